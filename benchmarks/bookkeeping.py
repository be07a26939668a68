"""Does keeping the per-frame record on a thread beside the loop pay? An A/B in one process.

    python benchmarks/bookkeeping.py [--steps 200] [--repeats 3] [--scenario rough_road] [--pose predicted]

Drives the same CLGo episode (curve-speed, the shipped weights) alternately with the episode's
:class:`evaluation.episode._Bookkeeper` (the lane metric, the gallery and the closed-loop measures
on one thread while the next detector call and env step run) and with a stand-in that does the
same work in the loop, and prints the median milliseconds per step of each, their ratio, and the
per-step cost of the bookkeeping itself measured without a detector (oracle, 48 x 64 frames).
Both give the same episode to the bit (tests/test_closed_loop.py checks the record).
"""
from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))


class InLoop:
    """The bookkeeper's interface, each frame's work done at once in the calling thread."""

    def __init__(self, depth: int = 8):
        pass

    def submit(self, fn, *args) -> None:
        fn(*args)

    def close(self) -> None:
        pass


def timed(job, bookkeeper, image_size=None) -> float:
    from evaluation import episode

    saved = episode._Bookkeeper
    episode._Bookkeeper = bookkeeper
    try:
        t0 = time.perf_counter()
        res = episode.run_episode(job, image_size=image_size)
        return (time.perf_counter() - t0) * 1e3 / res["steps"]
    finally:
        episode._Bookkeeper = saved


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--steps", type=int, default=200)
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--scenario", default="rough_road")
    p.add_argument("--pose", default="predicted")
    a = p.parse_args(argv)
    import torch

    from evaluation import episode
    from evaluation.jobs import Job

    torch.set_num_threads(2)
    clgo = Job(a.scenario, "clgo", a.pose, 0, 0, agent="curve-speed", max_steps=a.steps)
    oracle = Job(a.scenario, "oracle", "gt", 0, 0, agent="curve-speed", max_steps=a.steps)
    timed(clgo, InLoop)  # warm up: sessions, caches
    rows = {"thread": [], "in loop": [], "oracle thread": [], "oracle in loop": []}
    for _ in range(a.repeats):  # round robin, so that the machine's drift hits both alike
        rows["thread"].append(timed(clgo, episode._Bookkeeper))
        rows["in loop"].append(timed(clgo, InLoop))
        rows["oracle thread"].append(timed(oracle, episode._Bookkeeper, (48, 64)))
        rows["oracle in loop"].append(timed(oracle, InLoop, (48, 64)))
    med = {k: statistics.median(v) for k, v in rows.items()}
    print("| loop | ms per step (median of %d) |" % a.repeats)
    print("|---|---|")
    for k, v in med.items():
        print(f"| {k} | {v:.2f} |")
    print(f"\nCLGo episode: thread / in loop = {med['thread'] / med['in loop']:.3f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
