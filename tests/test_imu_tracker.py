"""The tracked-imu filter: the gyro carries the body pitch, the filter the road's pitch and the
gyro's bias, and the detector's noise is learnt from its innovations."""
import math

import numpy as np
import pytest

from perception.imu_tracker import ImuPoseTracker
from perception.types import Pose

DT = 0.05
H0, P0 = 1.5, math.radians(3.0)


def run(truth_pitch, truth_height, gyro, noise_deg=0.3, noise_h=0.04, seed=0, accel=None, with_gyro=True):
    rng = np.random.default_rng(seed)
    tr = ImuPoseTracker()
    tr.set_mount(H0, P0)
    out, noise = [], []
    accel = np.zeros(len(gyro)) if accel is None else accel
    for phi, h, w, a in zip(truth_pitch, truth_height, gyro, accel):
        est = Pose(h + rng.normal(0, noise_h), phi + math.radians(rng.normal(0, noise_deg)))
        out.append(tr.update(est, {"pitch_rate": w} if with_gyro else {}, DT, a))
        noise.append(np.diag(tr.R))
    tr.noise_history = np.array(noise)  # the measurement variances in use, frame by frame
    return tr, np.array([[p.pitch_rad, p.height_m] for p in out])


def test_the_detectors_noise_is_recovered_from_its_measurements():
    """The noise in use, averaged over the drive (one 10 s window's estimate scatters by about
    10 %), is the detector's within 10 %, at 0.3 and at 0.1 deg; the innovations are then
    consistent with their chi-square distribution."""
    n = 4000
    tr, _ = run(np.full(n, P0), np.full(n, H0), np.zeros(n), noise_deg=0.3, noise_h=0.04)
    r_pitch, r_h = np.sqrt(tr.noise_history[200:].mean(0))
    assert np.mean(tr.nis[1000:]) == pytest.approx(2.0, rel=0.15)  # consistent with chi-square, 2 dof
    assert math.degrees(r_pitch) == pytest.approx(0.3, rel=0.1)
    assert r_h == pytest.approx(0.04, rel=0.1)
    tr, _ = run(np.full(n, P0), np.full(n, H0), np.zeros(n), noise_deg=0.1, noise_h=0.01, seed=1)
    assert math.degrees(math.sqrt(tr.noise_history[200:, 0].mean())) == pytest.approx(0.1, rel=0.1)


def braking_and_accelerating(seconds=60.0):
    """The car's own suspension (the env's pymunk side view) under 0.5 Hz of braking and
    accelerating (+-3 m/s^2) on a flat road: the camera's true pitch, the body's pitch rate, the
    acceleration."""
    from clgo_env.vehicle import PitchModel, VehicleParams

    car = PitchModel(VehicleParams())
    car.place_road(0.0, 0.0)
    for _ in range(40):
        car.step(DT, 0.0, 0.0, 0.0, 0.0, 0.0)
    rest = car.chassis.angle
    t = np.arange(0, seconds, DT)
    accel = 3.0 * np.sin(2 * math.pi * 0.5 * t)
    pitch, rate = [], []
    for a in accel:
        car.step(DT, float(a), 0.0, 0.0, 0.0, 0.0)
        pitch.append(P0 - (car.chassis.angle - rest))
        rate.append(car.chassis.angular_velocity)
    return np.array(pitch), np.array(rate), accel


def test_the_gyro_carries_the_pitch_and_its_bias_is_learnt():
    """The body pitching as the car brakes and accelerates: the gyro and the suspension model carry
    it, the detector's noise is halved, and the gyro's turn-on bias is learnt."""
    pitch, rate, accel = braking_and_accelerating()
    assert np.ptp(np.degrees(pitch)) > 1.0  # the swing is several times the noise
    bias = math.radians(0.8)
    tr, est = run(pitch, np.full(len(pitch), H0), rate + bias, noise_deg=0.25, accel=accel)
    err = np.degrees(est[-400:, 0] - pitch[-400:])
    assert np.sqrt(np.mean(err ** 2)) < 0.5 * 0.25
    assert tr.gyro_bias == pytest.approx(bias, abs=math.radians(0.1))


def test_a_swing_no_force_explains_does_not_make_the_filter_worse_than_its_input():
    """The body pitching at 0.5 Hz relative to a flat road with no acceleration to explain it, the
    gyro and the suspension model at odds: the filter must not diverge from the detector. This car
    cannot do it (its suspension settles within a fraction of a second,
    ImuTrackerParams.suspension_lag_s), so the model reads the gyro's swing as the road pitching
    under the car with the body following it, holds the pitch relative to the road, and leaves the
    swing to the detector: 1.01 x the raw noise. Without a gyro reading the same filter smooths it
    to 0.68 x (it must still work when the IMU is missing), and with round 37's 2.2 s relaxation
    (which the env's braking showed wrong) the gyro carried it to 0.81 x: on this synthetic road
    the lag model costs, on the env's it gains (docs/trackers.md, round 38)."""
    t = np.arange(0, 60, DT)
    body = math.radians(1.0) * np.sin(2 * math.pi * 0.5 * t)  # the body pitching, nose up
    pitch = P0 - body  # a flat road: the camera's pitch is the mount's minus the body's
    tr, est = run(pitch, np.full(len(t), H0), np.gradient(body, DT) + math.radians(0.8), noise_deg=0.25)
    err = np.degrees(est[-400:, 0] - pitch[-400:])
    assert np.sqrt(np.mean(err ** 2)) < 1.05 * 0.25  # 1.01 of it with the defaults
    _, est = run(pitch, np.full(len(t), H0), np.gradient(body, DT), noise_deg=0.25, with_gyro=False)
    assert np.sqrt(np.mean(np.degrees(est[-400:, 0] - pitch[-400:]) ** 2)) < 0.8 * 0.25  # 0.68 of it


def test_a_static_load_step_is_absorbed_within_two_seconds():
    t = np.arange(0, 20, DT)
    pitch = np.where(t < 10, P0, P0 - math.radians(0.8))  # a boot load lifts the nose: the camera looks up
    height = np.where(t < 10, H0, H0 - 0.03)
    _, est = run(pitch, height, np.zeros(len(t)), noise_deg=0.1, noise_h=0.01)
    after = (t >= 12) & (t < 14)
    assert np.max(np.abs(np.degrees(est[after, 0] - pitch[after]))) < 0.2
    assert np.max(np.abs(est[after, 1] - height[after])) < 0.02


def test_a_crest_is_followed_not_rejected():
    """Over a crest the road plane pitches under the car while the body follows it: the gyro sees the
    body, the detector the pose relative to the road; the filter follows without losing track."""
    t = np.arange(0, 20, DT)
    plane = math.radians(3.0) * np.exp(-((t - 10) / 1.5) ** 2)  # the road's grade under the car
    body = plane  # the body rides the plane (no suspension motion)
    pitch = np.full(len(t), P0)  # so the camera's pitch relative to the road holds
    tr, est = run(pitch, np.full(len(t), H0), np.gradient(body, DT), noise_deg=0.1)
    assert len(tr.nis) >= len(t) - 3  # fused: at most the 0.1 % the chi-square gate rejects by chance
    assert np.max(np.abs(np.degrees(est[100:, 0] - pitch[100:]))) < 0.5  # 3 deg of crest, 2.4 deg/s at most


def test_a_detector_with_its_own_fit_gives_its_measured_noise_and_others_learn_it():
    """CLGo's tracker fit measured its errors against the truth: tracked-imu uses their whole
    variances, the slow part included (an online estimate reads CLGo's slowly varying error as
    pitch); oracle-2d has no fit, so its noise is learnt."""
    from perception.detector import create
    from perception.imu_tracker import fitted_noise
    from perception.pipeline import PerceptionPipeline
    from perception.tracker import TrackerParams

    p = TrackerParams.load()
    slow = p.error_ar1["slow"]
    assert fitted_noise(create("clgo")) == pytest.approx((p.R[1][1] + slow[1], p.R[0][0] + slow[0]))
    assert fitted_noise(create("oracle-2d")) is None
    pipe = PerceptionPipeline(create("clgo"), "tracked-imu")
    assert pipe.tracker.fitted_noise is not None


def test_the_noise_is_learnt_with_the_bodys_pitching_the_gyro_sees_taken_out():
    """A body pitching fast (a rough road: AR(1) of 0.7 a frame, 0.3 deg) under a 0.1 deg detector:
    the estimates alone cannot tell the pitching from the noise; with the gyro's integral added
    back only the noise is left, so it is learnt within 10 % and the pitch is estimated to about
    half the detector's noise (learnt from the raw estimates: 0.057-0.066 deg over five seeds)."""
    t = np.arange(0, 200, DT)
    rng = np.random.default_rng(0)
    body = np.zeros(len(t))
    kick = rng.normal(0, math.radians(0.3) * math.sqrt(1 - 0.7 ** 2), len(t))
    for k in range(1, len(t)):
        body[k] = 0.7 * body[k - 1] + kick[k]
    pitch = P0 - body
    rate = np.r_[0.0, np.diff(body) / DT]  # the gyro's rate over each frame
    tr, est = run(pitch, np.full(len(t), H0), rate, noise_deg=0.1)
    assert math.degrees(math.sqrt(tr.noise_history[200:, 0].mean())) == pytest.approx(0.1, rel=0.1)
    assert np.degrees(np.sqrt(np.mean((est[200:, 0] - pitch[200:]) ** 2))) < 0.55 * 0.1


def test_a_frame_without_a_gyro_rate_or_with_a_nan_acceleration_keeps_the_filter_finite():
    tr = ImuPoseTracker()
    tr.set_mount(H0, P0)
    pose = Pose(H0, P0)
    for k in range(40):
        imu = None if k % 7 == 3 else {"pitch_rate": math.nan if k % 5 == 2 else 0.0}
        out = tr.update(pose, imu, DT, math.nan if k % 3 == 1 else 0.0)
        assert out.is_finite()
    assert out.pitch_rad == pytest.approx(P0, abs=math.radians(0.05))
    assert tr.update(None, {"pitch_rate": 0.0}, DT, 0.0).is_finite()  # the gyro alone carries a frame


def test_the_accelerometer_shows_a_crest_and_a_dip_as_the_car_meets_them():
    """Over hard/crest_before_curve's dip and crest (the env's own car, IMU and speed, driven by
    the truth), the road plane pitches under the car before the body follows: the vertical
    acceleration says how fast (a_z / v), so the filter with the accelerometer's row follows the
    camera's pitch there better than with the gyro alone (seeds 0 and 1: 0.133 and 0.118 against
    0.137 and 0.129 deg RMS at 0.25 deg of noise, the detector's noise given). Since round 38 the
    gyro's row holds a suspension that settles within 0.1 s, which tells the road's pitch rate from
    the body's by itself; with round 37's 2.2 s relaxation this docstring said 0.16-0.19 for the
    gyro alone, and the accelerometer did more of the work."""
    from clgo_env.env import LaneKeepingEnv, hold_lane

    env = LaneKeepingEnv("hard/crest_before_curve", image_size=(48, 64))
    _, info = env.reset(seed=0)
    mount = info["calibration_height"], info["calibration_pitch"]
    frames = []
    for _ in range(240):
        frames.append((info["cam_pitch"], info["cam_height"], dict(info["imu"]), info["accel"], info["speed"], info["t"]))
        _, _, term, trunc, info = env.step(hold_lane(env, info))
        assert not (term or trunc)
    pitch, t = np.array([f[0] for f in frames]), np.array([f[5] for f in frames])
    over = (t > 4.5) & (t < 11.0)  # the dip, the crest and the braking after them
    assert np.ptp([f[2]["accel_z"] for f in frames]) > 2.0  # +-1 m/s^2 of vertical acceleration

    def rms_over(seed, with_accel):
        rng = np.random.default_rng(seed)
        f = ImuPoseTracker(fitted_noise=(math.radians(0.25) ** 2, 0.025 ** 2))
        f.set_mount(*mount)
        out = []
        for phi, h, imu, a, v, _ in frames:
            est = Pose(h + rng.normal(0, 0.025), phi + rng.normal(0, math.radians(0.25)))
            out.append(f.update(est, imu if with_accel else {"pitch_rate": imu["pitch_rate"]}, DT, a, v).pitch_rad)
        return math.degrees(float(np.sqrt(np.mean((np.array(out) - pitch)[over] ** 2))))

    for seed in (0, 1):
        with_accel, gyro_only = rms_over(seed, True), rms_over(seed, False)
        assert with_accel < 0.98 * gyro_only
        assert with_accel < 0.15


def test_a_slow_detector_error_is_carried_as_a_state_and_white_noise_still_smoothed_as_white():
    """Where the detector's fit finds a slow part in its error (CLGo's: it reads the road's slope
    as pitch), tracked-imu carries it as a state under one error model and takes the error as
    white under another, and the innovations choose. On noise that lasts it beats the filter that
    takes the whole error as white (the round-36 tracked-imu: CLGo's loaded_car 0.94 x raw in
    replays, with the two models 0.66); on white noise it smooths within 15 % of it. Without the
    white model the slow one alone did worse on white noise (flat_straight 0.25 -> 0.52 x raw)."""
    rng = np.random.default_rng(21)
    n, s, w, rho = 1200, math.radians(0.33), math.radians(0.12), 0.93
    slow_fit = {"slow": [0.0, s ** 2], "rho": [0.0, rho], "white": [0.01 ** 2, w ** 2]}
    whole = (s ** 2 + w ** 2, 0.01 ** 2)  # (pitch, height), as imu_tracker.fitted_noise gives it
    slow = np.zeros(n)
    for k in range(1, n):
        slow[k] = rho * slow[k - 1] + rng.normal(0, s * math.sqrt(1 - rho ** 2))
    noises = {"white": rng.normal(0, math.hypot(s, w), n), "lasting": slow + rng.normal(0, w, n)}
    gyro = rng.normal(0, math.radians(0.05), n)
    h = H0 + rng.normal(0, 0.01, n)
    for name, e in noises.items():
        rms = {}
        for label, slow_error in (("both", slow_fit), ("white", None)):
            tr = ImuPoseTracker(fitted_noise=whole, slow_error=slow_error)
            tr.set_mount(H0, P0)
            est = np.array([tr.update(Pose(h[k], P0 + e[k]), {"pitch_rate": gyro[k]}, DT).pitch_rad for k in range(n)])
            rms[label] = np.sqrt(np.mean((est[100:] - P0) ** 2))
        if name == "white":
            assert rms["both"] < 1.15 * rms["white"], (name, rms)
        else:
            assert rms["both"] < 0.8 * rms["white"], (name, rms)


def test_a_slow_error_without_the_fits_noise_is_refused():
    with pytest.raises(ValueError, match="fitted_noise"):
        ImuPoseTracker(slow_error={"slow": [0.0, 1e-5], "rho": [0.0, 0.9], "white": [1e-4, 1e-5]})


def test_the_innovations_tell_a_lasting_detector_error_from_a_white_one():
    """Each measured frame's innovation is kept (height, pitch; over its standard deviation) and
    the episode reports their lag-1 autocorrelation: with the gyro telling the pitch, a detector
    error that lasts seconds shows in them (learnt online, the filter takes it as white), a white
    one does not."""
    from perception.tracker import innovation_whiteness

    rng = np.random.default_rng(5)
    n, rho, s = 1200, math.exp(-DT / 2.0), math.radians(0.25)  # an error lasting 2 s
    slow = np.zeros(n)
    for k in range(1, n):
        slow[k] = rho * slow[k - 1] + rng.normal(0, s * math.sqrt(1 - rho ** 2))
    out = {}
    for name, e in (("white", rng.normal(0, s, n)), ("lasting", slow + rng.normal(0, math.radians(0.05), n))):
        tr = ImuPoseTracker()
        tr.set_mount(H0, P0)
        for k in range(n):
            tr.update(Pose(H0 + rng.normal(0, 0.02), P0 + e[k]), {"pitch_rate": rng.normal(0, math.radians(0.05))}, DT)
        out[name] = innovation_whiteness(tr.innovations, tr.noise_source)
    assert out["white"]["noise"] == "online" and out["white"]["n"] == n - 1
    assert not out["white"]["lasting"] and out["lasting"]["lasting"], out
    assert out["lasting"]["autocorr1"][1] > out["white"]["autocorr1"][1] + 0.2


def test_the_suspension_row_takes_the_pitch_a_step_of_acceleration_settles_to():
    """tracked-imu's gyro row settles to the fit's step response (settled_gain): the shipped car's
    dive holds from the first frame (its b0); a damped spring's is read once its swing has died
    down, near its static gain; a first-order fit that does not relax is refused, not turned into
    an infinite gain; a lag that is not a positive time is refused."""
    import dataclasses

    from perception.imu_tracker import ImuTrackerParams, settled_gain
    from perception.tracker import TrackerParams

    fit = TrackerParams.load()
    assert settled_gain(fit) == fit.order2["b"][1][0]
    o = dict(fit.order2, a=[fit.order2["a"][0], [1.59, -0.72]], b=[fit.order2["b"][0], [-0.0002, -0.0006]])
    spring = settled_gain(dataclasses.replace(fit, order2=o), seconds=3.0)
    assert spring == pytest.approx(-0.0008 / (1 - 1.59 + 0.72), rel=0.02)
    F = np.array(fit.F, float)
    F[3, 3] = 1.0
    with pytest.raises(ValueError, match="does not relax"):
        settled_gain(dataclasses.replace(fit, order2=None, F=F.tolist()))
    for bad in (0.0, -0.1, math.nan):
        with pytest.raises(ValueError, match="suspension_lag_s"):
            ImuTrackerParams(suspension_lag_s=bad)
