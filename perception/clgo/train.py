"""Train CLGo on frames rendered on the fly (or an Apollo-format directory) on the CPU.

    python -m perception.clgo.train --out runs/clgo [--steps 6000] [--resume]
    python -m perception.clgo.train --out runs/clgo --export perception/clgo/weights/clgo.pt

The paper's multi-step strategy: for the first ``separate_steps`` steps stage 1 (L_cam + L_3D +
L_grd + L_img) and stage 2 (L_3D, fed the GT pose) are trained separately; afterwards jointly,
stage 2 fed stage 1's pose through the differentiable IPM. Adam; colour-jitter augmentation; a
checkpoint every ``ckpt_every`` steps (atomic) from which ``--resume`` continues exactly (model,
optimiser, schedule and data stream position); a CSV log of losses and validation figures.
"""
from __future__ import annotations

import argparse
import collections
import csv
import dataclasses
import math
import os
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from . import checkpoint
from .data import RenderedStream, collate, frame_to_sample
from .losses import SetCriterion, total
from .model import CLGo, CLGoConfig


@dataclass(frozen=True)
class Recipe:
    """Optimiser and schedule (the A/Bs behind each default are in docs/training.md)."""

    lr: float = 1e-3
    """peak learning rate of the body (backbone + transformer)"""
    head_lr_mult: float = 1.0
    """learning-rate factor of the lane and pose heads"""
    warmup: int = 100
    """steps of linear warmup from 0"""
    final_lr_frac: float = 0.05
    """cosine decay to this fraction of the peak at the last step"""
    batch: int = 16
    clip: float = 1.0
    aux_loss: bool = True
    """DETR's auxiliary losses on every decoder layer"""


def lr_factor(step: int, recipe: Recipe, total_steps: int) -> float:
    """Linear warmup, then cosine decay to ``final_lr_frac`` at ``total_steps``."""
    if step < recipe.warmup:
        return (step + 1) / recipe.warmup
    t = min(1.0, (step - recipe.warmup) / max(1, total_steps - recipe.warmup))
    return recipe.final_lr_frac + (1 - recipe.final_lr_frac) * 0.5 * (1 + math.cos(math.pi * t))


def make_optimizer(module: torch.nn.Module, recipe: Recipe, total_steps: int):
    """Adam with the heads in their own parameter group, and the warmup-cosine schedule."""
    heads, body = [], []
    for name, p in module.named_parameters():
        (heads if any(t in name for t in ("lanes.", "pose.", "x_anchor")) else body).append(p)
    opt = torch.optim.Adam([{"params": body, "lr": recipe.lr},
                            {"params": heads, "lr": recipe.lr * recipe.head_lr_mult}])
    sched = torch.optim.lr_scheduler.LambdaLR(opt, lambda s: lr_factor(s, recipe, total_steps))
    return opt, sched


@dataclass
class Args:
    out: str = "runs/clgo"
    """run directory (checkpoint, log.csv)"""
    steps: int = 6000
    """total optimisation steps"""
    separate_steps: int = 4000
    """steps of separate stage training (stage 2 fed the GT pose) before joint training"""
    batch: int = 8
    lr: float = 4e-4
    lr_drop_at: float = 0.85
    """fraction of ``steps`` after which the learning rate drops by 10x"""
    seed: int = 0
    threads: int = 2
    workers: int = 1
    """data-rendering worker processes"""
    ckpt_every: int = 100
    val_every: int = 500
    val_frames: int = 48
    apollo_dir: str = ""
    """train on an Apollo-format directory (data_splits/<split>/train.json) instead of rendering"""
    apollo_split: str = "standard"
    resume: bool = False
    joint_pose_grad: bool = False
    """in the joint phase, let stage 2's loss reach stage 1's pose through the IPM (it destabilised
    the pose on the CPU budget: pitch error 0.38 -> 2.6 deg within 500 joint steps)"""
    stop_at: int = 0
    """stop (after a checkpoint) at this step, as an interruption would; 0 = run to --steps"""
    export: str = ""
    """write the shipped weights from the run's checkpoint to this path and exit"""


def parse_args(argv=None) -> Args:
    p = argparse.ArgumentParser(prog="python -m perception.clgo.train", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    for f in dataclasses.fields(Args):
        if f.type == "bool" or isinstance(f.default, bool):
            p.add_argument(f"--{f.name.replace('_', '-')}", action="store_true")
        else:
            p.add_argument(f"--{f.name.replace('_', '-')}", type=type(f.default), default=f.default)
    return Args(**vars(p.parse_args(argv)))


def validation_set(n: int) -> list[dict]:
    from clgo_env.dataset import render_sample

    return [frame_to_sample(render_sample("balanced", "test", 0, i)) for i in range(n)]


@torch.no_grad()
def validate(model: CLGo, crit: SetCriterion, val: list[dict]) -> dict:
    model.eval()
    sums: dict[str, float] = {}
    for i in range(0, len(val), 8):
        b = collate(val[i:i + 8])
        out = model(model.normalise(b["image"]))
        l1 = crit.stage1(out.stage1, out.height, out.pitch, b)
        l2 = crit.stage2(out.stage2, b)
        for k, v in [("val_err_h_m", l1["err_h_m"]), ("val_err_phi_deg", l1["err_phi_deg"]),
                     ("val_s1_pts", l1["pts"]), ("val_s2_pts", l2["pts"])]:
            sums[k] = sums.get(k, 0.0) + float(v) * len(b["h"])
    model.train()
    return {k: v / len(val) for k, v in sums.items()}


def train(args: Args) -> Path:
    torch.set_num_threads(args.threads)
    torch.manual_seed(args.seed)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    ckpt_path = out / "checkpoint.pt"
    cfg = CLGoConfig()
    model = CLGo(cfg)
    opt = torch.optim.Adam(model.parameters(), lr=args.lr)
    sched = torch.optim.lr_scheduler.MultiStepLR(opt, [int(args.lr_drop_at * args.steps)], 0.1)
    step = 0
    if args.resume and ckpt_path.exists():
        state = checkpoint.load_training(ckpt_path, model, opt, sched)
        step = state["step"]
        # the schedule follows this invocation's --steps (a run can be extended on resume)
        sched.milestones = collections.Counter([int(args.lr_drop_at * args.steps)])
    crit = SetCriterion(cfg.intrinsics)
    if args.apollo_dir:
        from clgo_env.dataset import ApolloDataset

        ds = ApolloDataset(args.apollo_dir, args.apollo_split, "train")
        stream = _ApolloStream(ds, args.seed, step * args.batch)
    else:
        stream = RenderedStream(args.seed, start=step * args.batch)
    # its own generator: creating the iterator must not draw from the global RNG (dropout), or a
    # resumed run would diverge from an uninterrupted one
    loader = torch.utils.data.DataLoader(stream, batch_size=args.batch, collate_fn=collate,
                                         num_workers=args.workers, prefetch_factor=4 if args.workers else None,
                                         generator=torch.Generator().manual_seed(args.seed))
    val = validation_set(args.val_frames)
    log_path = out / "log.csv"
    writer, fh = None, None
    t0 = time.time()
    model.train()
    bar = tqdm(total=args.steps, initial=step, desc="train clgo")
    for batch in loader:
        if step >= args.steps or (args.stop_at and step >= args.stop_at):
            break
        joint = step >= args.separate_steps
        images = model.normalise(batch["image"])
        pose = None if joint else (batch["h"], batch["phi"])
        o = model(images, pose=pose, detach_pose=not args.joint_pose_grad)
        l1 = crit.stage1(o.stage1, o.height, o.pitch, batch)
        l2 = crit.stage2(o.stage2, batch)
        loss = total(l1) + total(l2)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), 1.0)
        opt.step()
        sched.step()
        step += 1
        bar.update(1)
        row = {"step": step, "phase": "joint" if joint else "separate", "loss": loss.item(),
               **{f"s1_{k}": v.item() for k, v in l1.items()}, **{f"s2_{k}": v.item() for k, v in l2.items()},
               "lr": sched.get_last_lr()[0], "elapsed_s": round(time.time() - t0, 1)}
        if step % args.val_every == 0 or step == args.steps:
            row.update(validate(model, crit, val))
        if step % 10 == 0 or "val_err_h_m" in row:
            if writer is None:
                new = not log_path.exists()
                fh = open(log_path, "a", newline="")
                fields = list(row) + [k for k in ("val_err_h_m", "val_err_phi_deg", "val_s1_pts", "val_s2_pts") if k not in row]
                writer = csv.DictWriter(fh, fieldnames=fields, extrasaction="ignore")
                if new:
                    writer.writeheader()
            writer.writerow(row)
            fh.flush()
            bar.set_postfix(loss=f"{loss.item():.3f}", h=f"{float(l1['err_h_m']):.3f}", phi=f"{float(l1['err_phi_deg']):.2f}")
        if step % args.ckpt_every == 0 or step == args.steps or step == args.stop_at:
            checkpoint.save_training(ckpt_path, model, opt, sched, step, dataclasses.asdict(args))
    bar.close()
    if fh:
        fh.close()
    return ckpt_path


class _ApolloStream(torch.utils.data.IterableDataset):
    def __init__(self, ds, seed: int, start: int):
        self.ds, self.seed, self.start = ds, seed, start

    def __iter__(self):
        i = self.start
        while True:
            perm = np.random.default_rng([self.seed, i // len(self.ds)]).permutation(len(self.ds))
            yield frame_to_sample(self.ds[int(perm[i % len(self.ds)])])
            i += 1


def main(argv=None) -> int:
    args = parse_args(argv)
    if args.export:
        path = checkpoint.export_weights(Path(args.out) / "checkpoint.pt", Path(args.export))
        print(f"wrote {path} ({os.path.getsize(path) / 1e6:.1f} MB)")
        return 0
    train(args)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
