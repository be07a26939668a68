"""The registry of detectors by name, and :func:`run_detector`, which runs one safely.

Built-ins are known by ``"module:attr"`` strings (imported on first use, so that no detector module
is imported by the registry and the detectors, which import the types, form no cycle);
third-party packages register through the entry-point group ``clgo_env.detectors``
(``name = "package.module:factory"``); any ``package.module:Class`` path works without installing;
:func:`register` adds a factory at run time. :func:`create` looks them up in that order.
The data types live in :mod:`perception.types` and are re-exported here.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable

import numpy as np

from .plugins import LazyRegistry, entry_point, entry_point_names, resolve_plugin
from .types import (Detection, Detector, DetectorBase, FrameInput, GroundTruth, Lane3D, Pose,  # noqa: F401
                    source_files)  # (re-exported)

ENTRY_POINT_GROUP = "clgo_env.detectors"

#: the built-in detectors: name -> "module:factory"
BUILTIN = {
    "oracle": "perception.oracle:OracleDetector",
    "ipm-classic": "perception.ipm_classic:IPMClassicDetector",
    "clgo": "perception.clgo.detector:CLGoDetector",
    "clgo-stage1": "perception.clgo.detector:CLGoStage1Detector",
    "oracle-2d": "perception.oracle:Oracle2DDetector",
}

#: the pose sources that need the detector's own estimate
ESTIMATED_SOURCES = ("predicted", "tracked", "tracked-imu", "tracked-rh")


# ---------------------------------------------------------------------------------------------
# Registry
# ---------------------------------------------------------------------------------------------
_REGISTRY: dict[str, Callable[..., Detector]] = LazyRegistry("detector", BUILTIN)


def register(name: str):
    """Decorator: ``@register("my-detector")`` on a factory or class."""
    def deco(factory):
        _REGISTRY[name] = factory
        return factory
    return deco


def available() -> list[str]:
    return sorted(set(_REGISTRY.keys()) | entry_point_names(ENTRY_POINT_GROUP))


def resolve(name: str) -> Callable[..., Detector]:
    """The factory for ``name``: built-in, entry point, or ``package.module:Class``."""
    return resolve_plugin("detector", ENTRY_POINT_GROUP, name, _REGISTRY)


def create(name: str, **kwargs) -> Detector:
    from .plugins import call_factory

    det = call_factory("detector", name, resolve(name), **kwargs)
    for attr in ("detect", "reset"):
        if not callable(getattr(det, attr, None)):
            raise TypeError(f"detector {name!r} lacks a {attr}() method required by the Detector protocol")
    try:  # what it was created with: the pose tracker's fit is keyed by it (perception.tracker.detector_key)
        det.create_args = dict(kwargs)
    except AttributeError:  # a plug-in with __slots__ or a frozen class: keyed by its files alone
        pass
    return det


# ---------------------------------------------------------------------------------------------
# The contract, read the same way for subclasses of DetectorBase and protocol-only plug-ins
# ---------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Traits:
    """What the runner reads of a detector on every frame (:class:`perception.types.DetectorBase`'s
    fields; the files it reads are :func:`detector_files`, asked once per run)."""

    name: str
    estimates_pose: bool
    reads_truth: bool
    uses_pose: bool = True


def traits(det) -> Traits:
    """``det``'s contract, with :class:`DetectorBase`'s defaults for what it does not declare."""
    return Traits(str(getattr(det, "name", type(det).__name__)), bool(getattr(det, "estimates_pose", False)),
                  bool(getattr(det, "reads_truth", False)), bool(getattr(det, "uses_pose", True)))


def detector_files(det, factory=None) -> tuple[str, ...]:
    """The files whose contents change ``det``'s results: its ``files()`` (by default the source
    of its class), and the source of the ``factory`` that made it."""
    files = det.files() if callable(getattr(det, "files", None)) else source_files(type(det))
    if factory is not None:
        files = [*files, *source_files(factory)]
    return tuple(dict.fromkeys(str(f) for f in files))


def check_pose_source(det, source: str, label: str | None = None) -> None:
    """A clear error when ``source`` needs a pose estimate that ``det`` cannot give."""
    t = traits(det)
    if source in ESTIMATED_SOURCES and not t.estimates_pose:
        raise ValueError(f"detector {label or t.name!r} does not estimate the camera pose "
                         f"(estimates_pose = False), so pose source {source!r} cannot run; use gt or fixed, "
                         f"or give it a pose estimator (ipm-classic: --detector-arg pose_estimator=clgo)")


def distribution_version(name: str) -> str | None:
    """``dist==version`` of the installed package whose entry point registers detector ``name``."""
    ep = entry_point(ENTRY_POINT_GROUP, name) if name not in BUILTIN else None
    dist = getattr(ep, "dist", None)
    return f"{dist.name}=={dist.version}" if dist is not None else None


#: a lane point further than this from the camera is not a detection but a number gone wrong [m]
MAX_COORD_M = 1000.0


def check_pose(p, what: str = "estimate_pose") -> Pose:
    """``p`` if it is a finite :class:`Pose` within the camera model's range
    (:func:`clgo_env.geometry.validate_pose`), else ValueError."""
    from clgo_env.geometry import validate_pose

    if not isinstance(p, Pose):
        raise ValueError(f"{what} returned {type(p).__name__} {p!r}, expected a perception.types.Pose")
    if not p.is_finite():
        raise ValueError(f"{what} returned a non-finite pose {p!r}")
    try:
        validate_pose(float(p.height_m), float(p.pitch_rad))
    except (TypeError, ValueError) as e:
        raise ValueError(f"{what} returned {p!r}: {e}") from None
    return p


def check_lanes(lanes) -> tuple[list[Lane3D], list[str]]:
    """The lanes a detector returned, validated at the pipeline's boundary: a lane that is not
    ``[N >= 2, 3]`` finite points within :data:`MAX_COORD_M` is dropped; points out of order in Y are
    sorted; a probability outside [0, 1] is clipped. Each repair or drop is reported."""
    notes, shaped = [], []  # (k, note) a repair or drop of lane k; (k, points, probability) of the lanes of the right shape
    for k, lane in enumerate(lanes):
        try:
            pts, prob = np.asarray(lane.points, float), float(lane.prob)
        except (AttributeError, TypeError, ValueError) as e:
            notes.append((k, f"lane {k} dropped: not a Lane3D ({type(e).__name__}: {e})"))
            continue
        if pts.ndim != 2 or pts.shape[1] != 3 or len(pts) < 2:
            notes.append((k, f"lane {k} dropped: shape {pts.shape}, expected [N >= 2, 3]"))
            continue
        shaped.append((k, pts, prob))
    if not shaped:
        return [], [n for _, n in notes]
    # the checks of every lane at once, over their points laid end to end
    every = np.concatenate([pts for _, pts, _ in shaped])
    starts = np.cumsum([0] + [len(pts) for _, pts, _ in shaped[:-1]])
    finite = np.logical_and.reduceat(np.isfinite(every).all(axis=1), starts)
    with np.errstate(invalid="ignore"):
        biggest = np.maximum.reduceat(np.abs(every).max(axis=1), starts)
        backwards = np.diff(every[:, 1]) < 0
    backwards[starts[1:] - 1] = False  # not across two lanes
    unsorted = np.logical_or.reduceat(np.append(backwards, False), starts)
    clean = []
    for (k, pts, prob), ok, big, back in zip(shaped, finite, biggest, unsorted):
        if not (ok and math.isfinite(prob)):
            notes.append((k, f"lane {k} dropped: contains NaN or inf"))
            continue
        if big > MAX_COORD_M:
            notes.append((k, f"lane {k} dropped: a coordinate of {big:.3g} m (> {MAX_COORD_M:g} m)"))
            continue
        if back:
            pts = pts[np.argsort(pts[:, 1], kind="stable")]
            notes.append((k, f"lane {k} repaired: points sorted by Y"))
        if not 0.0 <= prob <= 1.0:
            notes.append((k, f"lane {k} repaired: probability {prob:g} clipped to [0, 1]"))
            prob = min(max(prob, 0.0), 1.0)
        clean.append(Lane3D(pts, prob))
    notes.sort(key=lambda n: n[0])  # in lane order, as one lane at a time gave them (stable: a lane's own in order)
    return clean, [n for _, n in notes]


def start_episode(det, seed: int | None = None) -> None:
    """``det`` before an episode: ``reset()``, then ``seed_episode(seed)`` where the detector draws
    its own errors per episode (e.g. oracle-2d's pose noise) and a seed is given."""
    det.reset()
    if seed is not None and callable(getattr(det, "seed_episode", None)):
        det.seed_episode(seed)


def run_detector(det: Detector, frame: FrameInput, pose: Pose | None) -> Detection:
    """Run one frame through ``det`` with the given pose (``None``: the detector's own estimate).

    The contract is enforced here, for every detector: exceptions (``SystemExit`` included),
    poses that are not a finite :class:`Pose` within the camera model's range, and malformed lanes
    (:func:`check_lanes`) are caught and reported in ``Detection.error``; the episode goes on."""
    estimated = None
    try:
        if pose is None:
            t = traits(det)
            if not t.estimates_pose:
                raise ValueError(f"detector {t.name!r} does not estimate the camera pose; give it one")
            estimated = check_pose(det.estimate_pose(frame))
        use = pose if pose is not None else estimated
        clean, notes = check_lanes(det.detect(frame, use))
        return Detection(clean, use, estimated, error="; ".join(notes) or None)
    except (Exception, SystemExit) as e:  # a failing detector must not end the episode
        what = f"exit({e.code!r})" if isinstance(e, SystemExit) else f"{type(e).__name__}: {e}"
        return Detection([], pose, estimated, error=what)
