"""Learning curve of a CLGo training run from its CSV log.

    python -m perception.clgo.plot_log runs/clgo/log.csv --out docs/clgo_learning_curve.png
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
    p.add_argument("log", type=Path)
    p.add_argument("--out", type=Path, default=Path("docs/clgo_learning_curve.png"))
    a = p.parse_args(argv)
    d = read_log(a.log)
    s = d["step"]
    fig, ax = plt.subplots(1, 3, figsize=(14, 4))
    k = 20
    smooth = lambda v: np.convolve(np.nan_to_num(v), np.ones(k) / k, mode="valid")  # noqa: E731
    ax[0].plot(s[k - 1:], smooth(d["loss"]), label="total loss (smoothed)")
    ax[0].set_yscale("log")
    ax[0].set_xlabel("step")
    ax[0].legend()
    v = ~np.isnan(d.get("val_err_phi_deg", np.full_like(s, np.nan)))
    ax[1].plot(s[v], d["val_err_phi_deg"][v], "o-", label="val pitch error [deg]")
    ax[1].plot(s[v], d["val_err_h_m"][v] * 10, "s-", label="val height error [dm]")
    ax[1].set_xlabel("step")
    ax[1].legend()
    ax[2].plot(s[v], d["val_s1_pts"][v], "o-", label="stage 1 |dX|+|dZ| [m]")
    ax[2].plot(s[v], d["val_s2_pts"][v], "s-", label="stage 2 |dX|+|dZ| [m]")
    ax[2].set_xlabel("step")
    ax[2].legend()
    fig.suptitle(f"CLGo training on the CPU ({a.log})")
    fig.tight_layout()
    a.out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(a.out, dpi=100)
    print(a.out)


if __name__ == "__main__":
    main()
