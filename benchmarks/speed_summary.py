"""The speed targets in one table: every figure a ratio to a baseline measured in the same run.

    python benchmarks/speed_summary.py [--quick]     # about 10 minutes on 2 cores (--quick: 4)

Rows (each measured here, medians of round-robin repeats):

* env step: the env with the camera, the oracle pipeline and pure pursuit (``env_steps.py``'s
  loop) against highway-env's ``lane-keeping-v0`` with random actions; and what an RL user runs
  (96 x 128 frames, steering only, ``ground_truth=False``) against the same baseline;
* render: the full 360x480 frame (shadows, patches, vehicles, noise) against the bare road
  (``render.py``);
* CLGo: the ``clgo`` detector's call (pose + lanes of a rendered frame) with the fast runtime
  (ONNX Runtime, where installed) against the torch default (``fused-cl``), and ``fused-cl``
  against fp32, batch 1, 2 threads (``clgo_speed.py``);
* closed loop: ``run_eval.py --scenarios rough_road --pose predicted --workers 1`` (CLGo) with
  ``--max-steps 401`` and ``--max-steps 1``: the episode's rate is 400 steps over the difference
  of the two wall times, the end-to-end rate 401 steps over the first (process start included);
* start-up: ``run_eval.py --help`` in a fresh process (``startup.py`` has the rest);
* PPO: ``examples/train_ppo.py`` at 96x128 (stable-baselines3; skipped when not installed);
* workers: episodes per minute of the default suite's first scenarios (all four pose sources,
  CLGo, pure pursuit) with ``--workers 2`` against ``--workers 1``.
"""
from __future__ import annotations

import argparse
import importlib.util
import json
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

import cv2

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "benchmarks"))


def _env(repeats: int, steps: int) -> tuple[float, float, float]:
    from env_steps import clgo_loop, highway_loop, rl_loop

    ours, rl, theirs = [], [], []
    for _ in range(repeats):
        ours.append(clgo_loop(steps))
        rl.append(rl_loop(steps, ground_truth=False))
        theirs.append(highway_loop(steps))
    return statistics.median(ours), statistics.median(rl), statistics.median(theirs)


def _render(repeats: int, frames: int) -> tuple[float, float]:
    from render import measure

    from clgo_env.appearance import Appearance

    full, bare = [], []
    for _ in range(repeats):
        full.append(measure(Appearance(shadows=12, patches=8, noise_std=3.0), (360, 480), frames, True))
        bare.append(measure(Appearance(shadows=0, patches=0, noise_std=0.0), (360, 480), frames, False))
    return statistics.median(full), statistics.median(bare)


def _clgo(repeats: int, frames: int) -> dict:
    from clgo_speed import measure

    from perception.clgo.checkpoint import DEFAULT_WEIGHTS

    return {mode: f for part, mode, f in measure(str(DEFAULT_WEIGHTS), frames, repeats, 2) if part == "detector"}


def _run_eval(args: list[str], out: Path) -> tuple[float, dict]:
    from backends import run_eval_timed

    try:
        wall, doc = run_eval_timed(args, out)
    except subprocess.CalledProcessError as e:
        raise RuntimeError(f"run_eval.py {' '.join(args)} failed:\n{e.stderr[-2000:]}") from None
    return wall, json.loads(doc)


def _closed_loop(work: Path, repeats: int) -> tuple[float, float]:
    """(episode rate, end-to-end rate) [Hz] of a 401-step CLGo episode, medians over repeats."""
    args = ["--scenarios", "rough_road", "--pose", "predicted", "--workers", "1", "--max-steps"]
    short, long = [], []
    for i in range(repeats):
        short.append(_run_eval(args + ["1"], work / f"loop1_{i}")[0])
        wall, res = _run_eval(args + ["401"], work / f"loop401_{i}")
        steps = sum(e["steps"] for e in res["episodes"])
        long.append(wall)
    t1, t401 = statistics.median(short), statistics.median(long)
    return (steps - 1) / (t401 - t1), steps / t401


def _help(repeats: int) -> float:
    from startup import timed

    return statistics.median(timed([sys.executable, "run_eval.py", "--help"]) for _ in range(repeats))


def _ppo(steps: int) -> float | None:
    if importlib.util.find_spec("stable_baselines3") is None:
        return None
    r = subprocess.run([sys.executable, str(ROOT / "examples" / "train_ppo.py"), "--steps", str(steps)], cwd=ROOT,
                       capture_output=True, text=True)
    if r.returncode != 0:
        raise RuntimeError(f"train_ppo.py failed:\n{r.stderr[-2000:]}")
    return json.loads(r.stdout[r.stdout.index("{"):])["steps_per_s"]


def _workers(work: Path, scenarios: list[str]) -> tuple[float, float, int]:
    suite = ["--scenarios", *scenarios, "--pose", "gt", "fixed", "predicted", "tracked"]
    one, _ = _run_eval(suite + ["--workers", "1"], work / "w1")
    two, _ = _run_eval(suite + ["--workers", "2"], work / "w2")
    return one, two, 4 * len(scenarios)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--quick", action="store_true", help="fewer repeats and a smaller suite (a rough check)")
    a = p.parse_args(argv)
    cv2.setNumThreads(1)
    reps = 3 if a.quick else 5
    work = Path(tempfile.mkdtemp(prefix="clgo_speed_"))
    rows = []
    ours, rl, theirs = _env(reps, 200 if a.quick else 300)
    rows.append(("env step (camera + oracle + pure pursuit)", f"{ours:.0f} steps/s", "highway-env lane-keeping-v0",
                 f"{theirs:.0f} steps/s", ours / theirs, ">= 0.10"))
    rows.append(("env step, 96x128, steering, ground_truth=False", f"{rl:.0f} steps/s",
                 "highway-env lane-keeping-v0", f"{theirs:.0f} steps/s", rl / theirs, ">= 0.15"))
    full, bare = _render(reps, 100 if a.quick else 200)
    rows.append(("render, full 360x480", f"{full:.0f} fps", "bare road", f"{bare:.0f} fps", full / bare, ">= 0.8"))
    det = _clgo(reps, 15 if a.quick else 30)
    if "onnx" in det:
        rows.append(("clgo detector call, onnx runtime", f"{det['onnx']:.1f} fps", "torch fused-cl",
                     f"{det['fused-cl']:.1f} fps", det["onnx"] / det["fused-cl"], ">= 1.4 (120 fps)"))
    rows.append(("clgo detector call, torch fused-cl", f"{det['fused-cl']:.1f} fps", "torch fp32",
                 f"{det['fp32']:.1f} fps", det["fused-cl"] / det["fp32"], ">= 1.6"))
    episode_hz, e2e_hz = _closed_loop(work, 1 if a.quick else 3)
    rows.append(("closed loop, CLGo predicted, rough_road, 1 worker: episode", f"{episode_hz:.1f} Hz",
                 "the 20 Hz camera", "20 Hz", episode_hz / 20.0, ">= 3.75 (75 Hz)"))
    rows.append(("closed loop, the same, end to end (401 steps, process start included)", f"{e2e_hz:.1f} Hz",
                 "the 20 Hz camera", "20 Hz", e2e_hz / 20.0, ">= 2.75 (55 Hz)"))
    help_s = _help(reps)
    rows.append(("run_eval.py --help", f"{help_s:.2f} s", "target", "1 s", 1.0 / help_s, ">= 1.0 (< 1 s)"))
    ppo = _ppo(1024 if a.quick else 2048)
    if ppo is not None:
        rows.append(("PPO example, 96x128", f"{ppo:.1f} steps/s", "target", "60 steps/s", ppo / 60.0, ">= 1.0"))
    scen = ["flat_straight"] if a.quick else ["flat_straight", "hard_accel_brake"]
    one, two, n = _workers(work, scen)
    rows.append((f"default suite, {n} episodes: episodes/min with --workers 2", f"{60 * n / two:.1f}",
                 "--workers 1", f"{60 * n / one:.1f}", one / two, ">= 1.7"))
    print("| what | measured | baseline | baseline measured | ratio | target |\n|---|---|---|---|---|---|")
    for what, m, base, bm, ratio, target in rows:
        print(f"| {what} | {m} | {base} | {bm} | {ratio:.2f} | {target} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
