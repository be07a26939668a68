"""Train CLGo on frames rendered on the fly (or an Apollo-format directory), stage by stage.

    python -m perception.clgo.train --out runs/s2 --stage 2 --init perception/clgo/weights/clgo.pt
    python -m perception.clgo.train --out runs/s1 --stage 1 --init perception/clgo/weights/clgo.pt
    python -m perception.clgo.train --out runs/s2 --resume                  # continue a run exactly (its saved arguments)
    python -m perception.clgo.train --export perception/clgo/weights/clgo.pt --out runs/s1 --stage2-from runs/s2

The paper's multi-step strategy, each stage at its own speed:

* ``--stage 2``: stage 2 alone on the IPM of the true pose, perturbed on a share of the frames by
  pose errors like stage 1's (``--pose-noise-*``), so that it learns to cope with the pose it will
  really get, and optionally shifted laterally with its targets (``--shift-m``). Stage 2 is ~5x cheaper per frame than stage 1 and decides the lanes under every pose
  source, so it gets its own process and its own frames.
* ``--stage 1``: stage 1 alone (L_cam + L_3D + L_grd + L_img).
* ``--stage joint``: both, stage 2 fed stage 1's pose (without gradient unless ``--joint-pose-grad``).

Adam with linear warmup and cosine decay (:class:`Recipe`), DETR's auxiliary decoder losses, an
atomic checkpoint every ``--ckpt-minutes`` from which ``--resume`` continues exactly (model,
optimiser, schedule, data stream position), and a CSV log of losses and validation figures on a
fixed validation set (balanced test frames, seed 0). ``--export`` writes fp16 weights; with
``--stage2-from`` stage 2's weights come from a second run.
"""
from __future__ import annotations

import argparse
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

from clgo_env import geometry
from clgo_env.dataset.sampling import HEADING_STD_DEG, LANE_JITTER_M

from . import checkpoint
from .data import X_LIMIT_M, Y_GRIDS, Y_STEPS, SceneStream, collate, frame_to_sample
from .losses import BOUND_LOSSES, BOUND_TARGETS, POINTS_GRIDS, SetCriterion, total
from .model import CLGo, CLGoConfig, parse_config_value
from .states import load as load_states

STAGES = ("1", "2", "joint")

#: the fixed validation set's composition: test frames 0..n-1 of each split (seed 0), n a share of
#: ``--val-frames``: the common roads, and the tight curves, hills and rare scenes CLGo must also keep.
#: 48 frames each since round 6 (16 of curves, hills and rare before: too few to decide a split's F,
#: which moved 4 points on them where 200 test frames moved under 1; docs/training.md)
VALIDATION_SHARES = (("balanced", 0.25), ("curves", 0.25), ("hills", 0.25), ("rare", 0.25))
VALIDATION_FRAMES = 192


@dataclass(frozen=True)
class Recipe:
    """Optimiser and schedule (the A/Bs behind each default are in docs/training.md): the one
    owner of these fields; the command line's ``--lr``, ``--head-lr-mult``, ``--warmup``,
    ``--final-lr-frac``, ``--batch``, ``--clip`` and ``--no-aux-loss`` are built from them."""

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


def warmup_cosine(step: int, progress: float, recipe: Recipe) -> float:
    """Linear warmup over ``recipe.warmup`` steps, then cosine decay to ``final_lr_frac`` as
    ``progress`` goes from 0 to 1."""
    if step < recipe.warmup:
        return (step + 1) / recipe.warmup
    c = 0.5 * (1 + math.cos(math.pi * min(1.0, progress)))
    return recipe.final_lr_frac + (1 - recipe.final_lr_frac) * c


def lr_factor(step: int, recipe: Recipe, total_steps: int) -> float:
    """Linear warmup, then cosine decay to ``final_lr_frac`` at ``total_steps``."""
    return warmup_cosine(step, (step - recipe.warmup) / max(1, total_steps - recipe.warmup), recipe)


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
    """run directory (checkpoint.pt, log.csv)"""
    stage: str = "2"
    """what to train: 1 | 2 | joint"""
    steps: int = 20000
    """total optimisation steps (the cosine schedule ends here)"""
    recipe: Recipe = dataclasses.field(default_factory=Recipe)
    """optimiser and schedule (its fields are options of their own: --lr, --batch, ...)"""
    views: int = 16
    """frames drawn from each rendered scene (one per batch, over this many batches)"""
    bound_loss: str = "kl"
    """how lane bounds are scored: kl (no vanishing gradient at a saturated head) or l1 (the paper's)"""
    bound_target: str = "visible"
    """what a lane's far bound is trained to: visible (the true line's end within the top view's
    range) or reach (nearer, where the query's own line first leaves the true one by 1.5 m: the
    metric's test; round 18)"""
    set: str = ""
    """CLGoConfig overrides for a new model, e.g. 'top_stride=16,dropout=0.1' (default: recommended())"""
    paper: bool = False
    """start from the paper's exact CLGoConfig instead of the recommended one"""
    weights: str = ""
    """loss-weight overrides, e.g. 'cam_h=100,cam_phi=60' (default: losses.WEIGHTS)"""
    init: str = ""
    """start from these weights (a shipped file or a checkpoint); new parameters keep their init"""
    pose_noise_p: float = 0.5
    """stage 2: share of frames whose IPM pose is perturbed"""
    pose_noise_pitch_deg: float = 0.3
    pose_noise_height_m: float = 0.05
    stage1_pose_p: float = 0.0
    """stage 2: share of frames whose IPM pose is stage 1's own estimate (stage 1 frozen, in eval
    mode, without gradient) instead of the perturbed true pose: stage 2 learns the errors stage 1
    really makes, which are tied to the image (a road's slope read as pitch), not white (round 19)"""
    lane_jitter_m: float = LANE_JITTER_M
    """the training views' lateral range around a lane's centre [m] (the test splits': 0.5). Wider
    views teach the detected centre to follow the car (round 6)"""
    mirror_p: float = 0.0
    """the share of training views mirrored left-right (image about the principal point, lines'
    X negated; :func:`perception.clgo.data.mirror`): a model that sees both sides of every scene
    has no side to lean to (round 30)"""
    lane_width_m: str = ""
    """'LOW,HIGH' [m]: every training road's lane width drawn uniformly from this range in place of
    its split's (the common splits' are 3.6 +- 0.08 m, so that stage 1 can read the camera height
    from them; a stage 2 trained on them reads a 3.25 m lane 0.31 m too wide: round 30). Empty:
    the splits' own widths"""
    heading_std_deg: float = HEADING_STD_DEG
    """the training views' heading spread off the road's [deg, standard deviation] (the test
    splits': 1.5); a car drifting in a bend is several degrees off"""
    y_grid: str = "paper"
    """the Y positions the lanes are supervised at: 'paper' (3, 5, 10, ... 100 m) or 'near' (the same
    with 6-9 and 12.5 m: the near field the agents steer by; perception.clgo.data.Y_GRIDS)"""
    points_grid: str = "all"
    """the Y samples the points term averages over: 'all' of --y-grid's, or only the 'paper''s (the
    near grid's extra samples then count in the near-field cost alone, --weights near=W), or 'depth':
    every sample weighted by the depth it stands for, as the metric weighs a line's length"""
    states: str = ""
    """recorded closed-loop states (.npz of python -m perception.clgo.states) for a share of the
    views: DAgger for perception (round 8)"""
    states_p: float = 0.5
    """with --states: the share of views placed at a recorded state"""
    shift_m: float = 0.0
    """stage 2: shift each top view laterally by up to this much [m] (uniform), the targets with it
    (:func:`shifted_targets`), so that stage 2 sees every offset of the lanes within its coarse
    feature cells (5.9 m wide at stride 32); 0 = off"""
    mix: str = "balanced=0.7,rare=0.3"
    """the training scenes' split mixture, 'split=share,...' (splits of clgo_env.dataset)"""
    seed: int = 0
    threads: int = 1
    workers: int = 1
    """data-rendering worker processes (the stream depends on this: keep it when resuming)"""
    device: str = "cpu"
    amp: bool = False
    """mixed precision (bf16 autocast on CPU, fp16 with a grad scaler on CUDA)"""
    channels_last: bool = True
    ckpt_minutes: float = 3.0
    ckpt_every: int = 0
    """also checkpoint every this many steps (0 = by time only)"""
    val_every: int = 500
    val_frames: int = VALIDATION_FRAMES
    """the fixed validation set's size (:data:`VALIDATION_FRAMES`)"""
    apollo_dir: str = ""
    """train on an Apollo-format directory (data_splits/<split>/train.json) instead of rendering"""
    apollo_split: str = "standard"
    resume: bool = False
    joint_pose_grad: bool = False
    """in the joint phase, let stage 2's loss reach stage 1's pose through the IPM"""
    stop_at: int = 0
    """stop (after a checkpoint) at this step, as an interruption would; 0 = run to --steps"""
    max_minutes: float = 0.0
    """stop (after a checkpoint) after this wall time; 0 = no limit"""
    export: str = ""
    """write fp16 weights from the run's checkpoint to this path and exit"""
    stage2_from: str = ""
    """with --export: take stage 2's weights from this run directory's checkpoint"""

    @property
    def batch(self) -> int:
        return self.recipe.batch

    def lane_widths(self) -> tuple[float, float] | None:
        """``--lane-width-m`` as (low, high), None when empty."""
        if not self.lane_width_m:
            return None
        lo, hi = (float(v) for v in self.lane_width_m.split(","))
        return lo, hi

    def scene_mix(self) -> tuple[tuple[str, float], ...]:
        from clgo_env.dataset import check_split

        mix = []
        for kv in filter(None, self.mix.split(",")):
            name, _, share = kv.partition("=")
            try:
                mix.append((check_split(name.strip()), float(share)))
            except ValueError as e:
                raise ValueError(f"--mix {self.mix!r}: {e} (expected 'split=share,...', e.g. balanced=0.7,rare=0.3)") from None
        if not mix or any(w < 0 for _, w in mix) or sum(w for _, w in mix) <= 0:
            raise ValueError(f"--mix {self.mix!r}: expected 'split=share,...' with shares >= 0 and a positive sum")
        return tuple(mix)

    def loss_weights(self) -> dict:
        from .losses import WEIGHTS

        w = dict(WEIGHTS)
        for kv in filter(None, self.weights.split(",")):
            k, _, v = kv.partition("=")
            if k.strip() not in w:
                raise ValueError(f"--weights: {k.strip()!r} is not a loss term ({', '.join(w)})")
            w[k.strip()] = float(v)
        return w

    def config(self) -> CLGoConfig:
        cfg = CLGoConfig.paper() if self.paper else CLGoConfig.recommended()
        over = {}
        for kv in filter(None, self.set.split(",")):
            k, _, v = kv.partition("=")
            over[k.strip()] = parse_config_value(k.strip(), v.strip())
        return dataclasses.replace(cfg, **over)


#: what a resumed run may change: how and how long it runs, not what it trains on or how
RUN_CONTROL = frozenset({"out", "resume", "threads", "workers", "device", "max_minutes", "stop_at",
                         "ckpt_minutes", "ckpt_every", "export", "stage2_from"})


def resumed_args(args: Args) -> Args:
    """``args`` of a ``--resume`` with the run's own saved arguments (its checkpoint's) in place of
    every option not given, so that ``--out DIR --resume`` alone continues the run exactly. An
    option given with a value other than the run's is an error (it would change the data stream or
    the recipe under the checkpoint); :data:`RUN_CONTROL` options may change. No checkpoint yet:
    ``args`` as they are (the run starts)."""
    ck = Path(args.out) / "checkpoint.pt"
    if not ck.exists():
        return args
    saved = torch.load(ck, map_location="cpu", weights_only=True).get("args") or {}
    given, default = dataclasses.asdict(args), dataclasses.asdict(Args())
    merged, clashes = dict(given), []

    def take(key, value, given, default, into):  # the run's value, unless one given differs
        if given[key] != default[key] and given[key] != value:
            clashes.append(f"--{key.replace('_', '-')} {given[key]} (the run's: {value})")
        into[key] = value

    for key, value in saved.items():
        if key not in given or key in RUN_CONTROL:
            continue
        if key == "recipe":
            merged["recipe"] = {}
            for k, v in {**default["recipe"], **value}.items():
                take(k, v, given["recipe"], default["recipe"], merged["recipe"])
        else:
            take(key, value, given, default, merged)
    if clashes:
        raise ValueError(f"{ck}: --resume continues the run with its own arguments; these differ: "
                         f"{', '.join(clashes)} (start a new --out to change them)")
    merged["recipe"] = Recipe(**merged["recipe"])
    return Args(**merged)


def parse_args(argv=None) -> Args:
    p = argparse.ArgumentParser(prog="python -m perception.clgo.train", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    for f in dataclasses.fields(Args):
        if f.name == "recipe":
            continue
        if isinstance(f.default, bool):
            p.add_argument(f"--{f.name.replace('_', '-')}", action="store_true")
        else:
            p.add_argument(f"--{f.name.replace('_', '-')}", type=type(f.default), default=f.default)
    recipe_fields = [f for f in dataclasses.fields(Recipe)]
    for f in recipe_fields:
        if f.name == "aux_loss":
            p.add_argument("--no-aux-loss", dest="aux_loss", action="store_false", help="no DETR auxiliary losses")
        else:
            p.add_argument(f"--{f.name.replace('_', '-')}", type=type(f.default), default=f.default)
    ns = vars(p.parse_args(argv))
    recipe = Recipe(**{f.name: ns.pop(f.name) for f in recipe_fields})
    args = Args(**ns, recipe=recipe)
    if args.stage not in STAGES:
        p.error(f"--stage must be one of {', '.join(STAGES)}, got {args.stage!r}")
    if args.bound_loss not in BOUND_LOSSES:
        p.error(f"--bound-loss must be one of {', '.join(BOUND_LOSSES)}, got {args.bound_loss!r}")
    if args.bound_target not in BOUND_TARGETS:
        p.error(f"--bound-target must be one of {', '.join(BOUND_TARGETS)}, got {args.bound_target!r}")
    if not args.lane_jitter_m >= 0:
        p.error(f"--lane-jitter-m must be >= 0 (metres), got {args.lane_jitter_m}")
    if args.lane_width_m:
        try:
            lo, hi = args.lane_widths()
        except ValueError:
            p.error(f"--lane-width-m must be LOW,HIGH in metres, e.g. 2.9,3.9, got {args.lane_width_m!r}")
        if not 3.0 <= lo <= hi <= 4.0:  # a road's bounds (clgo_env.road.RoadConfig.lane_width_m)
            p.error(f"--lane-width-m must be LOW,HIGH with 3.0 <= LOW <= HIGH <= 4.0 m, got {args.lane_width_m!r}")
    if not 0 <= args.mirror_p <= 1:
        p.error(f"--mirror-p must be a share in [0, 1], got {args.mirror_p}")
    if not args.heading_std_deg >= 0:
        p.error(f"--heading-std-deg must be >= 0 (degrees), got {args.heading_std_deg}")
    if args.points_grid not in POINTS_GRIDS:
        p.error(f"--points-grid must be one of {', '.join(POINTS_GRIDS)}, got {args.points_grid!r}")
    if args.y_grid not in Y_GRIDS:
        p.error(f"--y-grid must be one of {', '.join(Y_GRIDS)}, got {args.y_grid!r}")
    if not args.shift_m >= 0:
        p.error(f"--shift-m must be >= 0 (metres), got {args.shift_m}")
    if args.resume:
        try:
            args = resumed_args(args)
        except ValueError as e:
            p.error(str(e))
    if not 0 <= args.states_p <= 1:
        p.error(f"--states-p must be in [0, 1], got {args.states_p}")
    if not 0 <= args.stage1_pose_p <= 1:
        p.error(f"--stage1-pose-p must be in [0, 1], got {args.stage1_pose_p}")
    if args.stage1_pose_p and args.stage != "2":
        p.error(f"--stage1-pose-p applies to --stage 2 only (got --stage {args.stage}: joint already feeds stage 1's pose)")
    if args.states:
        try:
            load_states(args.states)
        except (OSError, ValueError, KeyError) as e:
            p.error(f"--states {args.states}: {e}")
    try:
        args.scene_mix()
    except ValueError as e:
        p.error(str(e))
    return args


def validation_frames(n: int) -> list:
    """The fixed validation set's rendered frames (``n`` in all, split by :data:`VALIDATION_SHARES`),
    each with its ``raw_file`` naming its split."""
    from perception.benchmark import load_frames

    counts = [max(1, round(n * share)) for _, share in VALIDATION_SHARES]
    counts[0] = max(1, n - sum(counts[1:]))
    return [f for (split, _), k in zip(VALIDATION_SHARES, counts) for f in load_frames(split, k, 0)]


def validation_set(n: int, frames: list | None = None) -> list[dict]:
    """The fixed validation set as training samples (``frames``: those of :func:`validation_frames`,
    already rendered)."""
    return [frame_to_sample(f) for f in (frames if frames is not None else validation_frames(n))]


@torch.no_grad()
def validate(model: CLGo, crit: SetCriterion, val: list[dict], device="cpu") -> dict:
    """Pose errors, stage 1's auxiliary lanes, and stage 2 with the true and the predicted pose."""
    was = model.training
    model.eval()
    rows = []
    for i in range(0, len(val), 8):
        b = {k: v.to(device) for k, v in collate(val[i:i + 8]).items()}
        images = model.normalise(b["image"])
        o = model(images)  # stage 2 on the predicted pose
        s2_gt = model.stage2_from(images, None, b["h"], b["phi"])[0]
        m1 = crit.lane_metrics(o.stage1, b)
        mg = crit.lane_metrics(s2_gt, b)
        mp = crit.lane_metrics(o.stage2, b)
        rows.append((len(b["h"]), {
            "val_err_h_m": float((o.height - b["h"]).abs().mean()),
            "val_err_phi_deg": float(torch.rad2deg((o.pitch - b["phi"]).abs()).mean()),
            "val_s1_pts": m1["pts"], "val_s2_pts": mg["pts"], "val_s2_pts_pred": mp["pts"],
            "val_s2_precision": mg["precision"], "val_s2_recall": mg["recall"], "val_s2_end_m": mg["end_m"],
            "val_s2_near": mg["pts_near"], "val_s2_ghosts": mg["ghosts"]}))
    model.train(was)
    n = sum(k for k, _ in rows)
    return {key: sum(k * r[key] for k, r in rows) / n for key in rows[0][1]}


VAL_KEYS = ("val_err_h_m", "val_err_phi_deg", "val_s1_pts", "val_s2_pts", "val_s2_pts_pred",
            "val_s2_precision", "val_s2_recall", "val_s2_end_m", "val_s2_near", "val_s2_ghosts")


def perturbed_pose(h: torch.Tensor, phi: torch.Tensor, args: Args, gen: torch.Generator):
    """The IPM pose for stage 2: the true pose, with Gaussian errors on a share of the frames."""
    n = h.shape[0]
    on = (torch.rand(n, generator=gen) < args.pose_noise_p).to(h.dtype)
    dh = torch.randn(n, generator=gen) * args.pose_noise_height_m * on
    dphi = torch.randn(n, generator=gen) * math.radians(args.pose_noise_pitch_deg) * on
    return h + dh.to(h.device), phi + dphi.to(phi.device)


def shifted_targets(batch: dict, x_shift: torch.Tensor, x_limit: float = X_LIMIT_M) -> dict:
    """The lane targets of top views shifted laterally by ``x_shift [B]`` [m] (``geometry.ipm_grid``).

    A lane point P at height Z above the ego ground meets the ground, along the ray from the camera
    centre C, at ``X_g = X C_z / (C_z - Z)``; the shifted top view shows it at ``X_g - x_shift``,
    which is where the true camera sees the point ``X - x_shift (C_z - Z) / C_z`` at the same Y and Z.
    So the targets move by that much: exactly ``x_shift`` on flat ground, less up a hill. Samples
    pushed beyond ``|X| <= x_limit`` stop counting, as :func:`data.lane_targets` drops them; the
    bounds stay the unshifted view's (a shift that moves where a line crosses the range does not
    move its bound; ``--shift-m`` was tried in round 6 and not adopted)."""
    _, cz = geometry.camera_centre(batch["h"], batch["phi"])
    cz = cz[:, None, None]
    x, z = batch["xz"][..., 0], batch["xz"][..., 1]
    x = x - x_shift[:, None, None] * (cz - z) / cz
    valid = batch["valid"] & (x.abs() <= x_limit)
    keep = batch["lane_mask"] & valid.any(-1)
    order = torch.argsort((~keep).to(torch.int8), dim=1, stable=True)  # the lanes kept first, as the matcher expects
    out = dict(batch)
    out["xz"] = torch.stack([x, z], -1).gather(1, order[..., None, None].expand(-1, -1, *x.shape[2:], 2))
    out["valid"] = valid.gather(1, order[..., None].expand_as(valid))
    out["bounds"] = batch["bounds"].gather(1, order[..., None].expand_as(batch["bounds"]))
    out["lane_mask"] = keep.gather(1, order)
    return out


class Trainer:
    def __init__(self, args: Args):
        self.args = args
        torch.set_num_threads(args.threads)
        torch.manual_seed(args.seed)
        self.device = torch.device(args.device)
        self.out = Path(args.out)
        self.out.mkdir(parents=True, exist_ok=True)
        self.ckpt_path = self.out / "checkpoint.pt"
        resuming = args.resume and self.ckpt_path.exists()
        cfg = args.config()
        if resuming:
            saved = torch.load(self.ckpt_path, map_location="cpu", weights_only=True)["config"]
            cfg = CLGoConfig.from_dict(saved)
        self.model = CLGo(cfg)
        if args.init and not resuming:
            checkpoint.load_init(self.model, args.init)
        self.model.to(self.device)
        if args.channels_last:
            self.model = self.model.to(memory_format=torch.channels_last)  # the top view follows (CLGo.channels_last)
        trained = {"1": self.model.stage1, "2": self.model.stage2, "joint": self.model}[args.stage]
        for p in self.model.parameters():
            p.requires_grad_(False)
        for p in trained.parameters():
            p.requires_grad_(True)
        self.trained = trained
        self.opt, self.sched = make_optimizer(trained, args.recipe, args.steps)
        self.step = 0
        if resuming:
            self.step = checkpoint.load_training(self.ckpt_path, self.model, self.opt, self.sched)["step"]
        self.crit = SetCriterion(cfg.intrinsics, bound_loss=args.bound_loss, points_grid=args.points_grid,
                                 bound_target=args.bound_target).to(self.device)
        self.weights = args.loss_weights()
        self.scaler = torch.amp.GradScaler("cuda") if (args.amp and self.device.type == "cuda") else None

    def loader(self):
        a = self.args
        if a.apollo_dir:
            from clgo_env.dataset import ApolloDataset

            ds = _ApolloStream(ApolloDataset(a.apollo_dir, a.apollo_split, "train"), a.seed, self.step, a.batch,
                               Y_GRIDS[a.y_grid])
        else:
            ds = SceneStream(a.seed, start=self.step, batch=a.batch, views=a.views, mix=a.scene_mix(),
                             lane_jitter_m=a.lane_jitter_m, heading_std_deg=a.heading_std_deg,
                             states=load_states(a.states) if a.states else None, states_p=a.states_p,
                             y_steps=Y_GRIDS[a.y_grid], mirror_p=a.mirror_p,
                             lane_width_m=a.lane_widths())
        return torch.utils.data.DataLoader(ds, batch_size=None, num_workers=a.workers,
                                           prefetch_factor=4 if a.workers else None,
                                           persistent_workers=False, pin_memory=self.device.type == "cuda",
                                           generator=torch.Generator().manual_seed(a.seed))

    def losses(self, batch: dict) -> tuple[torch.Tensor, dict]:
        a, model = self.args, self.model
        images = model.normalise(batch["image"])
        aux = a.recipe.aux_loss
        if a.stage == "2":
            gen = torch.Generator().manual_seed(a.seed * 1_000_003 + self.step)
            h, phi = perturbed_pose(batch["h"], batch["phi"], a, gen)
            if a.stage1_pose_p > 0:
                h, phi = self.stage1_pose(images, h, phi, gen)
            x_shift = None
            if a.shift_m > 0:
                x_shift = ((torch.rand(h.shape[0], generator=gen) * 2 - 1) * a.shift_m).to(h.device)
                batch = shifted_targets(batch, x_shift)
            lanes2, _ = model.stage2_from(images, None, h, phi, aux=aux, x_shift=x_shift)
            l2 = self.crit.stage2(lanes2, batch)
            return total(l2, self.weights), {f"s2_{k}": v for k, v in l2.items()}
        o = model(images, run_stage2=a.stage == "joint", detach_pose=not a.joint_pose_grad, aux=aux)
        l1 = self.crit.stage1(o.stage1, o.height, o.pitch, batch)
        logs = {f"s1_{k}": v for k, v in l1.items()}
        loss = total(l1, self.weights)
        if a.stage == "joint":
            l2 = self.crit.stage2(o.stage2, batch)
            logs.update({f"s2_{k}": v for k, v in l2.items()})
            loss = loss + total(l2, self.weights)
        return loss, logs

    @torch.no_grad()
    def stage1_pose(self, images: torch.Tensor, h: torch.Tensor, phi: torch.Tensor, gen: torch.Generator):
        """``(h, phi)`` with stage 1's own estimate in place on a share ``--stage1-pose-p`` of the
        frames (stage 1 runs on those frames only, in eval mode: its batch norms keep their
        statistics)."""
        on = torch.rand(h.shape[0], generator=gen) < self.args.stage1_pose_p
        if not bool(on.any()):
            return h, phi
        idx = on.nonzero().squeeze(1).to(h.device)
        stage1 = self.model.stage1
        was = stage1.training
        stage1.eval()
        try:
            _, (ph, pphi), _ = stage1(images.index_select(0, idx))
        finally:
            stage1.train(was)
        return h.index_copy(0, idx, ph.to(h.dtype)), phi.index_copy(0, idx, pphi.to(phi.dtype))

    def train_step(self, batch: dict) -> tuple[float, dict]:
        a = self.args
        batch = {k: v.to(self.device, non_blocking=True) for k, v in batch.items()}
        amp_dtype = torch.float16 if self.device.type == "cuda" else torch.bfloat16
        with torch.autocast(self.device.type, dtype=amp_dtype, enabled=a.amp):
            loss, logs = self.losses(batch)
        self.opt.zero_grad(set_to_none=True)
        if self.scaler is not None:
            self.scaler.scale(loss).backward()
            self.scaler.unscale_(self.opt)
            torch.nn.utils.clip_grad_norm_(self.trained.parameters(), self.args.recipe.clip)
            self.scaler.step(self.opt)
            self.scaler.update()
        else:
            loss.backward()
            torch.nn.utils.clip_grad_norm_(self.trained.parameters(), self.args.recipe.clip)
            self.opt.step()
        self.sched.step()
        self.step += 1
        return loss.item(), logs

    def save(self) -> None:
        checkpoint.save_training(self.ckpt_path, self.model, self.opt, self.sched, self.step,
                                 dataclasses.asdict(self.args))

    def run(self) -> Path:
        a = self.args
        val = validation_set(a.val_frames)
        log_path = self.out / "log.csv"
        fh = open(log_path, "a", newline="")
        writer = None
        t_start = t_ckpt = time.time()
        bar = tqdm(total=a.steps, initial=self.step, desc=f"train clgo stage {a.stage}")
        try:
            for batch in self.loader():
                if self.step >= a.steps or (a.stop_at and self.step >= a.stop_at):
                    break
                loss, logs = self.train_step(batch)
                bar.update(1)
                row = {"step": self.step, "stage": a.stage, "frames": self.step * a.batch, "loss": loss,
                       **{k: float(v.detach()) for k, v in logs.items() if "@" not in k},
                       "lr": self.sched.get_last_lr()[0], "elapsed_s": round(time.time() - t_start, 1)}
                if self.step % a.val_every == 0 or self.step == a.steps:
                    row.update(validate(self.model, self.crit, val, self.device))
                if self.step % 10 == 0 or "val_err_h_m" in row:
                    if writer is None:  # a resumed run keeps its log's columns (older logs lack newer keys)
                        fields = list(dict.fromkeys(list(row) + list(VAL_KEYS)))
                        if log_path.stat().st_size:
                            with open(log_path, newline="") as old:
                                fields = next(csv.reader(old))
                        writer = csv.DictWriter(fh, fieldnames=fields, extrasaction="ignore")
                        if log_path.stat().st_size == 0:
                            writer.writeheader()
                    writer.writerow(row)
                    fh.flush()
                    bar.set_postfix(loss=f"{loss:.3f}")
                now = time.time()
                timeout = a.max_minutes and now - t_start >= 60 * a.max_minutes
                if (now - t_ckpt >= 60 * a.ckpt_minutes or (a.ckpt_every and self.step % a.ckpt_every == 0)
                        or self.step == a.steps or self.step == a.stop_at or timeout):
                    self.save()
                    t_ckpt = now
                if timeout:
                    break
        finally:
            bar.close()
            fh.close()
        return self.ckpt_path


def train(args: Args) -> Path:
    return Trainer(args).run()


class _ApolloStream(torch.utils.data.IterableDataset):
    """Batches of an Apollo-format dataset in a seeded order per epoch; ``start`` is a batch index."""

    def __init__(self, ds, seed: int, start: int, batch: int, y_steps=Y_STEPS):
        self.ds, self.seed, self.start, self.batch, self.y_steps = ds, seed, start, batch, y_steps

    def __iter__(self):
        info = torch.utils.data.get_worker_info()
        w, W = (info.id, info.num_workers) if info else (0, 1)
        n = self.start + ((w - self.start) % W)
        while True:
            samples = []
            for i in range(n * self.batch, (n + 1) * self.batch):
                perm = np.random.default_rng([self.seed, i // len(self.ds)]).permutation(len(self.ds))
                samples.append(frame_to_sample(self.ds[int(perm[i % len(self.ds)])], self.y_steps))
            yield collate(samples)
            n += W


def export(args: Args) -> Path:
    """fp16 weights from the run's checkpoint; with ``--stage2-from``, stage 2 from that run's."""
    ck = Path(args.out) / "checkpoint.pt"
    if not args.stage2_from:
        return checkpoint.export_weights(ck, Path(args.export))
    return checkpoint.export_merged(ck, Path(args.stage2_from) / "checkpoint.pt", Path(args.export))


def main(argv=None) -> int:
    args = parse_args(argv)
    if args.export:
        path = export(args)
        print(f"wrote {path} ({os.path.getsize(path) / 1e6:.1f} MB)")
        return 0
    train(args)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
