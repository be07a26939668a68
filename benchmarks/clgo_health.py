"""Optimisation health check: can CLGo memorise a handful of fixed frames?

    python benchmarks/clgo_health.py --stage 2                       # 360 CPU-s = 3 min of 2 cores
    python benchmarks/clgo_health.py --stage 2 --threads 1 --set dropout=0.1 --set aux_loss=false

Renders ``--frames`` training frames once (balanced split, seed 0, no augmentation) and trains one
stage alone on them for a fixed CPU wall time with the given threads:

* stage 2 on the IPM made with the true pose: mean ``|dX| + |dZ|`` [m] over the matched queries'
  valid samples (the metric of L_3D, eval mode) and the precision / recall at p >= 0.5;
* stage 1: mean height error [m] and pitch error [deg] (and its auxiliary lanes' ``|dX| + |dZ|``).

``--set KEY=VALUE`` overrides a :class:`CLGoConfig` field or a recipe field (``lr``, ``warmup``,
``batch``), so that recipe A/Bs run at equal CPU time. Each step is the trainer's own
(:meth:`perception.clgo.train.Trainer.train_step`: its losses, clipping and optimiser, stage 2 on
the IPM of the true pose, no pose noise); only the learning rate's decay is over the CPU budget
instead of the steps. A healthy recipe memorises 32 frames to
< 0.05 m and < 0.05 deg / 1 cm within 3 minutes on 2 cores. Prints one table row per evaluation.
"""
from __future__ import annotations

import argparse
import dataclasses
import sys
import tempfile
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from clgo_env import geometry  # noqa: E402
from clgo_env.dataset import render_sample  # noqa: E402
from perception.clgo.data import collate, frame_to_sample  # noqa: E402
from perception.clgo.losses import WEIGHTS, SetCriterion  # noqa: E402
from perception.clgo.model import CLGo, CLGoConfig  # noqa: E402
from perception.clgo.train import Args, Recipe, Trainer, warmup_cosine  # noqa: E402


@torch.no_grad()
def evaluate_stage2(model: CLGo, crit: SetCriterion, tops: torch.Tensor, batch: dict) -> dict:
    model.eval()
    out = model.stage2_lanes(tops)
    m = crit.lane_metrics(out, batch)
    model.train()
    return m


@torch.no_grad()
def evaluate_stage1(model: CLGo, crit: SetCriterion, images: torch.Tensor, batch: dict) -> dict:
    model.eval()
    o = model(images, run_stage2=False)
    m = crit.lane_metrics(o.stage1, batch)
    m["h_cm"] = float((o.height - batch["h"]).abs().mean()) * 100
    m["phi_deg"] = float(torch.rad2deg((o.pitch - batch["phi"]).abs()).mean())
    model.train()
    return m


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--stage", type=int, choices=(1, 2), default=2)
    p.add_argument("--frames", type=int, default=32)
    p.add_argument("--cpu-seconds", type=float, default=360.0,
                   help="budget in CPU seconds over all threads (360 = 3 minutes of 2 cores)")
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--eval-every", type=float, default=60.0, help="CPU seconds between evaluations")
    p.add_argument("--init", default="", help="start from these weights (default: from scratch)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    p.add_argument("--weight", action="append", default=[], metavar="TERM=W",
                   help="override a loss weight (losses.WEIGHTS), e.g. cam_phi=60")
    a = p.parse_args(argv)
    cfg_over, recipe_over = [], {}
    cfg_fields = {f.name for f in dataclasses.fields(CLGoConfig)}
    recipe_fields = {f.name: f for f in dataclasses.fields(Recipe)}
    for kv in a.set:
        k, _, v = kv.partition("=")
        if k in cfg_fields:
            cfg_over.append(f"{k}={v}")
        elif k in recipe_fields:
            recipe_over[k] = type(recipe_fields[k].default)(v) if not isinstance(recipe_fields[k].default, bool) \
                else v.lower() in ("1", "true", "yes")
        else:
            p.error(f"--set {k}: not a CLGoConfig or recipe field")
    for kv in a.weight:
        if kv.partition("=")[0] not in WEIGHTS:
            p.error(f"--weight {kv.partition('=')[0]}: not a loss term ({', '.join(WEIGHTS)})")
    recipe = dataclasses.replace(Recipe(), **recipe_over)
    with tempfile.TemporaryDirectory() as tmp:
        args = Args(out=tmp, stage=str(a.stage), steps=10**9, recipe=recipe, set=",".join(cfg_over),
                    weights=",".join(a.weight), init=a.init, pose_noise_p=0.0, seed=a.seed, threads=a.threads)
        try:
            args.loss_weights()
        except ValueError as e:
            p.error(str(e))
        trainer = Trainer(args)
        return _memorise(trainer, a, recipe)


def _memorise(trainer: Trainer, a, recipe: Recipe) -> int:
    model, cfg = trainer.model, trainer.model.cfg
    model.train()
    crit = SetCriterion(cfg.intrinsics)
    samples = [frame_to_sample(render_sample("balanced", "train", a.seed, i)) for i in range(a.frames)]
    full = collate(samples)
    images = model.normalise(full["image"])
    tops = geometry.ipm_warp(images, full["h"], full["phi"], cfg.intrinsics, cfg.top_view)  # for the evaluations
    base_lrs = [g["initial_lr"] for g in trainer.opt.param_groups]  # (the scheduler scaled "lr" already)
    gen = torch.Generator().manual_seed(a.seed)
    t0, next_eval, cpu = time.process_time(), 0.0, 0.0
    wall0 = time.time()
    print(f"stage {a.stage}, {a.frames} frames, recipe {recipe}, config {cfg}, loss weights {trainer.weights}")
    print("| cpu s | wall s | step | |dX|+|dZ| [m] | near 20 m [m] | precision | recall | h [cm] | pitch [deg] |")
    print("|---|---|---|---|---|---|---|---|---|")
    while True:
        cpu = time.process_time() - t0
        if cpu >= next_eval or cpu >= a.cpu_seconds:
            m = (evaluate_stage2(model, crit, tops, full) if a.stage == 2 else evaluate_stage1(model, crit, images, full))
            print(f"| {cpu:.0f} | {time.time() - wall0:.0f} | {trainer.step} | {m['pts']:.3f} | {m['pts_near']:.3f} | "
                  f"{m['precision']:.2f} | {m['recall']:.2f} | {m.get('h_cm', float('nan')):.2f} | "
                  f"{m.get('phi_deg', float('nan')):.3f} |", flush=True)
            next_eval += a.eval_every
            if cpu >= a.cpu_seconds:
                break
        idx = torch.randperm(a.frames, generator=gen)[: recipe.batch]
        trainer.train_step({k: v[idx] if torch.is_tensor(v) and v.shape[:1] == (a.frames,) else v for k, v in full.items()})
        for group, lr in zip(trainer.opt.param_groups, base_lrs):  # decay over the CPU budget
            group["lr"] = lr * warmup_cosine(trainer.step, cpu / a.cpu_seconds, recipe)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
