"""The ``tracked-imu`` pose source: the detector's pose fused with the car's gyro (filterpy).

The camera's pitch relative to the road is the body's pitch (what the gyro integrates) minus the
road plane's under the car, which moves with the road's grade and with one axle riding over a bump
(no chassis gyro sees it). So the filter carries both:

    phi'  = -(omega - b) + rho        camera pitch [rad, positive down]; omega the gyro's pitch rate
                                      (nose up), b its bias
    b'    = w_b                       the gyro's bias (a turn-on offset of up to 1 deg/s, then slow)
    rho'  = -rho / tau_rho + w_rho    the road plane's pitch rate under the car [rad/s]
    h'    = -(h - h_mount) / tau_h + w_h   the camera height [m]: back to the mount's, pushed by load
    L'    = w_L                       the pitch's level: where the suspension comes to rest, relative
                                      to the mount (a load, a mount that shifted)

and each frame's pose estimate ``(phi, h)`` from the detector updates it. The suspension tells the
filter how the pitch relative to the road moves when nothing but the tyres' force acts: it settles
to ``k u`` a fraction of a second after the acceleration ``u`` the tyres achieved changes (the grade
enters it), ``dev' = alpha dev + beta u`` with ``dev = phi - phi_mount - L``, ``alpha = -1 / lag``,
``beta = k / lag`` and ``k`` the response of the vision-only ``tracked``'s fitted model
(:mod:`perception.tracker`).
Put together with the kinematics above it is one more measurement each frame, the gyro's rate:

    omega + beta u - alpha phi_mount = b + rho - alpha phi + alpha L   (+ the model's error)

so on a smooth road the gyro pins the road plane's rate ``rho`` (a hill's grade change is seen as
it happens, not learnt from noisy estimates) and the pitch between frames. The accelerometer says
how fast the road plane pitches directly: a car following the road's vertical curve (a crest, a
dip, a grade change) accelerates vertically at ``v^2 kappa``, and the road under it pitches at ``v
kappa``, so

    a_z / v = rho + c / v        a_z = f_x sin(theta) + f_z cos(theta) - g, the world-vertical
                                 acceleration from the specific force (theta, the body's absolute
                                 pitch, from sin(theta) = (f_x - v') / g with v' the wheel speed's
                                 rate of change); c the accelerometer's bias (a state: up to 20 mg
                                 at turn-on, 0.2 m/s^2, as much as a crest's whole signal)

is one more row: without it, the onset of a crest or a dip is pitch the model cannot explain for
the frames the detector needs to show it. The body's heave on a rough road or over a bump is in
``a_z`` too: that row's noise grows with the recent frame-to-frame changes of ``a_z`` (a road's
vertical curve changes it smoothly, a bump from one frame to the next), the same in every mode
(a mode that widened it would lose likelihood on every frame the row says little). The model knows
the tyres' force, not the road's bumps: its error's variance grows with the acceleration, its rate of
change and the gyro's own rate changes from frame to frame (a bump shows there first; quadratically
above a knee, so a rough road switches the model off while a hill's single rate step does not).
The measurement noise is the detector's own: measured by a tracker fit to that detector where
there is one, else learnt online from its measurements (:mod:`perception.noise_estimate`, as
``tracked`` does), so the filter adapts to whichever detector it serves instead of assuming one.
Where the fit found a slow part in the detector's error (``TrackerParams.error_ar1``: CLGo reads
the road's slope as pitch for as long as the slope lasts), that part is two more states (height,
pitch; an AR(1) each), and every motion mode runs under two error models, slow and white (the
error states held at 0, ``R`` the whole variance), as in ``tracked``: the innovations choose.
The pitch's noise is learnt from the estimates with the body's pitch as the gyro integrates it
added back (``phi + integral of omega``): what is left moves only with the road plane and the
gyro's bias, slowly, so the structure fit is not asked to tell the detector's noise from the car's
pitching.

How fast the road may pitch under the car is not one number: a smooth road, a rough one held for
seconds, a step (a load, a mount that shifts) and a bump held for a few frames (the road plane and
the camera's pitch relative to it move within a frame) are four modes of an interacting multiple
model (filterpy's ``IMMEstimator``), chosen frame by frame by the innovations. A measurement that
even the bump mode cannot explain (the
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
from clgo_env.imu import G

from .tracker import BUMP, CHI2_2DOF_999, JUMP, ROUGH
from .types import Pose


@dataclass(frozen=True)
class ImuTrackerParams:
    q_bias_rad_s: float = math.radians(0.02)  # the bias' random walk per sqrt(s)
    # the road plane's pitch rate: crests, dips and axles over bumps, in four modes mixed as an
    # interacting multiple model (perception.tracker.make_imm): a smooth road (q_road_rate), a rough
    # one held for seconds where the road plane under the car pitches fast and the camera's pitch
    # relative to it moves directly (rough_road_rate, rough_pitch per sqrt(s)), a step (a load put
    # in, a mount that shifts: jump_pitch, jump_height per frame, the level moving with the pitch)
    # and a bump held for a few frames (bump_road_rate, bump_pitch). Chosen on replays of recorded
    # episodes of both suites (evaluation.tracker_replay) with oracle-2d at 0.1-0.4 deg of white
    # pitch noise and with CLGo; with the bump as the only rough mode (round 14 to 35) a rough road
    # was lagged, as the vision tracker's was (perception.tracker.Modes)
    q_road_rate: float = 0.015  # [rad/s per sqrt(s)], on a smooth road
    tau_road_s: float = 0.5
    rough_road_rate: float = 0.2 / 3  # [rad/s per sqrt(s)]
    rough_pitch: float = math.radians(2.0) / 3  # [rad per sqrt(s)]
    bump_road_rate: float = 0.2  # [rad/s per sqrt(s)]
    bump_pitch: float = math.radians(2.0)  # [rad per sqrt(s)]
    jump_pitch: float = math.radians(0.5)  # [rad per frame]
    jump_height: float = 0.03  # [m per frame]
    stay: tuple = (0.99, 0.98, 0.8, 0.7)  # smooth, rough, step, bump: each mode's probability of holding
    q_height_m: float = 0.01  # [m per sqrt(s)]
    tau_height_s: float = 5.0
    q_level_rad: float = math.radians(0.01)  # the level's random walk [rad per frame]
    # the suspension model's pitch rate, how far it is trusted: its error's variance is the fitted
    # deviation's process noise times smooth_dev (smooth and step modes), rough_dev or bump_dev,
    # per frame, plus (accel_noise * beta * a)^2, (jerk_noise_s * beta * a')^2 and
    # bump_gain * m * (1 + m / bump_knee), m the mean square of the gyro rate's change from frame to
    # frame (over excite_tau_s): the model knows the tyres' force, not the road's bumps, and a bump
    # shows first in the gyro. Chosen on replays of tuning drives (seed 100, not the seeds reported);
    # accel_noise 3 -> 10 in round 37, for every detector, with the slow error model: where the
    # detector's error may be slow, a pitch the model misses while braking is read as that error
    # unless the model owns up to its doubt (replays of CLGo's runs, two error models:
    # hard_accel_brake 0.70 -> 0.61 x raw, brake_into_curve 0.57 -> 0.49; oracle-2d at 0.1 and 0.25
    # deg, white, whose fits find no slow part, unchanged to 0.01)
    # round 38: the row's suspension model is a lag, dev' = -(dev - k u) / suspension_lag_s, k the
    # pitch a step of acceleration settles to (settled_gain: the fit's second-order step response,
    # -0.35 deg per m/s^2 for the shipped car),
    # not the fit's first order, whose relaxation over 2.2 s (F[3, 3]) left a braking's pitch to the
    # road-rate and level states for seconds after it (the car's pitch answers within a few frames);
    # so accel_noise and jerk_noise_s scale a model that is right, 10 and 3 -> 0.1 and 0.1. Replays of
    # CLGo's runs of both suites (evaluation.tracker_replay results/r35_def results/r36c_hard): all 14
    # scenarios lower, hard_accel_brake 0.61 -> 0.56 x raw, crest_before_curve 0.80 -> 0.67,
    # tight_curves 0.60 -> 0.52
    suspension_lag_s: float = 0.1
    smooth_dev: float = 0.1
    rough_dev: float = 1.0
    bump_dev: float = 30.0
    accel_noise: float = 0.1
    jerk_noise_s: float = 0.1
    bump_gain: float = 10.0
    excite_tau_s: float = 0.5
    bump_knee: float = 1e-4  # [(rad/s)^2]
    gyro_noise_rad_s: float = math.radians(0.05)  # the gyro's white noise at the frame rate (inflated for the model)
    r_pitch_rad: float = math.radians(0.3)  # the detector's pitch noise before any frame is seen
    r_height_m: float = 0.05
    r_floor: tuple = (math.radians(0.02), 0.002)  # the noise estimate's floor (pitch [rad], height [m])
    max_rejects: int = 5
    # the accelerometer's road-rate row a_z / v = rho + c / v (module docstring): its white noise
    # (the heave the row ignores, with the sensor's own, at the frame rate), the gain on the recent
    # mean square of a_z's change from frame to frame (over excite_tau_s: a rough road's heave), the
    # speed below which it is not used (v small: a_z / v is noise), and the bias c's random walk.
    # Chosen on replays of the hard and default suites' recorded episodes (oracle-2d at 0.1-0.4
    # deg, CLGo) with evaluation.tracker_replay. The row's noise is the same in every mode: it
    # measures the road rate, whichever way the road moves; a rough mode that widened it (x100,
    # round 16 to 35) paid half the log of that factor in likelihood on every frame the row said
    # little, so the filter stayed smooth on a rough road (oracle-2d at 0.1 deg: rough_road
    # 1.15 x raw, with the row alike 0.93 x)
    # where the fit found a slow part in the detector's error, each error model's probability of
    # holding for another frame (slow, or white of the whole variance: ImuPoseTracker's slow_error)
    error_stay: float = 0.99
    vert_noise_mps2: float = 0.05
    vert_rough_gain: float = 1.0
    vert_min_speed_mps: float = 5.0
    q_vert_bias_mps2: float = 1e-4  # [m/s^2 per sqrt(s)]

    def __post_init__(self):
        if not (math.isfinite(self.suspension_lag_s) and self.suspension_lag_s > 0):
            raise ValueError(f"suspension_lag_s must be a time > 0 [s], got {self.suspension_lag_s}")


def settled_gain(fit, seconds: float = 1.0) -> float:
    """The camera pitch [rad] a step of 1 m/s^2 of achieved acceleration settles to, by the tracker
    fit ``fit`` (:class:`perception.tracker.TrackerParams`). Where it has a second-order pitch
    model, its step response: the first frame's where that is within 1 % of the response
    ``seconds`` later (the shipped car's dive holds from the first frame, -0.35 deg), else the
    later one (a damped spring's swing has died down by then). Else the first order's steady state
    ``b / (1 - a)``; a ValueError for a first order that does not relax (``a >= 1``)."""
    if fit.order2 is not None:
        (a1, a2), (b0, b1) = fit.order2["a"][1], fit.order2["b"][1]
        # dev_{k+1} = a1 dev_k + a2 dev_{k-1} + b0 u_{k+1} + b1 u_k, u a unit step at the first frame
        prev, later = 0.0, b0
        for _ in range(max(2, round(seconds / fit.dt)) - 1):
            prev, later = later, a1 * later + a2 * prev + b0 + b1
        return float(b0 if abs(later - b0) <= 0.01 * abs(b0) else later)
    a, b = float(np.asarray(fit.F, float)[3, 3]), float(np.asarray(fit.B, float)[3, 0])
    if not a < 1.0:
        raise ValueError(f"the tracker fit's first-order pitch model does not relax (F[3][3] = {a}): refit it "
                         f"with python -m evaluation.tracker_fit")
    return b / (1.0 - a)


def fitted_error(fit) -> tuple[tuple[float, float] | None, dict | None]:
    """What a tracker fit to the detector (``perception.tracker.matching_params``; None: there is
    none) tells this filter: the (pitch, height) variances of the whole error, its slow part
    included (what a filter that takes the error as white uses: ``tracked-rh``, and this one's
    white error model), and the slow part itself (``TrackerParams.error_ar1``, per axis height,
    pitch; None where the fit found the error white); ``(None, None)`` without a fit."""
    return (None, None) if fit is None else (fit.error_variance()[::-1], fit.error_ar1)


def fitted_noise(det) -> tuple[float, float] | None:
    """The (pitch, height) error variances of detector ``det`` from a tracker fit to it, if any
    (:func:`fitted_error`)."""
    from .tracker import matching_params

    return fitted_error(matching_params(det))[0]


#: the initial covariance of (pitch, gyro bias, road rate, height, level, accelerometer bias)
P_INIT = (math.radians(0.5) ** 2, math.radians(1.0) ** 2, 0.05 ** 2, 0.05 ** 2, math.radians(1.0) ** 2, 0.2 ** 2)
PHI, BIAS, ROAD, HEIGHT, LEVEL, VBIAS = range(6)
N_STATES = len(P_INIT)
#: where the fit found a slow part in the detector's error, it follows as two more states (height, pitch)
E_HEIGHT, E_PHI = 6, 7


class ImuPoseTracker:
    """``update(pose_or_None, imu, dt, accel, speed) -> Pose`` once per frame (``imu``: the env's
    ``info["imu"]``; ``accel``: the acceleration the tyres achieved, ``info["accel"]``, what
    ``tracked`` gets; ``speed``: the wheel speed [m/s], for the accelerometer's row)."""

    def __init__(self, params: ImuTrackerParams = ImuTrackerParams(), gate: float = CHI2_2DOF_999,
                 fitted_noise: tuple[float, float] | None = None, suspension=None, slow_error: dict | None = None):
        """``fitted_noise``: the detector's (pitch, height) error variances measured by a tracker fit
        to that detector (``perception.tracker.matching_params``), used as they are; None learns them.
        ``slow_error``: the slow part of that error as the fit found it (:func:`fitted_error`,
        ``TrackerParams.error_ar1``), with ``fitted_noise`` only: the error is then carried as a
        state under one error model and taken as white under another, as ``tracked`` does
        (``perception.tracker.Modes.error_stay``); None: white.
        ``suspension``: the fitted :class:`perception.tracker.TrackerParams` of the car: the pitch a
        step of acceleration settles to (:func:`settled_gain`) and the deviation's process noise;
        how fast it settles is ``params.suspension_lag_s``. None loads the shipped fit."""
        from .noise_estimate import MeasurementNoise
        from .tracker import TrackerParams

        self.p, self.gate = params, gate
        self.fitted_noise = None if fitted_noise is None else np.asarray(fitted_noise, float)
        if slow_error is not None and fitted_noise is None:
            raise ValueError("slow_error is a tracker fit's, and comes with that fit's fitted_noise")
        self.slow_error = slow_error
        self.n = N_STATES + (2 if slow_error is not None else 0)
        if slow_error is not None:
            from .tracker import slow_error_dynamics

            self._slow_rho, self._slow_q = slow_error_dynamics(slow_error)
        self.mount = (geometry.MOUNT_HEIGHT_M, geometry.MOUNT_PITCH_RAD)
        s = suspension or TrackerParams.load()
        Q = np.asarray(s.Q, float)
        gain = settled_gain(s)  # [rad per m/s^2]: the pitch a step of acceleration settles to
        self.alpha = -1.0 / params.suspension_lag_s  # [1/s]: the deviation's relaxation (negative)
        self.beta = gain / params.suspension_lag_s  # [rad/s per m/s^2]: nose down under braking
        self.dev_rate_var = Q[3, 3] / s.dt ** 2  # the fitted deviation's process noise as a rate variance
        # the rows a frame may have: the detector's pitch and height; the gyro and the suspension
        # model together, omega + beta u - alpha phi_mount = b + rho - alpha phi + alpha L (module docstring)
        # and the accelerometer's, a_z / v = rho + c / v (its last entry is 1 / v, set each frame)
        self._H = np.zeros((4, self.n))
        self._H[0, PHI] = self._H[1, HEIGHT] = 1.0
        if slow_error is not None:  # the detector measures the pose plus its slow error
            self._H[0, E_PHI] = self._H[1, E_HEIGHT] = 1.0
        self._H[2, [PHI, BIAS, ROAD, LEVEL]] = -self.alpha, 1.0, 1.0, self.alpha
        self._H[3, ROAD] = 1.0
        self.noise = MeasurementNoise([params.r_pitch_rad ** 2, params.r_height_m ** 2], np.array(params.r_floor) ** 2)
        self.reset()

    def set_mount(self, height_m: float, pitch_rad: float) -> None:
        self.mount = (float(height_m), float(pitch_rad))

    def reset(self) -> None:
        from .tracker import make_imm

        filters = []
        for _ in range(4 if self.slow_error is None else 8):  # the four modes (under each error model)
            kf = KalmanFilter(dim_x=self.n, dim_z=4, dim_u=2)
            kf.x = np.zeros((self.n, 1))
            kf.P = np.diag(self._p_init())
            filters.append(kf)
        if self.slow_error is None:
            self.imm = make_imm(filters, self.p.stay)
        else:  # slow error model first, then white; the innovations choose as in perception.tracker
            from .tracker import make_error_imm

            self.imm = make_error_imm(filters, self.p.stay, self.p.error_stay)
        self.noise.reset()
        self.body = 0.0  # the body's pitch as the gyro integrates it [rad, nose up] since the first frame
        self._last = None  # the previous frame's (gyro rate, acceleration)
        self._rate_change = 0.0  # mean square of the gyro rate's change a frame [(rad/s)^2]
        self._jerk = 0.0  # mean square of the acceleration's rate of change [(m/s^3)^2]
        self._speed = None  # the previous frame's wheel speed (for v')
        self._a_z = None  # the previous frame's world-vertical acceleration
        self._a_z_change = 0.0  # mean square of its change a frame [(m/s^2)^2]
        self.R_pose = np.diag([self.p.r_pitch_rad ** 2, self.p.r_height_m ** 2])
        self.initialised = False
        self.rejects = 0
        self.nis: list[float] = []  # normalised innovation squared of each measured frame (gated or not)
        self.innovations: list[np.ndarray] = []  # its innovation (height, pitch), each over its standard deviation

    @property
    def noise_source(self) -> str:
        """``"fitted"`` (the detector's own fit) or ``"online"`` (learnt from the measurements)."""
        return "online" if self.fitted_noise is None else "fitted"

    @property
    def R(self) -> np.ndarray:
        """The measurement covariance of the detector's pose in use (pitch rad^2, height m^2)."""
        return self.R_pose

    def _p_init(self) -> list:
        e = self.slow_error
        return list(P_INIT) + ([] if e is None else list(e["slow"]))  # E_HEIGHT, E_PHI: the fit's variances

    def _init(self, pose: Pose) -> None:
        x = np.zeros((self.n, 1))
        x[PHI, 0], x[HEIGHT, 0], x[LEVEL, 0] = pose.pitch_rad, pose.height_m, pose.pitch_rad - self.mount[1]
        for kf in self.imm.filters:
            kf.x = x.copy()
            kf.P = np.diag(self._p_init())
        self.imm.x = x.copy()
        self.initialised = True

    def _excitation(self, rate: float | None, accel: float, dt: float) -> float:
        """The suspension model's extra rate variance this frame: what the acceleration, its rate
        of change and the gyro's recent rate changes (a bump) say the model misses."""
        p = self.p
        if self._last is not None:
            k = math.exp(-dt / p.excite_tau_s)
            last_rate, last_accel = self._last
            if rate is not None and last_rate is not None:
                self._rate_change = k * self._rate_change + (1 - k) * (rate - last_rate) ** 2
            self._jerk = k * self._jerk + (1 - k) * ((accel - last_accel) / dt) ** 2
        self._last = (rate, accel)
        return ((p.accel_noise * self.beta * accel) ** 2 + p.jerk_noise_s ** 2 * self.beta ** 2 * self._jerk
                + p.bump_gain * self._rate_change * (1.0 + self._rate_change / p.bump_knee))

    def _vertical(self, imu: dict | None, speed: float | None, dt: float) -> float | None:
        """The world-vertical acceleration ``a_z`` [m/s^2] from the accelerometer (module
        docstring), or None without a reading, a speed or a previous frame's speed, or below the
        row's minimum speed; also updates the mean square of its change a frame."""
        f_x, f_z = (imu or {}).get("accel_x"), (imu or {}).get("accel_z")
        ok = all(v is not None and math.isfinite(v) for v in (f_x, f_z, speed)) and dt > 0
        last, self._speed = self._speed, (float(speed) if ok else None)
        if not ok or last is None:
            return None
        sin_th = min(0.3, max(-0.3, (f_x - (speed - last) / dt) / G))
        a_z = f_x * sin_th + f_z * math.sqrt(1.0 - sin_th * sin_th) - G
        if self._a_z is not None:
            k = math.exp(-dt / self.p.excite_tau_s)
            self._a_z_change = k * self._a_z_change + (1 - k) * (a_z - self._a_z) ** 2
        self._a_z = a_z
        return a_z if speed >= self.p.vert_min_speed_mps else None

    def _predict(self, omega: float, dt: float) -> None:
        p = self.p
        a_r, a_h = math.exp(-dt / p.tau_road_s), math.exp(-dt / p.tau_height_s)
        F = np.eye(self.n)
        F[PHI, BIAS] = F[PHI, ROAD] = dt
        F[ROAD, ROAD], F[HEIGHT, HEIGHT] = a_r, a_h
        B = np.zeros((self.n, 2))
        B[PHI, 0] = -dt
        B[HEIGHT, 1] = (1 - a_h) * self.mount[0]  # the height relaxes to the mount's
        base = np.diag([(p.gyro_noise_rad_s * dt) ** 2, p.q_bias_rad_s ** 2 * dt, p.q_road_rate ** 2 * dt,
                        p.q_height_m ** 2 * dt, p.q_level_rad ** 2, p.q_vert_bias_mps2 ** 2 * dt]
                       + [0.0] * (self.n - N_STATES))
        e = self.slow_error
        F_white = F
        if e is not None:  # the slow error: an AR(1) a frame per axis (the fit's), held at 0 by the white model
            F_white = F.copy()
            F[E_HEIGHT, E_HEIGHT], F[E_PHI, E_PHI] = self._slow_rho
            base[E_HEIGHT, E_HEIGHT], base[E_PHI, E_PHI] = self._slow_q
            F_white[E_HEIGHT, E_HEIGHT] = F_white[E_PHI, E_PHI] = 0.0
        for i, kf in enumerate(self.imm.filters):
            mode, white = i % 4, i >= 4
            q = base.copy()
            if white:
                q[N_STATES:, N_STATES:] = 0.0
            if mode in (ROUGH, BUMP):
                fast_pitch, fast_rate = (p.rough_pitch, p.rough_road_rate) if mode == ROUGH else (p.bump_pitch, p.bump_road_rate)
                q[PHI, PHI] += fast_pitch ** 2 * dt
                q[ROAD, ROAD] = fast_rate ** 2 * dt
            elif mode == JUMP:  # a step moves the pitch and its level together
                v = np.zeros((self.n, 1))
                v[PHI, 0] = v[LEVEL, 0] = 1.0
                q += p.jump_pitch ** 2 * (v @ v.T)
                q[HEIGHT, HEIGHT] += p.jump_height ** 2
            kf.F, kf.B, kf.Q = (F_white if white else F), B, q
        self.imm.predict(u=np.array([[omega], [1.0]]))

    def update(self, pose: Pose | None, imu: dict | None, dt: float, accel: float = 0.0,
               speed: float | None = None) -> Pose:
        if not self.initialised:
            if pose is None:
                return Pose(*self.mount)
            self.noise.add([pose.pitch_rad, pose.height_m])
            self._init(pose)
            return self.estimate()
        rate = (imu or {}).get("pitch_rate")
        rate = float(rate) if rate is not None and math.isfinite(rate) else None
        accel = float(accel) if accel is not None and math.isfinite(accel) else 0.0
        omega = rate if rate is not None else 0.0
        self.body += omega * dt
        excite = self._excitation(rate, accel, dt)
        a_z = self._vertical(imu, speed, dt)
        measured = pose is not None and pose.is_finite()
        if measured:
            # the noise from the estimate with the body's pitching taken out (module docstring)
            self.R_pose = np.diag(self.noise.add([pose.pitch_rad + self.body, pose.height_m])
                                  if self.fitted_noise is None else self.fitted_noise)
        self._predict(omega, dt)
        if not measured and rate is None and a_z is None:
            self.innovations.append(np.full(2, np.nan))
            return self.estimate()
        v = speed if a_z is not None else 1.0
        z = np.array([[pose.pitch_rad if measured else 0.0], [pose.height_m if measured else 0.0],
                      [omega + self.beta * accel - self.alpha * self.mount[1]], [a_z / v if a_z is not None else 0.0]])
        rows = ([0, 1] if measured else []) + ([2] if rate is not None else []) + ([3] if a_z is not None else [])
        H = self._H.copy()
        H[3, VBIAS] = 1.0 / v
        H, z = H[rows], z[rows]
        p = self.p
        r_vert = (p.vert_noise_mps2 ** 2 + p.vert_rough_gain * self._a_z_change) / v ** 2
        R_white = self.R_pose  # the white error model's: the error's whole variance
        if self.slow_error is not None:  # the slow model's: the fit's white part
            R_slow = np.maximum(self.R_pose - np.diag(np.asarray(self.slow_error["slow"], float)[::-1]), 0.0)
        for i, kf in enumerate(self.imm.filters):
            mode = i % 4
            dev = {ROUGH: p.rough_dev, BUMP: p.bump_dev}.get(mode, p.smooth_dev)
            R = np.zeros((4, 4))
            R[:2, :2] = R_white if i >= 4 or self.slow_error is None else R_slow
            R[2, 2] = dev * self.dev_rate_var + excite
            R[3, 3] = r_vert  # alike in every mode (ImuTrackerParams)
            kf.H, kf.R, kf.dim_z = H, R[np.ix_(rows, rows)], len(rows)  # the rows this frame has
        if not measured:
            self.imm.update(z)
            self.innovations.append(np.full(2, np.nan))  # no detector rows: keeps the frames' order
            return self.estimate()
        from .tracker import error_models_r, fuse

        R = self.imm.filters[0].R
        if self.slow_error is not None:  # the innovations' R: the error models' mix
            R = error_models_r(self.imm, R, self.imm.filters[4].R)
        nis, fused, y = fuse(self.imm, z, R, self.gate, widest=BUMP, gated=2)
        self.nis.append(nis)
        self.innovations.append(y[::-1])  # (height, pitch), as the other trackers give them
        if fused:
            self.rejects = 0
        else:
            self.rejects += 1
            if self.rejects >= self.p.max_rejects:  # lost: widen, do not forget what is known
                for kf in self.imm.filters:
                    kf.P[PHI, PHI] += math.radians(0.5) ** 2
                    kf.P[ROAD, ROAD] += 0.05 ** 2
                    kf.P[HEIGHT, HEIGHT] += 0.03 ** 2
                self.rejects = 0
        return self.estimate()

    def estimate(self) -> Pose:
        x = self.imm.x[:, 0]
        return Pose(float(x[HEIGHT]), float(x[PHI]))

    @property
    def gyro_bias(self) -> float:
        return float(self.imm.x[BIAS, 0])

    def std(self) -> tuple[float, float]:
        P = self.imm.P
        return float(math.sqrt(P[HEIGHT, HEIGHT])), float(math.sqrt(P[PHI, PHI]))
