"""Wall time of one suite with each run_eval backend, and whether their results are identical.

    python benchmarks/backends.py                       # the default suite (make eval's): CLGo x 4 poses x 7 scenarios
    python benchmarks/backends.py --scenarios flat_straight hard_accel_brake --max-steps 200

Runs ``run_eval.py`` from scratch (a fresh ``--out``) with ``--workers 1``, ``--workers 2`` and
``--backend ray`` (or ``--backends`` in the order given), each into the same output path (moved
aside after each run, so that the recorded command is the same), and prints wall time, episodes
per minute, the speed relative to the first backend and whether ``results.json`` is
byte-identical to the first run's.
"""
from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def run_eval_timed(args: list[str], out: Path) -> tuple[float, bytes]:
    """``run_eval.py ARGS --out OUT`` from the repository root: its wall time [s] and its
    ``results.json``. Raises :class:`subprocess.CalledProcessError` (with stderr) when it fails."""
    t = time.perf_counter()
    r = subprocess.run([sys.executable, str(ROOT / "run_eval.py"), *args, "--out", str(out)], cwd=ROOT,
                       capture_output=True, text=True)
    wall = time.perf_counter() - t
    r.check_returncode()
    return wall, (out / "results.json").read_bytes()


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--scenarios", nargs="*", default=None)
    p.add_argument("--detector", default="clgo")
    p.add_argument("--pose", nargs="+", default=["gt", "fixed", "predicted", "tracked"])
    p.add_argument("--max-steps", type=int, default=0)
    p.add_argument("--backends", nargs="+", default=["workers1", "workers2", "ray"])
    p.add_argument("--keep-first", type=Path, help="copy the first backend's output directory here")
    a = p.parse_args(argv)
    base = ["--detector", a.detector, "--pose", *a.pose]
    if a.scenarios:
        base += ["--scenarios", *a.scenarios]
    if a.max_steps:
        base += ["--max-steps", str(a.max_steps)]
    flags = {"workers1": ["--workers", "1"], "workers2": ["--workers", "2"], "ray": ["--backend", "ray"]}
    work = Path(tempfile.mkdtemp(prefix="clgo_backends_"))
    out = work / "out"
    rows, reference = [], None
    for name in a.backends:
        try:
            wall, doc = run_eval_timed(base + flags[name], out)
        except subprocess.CalledProcessError as e:
            print(e.stderr[-2000:], file=sys.stderr)
            return e.returncode
        episodes = len(json.loads(doc)["episodes"])
        reference = reference or doc
        rows.append((name, wall, episodes, doc == reference))
        if a.keep_first and len(rows) == 1:
            shutil.rmtree(a.keep_first, ignore_errors=True)
            shutil.copytree(out, a.keep_first)
        shutil.move(str(out), str(work / name))
    print(f"suite: {' '.join(base)}\n")
    first = " ".join(flags[rows[0][0]])
    print(f"| backend | wall [s] | episodes/min | speed vs {first} | results.json identical to {first}'s |\n|---|---|---|---|---|")
    for name, wall, n, same in rows:
        print(f"| {' '.join(flags[name])} | {wall:.0f} | {60 * n / wall:.1f} | {rows[0][1] / wall:.2f} | {same} |")
    shutil.rmtree(work, ignore_errors=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
