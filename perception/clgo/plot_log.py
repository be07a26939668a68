"""Learning curve of a CLGo training run from its CSV log.

    python -m perception.clgo.plot_log runs/clgo/log.csv --out docs/clgo_learning_curve.png
    python -m perception.clgo.plot_log --chain runs/s1/log.csv runs/s1_c3/log.csv runs/s2/log.csv runs/s2_c3/log.csv
"""
from __future__ import annotations

import argparse
import csv
from pathlib import Path

import numpy as np


def read_log(path: Path) -> dict[str, np.ndarray]:
    rows: dict[int, dict] = {}
    with open(path) as fh:
        for r in csv.DictReader(fh):
            rows[int(r["step"])] = r  # a resumed run rewrites steps after its checkpoint: keep the last
    steps = sorted(rows)
    cols = {k for r in rows.values() for k in r if k not in ("phase",)}
    out = {}
    for k in cols:
        vals = []
        for s in steps:
            v = rows[s].get(k, "")
            vals.append(float(v) if v not in ("", None) else np.nan)
        out[k] = np.array(vals)
    return out


def main(argv=None) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("logs", type=Path, nargs="+", help="log.csv of one or more runs (e.g. a stage-1 and a stage-2 run)")
    p.add_argument("--out", type=Path, default=Path("docs/clgo_learning_curve.png"))
    p.add_argument("--chain", action="store_true",
                   help="each run continues the previous run of its stage (--init from it): frames seen add up")
    a = p.parse_args(argv)
    offset = {"1": 0.0, "2": 0.0}
    fig, ax = plt.subplots(1, 3, figsize=(15, 4))
    k = 20
    smooth = lambda v: np.convolve(np.nan_to_num(v), np.ones(k) / k, mode="valid")  # noqa: E731
    for path in a.logs:
        d = read_log(path)
        name = path.parent.name
        frames = d["frames"] if "frames" in d else d["step"] * 8  # the first round's logs: batch 8
        stage = "2" if np.all(np.isnan(d.get("s1_err_h_m", np.full_like(frames, np.nan)))) else "1"
        if a.chain:
            frames = frames + offset[stage]
            offset[stage] = float(frames[-1])
        if len(frames) > k:
            ax[0].plot(frames[k - 1:], smooth(d["loss"]), label=f"{name}: training loss (smoothed)")
        v = ~np.isnan(d.get("val_err_phi_deg", np.full_like(frames, np.nan)))
        if stage == "1" or "frames" not in d:
            ax[1].plot(frames[v], d["val_err_phi_deg"][v], "o-", label=f"{name}: pitch error [deg]")
            ax[1].plot(frames[v], d["val_err_h_m"][v] * 10, "s-", label=f"{name}: height error [dm]")
        if stage == "2" or "frames" not in d:
            ax[2].plot(frames[v], d["val_s2_pts"][v], "o-", label=f"{name}: stage 2 |dX|+|dZ| [m], true pose")
            if "val_s2_precision" in d:
                ax[2].plot(frames[v], d["val_s2_precision"][v], "^--", label=f"{name}: stage 2 precision (p >= 0.5)")
    for x, title in zip(ax, ("loss", "pose (validation)", "lanes (validation)")):
        x.set_xlabel("frames seen")
        x.set_title(title)
        x.legend(fontsize=7)
    ax[0].set_yscale("log")
    fig.suptitle("CLGo training on the CPU: 48 balanced test frames (seed 0) as the fixed validation set")
    fig.tight_layout()
    a.out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(a.out, dpi=100)
    print(a.out)


if __name__ == "__main__":
    main()
