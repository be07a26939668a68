"""CLGo training throughput: the data pipeline, and each stage's training step per numeric mode.

    python benchmarks/clgo_train_speed.py [--threads 1] [--repeats 5]

Data (one process, one thread): frames/s of the per-frame renderer (``RenderedStream``, a new
road and renderer for every frame, the first round's stream) and of ``SceneStream`` (a road and
renderer built once per ``views`` frames), as a ratio to the former.

Compute: forward + backward + Adam step of stage 1 (360x480 frames: pose, auxiliary lanes,
geometry losses) and stage 2 (the 208x108 top view), batch 16, on fixed batches, in fp32,
channels-last, bf16 autocast, and channels-last + bf16, as frames/s and ratios to fp32.
Medians over ``--repeats`` timed runs.
"""
from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from perception.clgo.data import RenderedStream, SceneStream  # noqa: E402
from perception.clgo.losses import SetCriterion, total  # noqa: E402
from perception.clgo.model import CLGo, CLGoConfig  # noqa: E402
from perception.clgo.train import Recipe, make_optimizer  # noqa: E402


def data_rates(repeats: int, frames: int) -> dict:
    old, new = [], []
    for r in range(repeats):
        s = RenderedStream(seed=r)
        t = time.perf_counter()
        for i in range(frames // 4):
            s.sample(i)
        old.append((frames // 4) / (time.perf_counter() - t))
        st = SceneStream(seed=r, batch=8, views=16)
        t = time.perf_counter()
        for i in range(frames // 8):
            st.local_batch(i)
        new.append((frames // 8) * 8 / (time.perf_counter() - t))
    return {"RenderedStream (new road per frame)": statistics.median(old),
            "SceneStream (16 views per scene)": statistics.median(new)}


def loader_rate(workers: int, batches: int, batch: int = 8) -> float:
    """Frames/s through a DataLoader over SceneStream with ``workers`` rendering processes."""
    ds = SceneStream(seed=0, batch=batch, views=16)
    loader = torch.utils.data.DataLoader(ds, batch_size=None, num_workers=workers,
                                         prefetch_factor=4 if workers else None)
    it = iter(loader)
    next(it)  # start-up (process spawn, first scenes) is not timed
    t = time.perf_counter()
    for _ in range(batches):
        next(it)
    rate = batches * batch / (time.perf_counter() - t)
    del it
    return rate


def step_rate(stage: int, channels_last: bool, bf16: bool, batch: dict, repeats: int, steps: int) -> float:
    torch.manual_seed(0)
    model = CLGo(CLGoConfig.recommended())
    if channels_last:
        model = model.to(memory_format=torch.channels_last)
    module = model.stage1 if stage == 1 else model.stage2
    opt, _ = make_optimizer(module, Recipe(), 10**6)
    crit = SetCriterion(model.cfg.intrinsics)
    images = model.normalise(batch["image"])
    images = images.contiguous(memory_format=torch.channels_last if channels_last else torch.contiguous_format)
    tops = model.stage2_from(images, None, batch["h"], batch["phi"])[1].detach()
    if channels_last:
        tops = tops.contiguous(memory_format=torch.channels_last)

    def one():
        with torch.autocast("cpu", dtype=torch.bfloat16, enabled=bf16):
            if stage == 1:
                o = model(images, run_stage2=False, aux=True)
                loss = total(crit.stage1(o.stage1, o.height.float(), o.pitch.float(), batch))
            else:
                loss = total(crit.stage2(model.stage2_lanes(tops, aux=True), batch))
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()

    one()
    rates = []
    for _ in range(repeats):
        t = time.perf_counter()
        for _ in range(steps):
            one()
        rates.append(steps * len(batch["h"]) / (time.perf_counter() - t))
    return statistics.median(rates)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--repeats", type=int, default=5)
    p.add_argument("--frames", type=int, default=64, help="frames per data timing run")
    p.add_argument("--steps", type=int, default=3, help="training steps per compute timing run")
    p.add_argument("--skip-data", action="store_true")
    p.add_argument("--workers", default="1,2", help="DataLoader worker counts to time (rendering scales with cores)")
    a = p.parse_args(argv)
    torch.set_num_threads(a.threads)
    print(f"torch {torch.__version__}, {a.threads} thread(s), medians of {a.repeats} runs\n")
    if not a.skip_data:
        rates = data_rates(a.repeats, a.frames)
        base = next(iter(rates.values()))
        print("| data pipeline (1 process, 1 thread) | frames/s | ratio |\n|---|---|---|")
        for k, v in rates.items():
            print(f"| {k} | {v:.0f} | {v / base:.2f} |")
        print()
        counts = [int(w) for w in a.workers.split(",") if w]
        rates = {w: loader_rate(w, max(8, 4 * w * a.frames // 64)) for w in counts}
        print("| DataLoader render workers | frames/s | ratio to 1 |\n|---|---|---|")
        for w, r in rates.items():
            print(f"| {w} | {r:.0f} | {r / rates[counts[0]]:.2f} |")
        print()
    batch = SceneStream(seed=0, batch=16, views=16).local_batch(0)
    print("| stage | mode | frames/s | ratio to fp32 |\n|---|---|---|---|")
    for stage in (1, 2):
        base = None
        for name, cl, bf in (("fp32", False, False), ("channels-last", True, False), ("bf16 autocast", False, True),
                             ("channels-last + bf16", True, True)):
            r = step_rate(stage, cl, bf, batch, a.repeats, a.steps)
            base = base or r
            print(f"| {stage} | {name} | {r:.1f} | {r / base:.2f} |", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
