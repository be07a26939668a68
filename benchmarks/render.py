"""Renderer throughput: frames/s on one thread, median over repeats.

    python benchmarks/render.py [--frames 200] [--repeats 5]

The rows are measured round-robin, ``repeats`` times each.

Rows: the full renderer at 360x480 (shadows, patches, vehicles, noise), a bare road (no shadows,
patches, vehicles or noise; the baseline every ratio refers to), and 1080x1920 (Apollo size).
"""
from __future__ import annotations

import argparse
import statistics
import time

import cv2
import numpy as np

from clgo_env.appearance import Appearance
from clgo_env.dataset import frame_rng, sample_road
from clgo_env.render import Obstacle, RenderConfig, Renderer
from clgo_env.road import Road


def measure(app: Appearance, size, frames: int, obstacles: bool) -> float:
    rng = frame_rng("balanced", "test", 0, 0)
    road = Road(sample_road(rng, "balanced"))
    r = Renderer(road, app, RenderConfig(*size), seed=0)
    obs = [Obstacle(60.0, float(road.lane_offsets()[0])), Obstacle(90.0, float(road.lane_offsets()[-1]))] if obstacles else []
    frng = np.random.default_rng(0)
    poses = [(s, road.frame_at(s, 0.0)) for s in np.linspace(10, 80, 16)]
    t = time.perf_counter()
    for i in range(frames):
        s, f = poses[i % len(poses)]
        r.render(f, s, 1.6, 0.04 + 0.02 * np.sin(i), obs, rng=frng)
    return frames / (time.perf_counter() - t)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--frames", type=int, default=200)
    p.add_argument("--repeats", type=int, default=5)
    a = p.parse_args()
    cv2.setNumThreads(1)
    full = Appearance(shadows=12, patches=8, noise_std=3.0)
    bare = Appearance(shadows=0, patches=0, noise_std=0.0)
    rows = [("bare road 360x480 (baseline)", bare, (360, 480), False, a.frames),
            ("full 360x480", full, (360, 480), True, a.frames),
            ("full 1080x1920", full, (1080, 1920), True, max(10, a.frames // 10))]
    fps = {name: [] for name, *_ in rows}
    for _ in range(a.repeats):  # round-robin, so that a noisy neighbour hits every row alike
        for name, app, size, obs, n in rows:
            fps[name].append(measure(app, size, n, obs))
    results = [(name, statistics.median(v), min(v), max(v)) for name, v in fps.items()]
    base = results[0][1]
    print(f"{'configuration':<30}{'median fps':>12}{'min':>9}{'max':>9}{'ratio':>8}")
    for name, med, lo, hi in results:
        print(f"{name:<30}{med:>12.1f}{lo:>9.1f}{hi:>9.1f}{med / base:>8.2f}")


if __name__ == "__main__":
    main()
