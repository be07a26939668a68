"""The ride-height sensors, the levelling computation and the ``tracked-rh`` pose source: the two
axles' travels give the camera's pose over the road plane under the car (a gyro sees only the body),
and the detector's pose supplies what they cannot see (a shifted mount, a wrong calibration)."""
import math

import numpy as np
import pytest

from clgo_env.env import LaneKeepingEnv, hold_lane
from clgo_env.ride_height import RideHeightSensors, RideHeightSpec, levelling_pose
from perception.ride_height_tracker import RideHeightPoseTracker
from perception.types import Pose

DT = 0.05


def drive(scenario: str, frames: int, spec=RideHeightSpec.exact(), seed: int = 0):
    """(levelling pose from the sensors at the true mount, true pose, mount offset) per frame of a
    drive held on its lane by a ground-truth controller."""
    env = LaneKeepingEnv(scenario, image_size=(48, 64), ride_height=spec)
    _, info = env.reset(seed=seed)
    mount = (info["mount_height"], info["mount_pitch"])
    out = []
    for _ in range(frames):
        rh = info["ride_height"]
        out.append((levelling_pose(rh["front"], rh["rear"], env.params, mount), (info["cam_height"], info["cam_pitch"]),
                    env.vehicle.mount_offset, rh))
        _, _, term, trunc, info = env.step(hold_lane(env, info))
        if term or trunc:
            break
    return out


@pytest.mark.parametrize("scenario", ["hard_accel_brake", "rolling_hills", "hard/loaded_car"])
def test_exact_sensors_give_the_true_pose_on_smooth_roads(scenario):
    """Braking and acceleration (the body pitching by up to 2 deg), hills (the road plane turning
    under the car) and a loaded boot (the car settled nose up and 5 cm lower): the levelling
    computation from error-free travels is the true camera pose within 0.03 deg and 2 mm, where
    the suspension's static balance holds."""
    rows = drive(scenario, 300)[20:]  # after the first second, where the car settles onto its springs
    (h, phi), (th, tphi), (dh, dphi) = (np.array([r[i] for r in rows]).T for i in range(3))
    assert np.degrees(np.abs(phi + dphi - tphi)).max() < 0.03
    assert np.abs(h + dh - th).max() < 2e-3
    rest = LaneKeepingEnv(scenario, image_size=(48, 64)).params.mount_pitch_rad
    assert np.degrees(np.abs(tphi - rest)).max() > 0.3  # the pose moved off the mount's: followed, not constant


def test_bumps_leave_the_levelling_a_tenth_of_a_degree_off():
    """Over speed bumps the tyres' and dampers' dynamic forces are outside the static balance the
    levelling computation assumes: it is off by about 0.1 deg RMS there (the gyro-free bound of
    the sensors), still well under a detector's 0.25 deg."""
    rows = drive("speed_bumps", 400)
    err = np.degrees(np.array([r[0][1] + r[2][1] - r[1][1] for r in rows]))
    assert 0.02 < np.sqrt(np.mean(err ** 2)) < 0.15


def test_the_sensors_errors_are_seeded_and_bounded():
    spec = RideHeightSpec()
    a, b, c = (RideHeightSensors(spec) for _ in range(3))
    a.reset(np.random.default_rng(5))
    b.reset(np.random.default_rng(5))
    c.reset(np.random.default_rng(6))
    travels = (0.01, -0.02)
    ra, rb, rc = a.read(travels), b.read(travels), c.read(travels)
    assert ra == rb and ra != rc
    assert all(abs(v) <= spec.turn_on_offset_mm * 1e-3 for v in a.offset.values())
    reads = np.array([[a.read(travels)[k] for k in ("front", "rear")] for _ in range(2000)])
    assert np.std(reads, axis=0) == pytest.approx([spec.noise_mm * 1e-3] * 2, rel=0.1)
    exact = RideHeightSensors(RideHeightSpec.exact())
    assert exact.read(travels) == {"front": 0.01, "rear": -0.02}
    env1, env2 = (LaneKeepingEnv("rough_road", image_size=(48, 64)) for _ in range(2))
    assert env1.reset(seed=3)[1]["ride_height"] == env2.reset(seed=3)[1]["ride_height"]


def run(level_pitch, true_pitch, noise_deg=0.25, seed=0, level=True):
    """tracked-rh on a synthetic drive: the levelling reads ``level_pitch`` (height held), the
    detector the true pitch with white noise."""
    rng = np.random.default_rng(seed)
    tr = RideHeightPoseTracker()
    tr.set_mount(1.5, math.radians(2.0))
    out = []
    for lp, tp in zip(level_pitch, true_pitch):
        est = Pose(1.5 + rng.normal(0, 0.025), tp + math.radians(rng.normal(0, noise_deg)))
        out.append(tr.update(est, {"pitch": lp, "height": 1.5} if level else None, DT).pitch_rad)
    return tr, np.array(out)


def test_tracked_rh_follows_bumps_frame_by_frame_with_a_fifth_of_the_noise():
    """A rough road's pitch (AR(1), decorrelating within frames: no vision-only filter can smooth
    it) read by the levelling: the output follows it with the detector's noise averaged away."""
    rng = np.random.default_rng(1)
    n = 1200
    x = np.zeros(n)
    for k in range(1, n):
        x[k] = 0.66 * x[k - 1] + rng.normal(0, 0.24 * math.sqrt(1 - 0.66 ** 2))
    truth = math.radians(2.0) + np.radians(x)
    _, est = run(truth, truth)
    err = np.degrees(est[200:] - truth[200:])
    assert np.sqrt(np.mean(err ** 2)) < 0.2 * 0.25


def test_a_mount_shift_the_levelling_cannot_see_is_taken_from_the_detector_within_two_seconds():
    """The camera tips 0.5 deg down on its mount at 10 s: the levelling reads the body as before,
    the detector sees the new pitch; the offset follows within 2 s, and before the shift the wrong
    calibration (0.3 deg) is learnt the same way."""
    t = np.arange(0, 20, DT)
    level = np.full(len(t), math.radians(2.3))  # a calibration 0.3 deg off
    truth = np.where(t < 10, math.radians(2.0), math.radians(2.5))
    tr, est = run(level, truth, noise_deg=0.1)
    err = np.degrees(np.abs(est - truth))
    assert err[(t >= 8) & (t < 10)].max() < 0.1
    assert err[(t >= 12) & (t < 14)].max() < 0.15
    assert tr.offset[1] == pytest.approx(truth[-1] - level[-1], abs=math.radians(0.05))


def test_a_large_shift_seen_by_a_precise_detector_is_fused_not_refused():
    """A 1.5 deg tilt of the mount under 0.1 deg of detector noise: 15 sigma of the still and
    creeping modes, within the step mode's reach. Gated on the step mode it is taken from the
    first frames (gated on the creeping mode, the first five frames were refused, the full 1.5 deg
    used, before the state was widened: most of the episode's pitch error on mount_shift)."""
    t = np.arange(0, 16, DT)
    level = np.full(len(t), math.radians(2.0))
    truth = np.where(t < 6 - 1e-9, math.radians(2.0), math.radians(0.5))
    _, est = run(level, truth, noise_deg=0.1, seed=3)
    err = np.degrees(np.abs(est - truth))
    assert err[(t >= 6.1) & (t < 6.3)].max() < 0.75
    assert err[(t >= 8) & (t < 16)].max() < 0.15


def test_without_a_ride_height_reading_the_detectors_estimate_is_passed_on():
    truth = np.full(50, math.radians(2.0))
    _, est = run(truth, truth, level=False, seed=4)
    rng = np.random.default_rng(4)
    raw = [truth[0] + math.radians((rng.normal(0, 0.025), rng.normal(0, 0.25))[1]) for _ in truth]
    assert np.allclose(est, raw)
    tr = RideHeightPoseTracker()
    assert tr.update(None, {"pitch": float("nan"), "height": 1.5}, DT) == tr.update(None, None, DT)


def test_tracked_rh_in_closed_loop_beats_the_detectors_pose():
    """The pose source end to end: oracle-2d with 0.25 deg of pitch noise on a rough road; the
    trace records the levelling pose, and a replay gives the run's own tracked-rh pose."""
    from evaluation.episode import run_episode
    from evaluation.jobs import Job
    from evaluation.tracker_replay import calibration, noise_models, replay

    args = (("pose_noise_h_m", 0.025), ("pose_noise_pitch_deg", 0.25))
    res = {pose: run_episode(Job("rough_road", "oracle-2d", pose, 0, 0, detector_args=args, max_steps=200),
                             image_size=(48, 64)) for pose in ("predicted", "tracked-rh")}
    assert res["tracked-rh"]["pitch_rms_error_deg"] < 0.6 * res["predicted"]["pitch_rms_error_deg"]
    ep = res["tracked-rh"]
    tr = ep["trace"]
    again = RideHeightPoseTracker(fitted_noise=noise_models(ep)[1])
    again.set_mount(*calibration(ep))
    poses = [again.update(Pose(h, p), {"pitch": lp, "height": lh}, DT).pitch_rad
             for h, p, lp, lh in zip(tr["height_est"], tr["pitch_est"], tr["rh_pitch"], tr["rh_height"])]
    assert np.allclose(poses, tr["pitch_used"], rtol=0, atol=1e-12)
    r = replay(ep, calibration(ep), noise_models(ep))  # and the replay's figure is the run's
    assert r["tracked-rh"] == pytest.approx(ep["pitch_rms_error_deg"], rel=1e-9)


def test_a_detector_error_lasting_seconds_is_learnt_as_such_not_as_an_offset():
    """CLGo reads a hill's slope as pitch: an error of 0.5 deg that holds for about a second
    (AR(1), 0.96 a frame) over 0.1 deg of white noise. The error model learns both parts, and the
    output stays within half the raw error while the offset holds still."""
    from perception.noise_estimate import CorrelatedNoise

    rng = np.random.default_rng(11)
    n = 2400
    c = np.zeros(n)
    for k in range(1, n):
        c[k] = 0.96 * c[k - 1] + rng.normal(0, 0.5 * math.sqrt(1 - 0.96 ** 2))
    err = np.radians(c + rng.normal(0, 0.1, n))
    model = CorrelatedNoise((np.full(1, 1e-5), np.full(1, 1e-5), np.full(1, 0.9)), np.full(1, 1e-8))
    rs = [model.add([e]) for e in err]
    r, s, rho = (np.mean([m[i][0] for m in rs[400:]]) for i in range(3))
    assert math.degrees(math.sqrt(r)) == pytest.approx(0.1, rel=0.3)
    assert math.degrees(math.sqrt(s)) == pytest.approx(0.5, rel=0.3)
    assert rho > 0.8  # the grid of coefficients, fitted over 200 frames: 8 of its correlation times
    truth = np.full(n, math.radians(2.0))
    tr = RideHeightPoseTracker()
    tr.set_mount(1.5, truth[0])
    out = np.array([tr.update(Pose(1.5, p + e), {"pitch": p, "height": 1.5}, DT).pitch_rad for p, e in zip(truth, err)])
    assert np.sqrt(np.mean((out[200:] - truth[200:]) ** 2)) < 0.5 * np.sqrt(np.mean(err[200:] ** 2))
