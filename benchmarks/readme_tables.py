"""Markdown tables for the README from the results files that `make report` writes.

    python benchmarks/readme_tables.py   # reads results/bench_*.json, results/default, results/ipm_classic,
                                         # results/hard, results/headroom (scorecards)
"""
from __future__ import annotations

import json
from pathlib import Path

R = Path("results")


def offline(path: Path, split: str) -> list[str]:
    d = json.loads(path.read_text())["results"]
    rows = []
    for pose in ("gt", "fixed", "predicted"):
        f = d[pose]
        rows.append(f"| {split} | {pose} | {f['height_cm']:.1f} | {f['pitch_deg']:.2f} | {f['f_score']:.1f} | {f['ap']:.1f} | "
                    f"{f['precision']:.1f} | "
                    f"{f['x_error_near']:.3f} | {f['x_error_far']:.3f} | {f['z_error_near']:.3f} | {f['z_error_far']:.3f} |")
    return rows


def closed_loop(path: Path) -> list[str]:
    rows = []
    for r in json.loads(path.read_text())["summary"]:
        rows.append(f"| {r['scenario']} | {r['pose']} | {r['composite']:.1f} | {r['rms_offset_m']:.3f} | "
                    f"{r['max_abs_offset_m']:.3f} | {r['departures']:.0f} | {r['pitch_rms_error_deg']:.3f} | "
                    f"{r['height_rms_error_m']:.3f} | {r['lane_f_score']:.1f} |")
    return rows


def scorecard(path: Path) -> list[str]:
    """A run's scorecard: score with its 95 % interval, departures, F, and the paired difference
    against gt (n.s. where its interval holds 0)."""
    def ci(c, spec=".1f"):
        return f"[{format(c[0], spec)}, {format(c[1], spec)}]" if c else "-"

    rows = ["| scenario | pose | score [95 % CI] | departures | lat. accel > 3 m/s^2 [s] | lane F | diff vs gt [95 % CI] |",
            "|---|---|---|---|---|---|---|"]
    for r in json.loads(path.read_text())["rows"]:
        sc = r["scenario"] + (f" {r['sweep']}={r['severity']:g}" if r["sweep"] else "")
        diff = "" if r["pose"] == "gt" or r["diff_vs_gt"] is None else (
            f"{r['diff_vs_gt']:+.1f} {ci(r['diff_ci95'], '+.1f')}" + ("" if r["significant"] else " n.s."))
        rows.append(f"| {sc} | {r['pose']} | {r['mean_score']:.1f} {ci(r['ci95'])} | {r['departures']} | "
                    f"{r['lat_accel_exceed_s']:.2f} | {r['lane_f_score']:.1f} | {diff} |")
    return rows


def main() -> None:
    print("| split | pose | Height | Pitch | F-Score | AP | Precision | X near | X far | Z near | Z far |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for s in ("balanced", "rare", "visual", "hills", "curves"):
        p = R / f"bench_clgo_{s}.json"
        if p.exists():
            print("\n".join(offline(p, s)))
    for name in ("default", "ipm_classic"):
        p = R / name / "results.json"
        if p.exists():
            print(f"\n{name}:\n| scenario | pose | score | RMS offset [m] | max [m] | departures | pitch err [deg] | height err [m] | F |")
            print("|---|---|---|---|---|---|---|---|---|")
            print("\n".join(closed_loop(p)))
    for name in ("hard", "headroom", "sweep_calibration_pitch"):
        p = R / name / "scorecard.json"
        if p.exists():
            print(f"\n{name} (scorecard):")
            print("\n".join(scorecard(p)))
    p = R / "bench_ipm_classic_balanced.json"
    if p.exists():
        print("\nipm-classic offline:")
        print("\n".join(offline(p, "balanced")))


if __name__ == "__main__":
    main()
