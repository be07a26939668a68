"""Fingerprints of env episodes: one sha256 over every frame and every info value, per scenario.

    python benchmarks/step_hashes.py [--steps 150] [--scenarios mixed speed_bumps ...]

A speed change to the env that claims to compute the same thing is checked by running this at the
commit before it and after it (``git worktree add /tmp/before HEAD~1``; run it in both trees) and
comparing the lines. The loop drives with pure pursuit on the true lanes (so every code path of
the step runs: steering, speed profile, traffic, bumps, hills) and hashes the observation image,
the speed and the info dict (keys sorted; arrays by their bytes, floats by their repr), and,
with ``--dataset``, the dataset frames of the original splits too.
"""
from __future__ import annotations

import argparse
import hashlib

import numpy as np

DEFAULT = ["mixed", "speed_bumps", "highway_curves", "rolling_hills", "rough_road", "hard/loaded_car"]


def _update(h, value) -> None:
    if isinstance(value, np.ndarray):
        h.update(str(value.dtype).encode() + str(value.shape).encode())
        h.update(np.ascontiguousarray(value).tobytes())
    elif isinstance(value, dict):
        for k in sorted(value):
            h.update(k.encode())
            _update(h, value[k])
    elif isinstance(value, (list, tuple)):
        for v in value:
            _update(h, v)
    else:
        h.update(repr(value).encode())


def episode_hash(scenario: str, steps: int, seed: int = 0, image_size=None) -> str:
    import agents
    from clgo_env.env import LaneKeepingEnv
    from perception.detector import create
    from perception.pipeline import PerceptionPipeline

    kw = {"image_size": image_size} if image_size else {}
    env = LaneKeepingEnv(scenario, **kw)
    pipe = PerceptionPipeline(create("oracle"), "gt")
    agent = agents.create("pure-pursuit", scenario=env.scenario)
    h = hashlib.sha256()
    obs, info = env.reset(seed=seed)
    for _ in range(steps):
        _update(h, obs)
        _update(h, info)
        obs, reward, term, trunc, info = env.step(agent.act(pipe(obs, info), obs, info))
        _update(h, reward)
        if term or trunc:
            break
    _update(h, obs)
    _update(h, info)
    return h.hexdigest()[:16]


def dataset_hash(split: str, frames: int) -> str:
    from clgo_env.dataset import render_sample

    h = hashlib.sha256()
    for i in range(frames):
        f = render_sample(split, "train", 0, i)
        _update(h, f.image)
        _update(h, f.record())
    return h.hexdigest()[:16]


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--steps", type=int, default=150)
    p.add_argument("--scenarios", nargs="+", default=DEFAULT)
    p.add_argument("--dataset", type=int, default=0, help="also hash this many frames of each original split")
    a = p.parse_args(argv)
    import cv2

    cv2.setNumThreads(1)
    for sc in a.scenarios:
        print(f"{sc:<20} {a.steps} steps 360x480  {episode_hash(sc, a.steps)}")
    print(f"{'mixed':<20} {a.steps} steps 96x128   {episode_hash('mixed', a.steps, image_size=(96, 128))}")
    for split in ("balanced", "rare", "visual", "hills") if a.dataset else ():
        print(f"dataset {split:<12} {a.dataset} frames      {dataset_hash(split, a.dataset)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
