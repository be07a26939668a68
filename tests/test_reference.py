"""make eval ends by comparing its scorecard against the shipped reference, row by row."""
import json

from evaluation import reference


def _card(rows):
    return {"rows": [{"detector": "clgo", "agent": "pure-pursuit", "scenario": s, "sweep": None, "severity": None,
                      "pose": p, "mean_score": v, "departures": d, "ci95": ci} for s, p, v, d, ci in rows]}


def test_rows_agree_within_the_tolerance_and_differences_are_named(tmp_path, capsys):
    ref = tmp_path / "ref.json"
    ref.write_text(json.dumps(_card([("a", "gt", 90.0, 0, None), ("b", "gt", 80.0, 0, [70.0, 90.0]),
                                     ("c", "gt", 50.0, 1, None)])))
    run = tmp_path / "run"
    run.mkdir()
    (run / "scorecard.json").write_text(json.dumps(_card([("a", "gt", 91.5, 0, None), ("b", "gt", 72.0, 0, None),
                                                          ("c", "gt", 50.0, 0, None)])))
    assert reference.main([str(run), str(ref)]) == 1
    out = capsys.readouterr().out
    lines = {l.split()[0]: l for l in out.splitlines() if l[:2] in ("a ", "b ", "c ")}
    assert lines["a"].endswith("agrees")  # 1.5 points: within the 2-point floor
    assert lines["b"].endswith("agrees")  # 8 points: within the reference's seed interval (10)
    assert lines["c"].endswith("differs")  # the same score, but the departure is gone
    assert "2 of 3 rows agree" in out
    (run / "scorecard.json").write_text(ref.read_text())
    assert reference.main([str(run), str(ref)]) == 0
    assert reference.main([str(tmp_path / "nowhere"), str(ref)]) == 2


def test_the_shipped_references_cover_every_row_their_make_target_produces():
    """`make eval` and `make eval-hard` compare every row they write: a scenario or pose source added
    to a suite without refreshing its reference would be a row no one checks."""
    from evaluation.jobs import POSES
    from scenarios import SUITES, suite_scenarios

    for suite in ("default", "hard"):
        doc = json.loads((reference.REFERENCE_DIR / f"{suite}.json").read_text())
        rows = {(r["scenario"], r["pose"]): r for r in doc["rows"]}
        names = [s.split("/")[-1] for s in suite_scenarios(suite)]
        assert set(rows) == {(s, p) for s in names for p in POSES}, suite
        for r in rows.values():
            assert (r["detector"], r["agent"], r["n"]) == ("clgo", SUITES[suite].agent, SUITES[suite].seeds), (suite, r)
