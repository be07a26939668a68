import math

import numpy as np
import pytest

from perception.detector import Pose
from perception.tracker import PoseTracker, TrackerParams

MOUNT_H, MOUNT_P = 1.55, math.radians(2.0)


def run(signal_deg, noise_deg, seed=0, outliers=()):
    rng = np.random.default_rng(seed)
    tr = PoseTracker(TrackerParams.load())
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
    assert shipped.detector == "clgo"
    oracle = create("oracle-2d")
    with pytest.warns(UserWarning, match="fitted to clgo .* not to detector oracle-2d .*tracker_fit --detector oracle-2d"):
        tracker.params_for(oracle)
    # a file fitted to the detector at hand is found by its key and used, silently
    monkeypatch.setattr(tracker, "PARAMS_DIR", tmp_path)
    own = {**json.loads(tracker.PARAMS_FILE.read_text()), "R": [[1e-4, 0.0], [0.0, 1e-6]]}
    own["detector"], own["files_sha256"] = tracker.detector_key(oracle)
    tracker.params_path(*tracker.detector_key(oracle)).write_text(json.dumps(own))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert tracker.params_for(oracle).R == own["R"]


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
