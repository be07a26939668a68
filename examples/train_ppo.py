"""Train PPO (stable-baselines3) to keep the lane from small camera frames.

    pip install -e '.[rl]'
    python examples/train_ppo.py [--scenario flat_straight] [--steps 20000] [--size 96x128] [--out runs/ppo]

The env renders its camera at ``--size`` directly (the intrinsics scale with it, so the view is the
same scene at a lower resolution), with steering-only control (the env follows the scenario's speed
profile). The policy is SB3's ``MultiInputPolicy`` (a small CNN on the frame, an MLP on the speed).
Prints the training rate (env steps/s) and the mean return of the last episodes, then evaluates the
policy for one episode. Not part of the test suite (a smoke test runs it with a tiny budget).
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path


def make_env(scenario: str, size: tuple[int, int], seed: int):
    from stable_baselines3.common.monitor import Monitor

    from clgo_env.env import LaneKeepingEnv

    env = LaneKeepingEnv(scenario, control="steering", image_size=size)
    env.reset(seed=seed)
    return Monitor(env)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--scenario", default="flat_straight")
    p.add_argument("--steps", type=int, default=20000, help="training budget in env steps")
    p.add_argument("--size", default="96x128", help="camera HEIGHTxWIDTH")
    p.add_argument("--n-steps", type=int, default=512, help="PPO rollout length")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--threads", type=int, default=min(2, os.cpu_count() or 1),
                   help="torch threads for the policy's updates (default: 2, or 1 on a one-core machine)")
    p.add_argument("--out", type=Path, default=None, help="save the policy and a summary here")
    a = p.parse_args(argv)
    try:
        import torch
        from stable_baselines3 import PPO
    except ImportError:
        print("error: stable-baselines3 is not installed; pip install -e '.[rl]'", file=sys.stderr)
        return 2
    from clgo_env.dataset import parse_size

    torch.set_num_threads(a.threads)
    size = parse_size(a.size)
    env = make_env(a.scenario, size, a.seed)
    model = PPO("MultiInputPolicy", env, n_steps=min(a.n_steps, a.steps), batch_size=min(64, a.n_steps, a.steps),
                seed=a.seed, verbose=0, device="cpu")
    t0 = time.perf_counter()
    model.learn(total_timesteps=a.steps)
    elapsed = time.perf_counter() - t0
    returns = env.get_episode_rewards()
    lengths = env.get_episode_lengths()
    summary = {"scenario": a.scenario, "size": list(size), "steps": a.steps, "train_s": round(elapsed, 1),
               "steps_per_s": round(a.steps / elapsed, 1), "episodes": len(returns),
               "mean_return_last_5": float(sum(returns[-5:]) / max(1, len(returns[-5:]))) if returns else None,
               "mean_length_last_5": float(sum(lengths[-5:]) / max(1, len(lengths[-5:]))) if lengths else None}
    obs, _ = env.reset(seed=a.seed + 1)
    done, ret, n = False, 0.0, 0
    while not done:
        action, _ = model.predict(obs, deterministic=True)
        obs, r, term, trunc, _ = env.step(action)
        ret, n, done = ret + r, n + 1, term or trunc
    summary["eval_return"], summary["eval_steps"] = round(float(ret), 2), n
    print(json.dumps(summary, indent=1))
    if a.out:
        a.out.mkdir(parents=True, exist_ok=True)
        model.save(a.out / "ppo_policy")
        (a.out / "summary.json").write_text(json.dumps(summary, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
