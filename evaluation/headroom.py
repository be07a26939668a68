"""The headroom of the hard suite: does each scenario separate a perfect pose from a wrong one?

    python -m evaluation.headroom [--out results/headroom] [--workers 2] [--seeds 3]

Runs every scenario of ``scenarios/hard/`` with the 2D oracle (perfect image lanes, lifted with
the pose it is given: exactly as pose-sensitive as a perfect pose-dependent detector) and the
suite's curve-speed agent, under the ``gt`` and ``fixed`` pose sources, and checks, per scenario:

* with the true pose: no departure in any seed and a mean score of at least 85;
* ``fixed`` under the scenario's fault: a mean score at least 15 points lower, with the two 95 %
  intervals apart.

Prints one line per scenario, writes ``headroom.json`` into ``--out`` (beside the run's own
files; a rerun resumes) and exits with status 1 when a scenario lacks headroom.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

GT_MIN_SCORE = 85.0
MIN_GAP = 15.0


def check(card: dict) -> list[dict]:
    """Per scenario: the gt and fixed figures and whether the headroom criteria hold."""
    rows = {(r["scenario"], r["pose"]): r for r in card["rows"] if r["sweep"] is None}
    out = []
    for sc in sorted({s for s, _ in rows}):
        gt, fx = rows.get((sc, "gt")), rows.get((sc, "fixed"))
        if gt is None or fx is None:
            continue
        apart = bool(gt["ci95"] and fx["ci95"] and fx["ci95"][1] < gt["ci95"][0])
        ok = gt["departures"] == 0 and gt["mean_score"] >= GT_MIN_SCORE and \
            fx["mean_score"] <= gt["mean_score"] - MIN_GAP and apart
        out.append({"scenario": sc, "n": gt["n"], "gt_score": gt["mean_score"], "gt_ci95": gt["ci95"],
                    "gt_departures": gt["departures"], "fixed_score": fx["mean_score"], "fixed_ci95": fx["ci95"],
                    "fixed_departures": fx["departures"], "gap": gt["mean_score"] - fx["mean_score"],
                    "intervals_apart": apart, "headroom": bool(ok)})
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m evaluation.headroom", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", type=Path, default=Path("results/headroom"))
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--seeds", type=int, default=0, help="default: the hard suite's (3)")
    a = p.parse_args(argv)
    import run_eval
    from clgo_env.atomic import atomic_write_text

    argv_eval = ["--suite", "hard", "--detector", "oracle-2d", "--pose", "gt", "fixed", "--out", str(a.out),
                 "--workers", str(a.workers)] + (["--seeds", str(a.seeds)] if a.seeds else [])
    rc = run_eval.main(argv_eval)
    if rc:
        return rc
    res = check(json.loads((a.out / "scorecard.json").read_text()))
    atomic_write_text(a.out / "headroom.json", json.dumps({"criteria": {
        "gt_departures": 0, "gt_min_score": GT_MIN_SCORE, "min_gap": MIN_GAP, "intervals_apart": True},
        "scenarios": res}, indent=1))
    print(f"\n{'scenario':<22} {'n':>2} {'gt':>6} {'gt 95% CI':>14} {'dep':>4} {'fixed':>6} {'fixed 95% CI':>14} "
          f"{'gap':>6}  headroom")
    for r in res:
        ci = lambda c: f"[{c[0]:5.1f},{c[1]:5.1f}]" if c else "-"  # noqa: E731
        print(f"{r['scenario']:<22} {r['n']:>2} {r['gt_score']:6.1f} {ci(r['gt_ci95']):>14} {r['gt_departures']:>4} "
              f"{r['fixed_score']:6.1f} {ci(r['fixed_ci95']):>14} {r['gap']:6.1f}  {'yes' if r['headroom'] else 'NO'}")
    return 0 if res and all(r["headroom"] for r in res) else 1


if __name__ == "__main__":
    sys.exit(main())
