"""Candidate weights against the shipped ones along the oracle's path: a closed-loop gate in minutes.

    python -m evaluation.gate CANDIDATE [--base perception/clgo/weights/clgo.pt] [--detector clgo]
                              [--scenarios NAME ...] [--pose gt predicted] [--every 2] [--y lookahead]
                              [--tolerance-cm 0.1] [--json gate.json]

Each scenario (the default suite by default) is driven once by its oracle (ground truth steering:
:func:`evaluation.centre_error.oracle_for`), and on every ``--every``-th frame both weights files
see the same frame with each pose source: the ego-lane centre they give (what the agents steer by)
is compared with the true one at pure pursuit's lookahead (``--y``; or a fixed distance). The rows
pair the two weights frame by frame: the mean ``|error|`` of each, their difference (candidate minus
base) with a 95 % moving-block bootstrap interval over the frames (blocks of 2 s, the errors are
correlated over about that), the signed means, and each one's jitter (the standard deviation of the
error's change between compared frames; shown, not part of the verdict). A row whose difference exceeds
``--tolerance-cm`` (0.1 cm: at it the gate flagged 9 of the 11 Holm-significant losses of five
closed-loop A/Bs, docs/training.md round 26) is a predicted loss in the closed loop; the exit
status is 1 if any row is one, 0 otherwise (2 on bad input). A screen, not a verdict: it ranks a
candidate's rows well, but a candidate can lose a few tenths everywhere in the loop without its
centre moving (round 26's f3).

Why this predicts the loop: the default suite's score falls with the closed loop's RMS offset from
the lane centre, and with pure pursuit the car settles where the detected centre at the lookahead
says the centre is, so a weights file that moves that centre by a centimetre moves the car by about
as much. Checked against five paired closed-loop A/Bs of the default suite with
``evaluation.gate_check`` (docs/training.md, rounds 25 and 26). It sees only the lane centre: a candidate must still pass the
fixed validation set and the closed loop before it ships.
"""
from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

import numpy as np

from .centre_error import parse_y
from .perception_measures import jitter_split

BLOCK_S = 2.0  # [s] moving-block length of the bootstrap
N_BOOT = 2000


def block_bootstrap(d: np.ndarray, block: int, seed: int = 0, n: int = N_BOOT) -> tuple[float, float]:
    """95 % interval of the mean of the series ``d`` by a moving-block bootstrap (blocks of ``block`` samples)."""
    d = np.asarray(d, float)
    if d.size < 2:
        return (math.nan, math.nan)
    block = max(1, min(block, d.size))
    starts = np.arange(d.size - block + 1)
    k = math.ceil(d.size / block)
    rng = np.random.default_rng(seed)
    idx = (rng.choice(starts, size=(n, k))[:, :, None] + np.arange(block)[None, None, :]).reshape(n, -1)[:, :d.size]
    means = d[idx].mean(axis=1)
    lo, hi = np.percentile(means, [2.5, 97.5])
    return float(lo), float(hi)


def paired_row(name: str, pose: str, base: dict, cand: dict, hz: float, every: int, tol_m: float) -> dict:
    """One scenario x pose row from the two runs' per-frame signed errors (NaN where a run had no centre)."""
    eb, ec = np.asarray(base["signed_errors"], float), np.asarray(cand["signed_errors"], float)
    if eb.shape != ec.shape:
        raise RuntimeError(f"{name}: the two drives saw {eb.size} and {ec.size} frames (the oracle's drive must be the same)")
    both = np.isfinite(eb) & np.isfinite(ec)
    d = np.abs(ec[both]) - np.abs(eb[both])
    lo, hi = block_bootstrap(d, int(round(BLOCK_S * hz / every)))
    delta = float(d.mean()) if d.size else math.nan
    jb, jc = jitter_split(eb)["jitter"], jitter_split(ec)["jitter"]
    return {"scenario": name, "pose": pose, "frames": int(eb.size), "paired": int(both.sum()),
            "missing_base": int((~np.isfinite(eb)).sum()), "missing_candidate": int((~np.isfinite(ec)).sum()),
            "base_abs_m": float(np.abs(eb[both]).mean()) if both.any() else math.nan,
            "candidate_abs_m": float(np.abs(ec[both]).mean()) if both.any() else math.nan,
            "delta_abs_m": delta, "interval_m": [lo, hi],
            "base_signed_m": float(eb[both].mean()) if both.any() else math.nan,
            "candidate_signed_m": float(ec[both].mean()) if both.any() else math.nan,
            "base_jitter_m": math.nan if jb is None else jb, "candidate_jitter_m": math.nan if jc is None else jc,
            "loss": bool(delta > tol_m) or int((~np.isfinite(ec)).sum()) > int((~np.isfinite(eb)).sum())}


def main(argv=None) -> int:
    from tqdm import tqdm

    from perception.cli import check_output_file
    from perception.detector import create
    from perception.plugins import parse_kwargs
    from scenarios import load, suite_scenarios

    from .centre_error import scenario_errors

    p = argparse.ArgumentParser(prog="python -m evaluation.gate", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("candidate", help="the candidate weights file")
    p.add_argument("--base", default="perception/clgo/weights/clgo.pt", help="the weights to beat (the shipped ones)")
    p.add_argument("--detector", default="clgo", help="the detector both weights files are loaded into")
    p.add_argument("--detector-arg", action="append", default=[], metavar="KEY=VALUE",
                   help="further arguments of the detector, for both (not weights)")
    p.add_argument("--scenarios", nargs="+", default=None, help="default: the default suite")
    p.add_argument("--pose", nargs="+", default=["gt", "predicted"], choices=("gt", "fixed", "predicted"))
    p.add_argument("--every", type=int, default=2, help="compare every N-th camera frame")
    p.add_argument("--y", type=parse_y, default=None,
                   help="where the centres are compared: 'lookahead' (default) or a distance [m]")
    p.add_argument("--tolerance-cm", type=float, default=0.1,
                   help="a row whose mean |error| grows by more than this is a predicted loss (default 0.1 cm)")
    p.add_argument("--json", help="write the rows here")
    a = p.parse_args(argv)
    if a.every < 1:
        p.error(f"--every must be >= 1, got {a.every}")
    if not (math.isfinite(a.tolerance_cm) and a.tolerance_cm >= 0):
        p.error(f"--tolerance-cm must be a non-negative number, got {a.tolerance_cm}")
    kw = parse_kwargs(a.detector_arg)
    if "weights" in kw:
        p.error("give the weights as CANDIDATE and --base, not as --detector-arg weights=...")
    try:
        check_output_file(a.json)
        scenarios = a.scenarios or suite_scenarios("default")
        dets = {w: create(a.detector, weights=w, **kw) for w in (a.base, a.candidate)}
        hz = {s: load(s).policy_hz for s in scenarios}
    except (ValueError, KeyError, TypeError, FileNotFoundError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    rows = []
    for s in tqdm(scenarios, desc="scenarios"):
        for pose in a.pose:
            runs = {w: scenario_errors(s, d, a.every, 0, a.y, pose) for w, d in dets.items()}
            rows.append(paired_row(s, pose, runs[a.base], runs[a.candidate], hz[s], a.every, a.tolerance_cm / 100))
    where = "pure pursuit's lookahead" if a.y is None else f"Y = {a.y:g} m"
    print(f"ego-lane centre error at {where} along the oracle's path: {a.candidate} against {a.base}\n")
    print("| scenario | pose | frames | base mean abs [cm] | candidate [cm] | difference [cm] | 95 % interval | "
          "base signed [cm] | candidate signed [cm] | jitter base / candidate [cm] | verdict |\n"
          "|---|---|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        lo, hi = r["interval_m"]
        print(f"| {r['scenario']} | {r['pose']} | {r['paired']} | {100 * r['base_abs_m']:.2f} | {100 * r['candidate_abs_m']:.2f} | "
              f"{100 * r['delta_abs_m']:+.2f} | [{100 * lo:+.2f}, {100 * hi:+.2f}] | {100 * r['base_signed_m']:+.2f} | "
              f"{100 * r['candidate_signed_m']:+.2f} | {100 * r['base_jitter_m']:.2f} / {100 * r['candidate_jitter_m']:.2f} | "
              f"{'LOSS' if r['loss'] else 'ok'} |")
    losses = [f"{r['scenario']} ({r['pose']})" for r in rows if r["loss"]]
    print(f"\n{len(losses)} of {len(rows)} rows predict a loss of more than {a.tolerance_cm:g} cm"
          + (f": {', '.join(losses)}" if losses else ""))
    if a.json:
        from clgo_env.atomic import atomic_write_text

        atomic_write_text(Path(a.json), json.dumps({"base": a.base, "candidate": a.candidate, "rows": rows}, indent=1))
    return 1 if losses else 0


if __name__ == "__main__":
    raise SystemExit(main())
