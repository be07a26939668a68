"""evaluation.predictive: Kendall's tau of each perception measure with the closed-loop score."""
import json

import numpy as np
import pytest

from evaluation.predictive import main, predictive, rows


def _episodes(n_scen=8, seeds=2):
    rng = np.random.default_rng(1)
    eps = []
    for k in range(n_scen):
        for pose, err in (("gt", 0.05), ("predicted", 0.1 + 0.05 * k)):
            for s in range(seeds):
                score = 100 - 200 * err + rng.normal(0, 0.5)
                eps.append({"scenario": f"sc{k}", "detector": "det", "pose": pose, "sweep": None, "agent": "a",
                            "seed": s, "composite": score, "lane_f_score": float(rng.uniform(80, 95)),
                            "pitch_rms_error_deg": 0.0,
                            "perception": {"centre_err_8m": err, "ghost_rate": 0.0}})
    return eps


def test_a_measure_that_orders_the_drives_predicts_and_a_random_one_does_not():
    table = rows(_episodes())
    assert len(table) == 16 and all(r["score"] > 0 for r in table)
    res = {r["measure"]: r for r in predictive(table, boot=400)}
    assert res["centre_err_8m"]["tau"] > 0.8 and res["centre_err_8m"]["predicts"]  # an error: signed so +1 predicts
    assert not res["lane_f_score"]["predicts"] and abs(res["lane_f_score"]["tau"]) < 0.5
    assert np.isnan(res["ghost_rate"]["tau"]) and res["ghost_rate"]["ci95"] is None  # constant: no ranking


def test_cli_writes_json_and_refuses_too_few_rows(tmp_path, capsys):
    d = tmp_path / "run"
    d.mkdir()
    (d / "results.json").write_text(json.dumps({"episodes": _episodes()}))
    out = tmp_path / "p.json"
    assert main([str(d), "--boot", "200", "--json", str(out)]) == 0
    assert "centre_err_8m" in capsys.readouterr().out
    assert json.loads(out.read_text())["measures"][0]["measure"] == "lane_f_score"
    assert main([str(d), "--drop-detector", "det"]) == 2
    assert "too few to rank" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main([str(d), "--boot", "5"])


def test_checkpoints_of_one_detector_are_rows_of_their_own():
    """Two weights files of clgo are two detectors to rank, not one row averaged over both."""
    eps = _episodes(n_scen=3, seeds=1)
    other = [{**e, "config": {"detector_args": {"weights": "runs/cand.pt"}}, "composite": e["composite"] - 5}
             for e in eps]
    table = rows(eps + other)
    assert len(table) == 2 * len(rows(eps))
    assert {json.dumps(r["detector_args"]) for r in table} == {"{}", '{"weights": "runs/cand.pt"}'}
