"""CLGo inference speed on the CPU: frames/s at batch 1 on 2 threads, median over repeats.

    python benchmarks/clgo_speed.py [--weights PATH] [--frames 40] [--repeats 5] [--threads 2]

Rows: stage 1 alone (pose + auxiliary lanes), stage 2 alone (IPM + top-view lanes), the full
model; each in fp32 (the baseline every ratio refers to), channels-last fp32, ``fused-cl`` (batch
norms folded into the convolutions + channels-last: the ``clgo`` detector's default, see
``CLGo.for_inference``) and bf16 autocast where the CPU supports bf16. The paper's figure is 75 FPS
on a GPU.
"""
from __future__ import annotations

import argparse
import statistics
import time

import torch

from perception.clgo.checkpoint import DEFAULT_WEIGHTS, load_model
from perception.clgo.model import CLGo


def bench(fn, frames: int) -> float:
    for _ in range(3):
        fn()
    t = time.perf_counter()
    for _ in range(frames):
        fn()
    return frames / (time.perf_counter() - t)


def _load(weights: str) -> CLGo:
    try:
        return load_model(weights)
    except (FileNotFoundError, ValueError):
        return CLGo().eval()  # speed does not depend on the weights


def measure(weights: str, frames: int, repeats: int, threads: int) -> list[tuple[str, str, float]]:
    """``(part, mode, median fps)`` for every part and mode (round-robin over the modes)."""
    torch.set_num_threads(threads)
    model = _load(weights)
    x = torch.randn(1, 3, 360, 480)
    h, phi = torch.tensor([1.6]), torch.tensor([0.05])

    def stage1(m, xx):
        return lambda: m(xx, run_stage2=False)

    def stage2(m, xx):  # the detector's path: IPM, then stage 2
        return lambda: m.stage2_from(xx, None, h, phi)

    def full(m, xx):
        return lambda: m(xx, pose=(h, phi))

    modes = [("fp32", model, x, None)]
    xcl = x.contiguous(memory_format=torch.channels_last)  # what the detector's HWC frames give
    modes.append(("channels-last", _load(weights).for_inference("channels-last"), xcl, None))
    modes.append(("fused-cl", _load(weights).for_inference("fused-cl"), xcl, None))
    if bf16_supported():
        modes.append(("bf16 autocast", model, x, torch.bfloat16))
    rows = []
    with torch.inference_mode():
        for part, maker in (("stage 1", stage1), ("stage 2", stage2), ("full", full)):
            fns = []
            for name, m, xx, dtype in modes:
                fn = maker(m, xx)
                if dtype is not None:
                    def fn(inner=fn, dtype=dtype):
                        with torch.autocast("cpu", dtype=dtype):
                            return inner()
                fns.append((name, fn))
            fps = {name: [] for name, _ in fns}
            for _ in range(repeats):  # round-robin, so that a noisy neighbour hits every mode alike
                for name, fn in fns:
                    fps[name].append(bench(fn, frames))
            rows += [(part, name, statistics.median(v)) for name, v in fps.items()]
    return rows


def bf16_supported() -> bool:
    return torch.backends.mkldnn.is_available() and getattr(torch.backends.cpu, "get_cpu_capability", lambda: "")() in (
        "AVX512", "AVX512_BF16", "AMX")


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--weights", default=str(DEFAULT_WEIGHTS))
    p.add_argument("--frames", type=int, default=40)
    p.add_argument("--repeats", type=int, default=5)
    p.add_argument("--threads", type=int, default=2)
    a = p.parse_args()
    rows = measure(a.weights, a.frames, a.repeats, a.threads)
    base = {part: f for part, name, f in rows if name == "fp32"}
    print(f"threads {a.threads}, batch 1, 360x480; cpu capability: "
          f"{getattr(torch.backends.cpu, 'get_cpu_capability', lambda: '?')()}")
    print(f"{'part':<9}{'mode':<16}{'median fps':>11}{'ms/frame':>10}{'ratio':>8}")
    for part, name, f in rows:
        print(f"{part:<9}{name:<16}{f:>11.1f}{1000 / f:>10.2f}{f / base[part]:>8.2f}")


if __name__ == "__main__":
    main()
