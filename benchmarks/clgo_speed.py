"""CLGo inference speed on the CPU: frames/s at batch 1 on 2 threads, median over repeats.

    python benchmarks/clgo_speed.py [--weights PATH] [--frames 40] [--repeats 5] [--threads 2]

Parts: stage 1 alone (pose + auxiliary lanes), stage 2 alone (IPM + top-view lanes), the full
model, and the ``clgo`` detector's call (pose estimate + lanes of a new rendered frame, with the
post-processing into metric lanes: what the closed loop pays per step). Modes: fp32 (the baseline
every ratio refers to), channels-last fp32, ``fused-cl`` (batch norms folded into the convolutions
+ channels-last: the torch runtime's default, see ``CLGo.for_inference``), ``onnx`` (ONNX Runtime,
each stage one graph from the uint8 frame, IPM included: ``perception/clgo/runtime.py``; where it
is installed) and bf16 autocast where the CPU supports bf16. The onnx stage-2 row also normalises
the frame, which the torch rows of stage 2 take ready from stage 1. The paper's figure is 75 FPS
on a GPU.
"""
from __future__ import annotations

import argparse
import statistics
import time

import numpy as np
import torch

from perception.clgo.checkpoint import DEFAULT_WEIGHTS, load_model
from perception.clgo.model import CLGo
from perception.clgo.runtime import onnx_available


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


def _round_robin(fns: list, frames: int, repeats: int) -> dict:
    fps = {name: [] for name, _ in fns}
    for _ in range(repeats):  # round-robin, so that a noisy neighbour hits every mode alike
        for name, fn in fns:
            fps[name].append(bench(fn, frames))
    return {name: statistics.median(v) for name, v in fps.items()}


def _detector_calls(weights: str, threads: int) -> list:
    """``(mode, fn)``: one detector call per ``fn()`` on a new frame object (the stage-1 cache
    keys on the image object), cycling through rendered balanced frames."""
    from perception.benchmark import load_frames
    from perception.clgo.detector import CLGoDetector
    from perception.types import FrameInput

    images = [f.image for f in load_frames("balanced", 8, 0)]
    modes = [("fp32", dict(runtime="torch", layout="fp32")), ("fused-cl", dict(runtime="torch"))]
    if onnx_available():
        modes.append(("onnx", dict(runtime="onnx")))
    out = []
    for name, kw in modes:
        det = CLGoDetector(weights=weights, threads=threads, **kw)

        def call(det=det, k=[0]):
            k[0] += 1
            frame = FrameInput(images[k[0] % len(images)])
            det.detect(frame, det.estimate_pose(frame))
        out.append((name, call))
    return out


def measure(weights: str, frames: int, repeats: int, threads: int) -> list[tuple[str, str, float]]:
    """``(part, mode, median fps)`` for every part and mode (round-robin over the modes)."""
    torch.set_num_threads(threads)
    model = _load(weights)
    x = torch.randn(1, 3, 360, 480)
    image = np.random.default_rng(0).integers(0, 256, (1, 360, 480, 3), dtype=np.uint8)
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
    fast = None
    if onnx_available():
        from perception.clgo.runtime import OnnxCLGo, prepare

        prepared = prepare(weights if _weights_exist(weights) else DEFAULT_WEIGHTS)
        fast = OnnxCLGo(prepared[0], threads) if prepared else None
    onnx_parts = {"stage 1": lambda: fast.stage1(image), "stage 2": lambda: fast.stage2(image, h.numpy(), phi.numpy()),
                  "full": lambda: (fast.stage1(image), fast.stage2(image, h.numpy(), phi.numpy()))}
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
            if fast is not None:
                fns.append(("onnx", onnx_parts[part]))
            rows += [(part, name, f) for name, f in _round_robin(fns, frames, repeats).items()]
        rows += [("detector", name, f) for name, f in _round_robin(_detector_calls(weights, threads), frames,
                                                                     repeats).items()]
    return rows


MATMUL_N = 1024


def matmul_gflops(threads: int, repeats: int, n: int = MATMUL_N) -> float:
    """What this machine's float32 matmul reaches on ``threads`` threads [GFLOP/s], median over
    repeats: the ceiling a convolutional net's FLOP rate is read against."""
    torch.set_num_threads(threads)
    a, b = torch.randn(n, n), torch.randn(n, n)
    for _ in range(3):
        a @ b
    rates = []
    for _ in range(repeats):
        k, t0 = 0, time.perf_counter()
        while time.perf_counter() - t0 < 0.5:
            a @ b
            k += 1
        rates.append(2 * n ** 3 * k / (time.perf_counter() - t0) / 1e9)
    return statistics.median(rates)


def _weights_exist(weights: str) -> bool:
    try:
        load_model(weights)
        return True
    except (FileNotFoundError, ValueError):
        return False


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
    before = matmul_gflops(a.threads, a.repeats)
    rows = measure(a.weights, a.frames, a.repeats, a.threads)
    gemm = statistics.median([before, matmul_gflops(a.threads, a.repeats)])  # around the rows: the same run
    base = {part: f for part, name, f in rows if name == "fp32"}
    print(f"threads {a.threads}, batch 1, 360x480; cpu capability: "
          f"{getattr(torch.backends.cpu, 'get_cpu_capability', lambda: '?')()}")
    print(f"{'part':<9}{'mode':<16}{'median fps':>11}{'ms/frame':>10}{'ratio':>8}")
    for part, name, f in rows:
        print(f"{part:<9}{name:<16}{f:>11.1f}{1000 / f:>10.2f}{f / base[part]:>8.2f}")
    fps = {(part, name): f for part, name, f in rows}
    if ("detector", "onnx") in fps:
        print(f"detector call, onnx / fused-cl: {fps['detector', 'onnx'] / fps['detector', 'fused-cl']:.2f}")
    from perception.clgo.complexity import complexity

    from perception.clgo.detector import CLGoDetector

    c = complexity(_load(a.weights).cfg)
    mirror = CLGoDetector(weights=a.weights, runtime="torch").mirror_tta  # the detector rows' own setting
    # per frame: both stages and the IPM, and stage 2 (with its IPM) once more on the mirrored frame
    gflop = 2 * (c["macs_G"] + (c["stage2_macs_G"] if mirror else 0.0))
    print(f"FLOP rate against a {MATMUL_N}x{MATMUL_N} float32 matmul on {a.threads} threads ({gemm:.1f} GFLOP/s, "
          f"measured before and after the rows; CLGo {gflop:.3f} GFLOP a frame"
          f"{', stage 2 twice: the mirror TTA' if mirror else ''}):")
    for mode in ("onnx", "fused-cl", "fp32"):
        if ("detector", mode) in fps:
            rate = gflop * fps["detector", mode]
            print(f"  detector call, {mode:<9}{rate:>7.1f} GFLOP/s  {rate / gemm:.2f} x the matmul (target >= 0.8)")


if __name__ == "__main__":
    main()
