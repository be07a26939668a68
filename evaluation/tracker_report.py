"""What the pose trackers buy in one run: pitch error ratios, the chi-square check, score tests.

    python -m evaluation.tracker_report RUN [RUN ...] [--json out.json]

For each run (a ``run_eval.py --out`` directory with ``predicted`` and the tracked sources) and
each scenario: the pitch RMS error [deg] of ``predicted``, ``tracked``, ``tracked-imu`` and
``tracked-rh`` (the
seeds' mean), the trackers' ratios to ``predicted``, the share of episodes whose normalised
innovations pass the chi-square check (``tracker_nis``: the mean within its 95 % band) with the
NIS mean and lag-1 autocorrelation and the pitch innovations' own lag-1 autocorrelation
(``tracker_innovations``, ``inn``: above 0.15 the detector's error lasts longer than the filter's
noise model says), and the paired score difference of each tracker against the
source it must not fall below (``tracked`` vs ``predicted``, ``tracked-imu`` vs ``tracked``,
``tracked-rh`` vs ``tracked-imu``: each adds sensors to the one before) with
Holm's correction over the run's scenarios (``evaluation.ab``).
"""
from __future__ import annotations

import argparse
import json
import math

import numpy as np

from clgo_env.atomic import atomic_write_text
from perception.cli import check_output_file, input_errors, main_status

from .ab import ab, load_episodes

SOURCES = ("predicted", "tracked", "tracked-imu", "tracked-rh")
TESTS = (("predicted", "tracked"), ("tracked", "tracked-imu"), ("tracked-imu", "tracked-rh"))


def report(episodes: list[dict]) -> list[dict]:
    eps = [e for e in episodes if not e.get("failed") and e["pose"] in SOURCES]
    tests = {(a, b): {r["scenario"]: r for r in ab(episodes, episodes, "composite", a, b)["rows"]}
             for a, b in TESTS if {a, b} <= {e["pose"] for e in eps}}
    out = []
    for sc in sorted({e["scenario"] for e in eps}):
        row = {"scenario": sc}
        for pose in SOURCES:
            es = [e for e in eps if e["scenario"] == sc and e["pose"] == pose]
            p = [e["pitch_rms_error_deg"] for e in es if math.isfinite(e["pitch_rms_error_deg"])]
            row[pose] = float(np.mean(p)) if p else math.nan
            nis = [e["tracker_nis"] for e in es if e.get("tracker_nis")]
            if nis and pose != "predicted":
                row[f"{pose}_nis"] = {"consistent": sum(n["consistent"] for n in nis) / len(nis),
                                      "mean": float(np.mean([n["mean"] for n in nis])),
                                      "autocorr1": float(np.mean([n["autocorr1"] for n in nis]))}
            inn = [e["tracker_innovations"] for e in es if e.get("tracker_innovations")]
            if inn and pose != "predicted":  # the pitch innovations' lag-1 autocorrelation (perception.tracker.innovation_whiteness)
                row[f"{pose}_innovations"] = {"autocorr1_pitch": float(np.mean([i["autocorr1"][1] for i in inn])),
                                              "lasting": sum(i["lasting"] for i in inn) / len(inn)}
        for pose in SOURCES[1:]:
            row[f"{pose}_ratio"] = row[pose] / row["predicted"] if row["predicted"] > 0 else math.nan
        for (a, b), rows in tests.items():
            r = rows.get(sc)
            if r:
                row[f"{b}_vs_{a}"] = {"diff": r["diff"], "ci95": r["diff_ci95"], "p_holm": r["p_holm"],
                                      "significant_holm": r["significant_holm"]}
        out.append(row)
    return out


def text(name: str, rows: list[dict]) -> str:
    def f(v, spec=".3f"):
        return "-" if v is None or (isinstance(v, float) and not math.isfinite(v)) else format(v, spec)

    def test(r, key):
        t = r.get(key)
        if not t:
            return "-"
        return f"{t['diff']:+.1f}{' (Holm p ' + f(t['p_holm'], '.3f') + ')' if t['p_holm'] is not None else ''}" \
               f"{' **' if t['significant_holm'] else ''}"

    def nis(r, pose):
        n, i = r.get(f"{pose}_nis"), r.get(f"{pose}_innovations")
        return "-" if not n else (f"{n['mean']:.2f}/{n['autocorr1']:+.2f}/{100 * n['consistent']:.0f}%"
                                  + (f"/{i['autocorr1_pitch']:+.2f}" if i else ""))

    lines = [name, f"{'scenario':<20}{'pitch RMS [deg]: pred':>22}{'tracked':>9}{'imu':>8}{'rh':>8}{'ratio t':>9}"
                   f"{'ratio i':>9}{'ratio r':>9}  {'NIS t mean/ac1/ok/inn':>25}{'NIS i':>25}{'NIS r':>25}"
                   f"  {'score t-p':>22}  {'score i-t':>22}  {'score r-i':>22}"]
    for r in rows:
        lines.append(f"{r['scenario']:<20}{f(r['predicted']):>22}{f(r['tracked']):>9}{f(r['tracked-imu']):>8}"
                     f"{f(r['tracked-rh']):>8}{f(r['tracked_ratio'], '.2f'):>9}{f(r['tracked-imu_ratio'], '.2f'):>9}"
                     f"{f(r['tracked-rh_ratio'], '.2f'):>9}"
                     f"  {nis(r, 'tracked'):>25}{nis(r, 'tracked-imu'):>25}{nis(r, 'tracked-rh'):>25}"
                     f"  {test(r, 'tracked_vs_predicted'):>22}  {test(r, 'tracked-imu_vs_tracked'):>22}"
                     f"  {test(r, 'tracked-rh_vs_tracked-imu'):>22}")
    return "\n".join(lines)


def per_run(runs: list[str], compute, text_of, json_path: str | None, empty: str) -> int:
    """The body of a per-run report CLI: ``compute(run)``'s rows for each run (bad input, or no
    rows in any run (``empty``), is one line and exit 2), each run's ``text_of(run, rows)``, and
    all rows written to ``json_path`` when given (checked before any work)."""
    with input_errors():
        check_output_file(json_path)
        res = {run: compute(run) for run in runs}
        if not any(res.values()):
            raise ValueError(empty)
    print("\n\n".join(text_of(run, rows) for run, rows in res.items()))
    if json_path:
        atomic_write_text(json_path, json.dumps(res, indent=1))
    return 0


def main(argv=None) -> int:
    return main_status(_main, argv)


def _main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m evaluation.tracker_report", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("runs", nargs="+", help="run_eval.py --out directories")
    p.add_argument("--json", default=None, help="also write the rows here")
    a = p.parse_args(argv)
    return per_run(a.runs, lambda run: report(load_episodes(run)), text, a.json,
                   "no predicted, tracked, tracked-imu or tracked-rh episodes in the runs given")


if __name__ == "__main__":
    raise SystemExit(main())
