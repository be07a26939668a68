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
the detector's own, estimated online from the innovations (covariance matching: ``R`` follows the
average of ``nu nu^T - H P H^T`` with a time constant of ``r_window`` frames), so the filter adapts
to whichever detector it serves instead of assuming one. An innovation outside the chi-square gate
is not fused; after ``max_rejects`` in a row the state's uncertainty is widened (not reset): pitch
the road itself causes is a state here, not an outlier, and while the innovations run high the
road rate's process noise is raised (up to tenfold), so a crest is followed, not fought.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from filterpy.kalman import KalmanFilter

from clgo_env import geometry

from .types import Pose

CHI2_2DOF_999 = 13.82


@dataclass(frozen=True)
class ImuTrackerParams:
    q_bias_rad_s: float = math.radians(0.02)  # the bias' random walk per sqrt(s)
    # the road plane's pitch rate: crests, dips and axles over bumps. Chosen by hand on single
    # episodes of the hard suite with oracle-2d at 0.25 deg of white pitch noise: a loose fixed
    # value followed crests but passed noise on smooth roads, a tight one lost a crest (and the
    # road); a tight base with the boost below did both. The measured result is the README's
    # trackers run (run_eval.py --suite hard ... --pose predicted tracked tracked-imu)
    q_road_rate: float = 0.02  # [rad/s per sqrt(s)], on a smooth road
    tau_road_s: float = 0.5
    # ... raised while the innovations say the road pitches more than that (a crest, a dip, a bump):
    # q_road_rate x min(max_road_boost, max(1, nis_avg / 2)), nis_avg the normalised innovation
    # squared averaged over nis_window frames (2 on average where the model holds)
    nis_window: float = 10.0
    max_road_boost: float = 10.0
    q_height_m: float = 0.01  # [m per sqrt(s)]
    tau_height_s: float = 5.0
    gyro_noise_rad_s: float = math.radians(0.05)  # the gyro's white noise at the frame rate (inflated for the model)
    r_pitch_rad: float = math.radians(0.3)  # the detector's pitch noise before any innovation is seen
    r_height_m: float = 0.05
    r_window: float = 100.0  # frames: the time constant of the online noise estimate
    r_floor: tuple = (math.radians(0.02), 0.005)  # the estimate's floor (pitch [rad], height [m])
    max_rejects: int = 5


class ImuPoseTracker:
    """``update(pose_or_None, imu, dt) -> Pose`` once per frame (``imu``: the env's ``info["imu"]``)."""

    def __init__(self, params: ImuTrackerParams = ImuTrackerParams(), gate: float = CHI2_2DOF_999):
        self.p, self.gate = params, gate
        self.mount = (geometry.MOUNT_HEIGHT_M, geometry.MOUNT_PITCH_RAD)
        self.reset()

    def set_mount(self, height_m: float, pitch_rad: float) -> None:
        self.mount = (float(height_m), float(pitch_rad))

    def reset(self) -> None:
        kf = KalmanFilter(dim_x=4, dim_z=2, dim_u=1)
        kf.H = np.array([[1.0, 0, 0, 0], [0, 0, 0, 1.0]])
        kf.R = np.diag([self.p.r_pitch_rad ** 2, self.p.r_height_m ** 2])
        self.kf = kf
        self.initialised = False
        self.rejects = 0
        self.nis: list[float] = []  # normalised innovation squared of each measured frame (gated or not)
        self.nis_avg = 2.0

    def _init(self, pose: Pose) -> None:
        kf = self.kf
        kf.x = np.array([[pose.pitch_rad], [0.0], [0.0], [pose.height_m]])
        kf.P = np.diag([math.radians(0.5) ** 2, math.radians(1.0) ** 2, 0.05 ** 2, 0.05 ** 2])
        self.initialised = True

    def _predict(self, omega: float, dt: float) -> None:
        p, kf = self.p, self.kf
        a_r, a_h = math.exp(-dt / p.tau_road_s), math.exp(-dt / p.tau_height_s)
        kf.F = np.array([[1.0, dt, dt, 0.0], [0.0, 1.0, 0.0, 0.0], [0.0, 0.0, a_r, 0.0], [0.0, 0.0, 0.0, a_h]])
        kf.B = np.array([[-dt], [0.0], [0.0], [0.0]])
        boost = min(p.max_road_boost, max(1.0, self.nis_avg / 2.0))
        kf.Q = np.diag([(p.gyro_noise_rad_s * dt) ** 2, p.q_bias_rad_s ** 2 * dt, (boost * p.q_road_rate) ** 2 * dt,
                        p.q_height_m ** 2 * dt])
        kf.predict(u=np.array([[omega]]))
        kf.x[3, 0] += (1 - a_h) * self.mount[0]  # the height relaxes to the mount's

    def update(self, pose: Pose | None, imu: dict | None, dt: float) -> Pose:
        kf = self.kf
        if not self.initialised:
            if pose is None:
                return Pose(*self.mount)
            self._init(pose)
            return self.estimate()
        omega = float(imu["pitch_rate"]) if imu else 0.0
        self._predict(omega, dt)
        if pose is not None and pose.is_finite():
            z = np.array([[pose.pitch_rad], [pose.height_m]])
            nu = z - kf.H @ kf.x
            HPH = kf.H @ kf.P @ kf.H.T
            S = HPH + kf.R
            d2 = float((nu.T @ np.linalg.solve(S, nu)).item())
            self.nis_avg += (min(d2, 4 * self.gate) - self.nis_avg) / self.p.nis_window
            self.nis.append(d2)
            if d2 <= self.gate:
                kf.update(z)
                self.rejects = 0
            else:
                self.rejects += 1
                if self.rejects >= self.p.max_rejects:  # lost: widen, do not forget what is known
                    kf.P[0, 0] += math.radians(0.5) ** 2
                    kf.P[2, 2] += 0.05 ** 2
                    kf.P[3, 3] += 0.03 ** 2
                    self.rejects = 0
            # covariance matching: the detector's own noise, from its innovations
            a = 1.0 / self.p.r_window
            r = (1 - a) * np.diag(kf.R) + a * np.maximum((nu[:, 0] ** 2) - np.diag(HPH), 0.0)
            floor = np.array(self.p.r_floor) ** 2
            kf.R = np.diag(np.maximum(r, floor))
        return self.estimate()

    def estimate(self) -> Pose:
        x = self.kf.x[:, 0]
        return Pose(float(x[3]), float(x[0]))

    @property
    def gyro_bias(self) -> float:
        return float(self.kf.x[1, 0])

    def std(self) -> tuple[float, float]:
        return float(math.sqrt(self.kf.P[3, 3])), float(math.sqrt(self.kf.P[0, 0]))
