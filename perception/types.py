"""The data types of perception: poses, lanes, frames, detections and the detector contract.

A detector turns a camera frame into 3D lanes in the ego ground frame (X right, Y forward, Z up,
metres; see ``clgo_env/geometry.py``). A *pose-estimating* detector also estimates the camera pose
(height [m], pitch [rad, positive = down]) from the frame; a *pose-dependent* one needs a pose
given. Every detector implements ``detect(frame, pose)``; pose estimators also ``estimate_pose``;
an oracle declares ``reads_truth = True`` to be handed the frame's ground truth.

:class:`DetectorBase` declares everything the runner reads, each with its default; a plug-in
that only satisfies the :class:`Detector` protocol is read through the same defaults
(:func:`perception.detector.traits`).
"""
from __future__ import annotations

import inspect
import math
from dataclasses import dataclass, field
from typing import Protocol, runtime_checkable

import numpy as np

#: what the agent is handed: the detector's lanes as they are, or tracked over frames
#: (``perception.lane_tracker``); here, where a command line can read it without importing filters
LANE_MODES = ("raw", "tracked")


@dataclass(frozen=True)
class Pose:
    height_m: float
    pitch_rad: float

    def is_finite(self) -> bool:
        return math.isfinite(self.height_m) and math.isfinite(self.pitch_rad)


@dataclass
class Lane3D:
    points: np.ndarray  # [N, 3] ego ground frame [m], N >= 2, Y increasing
    prob: float = 1.0


@dataclass
class GroundTruth:
    """What the simulator knows about a frame; only oracle detectors may read it."""

    lanes: list[np.ndarray]  # each [N, 3]
    visibility: list[np.ndarray]  # each [N]
    pose: Pose
    centre_lines: list[np.ndarray] = field(default_factory=list)
    centre_visibility: list[np.ndarray] = field(default_factory=list)
    t: float | None = None  # the frame's time in its episode [s] (None for dataset frames)

    @classmethod
    def from_frame(cls, f) -> "GroundTruth":
        """From a dataset frame (``clgo_env.dataset.Frame``)."""
        return cls(f.lane_lines, f.lane_visibility, Pose(f.cam_height, f.cam_pitch), f.centre_lines,
                   f.centre_visibility)

    @classmethod
    def from_info(cls, info: dict) -> "GroundTruth":
        """From the env's ``info`` dict."""
        return cls(info["lane_lines"], info["lane_visibility"], Pose(info["cam_height"], info["cam_pitch"]),
                   info.get("centre_lines", []), info.get("centre_visibility", []), info.get("t"))


@dataclass
class FrameInput:
    image: np.ndarray  # [H, W, 3] uint8 BGR
    truth: GroundTruth | None = None
    index: int = 0  # frame number within the episode / split


@dataclass
class Detection:
    """One frame's perception output. ``error`` is set (and ``lanes`` empty) when the detector
    failed on this frame; the pipeline records it and goes on."""

    lanes: list[Lane3D]
    pose: Pose | None  # the pose the lanes were detected with
    estimated_pose: Pose | None = None  # the detector's own estimate, where it made one
    error: str | None = None
    #: with tracked lanes (perception.lane_tracker): the filtered ego road the lanes are drawn
    #: from, which the agents steer and plan on, and the detector's own lanes
    road_model: object | None = None
    raw_lanes: list | None = None


@runtime_checkable
class Detector(Protocol):
    name: str
    estimates_pose: bool

    def reset(self) -> None: ...

    def estimate_pose(self, frame: FrameInput) -> Pose: ...

    def detect(self, frame: FrameInput, pose: Pose) -> list[Lane3D]: ...


class DetectorBase:
    """The detector contract: what the runner reads of a detector, each with its default.

    * ``name``: shown in tables and results;
    * ``estimates_pose``: it implements :meth:`estimate_pose`, so it can serve the ``predicted``
      and ``tracked`` pose sources;
    * ``reads_truth``: it is handed ``frame.truth`` (the oracles; every other detector gets None);
    * ``uses_pose``: its lanes depend on the pose it is given (False for the 3D oracle, which is
      pose-blind: sweeps of the pose it is given are refused for it);
    * :meth:`files`: the files whose contents change its results (weights, its own source, the
      files of any detector it wraps); run_eval fingerprints their contents, so that an edited
      plug-in or new weights never reuse old episodes.
    """

    name: str = "detector"
    estimates_pose: bool = False
    reads_truth: bool = False
    uses_pose: bool = True

    def reset(self) -> None:
        """A new episode (or a new, unrelated frame sequence) begins."""

    def estimate_pose(self, frame: FrameInput) -> Pose:
        raise NotImplementedError(f"detector {self.name!r} does not estimate the camera pose")

    def detect(self, frame: FrameInput, pose: Pose) -> list[Lane3D]:
        raise NotImplementedError

    def files(self) -> list[str]:
        """The source file of the detector's class; override to add weights or wrapped detectors'
        files (and call ``super().files()``)."""
        return source_files(type(self))


def source_files(*objects) -> list[str]:
    """The source files that define ``objects`` (classes or functions), where Python knows them."""
    out = []
    for obj in objects:
        try:
            path = inspect.getsourcefile(obj)
        except TypeError:  # built-in or C-defined
            path = None
        if path and path not in out:
            out.append(path)
    return out
