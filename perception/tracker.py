"""A filterpy filter over camera height and pitch and their rates: the ``tracked`` pose source.

State, per axis (height, pitch) around the mount pose ``(h0, phi0)``: a slowly drifting *level*
(random walk: load, calibration drift, detector bias) and the suspension *deviation* that relaxes
as ``dev' = a dev + b u`` with ``u`` the longitudinal acceleration the tyres achieved [m/s^2]
(``info["accel"]``; braking pitches the nose down): ``x = [level_h, dev_h, level_phi, dev_phi]``; the detector
measures ``z = [h - h0, phi - phi0] = [level_h + dev_h, level_phi + dev_phi]``. Where the fit
holds a second-order model (``TrackerParams.order2``: ``dev_{k+1} = a1 dev_k + a2 dev_{k-1} + b0
u_{k+1} + b1 u_k``, the brakes' force building over a few frames and the spring answering it), each
axis carries its deviation of the frame before as a state as well and ``tracked`` uses that model.
The models and the deviation's process noise are fitted from simulated runs by
:mod:`evaluation.tracker_fit` per detector: ``tracker_params.json`` beside this file holds the shipped CLGo's;
``tracker_params/<detector>-<hash>.json`` another detector's (the hash of its weights and data
files). :func:`params_for` picks the file that matches the detector at hand and warns, naming the
command to fit one, when none does.

The filter mixes four motion modes (smooth road, rough road, a step in the level, a bump: :class:`Modes`)
as an interacting multiple model, so it smooths a smooth road without smoothing a bump away. Its
measurement noise is the detector's fitted ``R`` where the fit is the detector's own; for any
other detector it is learnt online from the measurements (:mod:`perception.noise_estimate`), so a
detector far more accurate than CLGo is not distrusted. A missing measurement (``None``)
only predicts. :meth:`reset` starts a new episode.
"""
from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from filterpy.kalman import KalmanFilter

from clgo_env import geometry

from .types import Pose

PARAMS_FILE = Path(__file__).with_name("tracker_params.json")
PARAMS_DIR = Path(__file__).with_name("tracker_params")
#: the files a tracker fit is keyed on: a detector's weights and data, not its source or caches
KEY_SUFFIXES = (".pt", ".pth", ".ckpt", ".npz", ".npy", ".bin", ".json", ".yaml", ".toml")
CHI2_2DOF_999 = 13.82
P0 = [0.05 ** 2, 0.02 ** 2, math.radians(1.0) ** 2, math.radians(1.0) ** 2]  # initial covariance


@dataclass
class TrackerParams:
    dt: float
    F: list  # 4x4
    B: list  # 4x1
    Q: list  # 4x4
    R: list  # 2x2
    mount_height_m: float = geometry.MOUNT_HEIGHT_M
    mount_pitch_rad: float = geometry.MOUNT_PITCH_RAD
    source: str = ""
    detector: str = ""  # the detector it was fitted to (its name) ...
    files_sha256: str = ""  # ... and the hash of its weights and data files (detector_key)
    #: "fitted": R is the detector's, measured against the truth by the fit; "online": the fit is
    #: another detector's, so the tracker learns the noise from the measurements (params_for)
    noise: str = "fitted"
    #: the suspension deviation as a second-order model per axis (height, pitch), fitted beside the
    #: first-order one: ``dev_{k+1} = a1 dev_k + a2 dev_{k-1} + b0 u_{k+1} + b1 u_k + w``, ``w`` of
    #: variance ``q``; ``{"a": [[a1, a2], [a1, a2]], "b": [[b0, b1], [b0, b1]], "q": [q_h, q_phi]}``.
    #: The car's pitch follows the achieved acceleration within a few frames (the brakes' force
    #: builds, the spring answers), which a first-order model fitted over bumpy roads lags by
    #: seconds. When set, ``tracked`` uses it; None: the first-order ``F``, ``B``, ``Q``
    #: (``tracked-imu``'s suspension row takes the pitch a step settles to from this model where it
    #: is set, else from the first order, and the deviation's noise from the first-order ``Q``)
    order2: dict | None = None
    #: the detector's error as a slow part and a white one, per axis (height, pitch):
    #: ``{"slow": [var_h, var_phi], "rho": [rho_h, rho_phi], "white": [var_h, var_phi]}``, the slow
    #: part an AR(1) of coefficient ``rho`` a frame. When set, the slow part is a state of its own
    #: (``e_{k+1} = rho e_k + w``) and ``R`` is the white part: a detector that reads the road's
    #: slope as pitch errs by the same amount for seconds, which a white ``R`` of the error's whole
    #: variance neither smooths nor describes (the innovations come out far below their chi-square
    #: mean). None: the error is white, of variance ``R``
    error_ar1: dict | None = None

    @classmethod
    def load(cls, path: Path = PARAMS_FILE) -> "TrackerParams":
        """The fitted parameters in ``path``; a missing or unreadable file is an error (a silent
        fallback would run ``tracked`` with parameters nobody fitted)."""
        path = Path(path)
        if not path.is_file():
            raise FileNotFoundError(f"{path}: the pose tracker's fitted parameters are missing; fit them with "
                                    f"`python -m evaluation.tracker_fit` (or reinstall the package)")
        try:
            params = cls(**json.loads(path.read_text()))
            e = params.error_ar1
            if e is not None and not (all(np.shape(e.get(k)) == (2,) for k in ("slow", "rho", "white"))
                                      and np.all(np.isfinite([*e["slow"], *e["rho"], *e["white"]]))
                                      and min(e["slow"]) >= 0 and all(0 <= r < 1 for r in e["rho"])):
                raise ValueError('"error_ar1" must hold "slow" >= 0, "rho" in [0, 1) and "white" of 2 finite numbers each')
            o = params.order2
            if o is not None and not (np.shape(o["a"]) == np.shape(o["b"]) == (2, 2) and np.shape(o["q"]) == (2,)
                                      and np.all(np.isfinite([*np.ravel(o["a"]), *np.ravel(o["b"]), *o["q"]]))):
                raise ValueError('"order2" must hold finite "a" and "b" of 2 x 2 and "q" of 2')
            return params
        except (ValueError, TypeError, KeyError) as e:
            raise ValueError(f"{path}: not a tracker parameter file ({e}); refit with `python -m evaluation.tracker_fit`") from None

    def error_variance(self) -> tuple[float, float]:
        """The detector's whole error variance (height m^2, pitch rad^2): ``R``'s, plus the slow
        part's where the fit found one (what a filter that takes the error as white should use)."""
        slow = self.error_ar1["slow"] if self.error_ar1 else (0.0, 0.0)
        return float(self.R[0][0] + slow[0]), float(self.R[1][1] + slow[1])

    @classmethod
    def default(cls, dt: float = 0.05) -> "TrackerParams":
        """Unfitted parameters, for tests and for fitting from scratch (never used silently)."""
        F = np.diag([1.0, 0.5, 1.0, 0.5])
        Q = np.diag([0.002 ** 2, 0.004 ** 2, math.radians(0.05) ** 2, math.radians(0.15) ** 2])
        R = np.diag([0.03 ** 2, math.radians(0.5) ** 2])
        return cls(dt, F.tolist(), np.zeros((4, 1)).tolist(), Q.tolist(), R.tolist(), source="fallback")


def detector_key(det) -> tuple[str, str]:
    """``(name, sha256)`` of a detector for the tracker's fit: its name, the contents of its
    weights and data files (:data:`KEY_SUFFIXES` among its ``files()``) and the arguments it was
    created with (:func:`perception.detector.create` records them), but those naming a file,
    whose contents count instead of their path: oracle-2d with 0.1 deg of pose noise is not
    the detector a fit at 0.4 deg was made for. A detector created without arguments keys as
    before arguments counted."""
    import hashlib
    import json

    from .detector import detector_files, traits

    h = hashlib.sha256()
    for f in sorted(set(detector_files(det))):
        path = Path(f)
        if path.suffix in KEY_SUFFIXES and path.is_file():
            h.update(path.name.encode() + b"\0" + hashlib.sha256(path.read_bytes()).digest())
    args = {k: v for k, v in sorted(getattr(det, "create_args", {}).items())
            if not (isinstance(v, str) and Path(v).is_file())}
    if args:
        h.update(b"args\0" + json.dumps(args, sort_keys=True, default=repr).encode())
    return traits(det).name, h.hexdigest()


def params_path(name: str, sha: str) -> Path:
    from clgo_env.atomic import safe_stem

    return PARAMS_DIR / f"{safe_stem(name)}-{sha[:12]}.json"


def matching_params(det) -> TrackerParams | None:
    """The parameters fitted to detector ``det`` itself (its own file, or the shipped one when it
    was fitted to ``det``), else None."""
    name, sha = detector_key(det)
    own = params_path(name, sha)
    if own.is_file():
        return TrackerParams.load(own)
    p = TrackerParams.load()
    return p if (p.detector, p.files_sha256) == (name, sha) else None


def params_for(det) -> TrackerParams:
    """The fitted parameters of detector ``det``: its own when one was fitted; else the shipped
    CLGo's motion model with the measurement noise learnt online (``noise = "online"``), and a
    warning that says how to fit one (the error of a detector is measured best against the truth:
    an online estimate cannot tell a detector's slowly varying error from the pitch itself)."""
    import dataclasses
    import json
    import warnings

    own = matching_params(det)
    if own is not None:
        return own
    name, sha = detector_key(det)
    p = TrackerParams.load()
    fitted = f"{p.detector} ({p.files_sha256[:12]})" if p.detector else "another detector"
    args = "".join(f" --detector-arg {k}={json.dumps(v) if not isinstance(v, str) else v}"
                   for k, v in sorted(getattr(det, "create_args", {}).items()))
    warnings.warn(f"the pose tracker's parameters were fitted to {fitted}, not to detector {name} ({sha[:12]}): "
                  f"it learns this detector's noise online; fit them with `python -m evaluation.tracker_fit "
                  f"--detector {name}{args}`", stacklevel=2)
    return dataclasses.replace(p, noise="online", error_ar1=None)  # another detector's slow error is not this one's


@dataclass(frozen=True)
class Modes:
    """The four motion modes the tracker mixes (an IMM): how the camera pose may move in a frame.

    * ``smooth``: the fitted suspension model with ``smooth_dev`` of its fitted process noise and a
      slow level (``level_step``: per frame, height m and pitch rad), what a smooth road does;
    * ``rough``: ``rough_dev`` times the noise on the deviation, held for seconds: a rough surface
      that keeps the camera pitching a little faster than the fitted model predicts;
    * ``jump``: the level may step by ``level_jump`` in a frame (a load put in, a mount that shifts);
    * ``bump``: ``bump_dev`` times the noise on the deviation, held for a few frames: a speed bump
      or a pothole.

    The fitted noise is one Gaussian over every road, which is too loose for a smooth road and too
    tight for a bump; the modes let the innovations choose. ``stay`` is each mode's probability of
    holding for another frame (:func:`make_imm` says where a mode goes when it leaves). With only a
    bump-wide rough mode (30 x, round 20 to 35), a rough road that pitches the camera by about twice
    the detector's noise a frame was too fast for the smooth mode and too slow for the bump mode,
    and the mix of the two lagged it: oracle-2d at 0.1 deg on rough_road was 1.15 x its raw
    estimate (worse than no filter); with the sustained 3 x mode 0.92 x, what a random walk tuned
    to that road's own pitch reaches (0.91; the oracle-model bound is 0.88).
    Chosen on replays of recorded episodes of both suites (evaluation.tracker_replay) with
    oracle-2d at 0.1, 0.25 and 0.4 deg of white pitch noise and with CLGo.
    """
    smooth_dev: float = 0.1
    rough_dev: float = 3.0
    #: the deviation's process noise grows with the acceleration, as ``(accel_noise * b * u)^2`` a
    #: frame on top of the mode's: the fitted gain ``b`` is one car's at one load, and a loaded car
    #: or a harder stop pitches otherwise (replays: loaded_car 0.74 -> 0.70 of raw at 0.1 deg,
    #: CLGo's hard_accel_brake 0.96 -> 0.83; the flat roads unchanged)
    accel_noise: float = 3.0
    #: the same for the second-order model (``TrackerParams.order2``), whose forced step follows
    #: the change of acceleration rather than the acceleration itself
    accel_noise_order2: float = 2.0
    level_step: tuple = (0.0005, math.radians(0.01))
    level_jump: tuple = (0.03, math.radians(0.5))
    bump_dev: float = 30.0
    stay: tuple = (0.99, 0.98, 0.8, 0.7)  # smooth, rough, jump, bump
    #: where the fit found a slow part in the detector's error (``TrackerParams.error_ar1``), the
    #: probability that the error model (slow, or white of the whole variance) holds for another
    #: frame: the IMM runs the four motion modes under each (replays of CLGo's round-35 runs: with
    #: the slow model alone flat_straight 0.53 x raw, with both 0.30 x as with the white fit, the
    #: hills' and crests' gains kept)
    error_stay: float = 0.99

    def __post_init__(self):
        if len(self.stay) != 4:
            raise ValueError(f"Modes.stay holds one probability per mode (smooth, rough, jump, bump), got {self.stay!r}")


#: the index of each mode's filter in the pose trackers' IMMs (:func:`make_imm`)
SMOOTH, ROUGH, JUMP, BUMP = range(4)


def mode_transitions(stay) -> tuple[np.ndarray, np.ndarray]:
    """The (smooth, rough, step[, bump]) modes' starting probabilities and transition matrix, one
    mode per entry of ``stay`` (each mode's probability to hold for another frame), starting mostly
    smooth. Three modes: a smooth road leaves to rough twice as often as to a step, and both return
    to smooth. Four (the pose trackers' :class:`Modes`): a smooth road leaves to a rough road, a
    step and a bump as 5 : 2 : 3; a rough road to smooth or a bump as 7 : 3; a bump ends on a
    smooth or a rough road alike."""
    s = stay
    if len(s) == 4:
        M = np.array([[s[0], (1 - s[0]) * 0.5, (1 - s[0]) * 0.2, (1 - s[0]) * 0.3],
                      [(1 - s[1]) * 0.7, s[1], 0.0, (1 - s[1]) * 0.3],
                      [1 - s[2], 0.0, s[2], 0.0],
                      [(1 - s[3]) * 0.5, (1 - s[3]) * 0.5, 0.0, s[3]]])
        return np.array([0.85, 0.05, 0.05, 0.05]), M
    M = np.array([[s[0], (1 - s[0]) * 0.7, (1 - s[0]) * 0.3], [1 - s[1], s[1], 0.0], [1 - s[2], 0.0, s[2]]])
    return np.array([0.9, 0.05, 0.05]), M


def make_error_imm(filters: list, stay, error_stay: float):
    """filterpy's IMM over the four motion modes under two error models (``filters``: the four under
    the slow one, then the four under the white one), the motion modes moving as
    :func:`mode_transitions` says and the error model holding with ``error_stay`` a frame; both
    error models equally likely at the start."""
    from filterpy.kalman import IMMEstimator

    if len(filters) != 2 * len(stay):
        raise ValueError(f"{len(filters)} filters but two error models of {len(stay)} modes")
    mu, M = mode_transitions(stay)
    s = error_stay
    return IMMEstimator(filters, np.kron([0.5, 0.5], mu), np.kron([[s, 1 - s], [1 - s, s]], M))


def slow_error_dynamics(error_ar1: dict) -> tuple[np.ndarray, np.ndarray]:
    """Per axis (height, pitch) the AR(1) coefficient a frame and the process noise of a fit's slow
    error (``TrackerParams.error_ar1``): ``e_{k+1} = rho e_k + w``, ``var w = var_s (1 - rho^2)``."""
    rho = np.asarray(error_ar1["rho"], float)
    return rho, np.asarray(error_ar1["slow"], float) * (1 - rho ** 2)


def error_models_r(imm, R_slow: np.ndarray, R_white: np.ndarray) -> np.ndarray:
    """The innovations' measurement covariance of a :func:`make_error_imm`: the slow and the white
    error models' mixed by their current probabilities."""
    w = float(np.sum(imm.mu[len(imm.mu) // 2:]))
    return (1 - w) * R_slow + w * R_white


def make_imm(filters: list, stay):
    """filterpy's IMM over the (smooth, rough, step[, bump]) filters, moving between them as
    :func:`mode_transitions` says."""
    from filterpy.kalman import IMMEstimator

    if len(filters) != len(stay):
        raise ValueError(f"{len(filters)} filters but {len(stay)} modes' stay probabilities")
    return IMMEstimator(filters, *mode_transitions(stay))


def fuse(imm, z: np.ndarray, R: np.ndarray, gate: float, widest: int = 1,
         gated: int | None = None) -> tuple[float, bool, np.ndarray]:
    """One measurement ``z`` into a predicted :func:`make_imm` (every mode's ``H`` alike): the
    normalised innovation squared against the mixed prior, and whether ``z`` was fused; one that
    even the widest mode (filter ``widest``: ``tracked``'s and ``tracked-imu``'s bump mode,
    ``tracked-rh``'s rough one) cannot explain
    (beyond ``4 * gate``) is not. ``gated``: only the first rows of ``z`` are the detector's (the
    NIS and the gate are theirs; the rest, an inertial sensor's, is fused with them). Also returns
    the detector's rows' innovation, each over its own standard deviation (for
    :func:`innovation_whiteness`)."""
    g = len(z) if gated is None else gated
    H, Rg = imm.filters[0].H[:g], R[:g, :g]
    y = z[:g] - H @ imm.x_prior
    S = H @ imm.P_prior @ H.T + Rg
    nis = (y.T @ np.linalg.solve(S, y)).item()
    normalised = y[:, 0] / np.sqrt(np.diag(S))
    wide = imm.filters[widest]
    y1 = z[:g] - H @ wide.x
    if (y1.T @ np.linalg.solve(H @ wide.P @ H.T + Rg, y1)).item() > 4 * gate:
        return nis, False, normalised
    imm.update(z)
    return nis, True, normalised


#: the floor of the online noise estimate (height m, pitch rad)
R_FLOOR = (0.002, math.radians(0.02))


class PoseTracker:
    """``update(pose_or_None, accel) -> Pose`` once per frame; ``std()`` gives the 1-sigma uncertainty.

    An interacting-multiple-model filter (filterpy's ``IMMEstimator``) over the fitted suspension
    model in four :class:`Modes`. The measurement noise is the fitted ``R`` (its variances) when
    the parameters were fitted to the detector at hand (``params.noise == "fitted"``), else learnt
    online from the measurements (:class:`perception.noise_estimate.MeasurementNoise`, the fitted
    ``R`` as its prior), so one fit serves detectors of any accuracy. A measurement that even the bump mode
    cannot explain (``gate``, chi-square of 2 dof, times 4) is not fused; after ``max_rejects`` in a
    row the state's uncertainty is widened (not reset)."""

    def __init__(self, params: TrackerParams | None = None, gate: float = CHI2_2DOF_999, max_rejects: int = 5,
                 modes: Modes = Modes()):
        from .noise_estimate import MeasurementNoise

        self.params = params or TrackerParams.load()
        self.gate, self.max_rejects, self.modes = gate, max_rejects, modes
        R = np.array(self.params.R, float)
        self.noise = MeasurementNoise(np.diag(R), np.array(R_FLOOR) ** 2)
        self.reset()

    def set_mount(self, height_m: float, pitch_rad: float) -> None:
        """The static calibration the spring model relaxes to (the scenario's camera mount)."""
        self.params.mount_height_m, self.params.mount_pitch_rad = float(height_m), float(pitch_rad)

    def _model(self):
        """The filter's matrices: ``F``, ``B`` (two inputs: this frame's acceleration and the last
        one), ``Q``, ``H`` and the indices of each axis' level and deviation. First order: ``x =
        [level_h, dev_h, level_phi, dev_phi]``; second order (``params.order2``): each axis adds
        its deviation of the frame before, ``x = [level_h, dev_h, dev_h', level_phi, dev_phi, dev_phi']``."""
        p = self.params
        if p.order2 is None:
            F, Q = np.array(p.F, float), np.array(p.Q, float)
            B = np.hstack([np.array(p.B, float), np.zeros((4, 1))])
            level, dev = [0, 2], [1, 3]
        else:
            o = p.order2
            F, B, Q = np.eye(6), np.zeros((6, 2)), np.zeros((6, 6))
            level, dev = [0, 3], [1, 4]
            for axis, (li, di) in enumerate(zip(level, dev)):
                F[di, di] = F[di + 1, di + 1] = 0.0
                F[di, [di, di + 1]] = o["a"][axis]
                F[di + 1, di] = 1.0
                B[di] = o["b"][axis]
                Q[di, di] = o["q"][axis]
                Q[li, li] = np.array(p.Q, float)[2 * axis, 2 * axis]
        e = p.error_ar1
        if e is not None:  # the detector's slow error, one AR(1) state per axis, after the rest
            n = len(F)
            F, B, Q = (np.pad(F, ((0, 2), (0, 2))), np.pad(B, ((0, 2), (0, 0))), np.pad(Q, ((0, 2), (0, 2))))
            (F[n, n], F[n + 1, n + 1]), (Q[n, n], Q[n + 1, n + 1]) = slow_error_dynamics(e)
        H = np.zeros((2, len(F)))
        H[0, [level[0], dev[0]]] = H[1, [level[1], dev[1]]] = 1.0
        if e is not None:
            H[0, -2] = H[1, -1] = 1.0
        return F, B, Q, H, level, dev

    def reset(self) -> None:
        m = self.modes
        F, B, Q, H, level, dev = self._model()
        n = len(F)
        p0 = np.zeros(n)
        p0[level], p0[dev] = (P0[0], P0[2]), (P0[1], P0[3])
        if self.params.order2 is not None:
            p0[[d + 1 for d in dev]] = p0[dev]
        if self.params.error_ar1 is not None:
            p0[-2:] = self.params.error_ar1["slow"]
        filters = []
        for mode in (SMOOTH, ROUGH, JUMP, BUMP):
            kf = KalmanFilter(dim_x=n, dim_z=2, dim_u=2)
            kf.F, kf.B, kf.H = F.copy(), B.copy(), H.copy()
            q = Q.copy()
            if mode != JUMP:
                scale = {SMOOTH: m.smooth_dev, ROUGH: m.rough_dev, BUMP: m.bump_dev}[mode]
                q[dev, dev] *= scale
                q[level, level] = np.array(m.level_step) ** 2
            else:
                q[level, level] += np.array(m.level_jump) ** 2
            kf.Q = q
            kf.R = np.array(self.params.R, float)
            kf.x = np.zeros((n, 1))
            kf.P = np.diag(p0)
            filters.append(kf)
        if self.params.error_ar1 is not None:
            # the fit says the detector's error is partly slow, but not on every road (CLGo's is near
            # white on a flat straight road, slow over hills and crests): the same four modes once
            # more with the error white, its states held at 0 and R its whole variance, and the
            # innovations choose between the two error models as between the motion modes
            import copy

            for f in filters[:4]:
                w = copy.deepcopy(f)
                w.F[-2:, :] = 0.0
                w.Q[-2:, :] = w.Q[:, -2:] = 0.0
                filters.append(w)
            self.imm = make_error_imm(filters, m.stay, m.error_stay)
        else:
            self.imm = make_imm(filters, m.stay)
        self._level, self._dev, self._p0 = level, dev, p0
        self._H_pose = H.copy()  # the pose itself: the level and the deviation, not the detector's slow error
        if self.params.error_ar1 is not None:
            self._H_pose[:, -2:] = 0.0
        self._mode_q = [f.Q.copy() for f in filters]  # each mode's process noise without the acceleration's part
        self._b_dev = B[dev]  # per axis, the gains of this frame's and the last frame's acceleration
        self._gain_noise = m.accel_noise if self.params.order2 is None else m.accel_noise_order2
        self._last_accel = 0.0
        self.noise.reset()
        self.initialised = False
        self.rejects = 0
        self.rejected_total = 0
        self.nis: list[float] = []  # normalised innovation squared of each measured frame (gated or not)
        self.innovations: list[np.ndarray] = []  # its innovation (height, pitch), each over its standard deviation

    @property
    def noise_source(self) -> str:
        """``"fitted"``: the detector's own fit gives the measurement noise; ``"online"``: learnt
        from the measurements."""
        return "online" if self.params.noise == "online" else "fitted"

    @property
    def R(self) -> np.ndarray:
        """The measurement covariance in use (height m^2, pitch rad^2)."""
        return self.imm.filters[0].R

    def _z(self, pose: Pose) -> np.ndarray:
        return np.array([[pose.height_m - self.params.mount_height_m], [pose.pitch_rad - self.params.mount_pitch_rad]])

    def update(self, pose: Pose | None, accel: float = 0.0, t: float | None = None) -> Pose:
        imm = self.imm
        accel = float(accel) if math.isfinite(accel) else 0.0
        u = np.array([[accel], [self._last_accel]])
        self._last_accel = accel
        measured = pose is not None and pose.is_finite()
        if measured and not self.initialised:
            z = self._z(pose)
            self.noise.add(z[:, 0])
            for f in imm.filters:  # start as a level offset
                f.x = np.zeros_like(f.x)
                f.x[self._level, 0] = z[:, 0]
            imm.x = imm.filters[0].x.copy()
            self.initialised = True
            return self.estimate()
        if measured:
            z = self._z(pose)
            R = np.diag(self.noise.add(z[:, 0])) if self.params.noise == "online" else np.diag(self.noise.prior[0])
            for f in imm.filters:
                f.R = R
            if self.params.error_ar1 is not None:  # the white error model's R: the whole variance
                R_all = R + np.diag(self.params.error_ar1["slow"])
                for f in imm.filters[4:]:
                    f.R = R_all
                R = error_models_r(imm, R, R_all)
        # the model's forced step this frame, times accel_noise: the uncertainty of the fitted gains
        excite = np.zeros(len(self._p0))
        excite[self._dev] = (self._gain_noise * (self._b_dev @ u)[:, 0]) ** 2
        excite = np.diag(excite)
        for f, q in zip(imm.filters, self._mode_q):
            f.Q = q + excite
        imm.predict(u=u)
        if not measured:
            self.innovations.append(np.full(2, np.nan))  # keeps the frames' order for innovation_whiteness
        else:
            nis, fused, y = fuse(imm, z, R, self.gate, widest=BUMP)
            self.nis.append(nis)
            self.innovations.append(y)
            if fused:
                self.rejects = 0
            else:
                self.rejects += 1
                self.rejected_total += 1
                if self.rejects >= self.max_rejects:  # lost: widen the state (not reset: pitch the
                    # road itself causes is not an outlier to start again from)
                    for f in imm.filters:
                        f.P = f.P + np.diag(self._p0)
                    self.rejects = 0
        return self.estimate()

    def estimate(self) -> Pose:
        h, phi = (self._H_pose @ self.imm.x)[:, 0]
        return Pose(float(h + self.params.mount_height_m), float(phi + self.params.mount_pitch_rad))

    def std(self) -> tuple[float, float]:
        """1-sigma uncertainty of (height [m], pitch [rad])."""
        H = self._H_pose
        P = H @ self.imm.P @ H.T
        return float(math.sqrt(P[0, 0])), float(math.sqrt(P[1, 1]))


def nis_consistency(nis, dof: int = 2) -> dict | None:
    """Is a filter's noise model right? Its normalised innovations squared (NIS) should be
    chi-square with ``dof`` degrees of freedom and white (Bar-Shalom, Li and Kirubarajan,
    *Estimation with Applications to Tracking and Navigation*, 5.4): the mean over N frames times N
    is chi-square with N dof degrees of freedom, so its two-sided 95 % band is
    ``[chi2.ppf(0.025, N dof), chi2.ppf(0.975, N dof)] / N``; the share of frames above the single
    frame's 95 % point should be near 5 %; and the NIS of consecutive frames should not be
    correlated (``autocorr1``, the lag-1 correlation; innovations that follow the road's slope or
    a lagging model make it positive). None with fewer than 10 frames."""
    from scipy import stats

    d = np.asarray([v for v in nis if math.isfinite(v)], float)
    if len(d) < 10:
        return None
    n = len(d)
    lo, hi = stats.chi2.ppf([0.025, 0.975], n * dof) / n
    c = d - d.mean()
    ac = float((c[1:] @ c[:-1]) / (c @ c)) if c @ c > 0 else 0.0
    return {"n": n, "dof": dof, "mean": float(d.mean()), "band95": [float(lo), float(hi)],
            "consistent": bool(lo <= d.mean() <= hi),
            "frac_above_95": float(np.mean(d > stats.chi2.ppf(0.95, dof))), "autocorr1": ac}


#: a lag-1 autocorrelation of the innovations above this says the detector's error lasts: a filter
#: follows part of such an error, so its innovations correlate less than the error itself (tracked-imu
#: on a still road, errors of 1 s and 2 s: 0.29 and 0.31, where the errors' own are 0.95 and 0.98);
#: the IMM's mixing gives a white error's innovations -0.04 to -0.11 over 1200 frames (the strict
#: 95 % band there is +-0.057)
LASTING_AUTOCORR = 0.15


def innovation_whiteness(innovations, noise: str | None = None) -> dict | None:
    """Are a filter's innovations white, as they are where its models are right? ``innovations``:
    one ``(height, pitch)`` pair a frame, each over its own standard deviation (what :func:`fuse`
    returns; NaN for a frame without a measurement). Per axis the lag-1 sample autocorrelation
    ``sum y_k y_{k+1} / sum y_k^2`` over the pairs of consecutive measured frames (not centred: a
    lasting offset is not white noise either) and the band ``+-1.96 /
    sqrt(N)`` that N white values stay within with 95 % (Bar-Shalom, Li and Kirubarajan, 5.4);
    ``white``: both axes within it; ``lasting``: an axis above :data:`LASTING_AUTOCORR`, the
    detector's error lasting longer than the filter's noise model says. Learnt online, such an
    error cannot be told from the pitch itself (``tracked`` follows it as pitch, and its
    innovations stay near white; ``tracked-imu``'s gyro tells the pitch, and they do not): only a
    fit against the truth (``python -m evaluation.tracker_fit``) can model it. ``noise``: where
    the filter's measurement noise came from (``"fitted"``, ``"online"``), recorded beside. None
    with fewer than 10 frames."""
    y = np.asarray(list(innovations), float).reshape(-1, 2)
    ok = np.all(np.isfinite(y), axis=1)
    if ok.sum() < 10:
        return None
    pairs = ok[1:] & ok[:-1]  # consecutive frames, both measured
    num = np.sum(np.where(pairs[:, None], y[1:] * y[:-1], 0.0), axis=0)
    den = np.sum(np.where(ok[:, None], y * y, 0.0), axis=0)
    ac = np.where(den > 0, num / np.where(den > 0, den, 1.0), 0.0)
    band = 1.96 / math.sqrt(int(ok.sum()))
    out = {"n": int(ok.sum()), "autocorr1": [float(a) for a in ac], "band95": band,
           "white": bool(np.all(np.abs(ac) <= band)), "lasting": bool(np.any(ac > LASTING_AUTOCORR))}
    if noise is not None:
        out["noise"] = noise
    return out
