"""The Detector protocol, its data types and the registry of detectors by name.

A detector turns a camera frame into 3D lanes in the ego ground frame (X right, Y forward, Z up,
metres; see ``clgo_env/geometry.py``). A *pose-estimating* detector also estimates the camera pose
(height [m], pitch [rad, positive = down]) from the frame; a *pose-dependent* one needs a pose
given. Every detector implements ``detect(frame, pose)``; pose estimators also ``estimate_pose``.

Registry: built-ins register with :func:`register`; third-party packages through the entry-point
group ``clgo_env.detectors`` (``name = "package.module:factory"``); and any ``package.module:Class``
path works without installing. :func:`create` finds them in that order.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Callable, Protocol, runtime_checkable

import numpy as np

from .plugins import entry_point_names, resolve_plugin

ENTRY_POINT_GROUP = "clgo_env.detectors"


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

    @classmethod
    def from_frame(cls, f) -> "GroundTruth":
        """From a dataset frame (``clgo_env.dataset.Frame``)."""
        return cls(f.lane_lines, f.lane_visibility, Pose(f.cam_height, f.cam_pitch), f.centre_lines,
                   f.centre_visibility)

    @classmethod
    def from_info(cls, info: dict) -> "GroundTruth":
        """From the env's ``info`` dict."""
        return cls(info["lane_lines"], info["lane_visibility"], Pose(info["cam_height"], info["cam_pitch"]),
                   info.get("centre_lines", []), info.get("centre_visibility", []))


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


@runtime_checkable
class Detector(Protocol):
    name: str
    estimates_pose: bool

    def reset(self) -> None: ...

    def estimate_pose(self, frame: FrameInput) -> Pose: ...

    def detect(self, frame: FrameInput, pose: Pose) -> list[Lane3D]: ...


# ---------------------------------------------------------------------------------------------
# Registry
# ---------------------------------------------------------------------------------------------
_REGISTRY: dict[str, Callable[..., Detector]] = {}


def register(name: str):
    """Decorator: ``@register("my-detector")`` on a factory or class."""
    def deco(factory):
        _REGISTRY[name] = factory
        return factory
    return deco


def _builtins() -> None:
    # importing the modules registers their detectors
    from . import ipm_classic, oracle  # noqa: F401
    try:
        from .clgo import detector as _clgo  # noqa: F401
    except ImportError:  # torch-less installs still get the oracle
        pass


def available() -> list[str]:
    _builtins()
    return sorted(set(_REGISTRY) | entry_point_names(ENTRY_POINT_GROUP))


def resolve(name: str) -> Callable[..., Detector]:
    """The factory for ``name``: built-in, entry point, or ``package.module:Class``."""
    _builtins()
    return resolve_plugin("detector", ENTRY_POINT_GROUP, name, _REGISTRY)


def create(name: str, **kwargs) -> Detector:
    from .plugins import call_factory

    det = call_factory("detector", name, resolve(name), **kwargs)
    for attr in ("detect", "reset"):
        if not callable(getattr(det, attr, None)):
            raise TypeError(f"detector {name!r} lacks a {attr}() method required by the Detector protocol")
    return det


def run_detector(det: Detector, frame: FrameInput, pose: Pose | None) -> Detection:
    """Run one frame through ``det`` with the given pose (``None``: the detector's own estimate).

    Exceptions, NaN poses and NaN lanes are caught and reported in ``Detection.error``."""
    estimated = None
    try:
        if pose is None or getattr(det, "always_estimate", False):
            if not getattr(det, "estimates_pose", False):
                raise ValueError(f"detector {det.name!r} does not estimate the camera pose; give it one")
            estimated = det.estimate_pose(frame)
            if not isinstance(estimated, Pose) or not estimated.is_finite():
                raise ValueError(f"estimate_pose returned a non-finite pose {estimated!r}")
        use = pose if pose is not None else estimated
        lanes = det.detect(frame, use)
        clean = []
        for k, lane in enumerate(lanes):
            pts = np.asarray(lane.points, float)
            if pts.ndim != 2 or pts.shape[1] != 3 or len(pts) < 2:
                raise ValueError(f"lane {k} has shape {pts.shape}, expected [N >= 2, 3]")
            if not (np.all(np.isfinite(pts)) and math.isfinite(lane.prob)):
                raise ValueError(f"lane {k} contains NaN or inf")
            clean.append(Lane3D(pts, float(lane.prob)))
        return Detection(clean, use, estimated)
    except Exception as e:  # a failing detector must not end the episode
        return Detection([], pose, estimated, error=f"{type(e).__name__}: {e}")
