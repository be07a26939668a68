"""Env throughput: steps/s with the camera frame rendered and the oracle pipeline, beside
highway-env's ``lane-keeping-v0`` measured in the same run (median over repeats).

    python benchmarks/env_steps.py [--steps 300] [--repeats 3]

Also prints where the time of one clgo-env step goes (physics, rendering, ground truth, perception
+ agent), from a profile of the same loop and of the 96 x 128 steering-only loop without ground truth.
"""
from __future__ import annotations

import argparse
import cProfile
import pstats
import statistics
import time

import cv2


def clgo_loop(steps: int, scenario: str = "mixed"):
    import agents
    from clgo_env.env import LaneKeepingEnv
    from perception.detector import create
    from perception.pipeline import PerceptionPipeline

    env = LaneKeepingEnv(scenario)
    pipe = PerceptionPipeline(create("oracle"), "gt")
    agent = agents.create("pure-pursuit", scenario=env.scenario)
    obs, info = env.reset(seed=0)
    t = time.perf_counter()
    for _ in range(steps):
        action = agent.act(pipe(obs, info), obs, info)
        obs, _, term, trunc, info = env.step(action)
        if term or trunc:
            obs, info = env.reset(seed=0)
    return steps / (time.perf_counter() - t)


def rl_loop(steps: int, ground_truth: bool, scenario: str = "mixed"):
    """What an RL user runs: 96 x 128 frames, steering only, a fixed action, with or without the
    ground truth of the view."""
    import numpy as np

    from clgo_env.env import LaneKeepingEnv

    env = LaneKeepingEnv(scenario, image_size=(96, 128), control="steering", ground_truth=ground_truth)
    env.reset(seed=0)
    action = np.zeros(1, np.float32)
    t = time.perf_counter()
    for _ in range(steps):
        _, _, term, trunc, _ = env.step(action)
        if term or trunc:
            env.reset(seed=0)
    return steps / (time.perf_counter() - t)


def highway_loop(steps: int):
    import gymnasium as gym
    import highway_env  # noqa: F401

    env = gym.make("lane-keeping-v0")
    env.reset(seed=0)
    t = time.perf_counter()
    for _ in range(steps):
        _, _, term, trunc, _ = env.step(env.action_space.sample())
        if term or trunc:
            env.reset(seed=0)
    return steps / (time.perf_counter() - t)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--steps", type=int, default=300)
    p.add_argument("--repeats", type=int, default=3)
    a = p.parse_args()
    cv2.setNumThreads(1)
    ours, theirs, rl_truth, rl_bare = [], [], [], []
    for _ in range(a.repeats):  # alternated, so that a noisy neighbour hits all alike
        ours.append(clgo_loop(a.steps))
        theirs.append(highway_loop(a.steps))
        rl_truth.append(rl_loop(a.steps, True))
        rl_bare.append(rl_loop(a.steps, False))
    mo, mt = statistics.median(ours), statistics.median(theirs)
    print(f"{'env':<52}{'median steps/s':>15}{'ratio':>8}")
    print(f"{'highway-env lane-keeping-v0 (baseline)':<52}{mt:>15.1f}{1.0:>8.2f}")
    print(f"{'clgo_env LaneKeeping-v0 + render + oracle + PP':<52}{mo:>15.1f}{mo / mt:>8.2f}")
    for name, xs in (("clgo_env 96x128, steering, with ground truth", rl_truth),
                     ("clgo_env 96x128, steering, ground_truth=False", rl_bare)):
        m = statistics.median(xs)
        print(f"{name:<52}{m:>15.1f}{m / mt:>8.2f}")
    for name, loop in (("clgo_env step (camera + oracle + pure pursuit)", lambda: clgo_loop(a.steps)),
                       ("clgo_env 96x128 step, steering, ground_truth=False", lambda: rl_loop(a.steps, False))):
        profile(name, loop)


def profile(name: str, loop) -> None:
    """Where one step's time goes, by cProfile of ``loop`` (cumulative times of its parts)."""
    prof = cProfile.Profile()
    prof.enable()
    loop()
    prof.disable()
    st = pstats.Stats(prof)
    buckets = {"vehicle physics (highway-env + pymunk)": (("vehicle.py", "advance"), ("vehicle.py", "state")),
               "rendering (render.py)": (("render.py", "render"),),
               "ground truth (truth.annotate)": (("truth.py", "annotate"),),
               "perception (oracle pipeline)": (("pipeline.py", "__call__"),), "agent (pure pursuit)": (("base.py", "act"),)}
    tot = next(v[3] for k, v in st.stats.items() if k[2] in ("clgo_loop", "rl_loop"))
    print(f"\nwhere the time of one {name} goes (cumulative, of the loop, under cProfile):")
    rest = 100.0
    for part, fns in buckets.items():
        cum = sum(v[3] for k, v in st.stats.items() for file, fn in fns if k[0].endswith(file) and k[2] == fn)
        rest -= 100 * cum / tot
        print(f"  {part:<42}{100 * cum / tot:>6.1f} %")
    print(f"  {'the rest (env.step bookkeeping, info, ...)':<42}{rest:>6.1f} %")


if __name__ == "__main__":
    main()
