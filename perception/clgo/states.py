"""The states a closed loop visits, taken from recorded episodes, for training views (DAgger for
perception: train on the offsets, headings and camera poses the car reaches under its own
perception, not only on the sampled ranges).

    python -m perception.clgo.states results/clgo_hard --out runs/states.npz

Each row is one recorded frame: ``offset_m`` from the lane centre, ``heading_rad`` off the road,
the true camera ``height_m`` and ``pitch_rad``. Frames past the lane's edge (``|offset| > 1.8 m``,
where the car has already left and the offset is measured from a lane it is not in) are left out.
The rows say where the car was, not on which road: :class:`perception.clgo.data.SceneStream`
places them on its random training roads (another split than the suites' scenarios), with a
random mirror (a bend's direction on the training road is random too).
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from clgo_env.atomic import atomic_write_bytes
from perception.cli import input_errors, main_status
from clgo_env.dataset.sampling import ViewState

FIELDS = ("offset_m", "heading_rad", "height_m", "pitch_rad")
MAX_OFFSET_M = 1.8


def collect(paths) -> np.ndarray:
    """The ``[N, 4]`` rows (:data:`FIELDS`) of every episode JSON under ``paths`` (files or result
    directories); a file without a trace with a heading is skipped."""
    rows = []
    files = []
    for p in map(Path, paths):
        files += sorted(p.glob("episodes/*.json")) if p.is_dir() else [p]
    for f in files:
        tr = json.loads(f.read_text()).get("trace") or {}
        if "heading" not in tr:
            continue
        a = np.array([tr["offset"], tr["heading"], tr["height_true"], tr["pitch_true"]], float).T
        a = a[np.isfinite(a).all(1) & (np.abs(a[:, 0]) <= MAX_OFFSET_M)]
        rows.append(a)
    if not rows:
        raise ValueError(f"no episode with a heading trace under {', '.join(map(str, paths))} "
                         "(record them with this version's run_eval.py)")
    return np.concatenate(rows).astype(np.float32)


def save(rows: np.ndarray, path: str | Path) -> None:
    import io

    buf = io.BytesIO()
    np.savez_compressed(buf, rows=rows, fields=np.array(FIELDS))
    atomic_write_bytes(Path(path), buf.getvalue())


def load(path: str | Path) -> np.ndarray:
    with np.load(path) as z:
        if tuple(z["fields"]) != FIELDS:
            raise ValueError(f"{path}: fields {tuple(z['fields'])}, expected {FIELDS}")
        rows = np.asarray(z["rows"], np.float32)
    if rows.ndim != 2 or rows.shape[1] != len(FIELDS) or not len(rows):
        raise ValueError(f"{path}: expected a non-empty [N, {len(FIELDS)}] array, got {rows.shape}")
    return rows


def draw(rows: np.ndarray, rng: np.random.Generator) -> ViewState:
    """A random recorded state, mirrored left-right with probability 1/2."""
    o, hd, h, phi = (float(v) for v in rows[int(rng.integers(len(rows)))])
    sign = 1.0 if rng.random() < 0.5 else -1.0
    return ViewState(sign * o, sign * hd, h, phi)


def main(argv=None) -> int:
    return main_status(_main, argv)


def _main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m perception.clgo.states", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("results", nargs="+", help="result directories of run_eval.py (or episode JSON files)")
    p.add_argument("--out", required=True, help="the .npz to write")
    a = p.parse_args(argv)
    with input_errors():
        rows = collect(a.results)
    save(rows, a.out)
    o, hd = np.abs(rows[:, 0]), np.degrees(np.abs(rows[:, 1]))
    print(f"{len(rows)} states -> {a.out}: |offset| p50 {np.median(o):.2f} p95 {np.percentile(o, 95):.2f} m, "
          f"|heading| p50 {np.median(hd):.2f} p95 {np.percentile(hd, 95):.2f} deg, "
          f"pitch {np.degrees(rows[:, 3].min()):.2f}..{np.degrees(rows[:, 3].max()):.2f} deg")
    return 0


if __name__ == "__main__":
    sys.exit(main())
