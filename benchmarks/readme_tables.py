"""Markdown tables for the README from the results files that `make report` writes.

    python benchmarks/readme_tables.py   # reads results/bench_*.json, results/default, results/ipm_classic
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


def main() -> None:
    print("| split | pose | Height | Pitch | F-Score | AP | Precision | X near | X far | Z near | Z far |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for s in ("balanced", "rare", "visual", "hills"):
        p = R / f"bench_clgo_{s}.json"
        if p.exists():
            print("\n".join(offline(p, s)))
    for name in ("default", "ipm_classic"):
        p = R / name / "results.json"
        if p.exists():
            print(f"\n{name}:\n| scenario | pose | score | RMS offset [m] | max [m] | departures | pitch err [deg] | height err [m] | F |")
            print("|---|---|---|---|---|---|---|---|---|")
            print("\n".join(closed_loop(p)))
    p = R / "bench_ipm_classic_balanced.json"
    if p.exists():
        print("\nipm-classic offline:")
        print("\n".join(offline(p, "balanced")))


if __name__ == "__main__":
    main()
