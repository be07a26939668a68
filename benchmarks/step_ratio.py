"""The closed-loop step against the detector call alone, measured round-robin in one run.

    python benchmarks/step_ratio.py [--scenario rough_road] [--repeats 3] [--steps 400]

Per repeat, one after the other (so a noisy neighbour hits both alike):

* the step: ``run_eval.py --scenarios S --pose predicted --workers 1`` with ``--max-steps 1`` and
  ``--max-steps STEPS+1``; the difference of their wall times over ``STEPS`` is one closed-loop
  step (env, detector, agent, metric, measures, bookkeeping; process start and set-up cancel);
* the detector alone: the ``clgo`` detector's ``predicted`` pipeline call (its pose estimate, then
  its lanes with that pose) on the ``STEPS`` frames the same scenario renders at seed 0, driven
  here by a ground-truth lateral controller, in this process on the same 2 threads.

Prints the medians and their ratio (the issue's target: a step costs at most 1.15 x the call).
"""
from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from backends import run_eval_timed  # noqa: E402


def frames(scenario: str, steps: int) -> list[tuple[dict, dict]]:
    """``steps`` (observation, info) pairs of the scenario at seed 0."""
    from clgo_env.env import LaneKeepingEnv, hold_lane

    env = LaneKeepingEnv(scenario)
    obs, info = env.reset(seed=0)
    out = []
    for _ in range(steps):
        out.append((obs, info))
        obs, _, term, trunc, info = env.step(hold_lane(env, info))
        if term or trunc:
            break
    return out


def detector_alone(recorded: list[tuple[dict, dict]]) -> float:
    """Seconds per frame of the clgo pipeline call (``predicted``) over the recorded frames."""
    from perception.detector import create
    from perception.pipeline import PerceptionPipeline

    pipe = PerceptionPipeline(create("clgo"), "predicted")
    pipe.reset(0)
    for obs, info in recorded[:3]:  # warm the sessions
        pipe(obs, info)
    pipe.reset(0)
    t = time.perf_counter()
    for obs, info in recorded:
        pipe(obs, info)
    return (time.perf_counter() - t) / len(recorded)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--scenario", default="rough_road")
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--steps", type=int, default=400)
    a = p.parse_args(argv)
    recorded = frames(a.scenario, a.steps)
    n = len(recorded)
    args = ["--scenarios", a.scenario, "--pose", "predicted", "--workers", "1", "--max-steps"]
    step, call = [], []
    with tempfile.TemporaryDirectory() as tmp:
        for i in range(a.repeats):
            t1, _ = run_eval_timed(args + ["1"], Path(tmp) / f"s1_{i}")
            tn, _ = run_eval_timed(args + [str(n + 1)], Path(tmp) / f"sn_{i}")
            step.append((tn - t1) / n)
            call.append(detector_alone(recorded))
    s, c = statistics.median(step), statistics.median(call)
    print(f"{a.scenario}, {n} steps, {a.repeats} round-robin repeats (medians)")
    print(f"{'closed-loop step':<24}{1000 * s:>8.1f} ms   repeats: {', '.join(f'{1000 * x:.1f}' for x in step)}")
    print(f"{'detector call alone':<24}{1000 * c:>8.1f} ms   repeats: {', '.join(f'{1000 * x:.1f}' for x in call)}")
    print(f"step / detector call: {s / c:.2f} (target <= 1.15)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
