"""The ``tracked-imu`` pose source: the detector's pose fused with the car's gyro (filterpy).

The camera's pitch relative to the road is the body's pitch (what the gyro integrates) minus the
road plane's under the car, which moves with the road's grade and with one axle riding over a bump
(no chassis gyro sees it). So the filter carries both:

    phi'  = -(omega - b) + rho        camera pitch [rad, positive down]; omega the gyro's pitch rate
                                      (nose up), b its bias
    b'    = w_b                       the gyro's bias (a turn-on offset of up to 1 deg/s, then slow)
    rho'  = -rho / tau_rho + w_rho    the road plane's pitch rate under the car [rad/s]
    h'    = -(h - h_mount) / tau_h + w_h   the camera height [m]: back to the mount's, pushed by load

and each frame's pose estimate ``(phi, h)`` from the detector updates it. The measurement noise is
the detector's own: measured by a tracker fit to that detector where there is one, else learnt
online from its measurements (:mod:`perception.noise_estimate`, as ``tracked`` does), so the filter
adapts to whichever detector it serves instead of assuming one. The pitch's noise is learnt from
the estimates with the body's pitch as the gyro integrates it added back (``phi + integral of
omega``): what is left moves only with the road plane and the gyro's bias, slowly, so the
structure fit is not asked to tell the detector's noise from the car's pitching (round 10's runs
at 0.25 deg replayed, ``python -m evaluation.tracker_replay results/r10b_o2d_0.25_*``: the
scenarios without bumps or rough surface 0.48-0.62 of the raw error -> 0.47-0.59).

How fast the road may pitch under the car is not one number: a smooth road, a rough one (bumps: the
road plane and the camera's pitch relative to it move within a frame) and a step (a load, a mount
that shifts) are three modes of an interacting multiple model (filterpy's ``IMMEstimator``), chosen
frame by frame by the innovations. A measurement that even the rough mode cannot explain (the
chi-square gate, 2 dof, times 4) is not fused; after ``max_rejects`` in a row the state's uncertainty
is widened (not reset): pitch the road itself causes is a state here, not an outlier, so a crest is
followed, not fought.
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
class ImuTrackerParams:
    q_bias_rad_s: float = math.radians(0.02)  # the bias' random walk per sqrt(s)
    # the road plane's pitch rate: crests, dips and axles over bumps, in three modes mixed as an
    # interacting multiple model: a smooth road (q_road_rate), a rough one where the road plane
    # under the car pitches fast and the camera's pitch relative to it moves directly
    # (rough_road_rate, rough_pitch per sqrt(s)), and a step (a load put in, a mount that shifts:
    # jump_pitch, jump_height per frame). Chosen on replays of recorded episodes of both suites
    # (evaluation.tracker_replay) with oracle-2d at 0.1-0.4 deg of white pitch noise
    q_road_rate: float = 0.01  # [rad/s per sqrt(s)], on a smooth road
    tau_road_s: float = 0.5
    rough_road_rate: float = 0.2  # [rad/s per sqrt(s)]
    rough_pitch: float = math.radians(1.0)  # [rad per sqrt(s)]
    jump_pitch: float = math.radians(0.5)  # [rad per frame]
    jump_height: float = 0.03  # [m per frame]
    stay: tuple = (0.99, 0.8, 0.8)  # each mode's probability of holding for another frame
    q_height_m: float = 0.01  # [m per sqrt(s)]
    tau_height_s: float = 5.0
    gyro_noise_rad_s: float = math.radians(0.05)  # the gyro's white noise at the frame rate (inflated for the model)
    r_pitch_rad: float = math.radians(0.3)  # the detector's pitch noise before any frame is seen
    r_height_m: float = 0.05
    r_floor: tuple = (math.radians(0.02), 0.002)  # the noise estimate's floor (pitch [rad], height [m])
    max_rejects: int = 5


def fitted_noise(det) -> tuple[float, float] | None:
    """The (pitch, height) error variances of detector ``det`` from a tracker fit to it, if any."""
    from .tracker import matching_params

    p = matching_params(det)
    return None if p is None else (float(p.R[1][1]), float(p.R[0][0]))


P_INIT = (math.radians(0.5) ** 2, math.radians(1.0) ** 2, 0.05 ** 2, 0.05 ** 2)


class ImuPoseTracker:
    """``update(pose_or_None, imu, dt) -> Pose`` once per frame (``imu``: the env's ``info["imu"]``)."""

    def __init__(self, params: ImuTrackerParams = ImuTrackerParams(), gate: float = CHI2_2DOF_999,
                 fitted_noise: tuple[float, float] | None = None):
        """``fitted_noise``: the detector's (pitch, height) error variances measured by a tracker fit
        to that detector (``perception.tracker.matching_params``), used as they are; None learns them."""
        from .noise_estimate import MeasurementNoise

        self.p, self.gate = params, gate
        self.fitted_noise = None if fitted_noise is None else np.asarray(fitted_noise, float)
        self.mount = (geometry.MOUNT_HEIGHT_M, geometry.MOUNT_PITCH_RAD)
        self.noise = MeasurementNoise([params.r_pitch_rad ** 2, params.r_height_m ** 2], np.array(params.r_floor) ** 2)
        self.reset()

    def set_mount(self, height_m: float, pitch_rad: float) -> None:
        self.mount = (float(height_m), float(pitch_rad))

    def reset(self) -> None:
        from .tracker import make_imm

        filters = []
        for _ in range(3):
            kf = KalmanFilter(dim_x=4, dim_z=2, dim_u=2)
            kf.H = np.array([[1.0, 0, 0, 0], [0, 0, 0, 1.0]])
            kf.R = np.diag([self.p.r_pitch_rad ** 2, self.p.r_height_m ** 2])
            kf.x = np.zeros((4, 1))
            kf.P = np.diag(P_INIT)
            filters.append(kf)
        self.imm = make_imm(filters, self.p.stay)
        self.noise.reset()
        self.body = 0.0  # the body's pitch as the gyro integrates it [rad, nose up] since the first frame
        self.initialised = False
        self.rejects = 0
        self.nis: list[float] = []  # normalised innovation squared of each measured frame (gated or not)

    @property
    def R(self) -> np.ndarray:
        """The measurement covariance in use (pitch rad^2, height m^2)."""
        return self.imm.filters[0].R

    def _init(self, pose: Pose) -> None:
        for kf in self.imm.filters:
            kf.x = np.array([[pose.pitch_rad], [0.0], [0.0], [pose.height_m]])
            kf.P = np.diag(P_INIT)
        self.imm.x = self.imm.filters[0].x.copy()
        self.initialised = True

    def _predict(self, omega: float, dt: float) -> None:
        p = self.p
        a_r, a_h = math.exp(-dt / p.tau_road_s), math.exp(-dt / p.tau_height_s)
        F = np.array([[1.0, dt, dt, 0.0], [0.0, 1.0, 0.0, 0.0], [0.0, 0.0, a_r, 0.0], [0.0, 0.0, 0.0, a_h]])
        B = np.array([[-dt, 0.0], [0.0, 0.0], [0.0, 0.0], [0.0, (1 - a_h) * self.mount[0]]])  # the height relaxes to the mount's
        base = [(p.gyro_noise_rad_s * dt) ** 2, p.q_bias_rad_s ** 2 * dt, p.q_road_rate ** 2 * dt, p.q_height_m ** 2 * dt]
        for mode, kf in enumerate(self.imm.filters):
            q = list(base)
            if mode == 1:
                q[0] += p.rough_pitch ** 2 * dt
                q[2] = p.rough_road_rate ** 2 * dt
            elif mode == 2:
                q[0] += p.jump_pitch ** 2
                q[3] += p.jump_height ** 2
            kf.F, kf.B, kf.Q = F, B, np.diag(q)
        self.imm.predict(u=np.array([[omega], [1.0]]))

    def update(self, pose: Pose | None, imu: dict | None, dt: float) -> Pose:
        if not self.initialised:
            if pose is None:
                return Pose(*self.mount)
            self.noise.add([pose.pitch_rad, pose.height_m])
            self._init(pose)
            return self.estimate()
        rate = (imu or {}).get("pitch_rate")
        omega = float(rate) if rate is not None else 0.0
        self.body += omega * dt
        measured = pose is not None and pose.is_finite()
        if measured:
            z = np.array([[pose.pitch_rad], [pose.height_m]])
            # the noise from the estimate with the body's pitching taken out (module docstring)
            R = np.diag(self.noise.add([pose.pitch_rad + self.body, pose.height_m]) if self.fitted_noise is None
                        else self.fitted_noise)
            for kf in self.imm.filters:
                kf.R = R
        self._predict(omega, dt)
        if measured:
            from .tracker import fuse

            nis, fused = fuse(self.imm, z, R, self.gate)
            self.nis.append(nis)
            if fused:
                self.rejects = 0
            else:
                self.rejects += 1
                if self.rejects >= self.p.max_rejects:  # lost: widen, do not forget what is known
                    for kf in self.imm.filters:
                        kf.P[0, 0] += math.radians(0.5) ** 2
                        kf.P[2, 2] += 0.05 ** 2
                        kf.P[3, 3] += 0.03 ** 2
                    self.rejects = 0
        return self.estimate()

    def estimate(self) -> Pose:
        x = self.imm.x[:, 0]
        return Pose(float(x[3]), float(x[0]))

    @property
    def gyro_bias(self) -> float:
        return float(self.imm.x[1, 0])

    def std(self) -> tuple[float, float]:
        P = self.imm.P
        return float(math.sqrt(P[3, 3])), float(math.sqrt(P[0, 0]))
