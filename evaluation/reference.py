"""Does this machine reproduce the shipped results? A run's scorecard against the reference
scorecard shipped in ``evaluation/references/`` (inside the package: an installed copy has them too), row by row.

    python -m evaluation.reference results/default                      # against evaluation/references/default.json
    python -m evaluation.reference results/headroom evaluation/references/headroom.json

Bit identity holds only per CPU and library versions: ONNX Runtime's and torch's kernels differ in
the last bits between instruction sets (AVX2, AVX-512), and a closed loop amplifies a last-bit
difference into another trajectory. So rows are compared within a tolerance: the reference row's
seed-to-seed 95 % interval half-width, and at least ``MIN_TOL_POINTS`` (the spread a run on
another CPU showed on single-seed rows). Prints one line per row (agrees / differs / missing) and
a summary; exit status 0 when every row agrees, 1 otherwise, 2 on bad input.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

REFERENCE_DIR = Path(__file__).resolve().parent / "references"
MIN_TOL_POINTS = 2.0


def _key(r: dict) -> tuple:
    return (r["detector"], r["agent"], r["scenario"], r.get("sweep") or "", r.get("severity"), r["pose"])


def _load(path: Path) -> dict:
    try:
        doc = json.loads(Path(path).read_text())
        return {_key(r): r for r in doc["rows"]}
    except (OSError, ValueError, KeyError, TypeError) as e:
        raise ValueError(f"{path}: not a scorecard.json of run_eval.py ({type(e).__name__}: {e})") from None


def compare(run: dict, ref: dict) -> list[dict]:
    out = []
    for k, r in sorted(ref.items(), key=lambda kv: tuple(str(x) for x in kv[0])):
        ci = r.get("ci95")
        tol = max(MIN_TOL_POINTS, (ci[1] - ci[0]) / 2 if ci else 0.0)
        new = run.get(k)
        row = {"key": k, "reference": r["mean_score"], "tolerance": tol, "departures_ref": r["departures"]}
        if new is None:
            row.update(status="missing", run=None)
        else:
            same_dep = (new["departures"] > 0) == (r["departures"] > 0)
            ok = abs(new["mean_score"] - r["mean_score"]) <= tol and same_dep
            row.update(status="agrees" if ok else "differs", run=new["mean_score"], departures_run=new["departures"])
        out.append(row)
    return out


def table(rows: list[dict]) -> str:
    lines = [f"{'scenario':<22} {'pose':<11} {'reference':>9} {'this run':>9} {'tol':>5}  status"]
    for r in rows:
        _, _, sc, sweep, sev, pose = r["key"]
        name = sc + (f" {sweep}={sev:g}" if sweep else "")
        run = f"{r['run']:9.1f}" if r["run"] is not None else "        -"
        lines.append(f"{name[:22]:<22} {pose:<11} {r['reference']:9.1f} {run} {r['tolerance']:5.1f}  {r['status']}")
    n = len(rows)
    agree = sum(r["status"] == "agrees" for r in rows)
    lines.append(f"{agree} of {n} rows agree with the reference within their tolerance"
                 + ("" if agree == n else "; see docs/performance.md on results across CPUs"))
    return "\n".join(lines)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m evaluation.reference", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("run", type=Path, help="a run_eval.py --out directory (its scorecard.json)")
    p.add_argument("reference", type=Path, nargs="?", help="a reference scorecard (default: evaluation/references/<run's name>.json)")
    a = p.parse_args(argv)
    ref_path = a.reference or REFERENCE_DIR / f"{a.run.name}.json"
    try:
        rows = compare(_load(a.run / "scorecard.json"), _load(ref_path))
    except ValueError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    print(f"this run ({a.run}) against the reference ({ref_path}):")
    print(table(rows))
    return 0 if all(r["status"] == "agrees" for r in rows) else 1


if __name__ == "__main__":
    raise SystemExit(main())
