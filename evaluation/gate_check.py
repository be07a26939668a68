"""How well ``evaluation.gate`` predicts the closed loop: its rows against paired closed-loop A/Bs.

    python -m evaluation.gate_check results/BASE GATE.json=results/CAND [GATE2.json=results/CAND2 ...] [--json out.json]

``results/BASE`` is a ``run_eval.py`` run of the gate's base weights; each ``GATE.json`` (written by
``python -m evaluation.gate CAND --json GATE.json``) is paired with a run of its candidate on the
same scenarios, pose sources and seeds (``results/CAND``). Per scenario x pose source: the gate's
difference of mean ``|error|`` and its verdict beside the closed loop's paired composite
difference (``evaluation.ab``: mean over seeds, Holm's correction over the scenarios of each pose
source). Then, over all rows: Kendall's tau (tau-b, ties counted) of the gate's difference against
the closed loop's, signed so that 1 means a larger error always came with a lower score, with a
95 % bootstrap interval over the rows; and how many of the closed loop's Holm-significant losses
the gate flagged, and how many of its flags were not losses at all (the closed loop's difference
>= 0). ``--tolerances-cm T ...`` recounts the flags as if the gate had been run with each
``--tolerance-cm`` (its rows keep the differences): where to set the gate's threshold.
"""
from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

import numpy as np


def pair_rows(base_run: str, gate_json: str, cand_run: str) -> list[dict]:
    """The gate's rows of ``gate_json`` with the closed loop's composite A/B of ``base_run`` -> ``cand_run``."""
    from .ab import ab, load_episodes

    gate = json.loads(Path(gate_json).read_text())
    a, b = load_episodes(base_run), load_episodes(cand_run)
    loop = {}
    for pose in sorted({r["pose"] for r in gate["rows"]}):
        for r in ab(a, b, "composite", pose, pose)["rows"]:
            loop[(r["scenario"], pose)] = r
    out = []
    for g in gate["rows"]:
        lr = loop.get((g["scenario"], g["pose"]))
        if lr is None:
            raise ValueError(f"{cand_run}: no paired episodes of {g['scenario']} with pose {g['pose']} "
                             f"(the gate {gate_json} has that row; run the candidate on the same scenarios and seeds)")
        out.append({"candidate": gate["candidate"], "scenario": g["scenario"], "pose": g["pose"],
                    "gate_delta_abs_m": g["delta_abs_m"], "gate_loss": g["loss"], "loop_diff": lr["diff"],
                    "loop_n": lr["n"], "loop_loss_holm": bool(lr["significant_holm"] and lr["diff"] < 0)})
    return out


def summary(rows: list[dict], boot: int = 2000, seed: int = 0, tolerance_m: float | None = None) -> dict:
    """Kendall's tau of ``-gate difference`` against the loop's difference (with a bootstrap
    interval over the rows), and the gate's hits and false alarms on the loop's losses (its flags
    as recorded, or recounted at ``tolerance_m``)."""
    from scipy import stats

    if tolerance_m is not None:
        rows = [{**r, "gate_loss": r["gate_delta_abs_m"] > tolerance_m} for r in rows]
    x = -np.array([r["gate_delta_abs_m"] for r in rows], float)
    y = np.array([r["loop_diff"] for r in rows], float)
    tau = float(stats.kendalltau(x, y).statistic) if len(rows) >= 2 else math.nan
    rng = np.random.default_rng(seed)
    taus = []
    for _ in range(boot if len(rows) >= 3 else 0):
        i = rng.integers(0, len(rows), len(rows))
        if np.ptp(x[i]) > 0 and np.ptp(y[i]) > 0:
            taus.append(stats.kendalltau(x[i], y[i]).statistic)
    ci = [float(v) for v in np.percentile(taus, [2.5, 97.5])] if taus else [math.nan, math.nan]
    losses = [r for r in rows if r["loop_loss_holm"]]
    flags = [r for r in rows if r["gate_loss"]]
    return {"rows": len(rows), "tau": tau, "tau_ci95": ci, "loop_losses": len(losses),
            "loop_losses_flagged": sum(r["gate_loss"] for r in losses), "gate_flags": len(flags),
            "gate_flags_without_loss": sum(r["loop_diff"] >= 0 for r in flags)}


def main(argv=None) -> int:
    from perception.cli import check_output_file

    p = argparse.ArgumentParser(prog="python -m evaluation.gate_check", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("base_run", help="run_eval.py --out directory of the gate's base weights")
    p.add_argument("pairs", nargs="+", metavar="GATE.json=RUN", help="a gate's JSON and its candidate's run")
    p.add_argument("--tolerances-cm", type=float, nargs="+", default=[],
                   help="also count the flags at these gate tolerances [cm]")
    p.add_argument("--json", help="write the rows and the summary here")
    a = p.parse_args(argv)
    rows = []
    try:
        check_output_file(a.json)
        for spec in a.pairs:
            gate_json, sep, run = spec.partition("=")
            if not sep or not gate_json or not run:
                raise ValueError(f"{spec!r}: expected GATE.json=RUN (a gate's --json and its candidate's run_eval.py --out)")
            rows += pair_rows(a.base_run, gate_json, run)
    except (ValueError, OSError, KeyError, json.JSONDecodeError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    print("| candidate | scenario | pose | gate: mean abs error change [cm] | gate | closed loop: composite change | "
          "loop loss (Holm) |\n|---|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {Path(r['candidate']).stem} | {r['scenario']} | {r['pose']} | {100 * r['gate_delta_abs_m']:+.2f} | "
              f"{'LOSS' if r['gate_loss'] else 'ok'} | {r['loop_diff']:+.2f} | {'yes' if r['loop_loss_holm'] else ''} |")
    s = summary(rows)
    print(f"\nKendall's tau (larger error, lower score = +1) over {s['rows']} rows: {s['tau']:+.2f} "
          f"[{s['tau_ci95'][0]:+.2f}, {s['tau_ci95'][1]:+.2f}]; the closed loop's {s['loop_losses']} Holm-significant "
          f"losses: {s['loop_losses_flagged']} flagged by the gate; its {s['gate_flags']} flags: "
          f"{s['gate_flags_without_loss']} where the closed loop did not lose at all")
    if a.tolerances_cm:
        print("\n| tolerance [cm] | loop losses flagged | gate flags | flags where the loop did not lose |\n|---|---|---|---|")
        for t in a.tolerances_cm:
            st = summary(rows, boot=0, tolerance_m=t / 100)
            print(f"| {t:g} | {st['loop_losses_flagged']} of {st['loop_losses']} | {st['gate_flags']} | {st['gate_flags_without_loss']} |")
    if a.json:
        from clgo_env.atomic import atomic_write_text

        atomic_write_text(Path(a.json), json.dumps({"rows": rows, "summary": s}, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
