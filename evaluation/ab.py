"""A/B of two evaluation runs, paired by episode: what changed between two pipelines (two weights
files, two detector settings) on the same scenarios, pose sources and seeds.

    python -m evaluation.ab results/A results/B [--metric rms_offset_m composite] [--json ab.json]

Each run is an ``--out`` directory of ``run_eval.py`` (its ``results.json``). Episodes are paired
by scenario, pose source, agent, sweep point and seed, so that what a seed fixes (start offset,
roughness, textures, traffic) cancels; per scenario x pose source the table gives A's and B's
mean, the mean of the paired differences B - A with its Student-t 95 % interval, and ``*`` where
that interval excludes 0; a last row per pose source pools every pair. Each scenario row also has
the paired t-test's p-value and Holm's step-down correction of it over the scenarios of its pose
source (``p_holm``; ``**`` where it is below 0.05: a difference that survives testing every
scenario at once). Episodes without a partner and failed ones are counted and left out. Exit
status 2 with one line on bad input.

Two pose sources of one run (or of two):

    python -m evaluation.ab results/R results/R --pose-a predicted --pose-b tracked
"""
from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

import numpy as np

from clgo_env.atomic import atomic_write_text
from .scorecard import t_interval

#: episode figures an A/B can compare (lower is better except where marked in METRIC_HIGHER)
METRICS = ("rms_offset_m", "composite", "mean_abs_offset_m", "max_abs_offset_m", "departures",
           "lane_f_score", "pitch_rms_error_deg", "height_rms_error_m", "max_lat_jerk_mps3")
METRIC_HIGHER = {"composite", "lane_f_score"}


def load_episodes(run: str | Path) -> list[dict]:
    """A run's episodes, its failed ones (``results.json``'s ``failed`` list, each marked ``failed``) last."""
    path = Path(run) / "results.json" if Path(run).is_dir() else Path(run)
    try:
        doc = json.loads(path.read_text())
        return doc["episodes"] + doc.get("failed", [])
    except FileNotFoundError:
        raise ValueError(f"{run}: no results.json (expected a run_eval.py --out directory)") from None
    except (json.JSONDecodeError, KeyError, TypeError) as e:
        raise ValueError(f"{path}: not a run_eval.py results file ({e})") from None


def _key(e: dict, pose: str | None = None) -> tuple:
    sweep = tuple(e["sweep"]) if e.get("sweep") else ()
    return e["scenario"], pose or e["pose"], e["agent"], sweep, e["seed"]


def holm(p: list[float]) -> list[float]:
    """Holm's step-down adjusted p-values (the family-wise error rate over all of ``p``)."""
    order = np.argsort(p, kind="mergesort")
    m, out, run = len(p), [1.0] * len(p), 0.0
    for rank, i in enumerate(order):
        run = max(run, min(1.0, (m - rank) * p[i]))
        out[i] = run
    return out


def paired_p(diff: np.ndarray) -> float | None:
    """The two-sided paired t-test's p-value (None below two pairs; 1 or 0 for constant differences)."""
    from scipy import stats

    if len(diff) < 2:
        return None
    if np.ptp(diff) == 0:
        return 1.0 if diff[0] == 0 else 0.0
    return float(stats.ttest_1samp(diff, 0.0).pvalue)


def ab(a: list[dict], b: list[dict], metric: str, pose_a: str | None = None, pose_b: str | None = None) -> dict:
    """Paired rows per (scenario, pose) and pooled per pose; ``unpaired``: episodes left out.
    With ``pose_a`` and ``pose_b``, A's episodes of one pose source are paired with B's of the
    other (the rows' ``pose`` reads ``A-pose>B-pose``)."""
    if metric not in METRICS:
        raise ValueError(f"--metric {metric!r}: expected one of {', '.join(METRICS)}")
    if (pose_a is None) != (pose_b is None):
        raise ValueError("--pose-a and --pose-b go together")
    label = f"{pose_a}>{pose_b}" if pose_a else None
    ea = {_key(e, label): e for e in a if not e.get("failed") and (pose_a is None or e["pose"] == pose_a)}
    eb = {_key(e, label): e for e in b if not e.get("failed") and (pose_b is None or e["pose"] == pose_b)}
    both = sorted(set(ea) & set(eb), key=lambda k: tuple(str(x) for x in k))
    groups: dict[tuple, list] = {}
    for k in both:
        va, vb = float(ea[k][metric]), float(eb[k][metric])
        if math.isfinite(va) and math.isfinite(vb):
            groups.setdefault((k[0], k[1]), []).append((va, vb))
            groups.setdefault(("all", k[1]), []).append((va, vb))
    rows = []
    for (scenario, pose), pairs in sorted(groups.items(), key=lambda kv: (kv[0][1], kv[0][0] == "all", kv[0][0])):
        x = np.array(pairs)
        diff = x[:, 1] - x[:, 0]
        ci = t_interval(diff)
        rows.append({"scenario": scenario, "pose": pose, "n": len(pairs), "a": float(x[:, 0].mean()),
                     "b": float(x[:, 1].mean()), "diff": float(diff.mean()), "diff_ci95": ci,
                     "significant": bool(ci is not None and (ci[0] > 0 or ci[1] < 0)),
                     "p": paired_p(diff) if scenario != "all" else None, "p_holm": None, "significant_holm": False})
    for pose in {r["pose"] for r in rows}:  # Holm over the scenarios of each pose source
        fam = [r for r in rows if r["pose"] == pose and r["p"] is not None]
        for r, ph in zip(fam, holm([r["p"] for r in fam])):
            r["p_holm"], r["significant_holm"] = ph, ph < 0.05
    unpaired = len(ea) + len(eb) - 2 * len(both) + sum(bool(e.get("failed")) for e in (*a, *b))
    return {"metric": metric, "higher_is_better": metric in METRIC_HIGHER, "rows": rows, "unpaired": unpaired}


def table(res: dict, name_a: str, name_b: str) -> str:
    m = res["metric"]
    better = "higher" if res["higher_is_better"] else "lower"
    pw = max([11] + [len(r["pose"]) + 1 for r in res["rows"]])
    lines = [f"{m} ({better} is better); A = {name_a}, B = {name_b}",
             f"{'scenario':<24}{'pose':<{pw}}{'n':>3}{'A':>10}{'B':>10}{'B - A':>10}  95 % interval"
             f"{'':<10}p (Holm)"]
    for r in res["rows"]:
        ci = "" if r["diff_ci95"] is None else f"[{r['diff_ci95'][0]:+.4f}, {r['diff_ci95'][1]:+.4f}]"
        ci += " *" if r["significant"] else ""
        ph = "" if r.get("p_holm") is None else f"{r['p_holm']:.3f}{' **' if r['significant_holm'] else ''}"
        lines.append(f"{r['scenario']:<24}{r['pose']:<{pw}}{r['n']:>3}{r['a']:>10.4f}{r['b']:>10.4f}"
                     f"{r['diff']:>+10.4f}  {ci:<30}{ph}")
    if res["unpaired"]:
        lines.append(f"({res['unpaired']} episodes without a partner or failed, left out)")
    return "\n".join(lines)


def main(argv=None) -> int:
    from perception.cli import main_status

    return main_status(_main, argv)


def _main(argv=None) -> int:
    from perception.cli import check_output_file, input_errors

    p = argparse.ArgumentParser(prog="python -m evaluation.ab", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("a", help="run A: a run_eval.py --out directory")
    p.add_argument("b", help="run B")
    p.add_argument("--metric", nargs="+", default=["rms_offset_m", "composite"], help=", ".join(METRICS))
    p.add_argument("--json", default=None, help="also write the rows here")
    p.add_argument("--pose-a", default=None, help="pair A's episodes of this pose source ...")
    p.add_argument("--pose-b", default=None, help="... with B's of this one (e.g. predicted and tracked of one run)")
    args = p.parse_args(argv)
    with input_errors():
        check_output_file(args.json)
        a, b = load_episodes(args.a), load_episodes(args.b)
        results = [ab(a, b, m, args.pose_a, args.pose_b) for m in args.metric]
        if not any(r["rows"] for r in results):
            raise ValueError(f"{args.a} and {args.b} share no episode (same scenarios, pose sources, agent and seeds?)")
    print("\n\n".join(table(r, args.a, args.b) for r in results))
    if args.json:
        atomic_write_text(args.json, json.dumps({"a": args.a, "b": args.b, "metrics": results}, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
