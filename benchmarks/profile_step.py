"""Where a closed-loop step's time goes, per step, under cProfile.

    python benchmarks/profile_step.py [--scenario rough_road] [--steps 400]     # profile a run, print the table
    python benchmarks/profile_step.py --compare before.prof after.prof         # profiles side by side

Runs ``run_eval.py --scenarios S --pose predicted --workers 1 --max-steps STEPS`` under cProfile
(``--keep F`` keeps the profile) and prints, per step [ms], the cumulative time of the loop's
parts: the whole step (``evaluation.loop.drive``), the perception pipeline's call (the detector
and its pose source), the lane metric, the env step, the agent, the closed-loop measures, the
gallery, and inside the detector the mirror merge, the lanes' sampling and their checks. The
profiler's overhead inflates Python-heavy parts more than ONNX Runtime's: compare profiles with
each other, not with wall-clock benchmarks (``benchmarks/step_ratio.py``).
"""
from __future__ import annotations

import argparse
import json
import pstats
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent

#: (file, function, label): the loop's parts, matched on the end of the file's path
PARTS = (("evaluation/loop.py", "drive", "the whole step"),
         ("perception/pipeline.py", "__call__", "perception pipeline (detector, pose source)"),
         ("perception/clgo/tta.py", "merge_mirrored", "  mirror merge"),
         ("perception/clgo/lanes.py", "lanes_from_arrays", "  lanes' sampling"),
         ("perception/detector.py", "check_lanes", "  lanes' checks"),
         ("perception/metrics.py", "add", "lane metric"),
         ("clgo_env/env.py", "step", "env step (vehicle, renderer)"),
         ("agents/base.py", "act", "agent"),
         ("evaluation/perception_measures.py", "add", "closed-loop measures"),
         ("evaluation/gallery.py", "offer", "gallery"))


def per_step_ms(path: str, steps: int) -> dict[str, float]:
    """Each part's cumulative time per step [ms] in the profile at ``path`` of ``steps`` steps."""
    stats = pstats.Stats(path).stats  # {(file, line, function): (cc, nc, tottime, cumtime, callers)}
    out = {}
    for file, fn, label in PARTS:
        t = sum(v[3] for (f, _, name), v in stats.items() if name == fn and f.replace("\\", "/").endswith(file))
        out[label] = 1000.0 * t / steps
    return out


def profile(scenario: str, steps: int, path: str) -> int:
    """Profile one episode of at most ``steps`` steps into ``path``; returns the steps it drove (an
    episode may end before the cap)."""
    with tempfile.TemporaryDirectory() as out:
        subprocess.run([sys.executable, "-m", "cProfile", "-o", path, str(ROOT / "run_eval.py"), "--scenarios", scenario,
                        "--pose", "predicted", "--workers", "1", "--max-steps", str(steps), "--out", out],
                       check=True, cwd=ROOT, stdout=subprocess.DEVNULL)
        return int(json.loads((Path(out) / "results.json").read_text())["episodes"][0]["steps"])


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--scenario", default="rough_road")
    p.add_argument("--steps", type=int, default=400, help="steps per episode (default 400)")
    p.add_argument("--keep", default=None, help="keep the profile in this file")
    p.add_argument("--compare", nargs="+", metavar="PROFILE",
                   help="print these profiles side by side (each of --steps steps: the episode's own count, which "
                        "a profile run prints)")
    a = p.parse_args(argv)
    if a.steps < 1:
        p.error("--steps must be >= 1")
    if a.compare:
        for path in a.compare:
            if not Path(path).is_file():
                p.error(f"{path}: no such profile")
        cols = [per_step_ms(path, a.steps) for path in a.compare]
        names = [Path(path).name for path in a.compare]
    else:
        with tempfile.TemporaryDirectory() as tmp:
            path = a.keep or str(Path(tmp) / "step.prof")
            steps = profile(a.scenario, a.steps, path)
            cols = [per_step_ms(path, steps)]
        names = [f"{a.scenario}, {steps} steps"]
    print(f"{'per step [ms], under cProfile':<46}" + "".join(f"{n[:22]:>24}" for n in names))
    for _, _, label in PARTS:
        print(f"{label:<46}" + "".join(f"{c[label]:>24.2f}" for c in cols))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
