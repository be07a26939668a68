"""The report of a run: per scenario x pipeline rows, the table, results.json / results.csv,
scorecard.json, plots and the results page (index.html).

    python -m evaluation.report OUT     # rebuild them all from OUT/episodes, without rerunning
"""
from __future__ import annotations

import csv
import io
import json
from pathlib import Path

import numpy as np

GROUP_FIELDS = ("scenario", "sweep", "detector", "pose", "agent", "episodes")  # what a row is
#: per-episode figures a row pools: counts are summed, the rest averaged (NaN-aware)
METRIC_FIELDS = ("composite", "rms_offset_m", "max_abs_offset_m", "departures", "time_out_of_lane_s",
                 "route_completion", "pitch_rms_error_deg", "height_rms_error_m", "lane_f_score", "lane_x_error_near",
                 "lane_x_error_far", "lane_z_error_near", "lane_z_error_far", "detector_errors")
COUNT_FIELDS = ("departures", "detector_errors")
#: the closed-loop perception measures a row pools (an episode's ``perception``; docs/metric.md)
PERCEPTION_FIELDS = ("centre_err_8m", "centre_jitter_8m", "ghost_rate", "identity_flips_per_km")
SUMMARY_FIELDS = GROUP_FIELDS + METRIC_FIELDS + PERCEPTION_FIELDS
RUN_ONLY_ARGS = ("workers", "debug", "backend", "ray_address", "ray_cpus_per_task", "check_headroom")


def aggregate(results: list[dict]) -> list[dict]:
    groups: dict = {}
    for r in results:
        if r.get("failed"):
            continue
        sweep = f"{r['sweep'][0]}={r['sweep'][1]:g}" if r.get("sweep") else ""
        groups.setdefault((r["scenario"], sweep, r["detector"], r["pose"], r["agent"]), []).append(r)
    rows = []
    for (sc, sweep, det, pose, agent), rs in groups.items():
        row = {"scenario": sc, "sweep": sweep, "detector": det, "pose": pose, "agent": agent, "episodes": len(rs)}
        for k in METRIC_FIELDS:
            vals = [r[k] for r in rs]
            row[k] = float(np.sum(vals)) if k in COUNT_FIELDS else float(np.nanmean(vals))
        for k in PERCEPTION_FIELDS:
            vals = [v for v in ((r.get("perception") or {}).get(k) for r in rs) if v is not None]
            row[k] = float(np.nanmean(vals)) if vals else float("nan")
        rows.append(row)
    return rows


def table(rows: list[dict]) -> str:
    det_w = max([10] + [len(r["detector"]) for r in rows])
    cols = [("scenario", 17, "s"), ("sweep", 18, "s"), ("detector", det_w, "s"), ("pose", 10, "s"),
            ("composite", 9, ".1f"), ("rms_offset_m", 8, ".3f"), ("max_abs_offset_m", 8, ".3f"), ("departures", 5, ".0f"),
            ("pitch_rms_error_deg", 8, ".3f"), ("height_rms_error_m", 8, ".3f"), ("lane_f_score", 7, ".1f"),
            ("lane_x_error_near", 7, ".3f"), ("detector_errors", 6, ".0f")]
    heads = ["scenario", "sweep", "detector", "pose", "score", "rms[m]", "max[m]", "dep", "pitch°", "h[m]", "F", "Xnear", "err"]
    if not any(r["sweep"] for r in rows):
        cols, heads = [c for c in cols if c[0] != "sweep"], [h for h in heads if h != "sweep"]
    lines = ["".join(f"{h:>{w}} " if i > 3 else f"{h:<{w}} " for i, (h, (_, w, _)) in enumerate(zip(heads, cols)))]
    for r in rows:
        lines.append("".join((f"{r[k]:<{w}} " if f == "s" else f"{r[k]:>{w}{f}} ") for k, w, f in cols))
    return "\n".join(lines)


def write_outputs(out: Path, results: list[dict], args=None) -> list[dict]:
    from perception.io import atomic_write_text

    from .scorecard import scorecard

    rows = aggregate(results)
    card = scorecard(results)
    slim = [{k: (v if k != "gallery" else [{gk: gv for gk, gv in g.items() if gk != "jpeg_base64"} for g in v])
             for k, v in r.items() if k != "trace"} for r in results if not r.get("failed")]
    doc = {"summary": rows, "episodes": slim}
    command = None
    failed = [r for r in results if r.get("failed")]
    if failed:
        doc["failed"] = failed
    if args is not None:  # what can change a result; not how it was run (workers, backend)
        command = args if isinstance(args, dict) else {k: (str(v) if isinstance(v, Path) else v)
                                                       for k, v in vars(args).items() if k not in RUN_ONLY_ARGS}
        doc = {"command": command, **doc}
    atomic_write_text(out / "results.json", json.dumps(doc, indent=2))
    atomic_write_text(out / "scorecard.json", json.dumps(card, indent=1))
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=list(SUMMARY_FIELDS))
    w.writeheader()
    w.writerows(rows)
    atomic_write_text(out / "results.csv", buf.getvalue())
    from clgo_env.plots import plot_scenarios, plot_sweeps

    plot_scenarios(out / "plots", [r for r in results if not r.get("failed")])
    from scenarios.sweeps import UNITS

    plot_sweeps(out / "plots", card["sweeps"], UNITS)
    from .page import write_page

    write_page(out, results, card, command)
    return rows, card


def rebuild(out: Path) -> tuple[list[dict], dict]:
    """Every output of a run, again, from its ``results.json`` and the episode files it lists."""
    out = Path(out)
    path = out / "results.json"
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such file; give the --out of a finished run_eval.py run")
    try:
        doc = json.loads(path.read_text())
        keys = [e["key"] for e in doc["episodes"]]
    except (ValueError, KeyError, TypeError) as e:
        raise ValueError(f"{path}: not a results.json of run_eval.py ({e})") from None
    results = []
    for k in keys:
        ep = out / "episodes" / f"{k}.json"
        if not ep.is_file():
            raise FileNotFoundError(f"{ep}: listed in {path} but missing")
        try:
            r = json.loads(ep.read_text())
        except (OSError, UnicodeDecodeError, ValueError) as e:
            raise ValueError(f"{ep}: unreadable episode file ({type(e).__name__}: {e}); rerun the run_eval.py "
                             f"command, which sets it aside and runs the episode again") from None
        if not isinstance(r, dict) or r.get("key") != k:
            raise ValueError(f"{ep}: not the episode {k!r} that {path} lists; rerun the run_eval.py command, "
                             f"which sets it aside and runs the episode again")
        results.append(r)
    return write_outputs(out, results + doc.get("failed", []), doc.get("command"))


def main(argv=None) -> int:
    import argparse
    import sys

    p = argparse.ArgumentParser(prog="python -m evaluation.report", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("out", type=Path, help="the --out of a run_eval.py run")
    a = p.parse_args(argv)
    try:
        _, card = rebuild(a.out)
    except (FileNotFoundError, ValueError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    print(f"{a.out / 'index.html'}: {len(card['rows'])} scorecard rows")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
