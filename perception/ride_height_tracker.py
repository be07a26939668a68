"""The ``tracked-rh`` pose source: the detector's pose fused with the car's ride-height sensors.

A car with automatic headlamp levelling measures each axle's suspension travel and computes from
them the body's pitch and height over the road plane under its wheels (``info["ride_height"]``,
:mod:`clgo_env.ride_height`): frame by frame, with a bump under one axle, a grade change and a load
in the boot, everything that moves the camera relative to the road through the suspension. What
it cannot see is the camera itself moving on the chassis (a mount that shifts or drifts) and a
calibration that was wrong from the start; those the detector's pose reveals, averaged over many
frames. So the state here is small: the offset ``o = (pitch, height)`` of the camera's true pose
from the levelling's, and each frame's measurement is ``z = detector's pose - levelling pose =
o + the detector's error - the levelling's error``; the output is ``levelling pose + o``.

The offset holds still, drifts (a mount creeping) or jumps (a mount that shifts, a knock): three
modes of an interacting multiple model (filterpy's ``IMMEstimator``, the same constructor and gated
measurement step as the other pose trackers: :func:`perception.tracker.make_imm`,
:func:`perception.tracker.fuse`). The measurement noise is the detector's own, as for
``tracked-imu``: a tracker fit to that detector where there is one, else learnt online from the
series ``z`` (:mod:`perception.noise_estimate`), which holds the detector's noise on top of a
nearly constant offset, whatever the road does. Without a ride-height reading (a car without the
sensors, or a frame where they fail) it passes the detector's estimate on (``predicted``).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from filterpy.kalman import KalmanFilter

from clgo_env import geometry

from .tracker import CHI2_2DOF_999
from .types import Pose


@dataclass(frozen=True)
class RideHeightTrackerParams:
    q_pitch: float = math.radians(0.005)  # the offset's random walk, steady mode [rad per sqrt(s)]
    q_height: float = 0.0005  # [m per sqrt(s)]
    drift_pitch: float = math.radians(0.03)  # drifting mode (a mount creeping) [rad per sqrt(s)]
    drift_height: float = 0.003  # [m per sqrt(s)]
    jump_pitch: float = math.radians(0.5)  # step mode (a mount that shifts) [rad per frame]
    jump_height: float = 0.03  # [m per frame]
    stay: tuple = (0.999, 0.9, 0.8)  # each mode's probability of holding for another frame
    # (the modes' noises and ``stay`` chosen on replays, evaluation.tracker_replay, of oracle-2d
    # drives at 0.25 deg on both suites, seeds 100-101, and of CLGo's on the default suite, seed
    # 100: not the evaluation's seeds)
    offset_pitch: float = math.radians(0.5)  # the offset's prior: a calibration's typical error
    offset_height: float = 0.03
    r_pitch_rad: float = math.radians(0.3)  # the detector's noise before any frame is seen
    r_height_m: float = 0.05
    r_floor: tuple = (math.radians(0.02), 0.002)  # the noise estimate's floor (pitch [rad], height [m])
    max_rejects: int = 5


class RideHeightPoseTracker:
    """``update(pose_or_None, ride_height, dt) -> Pose`` once per frame (``ride_height``: the env's
    ``info["ride_height"]``, with the levelling's ``pitch`` and ``height``).

    State: the offset ``o`` (pitch, height) and the detector's correlated error ``c`` (pitch,
    height), an AR(1) each; ``z = o + c + white noise``. A detector whose error lasts seconds (CLGo
    reads a hill's slope as pitch: 0.96 from frame to frame) would otherwise drag the offset along
    with it."""

    def __init__(self, params: RideHeightTrackerParams = RideHeightTrackerParams(), gate: float = CHI2_2DOF_999,
                 fitted_noise: tuple[float, float] | None = None):
        """``fitted_noise``: the detector's (pitch, height) error variances from a tracker fit to
        that detector (:func:`perception.imu_tracker.fitted_noise`): the total of the error model's
        prior, which is then learnt from the frames either way."""
        from .noise_estimate import CorrelatedNoise

        self.p, self.gate = params, gate
        total = np.asarray(fitted_noise if fitted_noise is not None else (params.r_pitch_rad ** 2, params.r_height_m ** 2), float)
        self.mount = (geometry.MOUNT_HEIGHT_M, geometry.MOUNT_PITCH_RAD)
        self.noise = CorrelatedNoise((0.5 * total, 0.5 * total, np.full(2, 0.9)), np.array(params.r_floor) ** 2)
        self.reset()

    def set_mount(self, height_m: float, pitch_rad: float) -> None:
        self.mount = (float(height_m), float(pitch_rad))

    #: the error model is learnt from the frames whatever the prior (``fitted_noise``)
    noise_source = "online"

    def reset(self) -> None:
        from .tracker import make_imm

        p = self.p
        r, s, _ = self.noise.prior
        filters = []
        for _ in range(3):
            kf = KalmanFilter(dim_x=4, dim_z=2)
            kf.H = np.array([[1.0, 0, 1.0, 0], [0, 1.0, 0, 1.0]])
            kf.R = np.diag(r)
            kf.x = np.zeros((4, 1))
            kf.P = np.diag([p.offset_pitch ** 2, p.offset_height ** 2, *s])
            filters.append(kf)
        self.imm = make_imm(filters, p.stay)
        self.noise.reset()
        self.rejects = 0
        self.nis: list[float] = []
        self.innovations: list[np.ndarray] = []  # (height, pitch), each over its standard deviation
        self.last = Pose(*self.mount)

    def _predict(self, dt: float, s: np.ndarray, rho: np.ndarray) -> None:
        p = self.p
        qc = list(s * (1 - rho ** 2))
        qs = ([p.q_pitch ** 2 * dt, p.q_height ** 2 * dt], [p.drift_pitch ** 2 * dt, p.drift_height ** 2 * dt],
              [p.q_pitch ** 2 * dt + p.jump_pitch ** 2, p.q_height ** 2 * dt + p.jump_height ** 2])
        F = np.diag([1.0, 1.0, *rho])
        for kf, q in zip(self.imm.filters, qs):
            kf.F, kf.Q = F, np.diag(q + qc)
        self.imm.predict()

    @staticmethod
    def levelling(ride_height: dict | None) -> Pose | None:
        """The levelling's pose in a frame's ``info["ride_height"]``, or None where it has none."""
        if not ride_height:
            return None
        pitch, height = ride_height.get("pitch"), ride_height.get("height")
        if pitch is None or height is None or not (math.isfinite(pitch) and math.isfinite(height)):
            return None
        return Pose(float(height), float(pitch))

    def update(self, pose: Pose | None, ride_height: dict | None, dt: float) -> Pose:
        level = self.levelling(ride_height)
        if level is None:  # no sensors this frame: the detector's estimate, else the last output
            self.last = pose if pose is not None and pose.is_finite() else self.last
            self.innovations.append(np.full(2, np.nan))  # keeps the frames' order
            return self.last
        measured = pose is not None and pose.is_finite()
        if measured:
            z = np.array([[pose.pitch_rad - level.pitch_rad], [pose.height_m - level.height_m]])
            r, s, rho = self.noise.add(z[:, 0])
        else:
            r, s, rho = self.noise.model
        self._predict(dt, s, rho)
        if measured:
            R = np.diag(r)
            for kf in self.imm.filters:
                kf.R = R
            from .tracker import fuse

            # gated on the step mode: a mount that shifts by more than the creeping mode explains
            # is what this filter is for (gated on that mode, a 1.5 deg shift seen with 0.1 deg of
            # noise was refused for frames, then taken up slowly)
            nis, fused, y = fuse(self.imm, z, R, self.gate, widest=2)
            self.nis.append(nis)
            self.innovations.append(y[::-1])  # (height, pitch), as the other trackers give them
            self.rejects = 0 if fused else self.rejects + 1
            if self.rejects >= self.p.max_rejects:  # lost: widen, do not forget what is known
                for kf in self.imm.filters:
                    kf.P[:2, :2] += np.diag([self.p.jump_pitch ** 2, self.p.jump_height ** 2])
                self.rejects = 0
        else:
            self.innovations.append(np.full(2, np.nan))  # keeps the frames' order
        o = self.imm.x[:, 0]
        self.last = Pose(level.height_m + float(o[1]), level.pitch_rad + float(o[0]))
        return self.last

    @property
    def offset(self) -> tuple[float, float]:
        """The estimated (height [m], pitch [rad]) of the camera from the levelling's pose."""
        return float(self.imm.x[1, 0]), float(self.imm.x[0, 0])

    def std(self) -> tuple[float, float]:
        P = self.imm.P
        return float(math.sqrt(P[1, 1])), float(math.sqrt(P[0, 0]))
