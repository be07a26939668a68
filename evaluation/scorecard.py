"""The scorecard of a run: per detector x agent x scenario x pose source, the mean lane-keeping
score with its 95 % confidence interval over seeds, the RMS lateral offset (with its interval and
its paired difference against ``gt``), departures, lateral-acceleration exceedances,
the lane F-score, and the resilience of each pose source against the true pose, paired by seed;
per sweep family, the area under the score-vs-severity curve (normalised to ``gt``) and the
breakpoint severity. Explained in ``docs/benchmark.md``.

Intervals are Student-t intervals of the mean over the seeds (``scipy.stats.t``; a score's clipped
to the score's range, 0-100), for the paired
statistics over the per-seed differences or ratios against ``gt`` on the same seed, so that what
the seeds share (road, faults) cancels; with one seed there is no interval (``null``). A
difference against ``gt`` whose interval holds 0 is marked not significant.
"""
from __future__ import annotations

import math

import numpy as np

from clgo_env.scoring import ISO_LAT_ACCEL

BREAK_SCORE = 50.0  # a severity breaks a pipeline at the first departure or a mean score below this
REFERENCE = "gt"


def _perception_mean(eps: dict, seeds: list, key: str) -> float | None:
    """An episode's closed-loop perception measure (docs/metric.md) averaged over the seeds that have it."""
    vals = [v for v in ((eps[s].get("perception") or {}).get(key) for s in seeds) if v is not None]
    return float(np.mean(vals)) if vals else None


def t_interval(x, level: float = 0.95) -> list[float] | None:
    """The Student-t interval of the mean of ``x``, or None for fewer than two values."""
    from scipy import stats

    x = np.asarray(x, float)
    if len(x) < 2:
        return None
    m, se = float(np.mean(x)), float(np.std(x, ddof=1) / math.sqrt(len(x)))
    if se == 0:
        return [m, m]
    lo, hi = stats.t.interval(level, len(x) - 1, loc=m, scale=se)
    return [float(lo), float(hi)]


def lat_accel_exceed_s(trace: dict, dt: float) -> float:
    """Time [s] with |lateral acceleration| above ISO 11270's 3 m/s^2."""
    return float(np.sum(np.abs(np.asarray(trace["lat_accel"], float)) > ISO_LAT_ACCEL) * dt)


def _sweep_value(r: dict) -> float | None:
    return float(r["sweep"][1]) if r.get("sweep") else None


def rows(results: list[dict]) -> list[dict]:
    """One row per detector x agent x scenario x sweep point x pose source (sorted)."""
    groups: dict = {}
    for r in results:
        if r.get("failed"):
            continue
        sweep = r["sweep"][0] if r.get("sweep") else None
        key = (r["detector"], r["agent"], r["scenario"], sweep, _sweep_value(r))
        groups.setdefault(key, {}).setdefault(r["pose"], {})[r["seed"]] = r
    out = []
    for (det, agent, sc, sweep, value), by_pose in sorted(groups.items(), key=lambda kv: tuple(
            "" if v is None else v for v in kv[0])):
        ref = by_pose.get(REFERENCE, {})
        for pose in sorted(by_pose, key=lambda p: (p != REFERENCE, p)):
            eps = by_pose[pose]
            seeds = sorted(eps)
            scores = [eps[s]["composite"] for s in seeds]
            ci = t_interval(scores)
            row = {"detector": det, "agent": agent, "scenario": sc, "sweep": sweep, "severity": value, "pose": pose,
                   "n": len(seeds), "seeds": seeds, "mean_score": float(np.mean(scores)),
                   "ci95": [max(0.0, ci[0]), min(100.0, ci[1])] if ci else None,  # within the score's range
                   "departures": int(sum(eps[s]["departures"] for s in seeds)),
                   "episodes_with_departure": int(sum(eps[s]["departures"] > 0 for s in seeds)),
                   "lat_accel_exceed_s": float(np.mean([eps[s].get("lat_accel_exceed_s", math.nan) for s in seeds])),
                   "lane_f_score": float(np.nanmean([eps[s]["lane_f_score"] for s in seeds])),
                   "pitch_rms_error_deg": float(np.nanmean([eps[s]["pitch_rms_error_deg"] for s in seeds])),
                   **{k: _perception_mean(eps, seeds, k) for k in ("centre_err_8m", "ghost_rate")},
                   "rms_offset_m": float(np.mean([eps[s]["rms_offset_m"] for s in seeds])),
                   "rms_offset_ci95": t_interval([eps[s]["rms_offset_m"] for s in seeds])}
            paired = [s for s in seeds if s in ref]
            if pose == REFERENCE or not paired:
                row.update(resilience=1.0 if pose == REFERENCE else None, resilience_ci95=None,
                           diff_vs_gt=0.0 if pose == REFERENCE else None, diff_ci95=None, significant=False,
                           rms_diff_vs_gt=0.0 if pose == REFERENCE else None, rms_diff_ci95=None)
            else:
                rms_diff = [eps[s]["rms_offset_m"] - ref[s]["rms_offset_m"] for s in paired]
                row.update(rms_diff_vs_gt=float(np.mean(rms_diff)), rms_diff_ci95=t_interval(rms_diff))
                diff = [eps[s]["composite"] - ref[s]["composite"] for s in paired]
                ratio = [eps[s]["composite"] / ref[s]["composite"] if ref[s]["composite"] > 0 else math.nan
                         for s in paired]
                ratio = [x for x in ratio if math.isfinite(x)]
                ci = t_interval(diff)
                row.update(resilience=float(np.mean(ratio)) if ratio else None, resilience_ci95=t_interval(ratio),
                           diff_vs_gt=float(np.mean(diff)), diff_ci95=ci,
                           significant=bool(ci is not None and (ci[0] > 0 or ci[1] < 0)))
            out.append(row)
    return out


def sweeps(card_rows: list[dict]) -> list[dict]:
    """Per detector x agent x scenario x sweep family x pose source: the area under the mean score
    over severity (trapezoid) divided by ``gt``'s (or, without a ``gt`` row, by the curve's value
    at the mildest severity held flat), the breakpoint (the first severity with a departure or a
    mean score below 50; None: it never breaks in the range), and the error budget: the severity
    at which the score has lost 5 and 15 points (``loss5``, ``loss15``, linear between sweep
    points; None: not within the range) against ``gt`` at the same severity, or against its own
    mildest severity where ``gt`` was not run (the pose-error families: there the source at
    severity 0 is the true pose)."""
    fam: dict = {}
    for r in card_rows:
        if r["sweep"] is not None:
            fam.setdefault((r["detector"], r["agent"], r["scenario"], r["sweep"]), {}).setdefault(r["pose"], []).append(r)

    def auc(xs, ys):
        return float(np.trapezoid(ys, xs)) if len(xs) > 1 else float(ys[0])

    out = []
    for (det, agent, scenario, name), by_pose in sorted(fam.items()):
        ref = sorted(by_pose[REFERENCE], key=lambda r: r["severity"]) if REFERENCE in by_pose else None
        for pose, rs in sorted(by_pose.items(), key=lambda kv: (kv[0] != REFERENCE, kv[0])):
            rs = sorted(rs, key=lambda r: r["severity"])
            xs, ys = [r["severity"] for r in rs], [r["mean_score"] for r in rs]
            if ref is not None and [r["severity"] for r in ref] == xs:
                base = [r["mean_score"] for r in ref]
            else:
                base = [ys[0]] * len(ys)
            brk = next((r["severity"] for r in rs if r["departures"] > 0 or r["mean_score"] < BREAK_SCORE), None)
            ref_auc = auc(xs, base)
            out.append({"detector": det, "agent": agent, "scenario": scenario, "sweep": name, "pose": pose,
                        "severities": xs, "mean_scores": ys,
                        "ci95": [r["ci95"] for r in rs], "lane_f_scores": [r["lane_f_score"] for r in rs],
                        "auc_norm": auc(xs, ys) / ref_auc if ref_auc else None, "breakpoint": brk,
                        "loss5": loss_at(xs, ys, base, 5.0), "loss15": loss_at(xs, ys, base, 15.0)})
    return out


def loss_at(xs, ys, base, points: float) -> float | None:
    """The first severity (linear between sweep points) where ``ys`` falls ``points`` below
    ``base``; None when it does not within the range."""
    loss = [b - y for b, y in zip(base, ys)]
    for i, l in enumerate(loss):
        if l >= points:
            if i == 0:
                return float(xs[0])
            x0, x1, l0 = xs[i - 1], xs[i], loss[i - 1]
            return float(x0 + (x1 - x0) * (points - l0) / (l - l0))
    return None


def scorecard(results: list[dict]) -> dict:
    card = rows(results)
    return {"interval": "95 % Student-t interval of the mean over seeds (paired against gt by seed)",
            "rows": card, "sweeps": sweeps(card)}


def _ci(ci) -> str:
    return f"[{ci[0]:5.1f},{ci[1]:5.1f}]" if ci else "      -      "


def table(card: dict) -> str:
    """The scorecard as a text table (rows, then sweep summaries)."""
    sweep = any(r["sweep"] for r in card["rows"])
    head = (f"{'detector':<10} {'agent':<12} {'scenario':<20} " + (f"{'sweep':<24} " if sweep else "")
            + f"{'pose':<11} {'n':>2} {'score':>6} {'95% CI':>13} {'RMS m':>6} "
            f"{'dep':>4} {'lat>3':>6} {'F':>6} {'resil':>6} {'diff vs gt [95% CI]':>22}")
    lines = [head]
    for r in card["rows"]:
        sc = f"{r['scenario'][:20]:<20} " + (f"{(r['sweep'] or '') + ('=' + format(r['severity'], 'g') if r['sweep'] else ''):<24}" if sweep else "")
        diff = ""
        if r["pose"] != REFERENCE and r["diff_vs_gt"] is not None:
            mark = "" if r["significant"] else " n.s."
            diff = f"{r['diff_vs_gt']:+6.1f} {_ci(r['diff_ci95'])}{mark}"
        res = f"{r['resilience']:6.2f}" if r["resilience"] is not None else "     -"
        lines.append(f"{r['detector'][:10]:<10} {r['agent'][:12]:<12} {sc}{r['pose']:<11} {r['n']:>2} "
                     f"{r['mean_score']:6.1f} {_ci(r['ci95'])} {r['rms_offset_m']:6.3f} {r['departures']:>4} {r['lat_accel_exceed_s']:6.2f} "
                     f"{r['lane_f_score']:6.1f} {res} {diff:>22}")
    if card["sweeps"]:
        lines += ["", f"{'detector':<10} {'agent':<12} {'scenario':<20} {'sweep':<16} {'pose':<11} {'AUC/gt':>7} "
                      f"{'breakpoint':>10} {'-5 pts at':>9} {'-15 pts at':>10}"]
        for s in card["sweeps"]:
            auc = f"{s['auc_norm']:7.2f}" if s["auc_norm"] is not None else "      -"
            brk, l5, l15 = ("none" if v is None else f"{v:.3g}" for v in (s["breakpoint"], s["loss5"], s["loss15"]))
            lines.append(f"{s['detector'][:10]:<10} {s['agent'][:12]:<12} {s['scenario'][:20]:<20} {s['sweep']:<16} "
                         f"{s['pose']:<11} {auc} {brk:>10} {l5:>9} {l15:>10}")
    return "\n".join(lines)
