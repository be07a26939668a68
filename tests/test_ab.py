"""evaluation.ab: two runs compared episode by episode."""
import json

import pytest

from evaluation.ab import ab, main


def _episode(scenario, seed, rms, pose="gt", **kw):
    return {"scenario": scenario, "pose": pose, "agent": "pure-pursuit", "sweep": None, "seed": seed,
            "rms_offset_m": rms, "composite": 100 - 100 * rms, **kw}


def _run(tmp_path, name, episodes):
    d = tmp_path / name
    d.mkdir()
    (d / "results.json").write_text(json.dumps({"episodes": episodes}))
    return str(d)


def test_pairs_by_seed_so_that_a_consistent_small_gain_is_significant(tmp_path):
    # seeds differ a lot between each other, B is 0.005 better on every one: only pairing shows it
    a = [_episode("flat", s, 0.02 + 0.01 * s) for s in range(4)] + [_episode("curvy", s, 0.05) for s in range(3)]
    b = [_episode("flat", s, 0.015 + 0.01 * s + 0.0001 * s) for s in range(4)]
    b += [_episode("curvy", 0, 0.05), _episode("curvy", 1, 0.06), _episode("curvy", 5, 0.01)]
    res = ab(a, b, "rms_offset_m")
    rows = {(r["scenario"], r["pose"]): r for r in res["rows"]}
    flat = rows[("flat", "gt")]
    assert flat["n"] == 4 and flat["significant"] and flat["diff"] == pytest.approx(-0.00485)
    assert flat["diff_ci95"][1] < 0
    curvy = rows[("curvy", "gt")]
    assert curvy["n"] == 2 and not curvy["significant"]  # seed 2 of A and seed 5 of B have no partner
    assert rows[("all", "gt")]["n"] == 6
    assert res["unpaired"] == 2


def test_cli_prints_the_table_and_refuses_bad_input(tmp_path, capsys):
    a = _run(tmp_path, "a", [_episode("flat", s, 0.03) for s in range(3)])
    b = _run(tmp_path, "b", [_episode("flat", s, 0.02 + 0.001 * s) for s in range(3)])
    out = tmp_path / "ab.json"
    assert main([a, b, "--json", str(out)]) == 0
    text = capsys.readouterr().out
    assert "rms_offset_m (lower is better)" in text and "composite (higher is better)" in text
    assert json.loads(out.read_text())["metrics"][0]["rows"][0]["n"] == 3
    assert main([a, str(tmp_path / "missing")]) == 2
    assert "no results.json" in capsys.readouterr().err
    assert main([a, b, "--metric", "speed"]) == 2
    assert "expected one of" in capsys.readouterr().err
    # a failed episode (results.json lists it under "failed") is counted as left out, not paired
    d = tmp_path / "d"
    d.mkdir()
    (d / "results.json").write_text(json.dumps({"episodes": [_episode("flat", s, 0.02) for s in range(2)],
                                                "failed": [{**_episode("flat", 2, 0.0), "failed": True}]}))
    assert main([a, str(d), "--metric", "rms_offset_m"]) == 0
    text = capsys.readouterr().out
    assert "flat                    gt           2" in text and "(2 episodes without a partner or failed" in text
    c = _run(tmp_path, "c", [_episode("other", 0, 0.03)])
    assert main([a, c]) == 2
    assert "share no episode" in capsys.readouterr().err


def test_holm_correction_over_the_scenarios_and_pose_sources_of_one_run(tmp_path):
    """Twenty scenarios, one with a real gain: each alone may look significant by chance, Holm's
    step-down keeps only what survives all of them; two pose sources of one run are paired."""
    from evaluation.ab import holm

    assert holm([0.01, 0.04, 0.03]) == pytest.approx([0.03, 0.06, 0.06])
    assert holm([0.5, 0.001]) == pytest.approx([0.5, 0.002])
    import numpy as np

    rng = np.random.default_rng(0)
    run = []
    for k in range(20):
        for s in range(5):
            base = 0.1 + 0.05 * rng.random()
            gain = 0.02 if k == 0 else 0.0
            run.append(_episode(f"sc{k:02d}", s, base, pose="predicted"))
            run.append(_episode(f"sc{k:02d}", s, base - gain + 0.002 * rng.standard_normal(), pose="tracked"))
    res = ab(run, run, "rms_offset_m", "predicted", "tracked")
    rows = {r["scenario"]: r for r in res["rows"] if r["scenario"] != "all"}
    assert all(r["pose"] == "predicted>tracked" and r["n"] == 5 for r in rows.values())
    assert rows["sc00"]["significant_holm"] and rows["sc00"]["diff"] == pytest.approx(-0.02, abs=0.003)
    assert not any(r["significant_holm"] for k, r in rows.items() if k != "sc00")
    assert all(r["p_holm"] >= r["p"] for r in rows.values())
    with pytest.raises(ValueError, match="go together"):
        ab(run, run, "rms_offset_m", "predicted", None)


def test_compares_the_pose_error_between_two_pose_sources_of_one_run(tmp_path):
    """``--metric height_rms_error_m`` with ``--pose-a predicted --pose-b tracked``: the filter's
    height error against the raw estimate's, paired by seed (lower is better)."""
    eps = [_episode("bumps", s, 0.05, pose="predicted", height_rms_error_m=0.10 + 0.01 * s) for s in range(3)]
    eps += [_episode("bumps", s, 0.05, pose="tracked", height_rms_error_m=0.06 + 0.01 * s) for s in range(3)]
    run = _run(tmp_path, "r", eps)
    assert main([run, run, "--pose-a", "predicted", "--pose-b", "tracked", "--metric", "height_rms_error_m"]) == 0
    res = ab(eps, eps, "height_rms_error_m", pose_a="predicted", pose_b="tracked")
    row = next(r for r in res["rows"] if r["scenario"] == "bumps")
    assert not res["higher_is_better"] and row["n"] == 3 and row["diff"] == pytest.approx(-0.04)
