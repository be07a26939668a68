"""Start-up times, each in a fresh process (median of ``--repeats``): what a user waits for before
anything runs.

    python benchmarks/startup.py [--repeats 5]

Rows: ``run_eval.py --help``; three bad-input errors (an unknown scenario, a malformed scenario
file, a detector argument of the wrong type: the last must import the detector's class to read
its signature); an episode worker made ready (``evaluation.runner`` imported and the detector
made, as a spawned worker of ``run_eval.py --workers N`` does before its first episode) for the
oracle and for CLGo; and the imports behind them, one per process.
"""
from __future__ import annotations

import argparse
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent

WORKER = ("from evaluation.runner import _worker_init; from evaluation.detectors import make_detector; "
          "_worker_init(1); make_detector({name!r}, ())")


def timed(cmd: list[str], expect_fail: bool = False) -> float:
    t = time.perf_counter()
    r = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True)
    wall = time.perf_counter() - t
    if (r.returncode != 0) != expect_fail:
        raise RuntimeError(f"{' '.join(cmd)} exited {r.returncode}:\n{r.stderr[-1500:]}")
    return wall


def rows(repeats: int) -> list[tuple[str, float]]:
    bad = Path(tempfile.mkdtemp()) / "bad.toml"
    bad.write_text("[road]\npieces = 3\n")
    py = sys.executable
    cases = [
        ("run_eval.py --help", [py, "run_eval.py", "--help"], False),
        ("bad input: unknown scenario", [py, "run_eval.py", "--scenarios", "no_such_scenario"], True),
        ("bad input: malformed scenario file", [py, "run_eval.py", "--scenarios", str(bad)], True),
        ("bad input: --detector-arg threads=abc", [py, "run_eval.py", "--detector-arg", "threads=abc"], True),
        ("worker ready, oracle", [py, "-c", WORKER.format(name="oracle")], False),
        ("worker ready, clgo (default runtime)", [py, "-c", WORKER.format(name="clgo")], False),
    ]
    cases += [(f"import {m}", [py, "-c", f"import {m}"], False)
              for m in ("clgo_env.scenario", "clgo_env.env", "evaluation.episode", "torch", "highway_env",
                        "onnxruntime", "matplotlib.pyplot")]
    times = {name: [] for name, _, _ in cases}
    for _ in range(repeats):  # round-robin: a noisy neighbour hits every row alike
        for name, cmd, fail in cases:
            times[name].append(timed(cmd, fail))
    return [(name, statistics.median(v)) for name, v in times.items()]


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--repeats", type=int, default=5)
    a = p.parse_args(argv)
    res = rows(a.repeats)
    base = dict(res)["import torch"]
    print(f"{'what':<44}{'median s':>9}{'/ import torch':>16}")
    for name, t in res:
        print(f"{name:<44}{t:>9.2f}{t / base:>16.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
