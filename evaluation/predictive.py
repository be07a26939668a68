"""Which perception measures predict the closed-loop score? Kendall's tau over result rows.

    python -m evaluation.predictive results/A results/B ... [--no-sweeps] [--drop-detector oracle-2d]
                                    [--boot 2000] [--json predictive.json]

Open-loop lane metrics are known to predict closed-loop driving poorly; this measures how well
each of ours does. A *row* is one scenario x detector x pose source x sweep point of the runs
given (its episodes' mean over seeds); a detector with other arguments (another checkpoint:
``--detector-arg weights=...``) is another detector. For each measure, Kendall's tau-b (ties counted, as
``scipy.stats.kendalltau``) between the measure and the row's composite score, signed so that
+1 means "the better the measure, the better the drive" (an error's tau is negated), with a 95 %
bootstrap interval over *scenarios* (scenarios drawn with replacement, every row of a drawn
scenario kept: rows of one scenario are not independent). The closed-loop measures are read over
the frames before each episode's first departure (what led to it; after it every measure is large
because the car is off its lane), the lane F and the pitch error over the whole episode, as the
scorecard has them. ``--no-sweeps`` leaves out sweep rows (oracle-2d's pose-noise sweeps make pose
error and score move together by construction); ``--drop-detector`` leaves out a detector's rows.
"""
from __future__ import annotations

import argparse
import json
import math

import numpy as np

from clgo_env.atomic import atomic_write_text
from perception.cli import check_output_file, input_errors, main_status

from .ab import load_episodes

def _pre(e: dict, key: str):
    """A closed-loop measure over the frames before the episode's first departure (all of its
    frames in runs recorded before that split existed)."""
    p = e.get("perception") or {}
    return (p.get("before_departure") or p).get(key)


def _bend(e: dict, key: str):
    """A closed-loop measure over the episode's bend frames (``by_class``; its frames after a
    departure included)."""
    return (((e.get("perception") or {}).get("by_class") or {}).get("bend") or {}).get(key)


def _abs(v):
    return None if v is None else abs(float(v))


#: (name, how to read it from an episode, higher is better)
MEASURES = (
    ("lane_f_score", lambda e: e.get("lane_f_score"), True),
    ("pitch_rms_error_deg", lambda e: e.get("pitch_rms_error_deg"), False),
    ("centre_err_8m", lambda e: _pre(e, "centre_err_8m"), False),
    ("centre_err_la", lambda e: _pre(e, "centre_err_la"), False),
    ("centre_jitter_8m", lambda e: _pre(e, "centre_jitter_8m"), False),
    ("centre_jump_rate", lambda e: _pre(e, "centre_jump_rate"), False),
    ("centre_jitter_smooth_8m", lambda e: _pre(e, "centre_jitter_smooth_8m"), False),
    ("bend_centre_err_8m", lambda e: _bend(e, "centre_err_8m"), False),
    ("bend_outward_la_abs", lambda e: _abs(_bend(e, "bend_outward_la")), False),
    ("ghost_rate", lambda e: _pre(e, "ghost_rate"), False),
    ("identity_flips_per_km", lambda e: _pre(e, "identity_flips_per_km"), False),
    ("missing", lambda e: _pre(e, "missing"), False),
    ("cap_error_mps", lambda e: _pre(e, "cap_error_mps"), False),
)


def rows(episodes: list[dict], no_sweeps: bool = False, drop=()) -> list[dict]:
    groups: dict[tuple, list] = {}
    for e in episodes:
        if e.get("failed") or e["detector"] in drop or (no_sweeps and e.get("sweep")):
            continue
        args = json.dumps((e.get("config") or {}).get("detector_args") or {}, sort_keys=True)
        key = (e["scenario"], e["detector"], args, e["pose"], json.dumps(e.get("sweep")), e.get("agent"))
        groups.setdefault(key, []).append(e)
    out = []
    for (sc, det, args, pose, sweep, agent), es in sorted(groups.items()):
        r = {"scenario": sc, "detector": det, "detector_args": json.loads(args), "pose": pose,
             "sweep": json.loads(sweep), "agent": agent,
             "score": float(np.mean([e["composite"] for e in es]))}
        for name, get, _ in MEASURES:
            v = [get(e) for e in es]
            v = [float(x) for x in v if x is not None and math.isfinite(float(x))]
            r[name] = float(np.mean(v)) if v else math.nan
        out.append(r)
    return out


def _tau(x: np.ndarray, y: np.ndarray) -> float:
    from scipy import stats

    ok = np.isfinite(x) & np.isfinite(y)
    if ok.sum() < 3 or np.ptp(x[ok]) == 0 or np.ptp(y[ok]) == 0:
        return math.nan
    return float(stats.kendalltau(x[ok], y[ok]).statistic)


def predictive(table: list[dict], boot: int = 2000, seed: int = 0) -> list[dict]:
    scen = sorted({r["scenario"] for r in table})
    by = {s: [i for i, r in enumerate(table) if r["scenario"] == s] for s in scen}
    y = np.array([r["score"] for r in table])
    rng = np.random.default_rng(seed)
    draws = [np.concatenate([by[s] for s in rng.choice(scen, len(scen))]) for _ in range(boot)]
    out = []
    for name, _, higher in MEASURES:
        x = np.array([r[name] for r in table]) * (1.0 if higher else -1.0)
        tau = _tau(x, y)
        bs = np.array([_tau(x[d], y[d]) for d in draws]) if math.isfinite(tau) else np.array([])
        bs = bs[np.isfinite(bs)]
        ci = [float(np.percentile(bs, 2.5)), float(np.percentile(bs, 97.5))] if len(bs) >= 100 else None
        out.append({"measure": name, "rows": int(np.isfinite(x).sum()), "tau": tau, "ci95": ci,
                    "predicts": bool(ci is not None and ci[0] > 0)})
    return out


def text(res: list[dict], n_rows: int, n_scen: int) -> str:
    lines = [f"Kendall's tau-b with the composite score ({n_rows} rows, {n_scen} scenarios; +1: the better the "
             f"measure, the better the drive; 95 % bootstrap over scenarios)",
             f"{'measure':<24}{'rows':>5}{'tau':>8}  95 % interval"]
    for r in res:
        ci = "-" if r["ci95"] is None else f"[{r['ci95'][0]:+.2f}, {r['ci95'][1]:+.2f}]"
        tau = "-" if not math.isfinite(r["tau"]) else f"{r['tau']:+.2f}"
        lines.append(f"{r['measure']:<24}{r['rows']:>5}{tau:>8}  {ci}{'  predicts' if r['predicts'] else ''}")
    return "\n".join(lines)


def main(argv=None) -> int:
    return main_status(_main, argv)


def _main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m evaluation.predictive", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("runs", nargs="+", help="run_eval.py --out directories")
    p.add_argument("--no-sweeps", action="store_true", help="leave out sweep rows")
    p.add_argument("--drop-detector", action="append", default=[], help="leave out this detector's rows")
    p.add_argument("--boot", type=int, default=2000, help="bootstrap draws (default 2000)")
    p.add_argument("--json", default=None, help="also write the results here")
    a = p.parse_args(argv)
    if a.boot < 100:
        p.error(f"--boot must be >= 100, got {a.boot}")
    with input_errors():
        check_output_file(a.json)
        eps = [e for run in a.runs for e in load_episodes(run)]
        table = rows(eps, a.no_sweeps, set(a.drop_detector))
        n_scen = len({r["scenario"] for r in table})
        if len(table) < 4 or n_scen < 2:
            raise ValueError(f"{len(table)} rows over {n_scen} scenarios: too few to rank (give more runs)")
    res = predictive(table, a.boot)
    print(text(res, len(table), n_scen))
    if a.json:
        atomic_write_text(a.json, json.dumps({"runs": a.runs, "rows": table, "measures": res}, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
