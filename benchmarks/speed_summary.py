"""The speed targets in one table: every figure a ratio to a baseline measured in the same run.

    python benchmarks/speed_summary.py [--quick]     # about 6 minutes on 2 cores (--quick: 2)

Rows (each measured here, medians of round-robin repeats):

* env step: the env with the camera, the oracle pipeline and pure pursuit (``env_steps.py``'s
  loop) against highway-env's ``lane-keeping-v0`` with random actions;
* render: the full 360x480 frame (shadows, patches, vehicles, noise) against the bare road
  (``render.py``);
* CLGo: the ``clgo`` detector's default layout (``fused-cl``) against fp32, full model, batch 1,
  2 threads (``clgo_speed.py``);
* closed loop: ``run_eval.py --scenarios rough_road --pose predicted --workers 1`` (CLGo), steps
  per second of wall time, process start included, against the 20 Hz camera;
* PPO: ``examples/train_ppo.py`` at 96x128 (stable-baselines3; skipped when not installed);
* workers: ``run_eval.py --workers 2`` against ``--workers 1`` on a 6-episode suite.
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


def _env(repeats: int, steps: int) -> tuple[float, float]:
    from env_steps import clgo_loop, highway_loop

    ours, theirs = [], []
    for _ in range(repeats):
        ours.append(clgo_loop(steps))
        theirs.append(highway_loop(steps))
    return statistics.median(ours), statistics.median(theirs)


def _render(repeats: int, frames: int) -> tuple[float, float]:
    from render import measure

    from clgo_env.appearance import Appearance

    full, bare = [], []
    for _ in range(repeats):
        full.append(measure(Appearance(shadows=12, patches=8, noise_std=3.0), (360, 480), frames, True))
        bare.append(measure(Appearance(shadows=0, patches=0, noise_std=0.0), (360, 480), frames, False))
    return statistics.median(full), statistics.median(bare)


def _clgo(repeats: int, frames: int) -> tuple[float, float]:
    from clgo_speed import measure

    from perception.clgo.checkpoint import DEFAULT_WEIGHTS

    fps = {mode: f for part, mode, f in measure(str(DEFAULT_WEIGHTS), frames, repeats, 2) if part == "full"}
    return fps["fused-cl"], fps["fp32"]


def _run_eval(args: list[str], out: Path) -> tuple[float, dict]:
    from backends import run_eval_timed

    try:
        wall, doc = run_eval_timed(args, out)
    except subprocess.CalledProcessError as e:
        raise RuntimeError(f"run_eval.py {' '.join(args)} failed:\n{e.stderr[-2000:]}") from None
    return wall, json.loads(doc)


def _closed_loop(work: Path) -> float:
    wall, res = _run_eval(["--scenarios", "rough_road", "--pose", "predicted", "--workers", "1"], work / "loop")
    return sum(e["steps"] for e in res["episodes"]) / wall


def _ppo(steps: int) -> float | None:
    if importlib.util.find_spec("stable_baselines3") is None:
        return None
    r = subprocess.run([sys.executable, str(ROOT / "examples" / "train_ppo.py"), "--steps", str(steps)], cwd=ROOT,
                       capture_output=True, text=True)
    if r.returncode != 0:
        raise RuntimeError(f"train_ppo.py failed:\n{r.stderr[-2000:]}")
    return json.loads(r.stdout[r.stdout.index("{"):])["steps_per_s"]


def _workers(work: Path, scenarios: list[str]) -> tuple[float, float]:
    suite = ["--scenarios", *scenarios, "--pose", "gt", "predicted"]
    one, _ = _run_eval(suite + ["--workers", "1"], work / "w1")
    two, _ = _run_eval(suite + ["--workers", "2"], work / "w2")
    return one, two


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--quick", action="store_true", help="fewer repeats and a smaller suite (a rough check)")
    a = p.parse_args(argv)
    cv2.setNumThreads(1)
    reps = 3 if a.quick else 5
    work = Path(tempfile.mkdtemp(prefix="clgo_speed_"))
    rows = []
    ours, theirs = _env(reps, 200 if a.quick else 300)
    rows.append(("env step (camera + oracle + pure pursuit)", f"{ours:.0f} steps/s", "highway-env lane-keeping-v0",
                 f"{theirs:.0f} steps/s", ours / theirs, ">= 0.12"))
    full, bare = _render(reps, 100 if a.quick else 200)
    rows.append(("render, full 360x480", f"{full:.0f} fps", "bare road", f"{bare:.0f} fps", full / bare, ">= 0.8"))
    fused, fp32 = _clgo(reps, 15 if a.quick else 30)
    rows.append(("clgo detector default (fused-cl)", f"{fused:.1f} fps", "fp32", f"{fp32:.1f} fps", fused / fp32,
                 ">= 1.6"))
    hz = _closed_loop(work)
    rows.append(("closed loop, CLGo predicted, 1 worker", f"{hz:.1f} Hz", "the 20 Hz camera", "20 Hz", hz / 20.0,
                 ">= 2.5 (50 Hz)"))
    ppo = _ppo(1024 if a.quick else 2048)
    if ppo is not None:
        rows.append(("PPO example, 96x128", f"{ppo:.1f} steps/s", "target", "60 steps/s", ppo / 60.0, ">= 1.0"))
    scen = ["flat_straight", "rough_road"] if a.quick else ["flat_straight", "hard_accel_brake", "rough_road"]
    one, two = _workers(work, scen)
    rows.append((f"run_eval --workers 2 ({2 * len(scen)} episodes)", f"{two:.0f} s", "--workers 1", f"{one:.0f} s",
                 one / two, ">= 1.7"))
    print("| what | measured | baseline | baseline measured | ratio | target |\n|---|---|---|---|---|---|")
    for what, m, base, bm, ratio, target in rows:
        print(f"| {what} | {m} | {base} | {bm} | {ratio:.2f} | {target} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
