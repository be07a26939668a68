import math

import math

import numpy as np
import pytest

from perception.detector import Pose
from perception.tracker import PoseTracker, TrackerParams

MOUNT_H, MOUNT_P = 1.55, math.radians(2.0)


def run(signal_deg, noise_deg, seed=0, outliers=(), noise="fitted", params=None):
    """``noise="online"``: the tracker as another detector than the fitted one gets it (params_for);
    ``params``: the fit (default: the shipped CLGo's)."""
    import dataclasses

    rng = np.random.default_rng(seed)
    p = params or TrackerParams.load()
    p = dataclasses.replace(p, noise=noise, error_ar1=p.error_ar1 if noise == "fitted" else None)
    tr = PoseTracker(p)
    tr.set_mount(MOUNT_H, MOUNT_P)
    tr.reset()
    est, meas = [], []
    for k, s in enumerate(signal_deg):
        z = math.radians(s + rng.normal(0, noise_deg))
        if k in outliers:
            z += math.radians(10.0)
        meas.append(math.degrees(z))
        est.append(math.degrees(tr.update(Pose(MOUNT_H + rng.normal(0, 0.01), z), 0.0).pitch_rad))
    return np.array(est), np.array(meas), tr


def test_tracker_beats_raw_measurements_on_a_noisy_sinusoid():
    t = np.arange(400) * 0.05
    truth = 2.0 + 0.8 * np.sin(2 * np.pi * 0.5 * t)
    est, meas, _ = run(truth, 0.5)
    rms_est = np.sqrt(np.mean((est[20:] - truth[20:]) ** 2))
    rms_raw = np.sqrt(np.mean((meas[20:] - truth[20:]) ** 2))
    assert rms_est < rms_raw * 0.9


def test_tracker_converges_and_rejects_outliers():
    truth = np.full(200, 3.5)
    est, _, tr = run(truth, 0.3, outliers={100, 150})
    assert abs(est[40:].mean() - 3.5) < 0.2
    assert abs(est[100] - 3.5) < 0.6 and abs(est[150] - 3.5) < 0.6
    assert tr.rejected_total >= 2
    sh, sp = tr.std()
    assert 0 < sp < math.radians(1.0) and 0 < sh < 0.1


def test_missing_measurements_coast_and_reset_clears():
    tr = PoseTracker()
    tr.set_mount(MOUNT_H, MOUNT_P)
    tr.update(Pose(1.6, MOUNT_P + 0.03))
    first = tr.estimate().pitch_rad
    for _ in range(20):
        p = tr.update(None)  # no measurement: it coasts, more and more uncertain
    assert p.pitch_rad == pytest.approx(first, abs=1e-3) and 0 < tr.std()[1] < math.radians(5)
    tr.reset()
    assert not tr.initialised


def test_the_fit_is_keyed_by_the_detector_and_a_mismatch_warns(tmp_path, monkeypatch):
    import json
    import warnings

    from perception import tracker
    from perception.detector import create

    clgo = create("clgo")
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        shipped = tracker.params_for(clgo)  # the shipped file was fitted to the shipped weights: no warning
    assert shipped.detector == "clgo" and shipped.noise == "fitted"
    oracle = create("oracle-2d")
    with pytest.warns(UserWarning, match="fitted to clgo .* not to detector oracle-2d.*online.*tracker_fit --detector oracle-2d"):
        borrowed = tracker.params_for(oracle)
    assert borrowed.noise == "online" and tracker.matching_params(oracle) is None  # another's R is not used
    # a file fitted to the detector at hand is found by its key and used, silently
    monkeypatch.setattr(tracker, "PARAMS_DIR", tmp_path)
    own = {**json.loads(tracker.PARAMS_FILE.read_text()), "R": [[1e-4, 0.0], [0.0, 1e-6]]}
    own["detector"], own["files_sha256"] = tracker.detector_key(oracle)
    tracker.params_path(*tracker.detector_key(oracle)).write_text(json.dumps(own))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert tracker.params_for(oracle).R == own["R"]


def test_tracker_fit_recovers_a_detectors_known_pose_noise_and_its_file_is_used(tmp_path, monkeypatch):
    """``python -m evaluation.tracker_fit --detector NAME`` on a detector whose pose noise is known
    (oracle-2d: white, 0.3 deg pitch and 3 cm height, plus a 2 cm height bias): the fitted R is that
    noise within 10 %, the bias is reported and not counted as noise, and the file written under
    the detector's key is the one the tracker then picks for it, without a warning."""
    import json
    import warnings

    from evaluation import tracker_fit
    from perception import tracker
    from perception.detector import create
    from perception.plugins import parse_kwargs

    monkeypatch.setattr(tracker, "PARAMS_DIR", tmp_path)
    args = ["pose_noise_pitch_deg=0.3", "pose_noise_h_m=0.03", "pose_bias_h_m=0.02"]
    argv = ["--detector", "oracle-2d", "--scenarios", "flat_straight", "--every", "1"]
    for a in args:
        argv += ["--detector-arg", a]
    assert tracker_fit.main(argv) == 0
    oracle = create("oracle-2d", **parse_kwargs(args))
    path = tracker.params_path(*tracker.detector_key(oracle))
    fitted = json.loads(path.read_text())
    R = np.array(fitted["R"])
    assert math.degrees(math.sqrt(R[1, 1])) == pytest.approx(0.3, rel=0.10)
    assert math.sqrt(R[0, 0]) == pytest.approx(0.03, rel=0.10)
    assert "measurement bias (h m, phi rad) = (0.02" in fitted["source"]
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert tracker.params_for(oracle).R == fitted["R"]
    # the fit is keyed by the noise it was made for: the same detector with other noise learns its own
    quieter = create("oracle-2d", **parse_kwargs(["pose_noise_pitch_deg=0.1"]))
    assert tracker.matching_params(quieter) is None
    assert tracker.detector_key(create("clgo"))[1] == tracker.TrackerParams.load().files_sha256  # shipped fit kept


def test_a_missing_fit_is_an_error_not_a_silent_fallback(tmp_path):
    """An install without ``tracker_params.json`` must not run ``tracked`` on parameters nobody fitted."""
    from perception.tracker import TrackerParams

    with pytest.raises(FileNotFoundError, match=r"missing\.json: the pose tracker's fitted parameters are missing; "
                                                r"fit them with `python -m evaluation\.tracker_fit`"):
        TrackerParams.load(tmp_path / "missing.json")
    (tmp_path / "bad.json").write_text('{"dt": 0.05}')
    with pytest.raises(ValueError, match="bad.json: not a tracker parameter file"):
        TrackerParams.load(tmp_path / "bad.json")


def test_nis_consistency_accepts_a_right_noise_model_and_flags_a_wrong_one():
    """The chi-square check of a filter's innovations: NIS drawn from chi2(2) is consistent; the
    same scaled by 2 (noise twice the model's variance) or correlated from frame to frame is not."""
    import numpy as np

    from perception.tracker import nis_consistency

    rng = np.random.default_rng(0)
    good = rng.chisquare(2, 2000)
    r = nis_consistency(good)
    assert r["consistent"] and abs(r["frac_above_95"] - 0.05) < 0.015 and abs(r["autocorr1"]) < 0.06
    assert not nis_consistency(2 * good)["consistent"]
    slow = np.repeat(rng.chisquare(2, 200), 10)  # each value held for 10 frames: not white
    assert nis_consistency(slow)["autocorr1"] > 0.8
    assert nis_consistency(good[:5]) is None


def test_a_tracked_episode_reports_the_chi_square_check_of_its_innovations():
    from evaluation.episode import run_episode
    from evaluation.jobs import Job

    res = run_episode(Job("flat_straight", "oracle-2d", "tracked", 0, 0, detector_args=(("pose_noise_pitch_deg", 0.2),),
                          max_steps=60), image_size=(48, 64))
    nis = res["tracker_nis"]
    assert nis["n"] >= 50 and nis["dof"] == 2 and len(nis["band95"]) == 2
    assert run_episode(Job("flat_straight", "oracle", "gt", 0, 0, max_steps=5), image_size=(48, 64))["tracker_nis"] is None


def test_tracker_report_gives_the_pitch_ratios_the_chi_square_share_and_the_score_tests(tmp_path, capsys):
    import json

    from evaluation.tracker_report import main, report

    eps = []
    for s in range(3):
        for pose, pitch in (("predicted", 0.4), ("tracked", 0.2), ("tracked-imu", 0.1)):
            nis = None if pose == "predicted" else {"mean": 2.0, "autocorr1": 0.1, "consistent": s != 0}
            eps.append({"scenario": "a", "pose": pose, "agent": "x", "sweep": None, "seed": s,
                        "pitch_rms_error_deg": pitch, "composite": 90.0 + s + (pose == "tracked"), "tracker_nis": nis})
    (r,) = report(eps)
    assert r["tracked_ratio"] == pytest.approx(0.5) and r["tracked-imu_ratio"] == pytest.approx(0.25)
    assert r["tracked_nis"]["consistent"] == pytest.approx(2 / 3)
    assert r["tracked_vs_predicted"]["diff"] == pytest.approx(1.0)
    assert r["tracked-imu_vs_tracked"]["diff"] == pytest.approx(-1.0)
    d = tmp_path / "run"
    d.mkdir()
    (d / "results.json").write_text(json.dumps({"episodes": eps}))
    assert main([str(d)]) == 0 and "0.50" in capsys.readouterr().out


def test_the_detectors_noise_is_learnt_online_within_ten_percent():
    """One fit (CLGo's motion model) serves detectors of any accuracy: for a detector without its
    own fit, the noise in use follows the detector's white noise, 0.1 or 0.4 deg, within 10 %, with
    the pitch moving under it (CLGo's fitted 0.34 deg is only the prior)."""
    t = np.arange(600) * 0.05
    truth = 2.0 + 0.5 * np.sin(2 * np.pi * 0.2 * t)
    for noise in (0.1, 0.4):
        _, _, tr = run(truth, noise, seed=3, noise="online")
        assert math.degrees(math.sqrt(tr.R[1, 1])) == pytest.approx(noise, rel=0.1)


def test_a_bump_is_followed_and_a_smooth_road_smoothed():
    """On a smooth road with a bump (a 0.8 deg pitch transient of 0.3 s, faster than the fitted
    suspension model), the filter (its rough mode) follows the bump and stays better than the raw
    0.1 deg estimate over the whole drive and near the bump; without the modes (the fitted model
    alone) it lagged such bumps to 2.6 x the raw error on the speed_bumps scenario."""
    t = np.arange(400) * 0.05
    truth = np.full(len(t), 2.0)
    bump = (t >= 10.0) & (t < 10.3)
    truth[bump] += 0.8 * np.sin(np.pi * (t[bump] - 10.0) / 0.3)
    est, meas, tr = run(truth, 0.1, seed=4, noise="online")
    err, raw = np.abs(est - truth), np.abs(meas - truth)
    assert np.sqrt(np.mean(err[40:] ** 2)) < 0.7 * np.sqrt(np.mean(raw[40:] ** 2))
    near = (t >= 9.8) & (t < 10.8)
    assert np.sqrt(np.mean(err[near] ** 2)) < 1.2 * np.sqrt(np.mean(raw[near] ** 2))


def test_a_rough_road_is_not_smoothed_into_a_worse_estimate():
    """Pitch that decorrelates within a few frames (AR(1), rho 0.66, 0.24 deg: the rough_road
    scenario's) under 0.1 deg of noise: no filter can do much better than the raw estimate, and
    this one must not do worse."""
    rng = np.random.default_rng(5)
    x = np.zeros(600)
    for k in range(1, len(x)):
        x[k] = 0.66 * x[k - 1] + rng.normal(0, 0.24 * math.sqrt(1 - 0.66 ** 2))
    est, meas, _ = run(2.0 + x, 0.1, seed=6, noise="online")
    truth = 2.0 + x
    assert np.sqrt(np.mean((est[40:] - truth[40:]) ** 2)) <= 1.05 * np.sqrt(np.mean((meas[40:] - truth[40:]) ** 2))


def test_on_the_rough_road_scenario_both_trackers_beat_their_input():
    """The rough_road scenario's pitch (0.24 deg, a third of it gone within a frame, oscillating
    over about eight) under oracle-2d's 0.1 deg of white noise, replayed through today's filters:
    both must beat the raw estimate. With one bump-wide rough mode beside the smooth one, the
    vision filter's mix lagged it (1.15 x raw over the default suite's three seeds), and
    ``tracked-imu``'s rough mode, which also widened the accelerometer's row, lost every frame's
    likelihood to the smooth mode (1.15 x)."""
    from evaluation.episode import run_episode
    from evaluation.jobs import Job
    from evaluation.tracker_replay import calibration, noise_models, replay

    res = run_episode(Job("rough_road", "oracle-2d", "predicted", 0, 0,
                          detector_args=(("pose_noise_h_m", 0.01), ("pose_noise_pitch_deg", 0.1)), max_steps=300),
                      image_size=(48, 64))
    r = replay(res, calibration(res), noise_models(res))
    assert r["tracked"] < 0.97 * r["raw"] and r["tracked-imu"] < 0.97 * r["raw"], r


def test_a_static_load_step_is_absorbed_within_two_seconds():
    """A load put in at 10 s lifts the nose by 0.8 deg for good: the jump mode takes the new level
    within 2 s; a level that only random-walked lagged such steps (round 8's runs at 0.1 deg:
    mount_shift 1.35 x and loaded_car 1.30 x the raw error)."""
    t = np.arange(400) * 0.05
    truth = np.where(t < 10, 2.0, 1.2)
    for noise in ("fitted", "online"):
        est, _, tr = run(truth, 0.1, seed=7, noise=noise)
        after = (t >= 12) & (t < 15)
        assert np.max(np.abs(est[after] - truth[after])) < 0.25, noise


def test_a_recorded_episode_replays_through_both_trackers_like_the_run():
    """The trace carries the trackers' inputs: replaying a tracked episode's own inputs through a
    fresh tracker gives the pose the run used, frame by frame."""
    from evaluation.episode import run_episode
    from evaluation.jobs import Job
    from evaluation.tracker_replay import calibration, noise_models, replay

    res = run_episode(Job("speed_bumps", "oracle-2d", "tracked", 0, 0, detector_args=(("pose_noise_pitch_deg", 0.2),),
                          max_steps=80), image_size=(48, 64))
    tr = res["trace"]
    params, imu_noise = noise_models(res)
    assert params.noise == "online" and imu_noise is None  # oracle-2d has no fit of its own
    tracker = PoseTracker(params)
    tracker.set_mount(*calibration(res))
    again = [tracker.update(Pose(h, p), a).pitch_rad for h, p, a in zip(tr["height_est"], tr["pitch_est"], tr["accel"])]
    assert np.allclose(again, tr["pitch_used"], atol=1e-12)
    r = replay(res, calibration(res), (params, imu_noise))
    assert r["raw"] > 0 and 0 < r["tracked"] < 2 * r["raw"] and r["tracked-imu"] > 0


def test_a_recorded_tracked_imu_episode_replays_like_the_run():
    """The same for ``tracked-imu``: the gyro's rate, the accelerometer, the achieved acceleration
    and the wheel speed in the trace (recorded after each step: the frame's is the step's before),
    fed to a fresh filter, give the pose the run used (specific force: about g upwards on a level
    road)."""
    from evaluation.episode import run_episode
    from evaluation.jobs import Job
    from evaluation.tracker_replay import calibration
    from perception.imu_tracker import ImuPoseTracker

    res = run_episode(Job("speed_bumps", "oracle-2d", "tracked-imu", 0, 0,
                          detector_args=(("pose_noise_pitch_deg", 0.2),), max_steps=80), image_size=(48, 64))
    tr = res["trace"]
    f = ImuPoseTracker()
    f.set_mount(*calibration(res))
    t, speed = tr["t"], [math.nan] + tr["speed"][:-1]
    again = [f.update(Pose(h, p), {"pitch_rate": w, "accel_x": fx, "accel_z": fz},
                      t[k] - t[k - 1] if k and t[k] > t[k - 1] else 0.05, a, speed[k]).pitch_rad
             for k, (h, p, w, fx, fz, a) in enumerate(zip(tr["height_est"], tr["pitch_est"], tr["gyro_pitch_rate"],
                                                           tr["imu_accel_x"], tr["imu_accel_z"], tr["accel"]))]
    assert np.allclose(again, tr["pitch_used"], atol=1e-9)
    without = ImuPoseTracker()  # the accelerometer's row is in use: without it the poses differ
    without.set_mount(*calibration(res))
    alone = [without.update(Pose(h, p), {"pitch_rate": w}, 0.05, a).pitch_rad
             for h, p, w, a in zip(tr["height_est"], tr["pitch_est"], tr["gyro_pitch_rate"], tr["accel"])]
    assert not np.allclose(alone, tr["pitch_used"], atol=1e-6)
    assert np.median(tr["imu_accel_z"]) == pytest.approx(9.81, abs=0.3)
    assert np.all(np.isfinite(tr["imu_accel_x"]))


def test_the_oracle_model_filter_matches_the_theory_for_an_ar1_pitch():
    """AR(1) pitch (rho 0.66, 0.24 deg) under 0.1 deg of white noise: the steady-state Kalman error
    is 0.088 deg (the rough-road case no tracker can smooth much), 0.88 of the raw error."""
    from evaluation.tracker_replay import oracle_model_rms

    rng = np.random.default_rng(8)
    x = np.zeros(20000)
    for k in range(1, len(x)):
        x[k] = 0.66 * x[k - 1] + rng.normal(0, 0.24 * math.sqrt(1 - 0.66 ** 2))
    truth = np.radians(x)
    raw = truth + np.radians(rng.normal(0, 0.1, len(x)))
    assert oracle_model_rms(truth, raw, order=1) == pytest.approx(0.088, abs=0.004)


def test_a_crest_is_followed_not_rejected():
    """Over a crest the camera's pitch relative to the road ahead swings by 1.5 deg within a couple
    of seconds: pitch the road causes, which the filter must follow, never gate as an outlier
    and start again from: with a fit of the detector at hand (white noise of 0.1 deg) and with the
    noise learnt online. With CLGo's fit, whose error lasts (a slow part of 0.33 deg, tau 0.7 s),
    the filter gives a fast swing less weight, but rejects none of it either."""
    import dataclasses

    t = np.arange(400) * 0.05
    truth = 2.0 + 1.5 * np.exp(-(((t - 10) / 1.0) ** 2))
    white = dataclasses.replace(TrackerParams.load(), R=np.diag([0.01 ** 2, math.radians(0.1) ** 2]).tolist(),
                                error_ar1=None)
    for noise in ("fitted", "online"):
        est, _, tr = run(truth, 0.1, seed=9, noise=noise, params=white)
        assert tr.rejected_total == 0, noise
        assert np.max(np.abs(est[40:] - truth[40:])) < 0.5, noise
    assert TrackerParams.load().error_ar1 is not None
    _, _, tr = run(truth, 0.1, seed=9)
    assert tr.rejected_total == 0


def test_replay_of_a_run_without_the_trackers_inputs_is_one_line_and_exit_2(tmp_path, capsys):
    import json

    from evaluation.tracker_replay import main

    d = tmp_path / "run"
    (d / "episodes").mkdir(parents=True)
    ep = {"key": "k", "scenario": "flat_straight", "detector": "oracle-2d", "pose": "predicted",
          "trace": {"t": [0.05], "pitch_true": [0.0]}}  # an old trace: no accel, gyro, raw height
    (d / "episodes" / "k.json").write_text(json.dumps(ep))
    (d / "results.json").write_text(json.dumps({"episodes": [ep]}))
    assert main([str(d)]) == 2
    assert "trackers' inputs" in capsys.readouterr().err


def test_the_suspension_fit_of_recorded_traces_recovers_a_known_car(tmp_path, capsys):
    """``tracker_replay --suspension-fit`` fits the pitch's second-order model to the runs' traces
    (the frame's truth lagged as the trackers used it, an intercept per episode): on traces of a
    known damped spring (1.14 Hz, 0.85 of its swing kept a frame), each episode resting at another
    level, it gives that spring's coefficients and static gain, beside the shipped fit's; a scenario
    with no episode, --scenario without --suspension-fit and a filter's parameters with it are
    refused in one line, exit 2."""
    import json

    from evaluation.tracker_replay import main, suspension_fit

    rng = np.random.default_rng(3)
    a1, a2, b0, b1 = 1.59, -0.72, -0.0002, -0.0006
    eps = []
    for i in range(3):
        u = np.repeat(rng.uniform(-4, 3, 40), 15)  # held accelerations, 0.75 s each
        dev = np.zeros(len(u))
        for k in range(2, len(u)):
            dev[k] = a1 * dev[k - 1] + a2 * dev[k - 2] + b0 * u[k] + b1 * u[k - 1]
        pitch = math.radians(1.0 + i) + dev  # each episode at its own level (a load, a mount)
        # the trace records the truth after each step; the frame the pose was used on is the one before
        eps.append({"scenario": "brakes", "reset_pose": {"pitch": float(pitch[0])},
                    "trace": {"pitch_true": pitch[1:].tolist() + [float(pitch[-1])], "accel": u.tolist()}})
    fit = suspension_fit(eps)
    assert fit["a"] == pytest.approx([a1, a2], abs=1e-6) and fit["b"] == pytest.approx([b0, b1], abs=1e-8)
    assert fit["gain_deg"] == pytest.approx(math.degrees((b0 + b1) / (1 - a1 - a2)), rel=1e-6)
    assert fit["episodes"] == 3 and "shipped" in fit
    d = tmp_path / "run"
    (d / "episodes").mkdir(parents=True)
    ep = dict(eps[0], key="k", detector="oracle-2d", pose="predicted")
    ep["trace"] = dict(ep["trace"], t=[0.05 * (k + 1) for k in range(len(ep["trace"]["accel"]))],
                       pitch_est=[0.0] * 600, height_est=[1.5] * 600, gyro_pitch_rate=[0.0] * 600)
    (d / "episodes" / "k.json").write_text(json.dumps(ep))
    (d / "results.json").write_text(json.dumps({"episodes": [ep]}))
    assert main([str(d), "--suspension-fit"]) == 0
    out = capsys.readouterr().out
    assert "a1 +1.5900" in out and "a swing of 1.14 Hz" in out
    assert main([str(d), "--suspension-fit", "--scenario", "nowhere"]) == 2
    assert "nowhere" in capsys.readouterr().err
    for args, says in ((["--scenario", "brakes"], "goes with --suspension-fit"),
                       (["--suspension-fit", "--imu-param", "q_road_rate=0.03"], "do not apply")):
        with pytest.raises(SystemExit) as e:
            main([str(d)] + args)
        assert e.value.code == 2 and says in capsys.readouterr().err


def test_a_nan_acceleration_does_not_poison_the_filter():
    tr = PoseTracker(TrackerParams.load())
    tr.set_mount(MOUNT_H, MOUNT_P)
    for k in range(30):
        p = tr.update(Pose(MOUNT_H, MOUNT_P), math.nan if k == 10 else 0.0)
    assert math.isfinite(p.pitch_rad) and abs(p.pitch_rad - MOUNT_P) < math.radians(0.1)


def test_a_replay_takes_the_imu_filters_parameters_from_the_command_line(capsys):
    """``--imu-param NAME=VALUE`` replays ``tracked-imu`` with that field changed; an unknown field,
    a non-number or a tuple of the wrong length is refused in one line, exit 2."""
    from evaluation.tracker_replay import imu_params_from, main

    p = imu_params_from(["q_road_rate=0.03", "stay=0.98,0.9,0.8,0.7", "max_rejects=7"])
    assert (p.q_road_rate, p.stay, p.max_rejects) == (0.03, (0.98, 0.9, 0.8, 0.7), 7)
    assert imu_params_from([]) is None
    for bad, says in (("nope=1", "NAME one of"), ("q_road_rate=fast", "must be a number"),
                      ("stay=0.9,0.8,0.8", "tuple of 4"), ("q_road_rate=nan", "finite"),
                      ("suspension_lag_s=0", "must be a time > 0")):
        with pytest.raises(SystemExit) as e:
            main(["results/none", "--imu-param", bad])
        assert e.value.code == 2 and says in capsys.readouterr().err


def test_a_replay_takes_the_vision_filters_modes_from_the_command_line(capsys):
    """``--mode NAME=VALUE`` replays ``tracked`` with that field of its motion modes changed: a
    smooth mode as loose as the rough one follows the raw estimate more closely than the fitted
    one; ``tracked-imu`` is untouched. A bad field or value is refused in one line, exit 2."""
    from evaluation.episode import run_episode
    from evaluation.jobs import Job
    from evaluation.tracker_replay import calibration, main, modes_from, noise_models, replay

    m = modes_from(["smooth_dev=0.03", "stay=0.98,0.9,0.8,0.7"])
    assert (m.smooth_dev, m.stay, m.rough_dev) == (0.03, (0.98, 0.9, 0.8, 0.7), 3.0) and modes_from([]) is None
    res = run_episode(Job("flat_straight", "oracle-2d", "predicted", 0, 0, detector_args=(("pose_noise_pitch_deg", 0.2),),
                          max_steps=120), image_size=(48, 64))
    models = noise_models(res)
    plain = replay(res, calibration(res), models)
    loose = replay(res, calibration(res), models, modes=modes_from(["smooth_dev=30", "stay=0.5,0.5,0.5,0.5"]))
    assert abs(loose["tracked"] - loose["raw"]) < abs(plain["tracked"] - plain["raw"])
    assert loose["tracked-imu"] == plain["tracked-imu"]
    for bad, says in (("nope=1", "NAME one of"), ("smooth_dev=inf", "finite")):
        with pytest.raises(SystemExit) as e:
            main(["results/none", "--mode", bad])
        assert e.value.code == 2 and says in capsys.readouterr().err


def _spring_pitch(u, dt=0.05, f_hz=1.2, zeta=0.4, gain=(0.004, math.radians(0.4)), sub=20):
    """A damped spring's deviation (height m, pitch rad) answering the acceleration ``u`` [m/s^2]
    per frame, as the car's suspension does (``gain``: the static deviation per m/s^2)."""
    w = 2 * math.pi * f_hz
    out = np.zeros((len(u), 2))
    x, v = np.zeros(2), np.zeros(2)
    for k in range(1, len(u)):
        for _ in range(sub):  # u[k]: the acceleration over the step that ends at frame k
            acc = -w * w * x - 2 * zeta * w * v + w * w * np.array(gain) * u[k]
            v = v + acc * dt / sub
            x = x + v * dt / sub
        out[k] = x
    return out


def _brake_profile(rng, seconds=60.0, dt=0.05):
    """Braking and accelerating in held steps of 1-3 s, as a speed profile gives them."""
    u, k = np.zeros(int(seconds / dt)), 0
    while k < len(u):
        n = int(rng.uniform(1.0, 3.0) / dt)
        u[k:k + n] = rng.choice([0.0, 0.0, -6.0, -3.0, 2.0])
        k += n
    return u


def test_the_second_order_suspension_model_follows_a_brake_onset_that_the_first_order_lags():
    """The suspension is a damped spring: the pitch answers braking within a few frames and
    overshoots. Fitted from noise-free drives (evaluation.tracker_fit), the second-order model
    (``TrackerParams.order2``) recovers it one step ahead to a fraction of the first-order model's
    error and, given 0.1 deg of white noise, tracks the pitch with less error than the first-order
    filter, most of all in the second after a change of acceleration (both with the fitted gains
    taken as exact, ``accel_noise = 0``: the models alone are compared)."""
    from evaluation.tracker_fit import fit, fit_order2
    from perception.tracker import Modes

    rng = np.random.default_rng(3)
    train = []
    for _ in range(3):
        u = _brake_profile(rng)
        train.append((np.column_stack([_spring_pitch(u), u]), 0.05))
    dt, F, B, Q = fit(train)
    o2 = fit_order2(train)
    assert o2["q"][1] < 0.05 * Q[3, 3]  # one step ahead, the spring is nearly exact in second order
    R = np.diag([0.01 ** 2, math.radians(0.1) ** 2]).tolist()
    first = TrackerParams(dt, F.tolist(), B.tolist(), Q.tolist(), R)
    second = TrackerParams(dt, F.tolist(), B.tolist(), Q.tolist(), R, order2=o2)
    u = _brake_profile(np.random.default_rng(11))
    dev = _spring_pitch(u)
    noise = np.random.default_rng(5).normal(0, 1, (len(u), 2)) * [0.01, math.radians(0.1)]
    err = {}
    for name, p in (("first", first), ("second", second)):
        tr = PoseTracker(p, modes=Modes(accel_noise=0.0, accel_noise_order2=0.0))
        tr.set_mount(MOUNT_H, MOUNT_P)
        est = np.array([tr.update(Pose(MOUNT_H + dev[k, 0] + noise[k, 0], MOUNT_P + dev[k, 1] + noise[k, 1]),
                                  u[k]).pitch_rad - MOUNT_P for k in range(len(u))])
        err[name] = np.degrees(est - dev[:, 1])[20:]
    onset = np.flatnonzero(np.abs(np.diff(u)) > 0)[1:] + 1
    near = np.unique(np.concatenate([np.arange(k, k + 20) for k in onset]))
    near = near[(near >= 20) & (near < len(u))] - 20
    rms = {n: float(np.sqrt(np.mean(e ** 2))) for n, e in err.items()}
    rms_near = {n: float(np.sqrt(np.mean(e[near] ** 2))) for n, e in err.items()}
    assert rms["second"] < 0.3 * 0.1  # under a third of the raw noise over the whole drive
    assert rms["second"] < 0.5 * rms["first"], rms
    assert rms_near["second"] < 0.5 * rms_near["first"], rms_near


def test_a_tracker_fit_with_a_malformed_second_order_model_is_refused_naming_the_file(tmp_path):
    import json

    from perception.tracker import PARAMS_FILE

    doc = json.loads(PARAMS_FILE.read_text())
    for bad in ({"a": [[1.0, 0.0]], "b": [[0.0, 0.0], [0.0, 0.0]], "q": [0.0, 0.0]}, {"a": [[1, 0], [1, 0]]},
                {"a": [[1, 0], [1, 0]], "b": [[0, 0], [0, float("nan")]], "q": [0, 0]}):
        path = tmp_path / "p.json"
        path.write_text(json.dumps({**doc, "order2": bad}))
        with pytest.raises(ValueError, match=f"{path}.*order2|{path}.*'b'"):
            TrackerParams.load(path)


def test_tracker_fit_tells_a_slow_detector_error_from_a_white_one():
    """The fit's whiteness check: white errors keep a white ``R``; an error that lasts (AR(1) of
    rho 0.95 a frame, 0.3 deg, under 0.1 deg of white noise, sampled every second frame as the fit
    does) is split into its slow part, recovered within 10 %, and the white rest."""
    from evaluation.tracker_fit import fit_error

    rng = np.random.default_rng(11)
    white = [rng.normal(0, [0.02, math.radians(0.3)], (400, 2)) for _ in range(6)]
    R, ar1, verdict = fit_error(white, every=2)
    assert ar1 is None and verdict["white"] == [True, True]
    assert math.degrees(math.sqrt(R[1, 1])) == pytest.approx(0.3, rel=0.05)

    rho, s, w = 0.95, math.radians(0.3), math.radians(0.1)
    drives = []
    for _ in range(12):
        e = np.zeros(800)
        e[0] = rng.normal(0, s)
        for k in range(1, len(e)):
            e[k] = rho * e[k - 1] + rng.normal(0, s * math.sqrt(1 - rho ** 2))
        pitch = (e + rng.normal(0, w, len(e)))[::2]
        drives.append(np.column_stack([rng.normal(0, 0.02, len(pitch)), pitch]))
    R, ar1, verdict = fit_error(drives, every=2)
    assert verdict["white"] == [True, False] and ar1 is not None
    assert ar1["rho"][1] == pytest.approx(rho, abs=0.01)
    assert math.sqrt(ar1["slow"][1]) == pytest.approx(s, rel=0.1)
    assert math.sqrt(R[1, 1]) == pytest.approx(w, rel=0.25)


def test_a_slow_detector_error_carried_as_a_state_beats_taking_it_as_white():
    """A level road, a detector whose pitch error lasts about a second (AR(1), tau 1 s, 0.3 deg;
    oracle-2d's ``pose_noise_tau_s=1``): taken as white noise of its whole variance, no filter can
    smooth it (0.97-1.00 x the raw error on both suites, round 36); carried as a state of its own
    with the fitted slow part, the tracker averages over the seconds the error varies in and its
    normalised innovations come near their chi-square mean of 2."""
    import dataclasses

    rng = np.random.default_rng(12)
    rho, s = math.exp(-0.05 / 1.0), math.radians(0.3)
    n = 1200
    e = np.zeros(n)
    for k in range(1, n):
        e[k] = rho * e[k - 1] + rng.normal(0, s * math.sqrt(1 - rho ** 2))
    base = TrackerParams.load()
    floor = math.radians(0.02) ** 2
    white = dataclasses.replace(base, R=np.diag([0.01 ** 2, s ** 2]).tolist(), error_ar1=None)
    slow = dataclasses.replace(base, R=np.diag([0.01 ** 2, floor]).tolist(),
                               error_ar1={"slow": [0.0, s ** 2], "rho": [0.0, rho], "white": [0.01 ** 2, floor]})
    out = {}
    for name, params in (("white", white), ("slow", slow)):
        tr = PoseTracker(params)
        tr.set_mount(MOUNT_H, MOUNT_P)
        h = MOUNT_H + np.random.default_rng(13).normal(0, 0.01, n)  # white height noise, as R says
        est = np.array([tr.update(Pose(h[k], MOUNT_P + e[k]), 0.0).pitch_rad for k in range(n)])
        out[name] = (np.sqrt(np.mean((est[100:] - MOUNT_P) ** 2)), float(np.mean(tr.nis)))
    raw = np.sqrt(np.mean(e[100:] ** 2))
    assert out["slow"][0] < 0.6 * raw and out["slow"][0] < 0.7 * out["white"][0], (out, raw)
    assert 1.0 < out["slow"][1] < 3.0, out


def test_with_a_slow_error_fit_a_white_road_is_still_smoothed_as_white():
    """CLGo's fit finds a slow part in its error, pooled over every road, but on a flat straight
    road its error is near white. The filter runs its motion modes under both error models (slow,
    and white of the whole variance) and lets the innovations choose: on white noise it smooths as
    well as a white fit would (with the slow model alone, CLGo's flat_straight was 0.53 x raw
    against the white fit's 0.30, round 36's replays), and on noise that lasts it keeps the slow
    model's gain."""
    import dataclasses

    rng = np.random.default_rng(14)
    n, s, w, rho = 1200, math.radians(0.33), math.radians(0.12), 0.93
    fit = dataclasses.replace(TrackerParams.load(), R=np.diag([0.01 ** 2, w ** 2]).tolist(),
                              error_ar1={"slow": [0.0, s ** 2], "rho": [0.0, rho], "white": [0.01 ** 2, w ** 2]})
    white_fit = dataclasses.replace(fit, R=np.diag([0.01 ** 2, s ** 2 + w ** 2]).tolist(), error_ar1=None)
    slow = np.zeros(n)
    for k in range(1, n):
        slow[k] = rho * slow[k - 1] + rng.normal(0, s * math.sqrt(1 - rho ** 2))
    noises = {"white": rng.normal(0, math.hypot(s, w), n), "lasting": slow + rng.normal(0, w, n)}
    h = MOUNT_H + rng.normal(0, 0.01, n)
    for name, e in noises.items():
        rms = {}
        for label, params in (("both", fit), ("white fit", white_fit)):
            tr = PoseTracker(params)
            tr.set_mount(MOUNT_H, MOUNT_P)
            est = np.array([tr.update(Pose(h[k], MOUNT_P + e[k]), 0.0).pitch_rad for k in range(n)])
            rms[label] = np.sqrt(np.mean((est[100:] - MOUNT_P) ** 2))
        if name == "white":
            assert rms["both"] < 1.15 * rms["white fit"], (name, rms)
        else:
            assert rms["both"] < 0.8 * rms["white fit"], (name, rms)
