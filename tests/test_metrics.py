"""Hand-worked cases of the Apollo 3D-lane metric (docs/metric.md)."""
import json

import numpy as np
import pytest

from perception import metrics
from perception.evaluate import main as evaluate_main


def lane(x, y0=0.0, y1=110.0, z=0.0, n=111):
    y = np.linspace(y0, y1, n)
    return np.stack([np.full(n, float(x)), y, np.full(n, float(z))], 1).tolist()


def frame(gt_lanes, pred_lanes, probs=None, raw="a.jpg"):
    g = {"raw_file": raw, "cam_height": 1.6, "cam_pitch": 0.02, "laneLines": gt_lanes,
         "laneLines_visibility": [[1] * len(l) for l in gt_lanes]}
    p = {"raw_file": raw, "laneLines": pred_lanes, "laneLines_prob": probs or [0.99] * len(pred_lanes)}
    return g, p


def run(gt_lanes, pred_lanes, probs=None):
    g, p = frame(gt_lanes, pred_lanes, probs)
    return metrics.evaluate_records([g], [p])["laneLines"]


def test_perfect_prediction_scores_100_with_zero_error():
    gts = [lane(-1.8), lane(1.8), lane(5.4)]
    r = run(gts, gts)
    assert r["f_score"] == pytest.approx(1.0, abs=1e-5)
    assert r["ap"] == pytest.approx(1.0, abs=1e-5)
    for k in ("x_error_near", "x_error_far", "z_error_near", "z_error_far"):
        assert r[k] == pytest.approx(0.0, abs=1e-9)


def test_lane_shifted_one_metre_matches_with_x_error_one():
    r = run([lane(0.0)], [lane(1.0)])
    assert r["recall"] == pytest.approx(1.0, abs=1e-5) and r["precision"] == pytest.approx(1.0, abs=1e-5)
    assert r["x_error_near"] == pytest.approx(1.0) and r["x_error_far"] == pytest.approx(1.0)


def test_lane_shifted_two_metres_is_not_matched():
    r = run([lane(0.0)], [lane(2.0)])
    assert r["recall"] == pytest.approx(0.0) and r["precision"] == pytest.approx(0.0)


def test_far_gt_lane_counts_in_recall_but_never_matches():
    r = run([lane(0.0), lane(12.0)], [lane(0.0), lane(12.0)])
    assert r["n_gt"] == 2
    assert r["recall"] == pytest.approx(0.5, abs=1e-5)


def test_seventy_five_percent_rule_at_its_edge():
    # GT visible on all 100 samples; prediction within 1.5 m on exactly 75 of them -> recall counts.
    gt = lane(0.0, 0.0, 110.0)
    y = np.arange(3, 103, dtype=float)
    x = np.where(y < 78, 0.5, 3.0)  # samples 3..77 (75 of them) close, the rest 3 m off
    pred = np.stack([x, y, np.zeros_like(y)], 1).tolist()
    assert run([gt], [pred])["recall"] == pytest.approx(1.0, abs=1e-5)
    x74 = np.where(y < 77, 0.5, 3.0)  # 74 close -> fails
    pred74 = np.stack([x74, y, np.zeros_like(y)], 1).tolist()
    assert run([gt], [pred74])["recall"] == pytest.approx(0.0, abs=1e-5)


def test_lane_ending_before_40m_gets_far_penalty():
    short = lane(0.0, 0.0, 35.0, n=36)
    r = run([short], [short])
    assert r["x_error_near"] == pytest.approx(0.0, abs=1e-9)
    assert r["x_error_far"] == pytest.approx(1.5) and r["z_error_far"] == pytest.approx(1.5)


def test_thresholds_are_strict():
    # a prediction with probability exactly 0.05 is never counted (prob > threshold)
    r = run([lane(0.0)], [lane(0.0)], probs=[0.05])
    assert r["n_pred"] == 0 and r["recall"] == pytest.approx(0.0)


def test_empty_prediction_gives_zero_recall():
    r = run([lane(0.0), lane(3.6)], [])
    assert r["recall"] == pytest.approx(0.0) and r["n_gt"] == 2


def test_z_error_and_pose_error():
    g, p = frame([lane(0.0)], [lane(0.0, z=0.3)])
    p.update(cam_height=1.5, cam_pitch=0.02 + np.radians(1.0))
    out = metrics.evaluate_records([g], [p])
    assert out["laneLines"]["z_error_near"] == pytest.approx(0.3)
    assert out["pose"]["height_error_m"] == pytest.approx(0.1)
    assert out["pose"]["pitch_error_deg"] == pytest.approx(1.0)
    # the signed means: the estimate 0.1 m low and 1 deg high
    assert out["pose"]["height_bias_m"] == pytest.approx(-0.1)
    assert out["pose"]["pitch_bias_deg"] == pytest.approx(1.0)


def test_ap_is_mean_interpolated_precision():
    R = np.full(19, 0.5)
    P = np.full(19, 1.0)
    # (1,0) ... (0.5,1) x19 ... (0,1): precision 1 for r <= 0.5, linear to 0 at r = 1
    q = np.linspace(0.05, 0.95, 19)
    expected = np.mean(np.where(q <= 0.5, 1.0, (1 - q) / 0.5))
    assert metrics.average_precision(R, P) == pytest.approx(expected)


def test_cli_errors_and_json(tmp_path, capsys):
    g, p = frame([lane(0.0)], [lane(0.0)])
    gt, pr = tmp_path / "gt.json", tmp_path / "pred.json"
    gt.write_text(json.dumps(g) + "\n")
    pr.write_text(json.dumps(p) + "\n")
    assert evaluate_main([str(gt), str(pr), "--json", str(tmp_path / "o.json")]) == 0
    assert json.loads((tmp_path / "o.json").read_text())["laneLines"]["f_score"] > 0.99
    pr.write_text(json.dumps(dict(p, raw_file="other.jpg")) + "\n")
    assert evaluate_main([str(gt), str(pr)]) == 2
    assert "do not match" in capsys.readouterr().err
    pr.write_text(json.dumps(dict(p, laneLines=[[[0, 5, 0]]])) + "\n")
    assert evaluate_main([str(gt), str(pr)]) == 2
    assert "needs >= 2" in capsys.readouterr().err
    bad = dict(p)
    del bad["laneLines_prob"]
    pr.write_text(json.dumps(bad) + "\n")
    assert evaluate_main([str(gt), str(pr)]) == 2
    assert "laneLines_prob" in capsys.readouterr().err


def test_precision_audit_sorts_false_positives_by_cause():
    """A lane in the right place that runs on past its GT lane's visible end is 'too long' (and
    right once cut there); one 1.2 m off on its far half is 'off'; one where there is no lane is
    'unmatched'."""
    from perception.precision_audit import audit_frame

    y = np.arange(0.0, 110.0, 1.0)
    line = lambda x, y=y: np.stack([np.full_like(y, x), y, np.zeros_like(y)], -1)  # noqa: E731
    gt = [line(-1.8), line(1.8), line(5.4)]
    vis = [np.ones_like(y), (y <= 45.0).astype(float), np.ones_like(y)]
    bent = line(5.4)
    bent[:, 0] += np.where(y > 40, 1.6, 0.0)
    preds = [line(-1.8), line(1.8), bent, line(-8.0)]
    causes, cut, ends = audit_frame(preds, np.array([0.9, 0.9, 0.9, 0.9]), [*gt], vis, 0.5)
    assert causes == ["right", "too long", "off", "unmatched"]
    assert cut[1][:, 1].max() <= 45.0 and cut[0][:, 1].max() == 109.0
    assert ends == [(109.0, 109.0), (109.0, 45.0), (109.0, 109.0)]  # (predicted, visible) far ends of the matched
    acc = metrics.Accumulator()
    acc.add(cut, [0.9] * 4, gt, vis)
    assert acc.counts[0, 1] == 2  # the cut lane now counts as right; the off and unmatched ones do not


def test_breakdown_tells_a_bend_line_that_runs_on_inside_the_range_from_a_ghost_and_an_unmatchable_line():
    y = np.linspace(0, 110, 111)
    bend = np.stack([2 + y ** 2 / 200, y, 0 * y], 1)  # R = 100 m: leaves x = 10 m at y = 40 m
    bend = bend[bend[:, 0] < 29].tolist()
    under = np.stack([2 + y ** 2 / 400, y, 0 * y], 1).tolist()  # half the curvature: inside the range to 56 m
    gts = [lane(-1.8), bend, lane(15.0)]  # the last one never within |x| <= 10
    preds = [lane(-1.8), under, lane(-6.0)]  # the last one a ghost
    g, p = frame(gts, preds)
    r = metrics.evaluate_records([g], [p], breakdown=True)["laneLines"]
    b = r["breakdown"]
    assert (b["gt_matched"], b["gt_partial"], b["gt_missed"], b["gt_outside"]) == (1, 1, 0, 1)
    assert (b["pred_matched"], b["pred_partial"], b["pred_unassigned"]) == (1, 1, 1)
    # the under-curved line: right to 24 m, off to 40 m, then to 56 m where the true line has left the range
    assert b["partial_close"] == 22 and b["partial_off"] == 16 and b["partial_out_of_range"] == 16
    assert b["partial_past_end"] == 0
    assert r["f_score"] == pytest.approx(1 / 3, abs=1e-4)
    assert b["f_if_partial_matched"] == pytest.approx(2 / 3, abs=1e-4)
    # of the curvature, the under-curved line carries half (the straight pair is no bend)
    assert b["bend_pairs"] == 1 and b["bend_ratio_quartiles"] == pytest.approx([0.5] * 3, abs=1e-6)


def test_breakdown_cli(tmp_path, capsys):
    g, p = frame([lane(-1.8), lane(1.8)], [lane(-1.8)])
    (tmp_path / "gt.json").write_text(json.dumps(g) + "\n")
    (tmp_path / "pred.json").write_text(json.dumps(p) + "\n")
    assert evaluate_main([str(tmp_path / "gt.json"), str(tmp_path / "pred.json"), "--breakdown"]) == 0
    out = capsys.readouterr().out
    assert "missed      1   50.0 %" in out and "F if every assigned pair passed the 75 % tests: 66.67" in out
    assert "assigned pairs on a bend (R <= 1000 m) 0:" in out


def test_lanes_resampled_together_give_the_numbers_of_one_lane_at_a_time():
    """frame_pair_stats resamples a frame's lanes together, laid end to end; the samples and
    their visibility must be those of resample_lane, bit for bit: increasing, reversed and
    unordered depths, lanes of different lengths, 2-D lanes, repeated depths, a NaN depth."""
    from perception.metrics import resample_lane, resample_lanes

    rng = np.random.default_rng(3)

    def lane(n, ys=None, cols=3):
        y = np.linspace(3, 150, n) if ys is None else ys
        return np.column_stack([rng.normal(0, 8) + np.cumsum(rng.normal(0, 0.05, n)), y, rng.normal(0, 0.1, n)])[:, :cols]

    dup = np.array([[3.0, 5, 6], [3, 5, 7], [4, 8, 9]])
    lanes = ([lane(50) for _ in range(6)] + [lane(50, rng.uniform(0, 160, 50)) for _ in range(3)]
             + [lane(30)[::-1], lane(31)[::-1], lane(20, cols=2), lane(23, cols=2), lane(7), lane(2), dup, dup + 1,
                lane(5, np.array([3.0, 9, np.nan, 20, 40])), lane(60, np.linspace(-5, 260, 60))])
    for one, together in zip((resample_lane(l) for l in lanes), resample_lanes(lanes)):
        for a, b in zip(one, together):
            assert np.array_equal(a, b, equal_nan=True)
    with pytest.raises(ValueError, match="shape"):
        resample_lanes([lane(5), np.zeros((1, 3))])
