import math

import numpy as np
import pytest

from perception import benchmark, detector
from perception.detector import FrameInput, GroundTruth, Lane3D, Pose, run_detector


def truth():
    y = np.arange(3.0, 80.0)
    lanes = [np.stack([np.full_like(y, x), y, np.zeros_like(y)], 1) for x in (-1.75, 1.75)]
    return GroundTruth(lanes, [np.ones(len(y))] * 2, Pose(1.6, math.radians(3)))


def test_registry_knows_builtins_and_explains_unknown_names():
    assert "oracle" in detector.available()
    with pytest.raises(KeyError, match="unknown detector 'nope'.*oracle"):
        detector.create("nope")
    with pytest.raises(RuntimeError, match="could not be imported"):
        detector.create("no_such_module:Thing")
    det = detector.create("perception.oracle:OracleDetector")
    assert det.name == "oracle"


def test_oracle_noise_dropout_latency_and_flat_ground():
    t = truth()
    img = np.zeros((360, 480, 3), np.uint8)
    exact = detector.create("oracle")
    d = run_detector(exact, FrameInput(img, t), None)
    assert d.error is None and len(d.lanes) == 2 and d.pose == t.pose
    noisy = detector.create("oracle", pose_noise_pitch_deg=1.0, seed=3)
    errs = [abs(run_detector(noisy, FrameInput(img, t), None).pose.pitch_rad - t.pose.pitch_rad) for _ in range(50)]
    assert 0.3 < math.degrees(np.mean(errs)) < 1.3
    drop = detector.create("oracle", dropout=1.0)
    assert run_detector(drop, FrameInput(img, t), t.pose).lanes == []
    # flat-ground lifting with a wrong pitch bends lanes; with the true pose it is exact on flat road
    flat = detector.create("oracle", flat_ground=True)
    ok = run_detector(flat, FrameInput(img, t), t.pose).lanes[0].points
    assert np.allclose(ok[:, 0], -1.75, atol=1e-6)
    bad = run_detector(flat, FrameInput(img, t), Pose(1.6, math.radians(5))).lanes[0].points
    assert np.abs(bad[:, 1] - ok[:, 1]).max() > 5
    late = detector.create("oracle", latency_frames=2)
    truths = [GroundTruth([l + np.array([dx, 0.0, 0.0]) for l in t.lanes], t.visibility,
                          Pose(1.5 + 0.01 * k, 0.02 + 0.001 * k)) for k, dx in enumerate((0.0, 0.5, 1.0, 1.5))]
    outs = [run_detector(late, FrameInput(img, tr), None) for tr in truths]
    # two frames late: frame k shows frame k - 2 (the first frames repeat the oldest one there is)
    assert outs[3].estimated_pose == truths[1].pose and outs[2].estimated_pose == truths[0].pose
    assert np.allclose(outs[3].lanes[0].points[:, 0], truths[1].lanes[0][:, 0])


def test_failing_or_nan_detectors_are_recorded_not_raised():
    class Boom:
        name, estimates_pose = "boom", True
        def reset(self): ...
        def estimate_pose(self, f): raise RuntimeError("kaput")
        def detect(self, f, p): return []

    class NaN:
        name, estimates_pose = "nan", True
        def reset(self): ...
        def estimate_pose(self, f): return Pose(float("nan"), 0.0)
        def detect(self, f, p): return [Lane3D(np.full((3, 3), np.nan))]

    img = np.zeros((360, 480, 3), np.uint8)
    d = run_detector(Boom(), FrameInput(img), None)
    assert d.lanes == [] and "kaput" in d.error
    assert "non-finite" in run_detector(NaN(), FrameInput(img), None).error
    assert "NaN" in run_detector(NaN(), FrameInput(img), Pose(1.6, 0.0)).error


def test_offline_benchmark_with_oracle(tmp_path):
    s = benchmark.run("oracle", "balanced", 6, ("gt", "fixed", "predicted"), out=tmp_path,
                      detector_args={"flat_ground": True})
    r = s["results"]
    assert r["gt"]["height_cm"] < 1e-3 and r["fixed"]["pitch_deg"] > 0.5
    assert r["gt"]["f_score"] > r["fixed"]["f_score"]
    assert "decrease" in r
    assert len((tmp_path / "pred_fixed.json").read_text().splitlines()) == 6
    ext = benchmark.run("oracle", "balanced", 6, ("gt",), predictions=tmp_path / "pred_fixed.json")
    assert ext["results"]["external"]["f_score"] == pytest.approx(r["fixed"]["f_score"])
    assert benchmark.main(["--split", "balanced", "--frames", "1", "--pose", "sideways"]) == 2


def _estimates(det, n=4000, dt=0.05):
    t = truth()
    img = np.zeros((360, 480, 3), np.uint8)
    out = []
    for k in range(n):
        tk = GroundTruth(t.lanes, t.visibility, t.pose, t=k * dt)
        out.append(det.estimate_pose(FrameInput(img, tk, k)))
    return (np.degrees([p.pitch_rad - t.pose.pitch_rad for p in out]), np.array([p.height_m - t.pose.height_m for p in out]))


def test_oracle_2d_pose_noise_white_correlated_and_biased_seeded_per_episode():
    white = detector.create("oracle-2d", pose_noise_pitch_deg=0.1, pose_noise_h_m=0.02)
    white.seed_episode(0)
    dp, dh = _estimates(white)
    assert np.std(dp) == pytest.approx(0.1, rel=0.1) and np.std(dh) == pytest.approx(0.02, rel=0.1)
    assert abs(np.corrcoef(dp[:-1], dp[1:])[0, 1]) < 0.1
    # another episode seed draws other noise; the same seed the same
    white.seed_episode(1)
    assert not np.allclose(_estimates(white, 50)[0], dp[:50])
    white.seed_episode(0)
    assert np.allclose(_estimates(white, 50)[0], dp[:50])
    ar = detector.create("oracle-2d", pose_noise_pitch_deg=0.2, pose_noise_tau_s=1.0)
    ar.seed_episode(0)
    dp, _ = _estimates(ar, 20000)
    assert np.std(dp) == pytest.approx(0.2, rel=0.15)
    assert np.corrcoef(dp[:-1], dp[1:])[0, 1] == pytest.approx(math.exp(-0.05), abs=0.02)
    bias = detector.create("oracle-2d", pose_bias_pitch_deg=0.5, pose_bias_h_m=-0.05)
    dp, dh = _estimates(bias, 10)
    assert np.allclose(dp, 0.5) and np.allclose(dh, -0.05)
    with pytest.raises(ValueError, match="pose_noise_pitch_deg"):
        detector.create("oracle-2d", pose_noise_pitch_deg=float("nan"))
    with pytest.raises(ValueError, match="pose_bias_h_m"):
        detector.create("oracle-2d", pose_bias_h_m=float("inf"))


def test_oracle_2d_drops_what_it_cannot_lift_stably_by_the_same_rule_for_every_pose():
    from perception.oracle import MAX_RANGE_M

    y = np.arange(3.0, 140.0)
    lanes = [np.stack([np.full_like(y, x), y, np.zeros_like(y)], 1) for x in (-1.75, 1.75)]
    t = GroundTruth(lanes, [np.ones(len(y))] * 2, Pose(1.6, math.radians(3)))
    img = np.zeros((360, 480, 3), np.uint8)
    det = detector.create("oracle-2d")
    exact = run_detector(det, FrameInput(img, t), t.pose).lanes[0].points
    assert exact[:, 1].max() <= MAX_RANGE_M and np.allclose(exact[:, 0], -1.75)
    # a pose looking 0.8 deg too far up lifts far points towards the horizon: they are cut where
    # the ray grazes the road, not returned at hundreds of metres
    up = run_detector(det, FrameInput(img, t), Pose(1.6, math.radians(3 - 0.8))).lanes[0].points
    assert up[:, 1].max() <= MAX_RANGE_M and np.all(np.diff(up[:, 1]) > 0)
    assert len(up) < len(exact)


def test_benchmark_breakdown_counts_every_line_once_and_the_oracles_only_losses_are_lines_outside_the_range(capsys):
    """--breakdown: the true lines' kinds add up to nGT and the predictions' to those kept; the
    oracle with the true pose fails only where the metric cannot match (lines outside |x| <= 10 m)."""
    assert benchmark.main(["--split", "curves", "--frames", "4", "--pose", "gt", "--breakdown"]) == 0
    out = capsys.readouterr().out
    assert "gt: at threshold" in out and "partly      0    0.0 %" in out
    s = benchmark.run("oracle", "curves", 4, ("gt",), breakdown=True)
    b = s["results"]["gt"]["breakdown"]
    assert b["gt_partial"] == b["gt_missed"] == b["pred_partial"] == 0
    assert b["f_if_partial_matched"] == pytest.approx(s["results"]["gt"]["f_score"] / 100, abs=1e-4)
