"""CLGo losses: L_cam, L_3D (class + points + bounds), and the geometry constraints L_grd, L_img.

Each term is a method returning a dict (DETR's criterion); :data:`WEIGHTS` decides what is summed.
Auxiliary decoder-layer outputs (``LaneOutput.aux``) get their own matching and L_3D terms, keyed
``cls@0``, ``pts@0``, ... and weighted like the final layer's.
Units: points [m]; bounds in Y / 100 m; image points in u/W*10, v/H*10; pose: h [m], phi [rad].
"""
from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from clgo_env import geometry

from .data import Y_STEPS
from .matcher import HungarianMatcher
from .model import BOUND_MAX, LaneOutput, lane_points

A_CLS, A_PTS, A_BND = 1.0, 5.0, 5.0
#: weights of the summed terms (anything else in the dict is logged only)
#: pose weights: h in m, phi in rad (100 per m and 60 per rad: 1 per cm, ~1 per degree). The first
#: round's 5 and 10 left the pose far behind the lanes; 20 per m kept the height near a constant
#: guess (both A/Bs in docs/training.md)
WEIGHTS = {"cls": A_CLS, "pts": A_PTS, "bnd": A_BND, "cam_h": 100.0, "cam_phi": 60.0, "grd": 1.0, "img": A_PTS,
           "ghost": 0.0, "near": 0.0, "miss": 0.0}
#: the ghost cost (``--weights ghost=W``, off by default): a false line near the ego steers the car
#: where a false line far off does not, so an unmatched query whose near field (Y 5-30 m) lies
#: inside the ego corridor (|X| < GHOST_CORRIDOR_M) with no true line within GHOST_CLEAR_M pays
#: -log(1 - p) on top of the classification term
GHOST_CORRIDOR_M, GHOST_CLEAR_M = 1.3, 0.5
POINTS_GRIDS = ("all", "paper", "depth")
GHOST_NEAR_M = (5.0, 30.0)  # the Y range [m] whose samples place a would-be line (the paper's grid: 5-30 m)
#: the near-field cost (``--weights near=W``, off by default): the agents steer by the ego lane's
#: centre 5-20 m ahead, where the points term weighs a sample no more than one 80 m away; this one
#: adds |dX| over the samples at Y <= NEAR_Y_MAX_M of the true lines bounding the ego lane's
#: neighbourhood (|X| < EGO_LINE_M at Y = 10 m: the ego lane's own lines with the car up to 1.5 m off)
NEAR_Y_MAX_M, EGO_LINE_M = 20.0, 3.0
#: the missed-ego-line cost (``--weights miss=W``, off by default): a lost ego line at a bend's entry
#: throws the agent's centre by half a lane, where a lost line far off costs the F-score alone; the
#: query matched to a true line the near-field cost counts (:meth:`SetCriterion.near_mask`) pays
#: -log(p) on top of the classification term, whose no-lane weighting dilutes it among the queries
NO_LANE_WEIGHT = 0.4
MIN_RAY_DEPTH = 0.5  # [m] points closer than this below the camera height are left out of L_grd


BOUND_LOSSES = ("l1", "kl")
#: what a lane's far bound is trained to (``--bound-target``): ``"visible"``, the true line's last
#: visible Y within the top view's range (:func:`perception.clgo.data.lane_targets`); ``"reach"``,
#: that or, where the query's own line (gradient stopped) first leaves the true one by
#: :data:`REACH_M` or more beyond :data:`REACH_FROM_M`, the Y where it does (interpolated between
#: samples), whichever is nearer. The standard metric counts a detected line
#: only when 75 % of its samples lie within 1.5 m of the true one, so a line that runs on where it
#: is wrong fails however good its near part (an oracle trim of the shipped weights' lines at that
#: point, ``perception.clgo.compare``'s "F pred oracle ends", raises the fixed set's F pred
#: 76.6 -> 84.3; precision 72 -> 88 % and recall unchanged in an ad-hoc reading of the same cut);
#: ``reach`` teaches the bounds head where its own lines stop being right
BOUND_TARGETS = ("visible", "reach")
REACH_M, REACH_FROM_M = 1.5, 10.0


def reach(dist: torch.Tensor, valid: torch.Tensor, y: torch.Tensor, limit: float = REACH_M,
          start: float = REACH_FROM_M) -> torch.Tensor:
    """``[L]`` Y [m] where each line's distance ``dist [L, K]`` from its true line (over the ``valid``
    samples at the ascending depths ``y [K]``) first reaches ``limit`` at a depth of at least
    ``start``, linearly interpolated from the sample before; ``inf`` for a line that never does."""
    bad = valid & (dist >= limit) & (y >= start)[None]
    k = torch.where(bad.any(-1), bad.float().argmax(-1), torch.full_like(bad[:, 0], -1, dtype=torch.long))
    i = torch.arange(len(k), device=dist.device)
    kk = k.clamp(min=0)
    prev = (kk - 1).clamp(min=0)
    d1, d0 = dist[i, kk], dist[i, prev]
    ok = (kk > 0) & valid[i, prev] & (d0 < limit)
    frac = torch.where(ok, ((limit - d0) / (d1 - d0).clamp(min=1e-6)).clamp(0, 1), torch.ones_like(d1))
    y_at = torch.where(ok, y[prev] + frac * (y[kk] - y[prev]), y[kk])
    return torch.where(k >= 0, y_at, torch.full_like(y_at, float("inf")))


def depth_weights(y: torch.Tensor) -> torch.Tensor:
    """``[K]`` the depth [m] each of the ascending samples ``y [K]`` stands for: from the midpoint
    with the sample before to the midpoint with the sample after (the first and last reach their
    own Y). Averaged with these weights, an error along a line counts as the standard metric's
    evenly spaced 1 m samples count it, whatever the grid: on the paper's grid (3, 5, 10, ... 100 m)
    the 3-20 m stretch is 5 of 11 samples but 17 of the metric's 100."""
    mid = (y[1:] + y[:-1]) / 2
    return torch.cat([mid, y[-1:]]) - torch.cat([y[:1], mid])


class SetCriterion(nn.Module):
    """``bound_loss``: how the lane bounds are scored. ``"kl"`` (the default, chosen by an equal-frames
    A/B in docs/training.md): the KL divergence between Bernoulli(t / BOUND_MAX) and Bernoulli(target / BOUND_MAX),
    i.e. a soft-target cross-entropy on the bounds' logits less its minimum. Both are 0 at a perfect
    prediction; the KL's gradient on the logit is ``(t - target) / BOUND_MAX``, where the L1's is
    scaled by the sigmoid's slope and vanishes as the head saturates. ``"l1"``: |t - target| (the
    paper's L1). ``points_grid``: the Y samples the points term averages over: ``"all"`` of the
    targets' grid, or only the paper's (:data:`perception.clgo.data.Y_STEPS`), so that a denser
    grid's extra samples count in the near-field cost alone, or ``"depth"``: every sample of the
    grid, each weighted by the depth it stands for (:func:`depth_weights`). ``bound_target``: what
    the far bound is trained to (:data:`BOUND_TARGETS`)."""

    def __init__(self, K: geometry.Intrinsics, matcher: HungarianMatcher | None = None, bound_loss: str = "kl",
                 points_grid: str = "all", bound_target: str = "visible"):
        super().__init__()
        if bound_loss not in BOUND_LOSSES:
            raise ValueError(f"bound_loss must be one of {', '.join(BOUND_LOSSES)}, got {bound_loss!r}")
        if points_grid not in POINTS_GRIDS:
            raise ValueError(f"points_grid must be one of {', '.join(POINTS_GRIDS)}, got {points_grid!r}")
        if bound_target not in BOUND_TARGETS:
            raise ValueError(f"bound_target must be one of {', '.join(BOUND_TARGETS)}, got {bound_target!r}")
        self.bound_loss, self.points_grid, self.bound_target = bound_loss, points_grid, bound_target
        self.K = K
        self.matcher = matcher or HungarianMatcher(A_CLS, A_PTS, A_BND)
        self.register_buffer("cls_weight", torch.tensor([NO_LANE_WEIGHT, 1.0]), persistent=False)
        self.register_buffer("paper_y", torch.tensor(Y_STEPS), persistent=False)

    @staticmethod
    def _gather(indices):
        b_idx = torch.cat([torch.full_like(q, b) for b, (q, _) in enumerate(indices)])
        q_idx = torch.cat([q for q, _ in indices])
        g_idx = torch.cat([g for _, g in indices])
        return b_idx, q_idx, g_idx

    def lane_losses(self, out: LaneOutput, targets: dict, indices) -> dict:
        """L_3D: classification over all queries, points and bounds over matched ones."""
        b, q, g = self._gather(indices)
        n_lanes = max(1, len(b))
        cls_t = torch.zeros(out.logits.shape[:2], dtype=torch.long, device=out.logits.device)
        cls_t[b, q] = 1
        loss_cls = F.cross_entropy(out.logits.flatten(0, 1), cls_t.flatten(), weight=self.cls_weight)
        X, Z = lane_points(out, targets["y"])
        valid = targets["valid"][b, g].float()
        on_grid = valid
        if self.points_grid == "paper":  # a denser grid's extra samples count in the near-field cost only
            y = targets["y"].reshape(-1)
            on_grid = valid * torch.isin(y, self.paper_y.to(y.dtype)).float()
        elif self.points_grid == "depth":  # each sample weighs the depth it stands for, as the metric's 1 m samples
            on_grid = valid * depth_weights(targets["y"].reshape(-1))
        dx = (X[b, q] - targets["xz"][b, g, :, 0]).abs()
        dz = (Z[b, q] - targets["xz"][b, g, :, 1]).abs()
        d = dx + dz
        loss_pts = ((d * on_grid).sum(-1) / on_grid.sum(-1).clamp(min=1)).sum() / n_lanes
        t = targets["bounds"][b, g]
        if self.bound_target == "reach":
            t = torch.stack([t[:, 0], torch.minimum(t[:, 1], reach(torch.hypot(dx, dz).detach(), targets["valid"][b, g],
                                                                   targets["y"].reshape(-1)) / 100.0)], -1)
        loss_bnd = self._bound_loss(out, t, b, q) / n_lanes
        ghost = self.ghost_mask(X, targets, cls_t > 0)
        logp = F.log_softmax(out.logits.float(), -1)  # [B, Q, 2]: no lane, lane
        loss_ghost = (-logp[..., 0] * ghost).sum() / out.logits.shape[0]
        near = valid * self.near_mask(targets, g, b)
        loss_near = ((dx * near).sum(-1) / near.sum(-1).clamp(min=1)).sum() / n_lanes
        loss_miss = (-logp[b, q, 1] * (near.sum(-1) > 0)).sum() / out.logits.shape[0]
        return {"cls": loss_cls, "pts": loss_pts, "bnd": loss_bnd, "ghost": loss_ghost, "near": loss_near,
                "miss": loss_miss}

    @staticmethod
    def near_mask(targets: dict, g: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
        """``[L, K]``: the samples the near-field cost counts for the matched true lines ``(b, g)``:
        Y <= :data:`NEAR_Y_MAX_M` on lines within :data:`EGO_LINE_M` of the car at Y = 10 m."""
        y = targets["y"].reshape(-1)
        i10 = int(torch.argmin((y - 10.0).abs()))
        ego = targets["xz"][b, g, i10, 0].abs() < EGO_LINE_M  # [L]
        return (ego[:, None] & (y <= NEAR_Y_MAX_M)[None]).float()

    @staticmethod
    def ghost_mask(X: torch.Tensor, targets: dict, matched: torch.Tensor) -> torch.Tensor:
        """``[B, Q]``: the queries that would be ghosts if they were lines: not matched, their mean
        near-field X inside the ego corridor, no true lane within :data:`GHOST_CLEAR_M` there."""
        with torch.no_grad():
            y = targets["y"].reshape(-1)
            near = (y >= GHOST_NEAR_M[0]) & (y <= GHOST_NEAR_M[1])
            xq = X[..., near]  # [B, Q, k]
            xg = targets["xz"][..., near, 0]  # [B, G, k]
            vg = (targets["valid"][..., near] & targets["lane_mask"][..., None]).float()
            d = (xq[:, :, None] - xg[:, None]).abs()  # [B, Q, G, k]
            d = (d * vg[:, None]).sum(-1) / vg[:, None].sum(-1).clamp(min=1)
            d = torch.where(vg.sum(-1)[:, None] > 0, d, torch.full_like(d, float("inf")))
            clear = d.amin(-1) > GHOST_CLEAR_M if d.shape[-1] else torch.ones_like(matched)
            return (~matched & (xq.mean(-1).abs() < GHOST_CORRIDOR_M) & clear).float()

    def _bound_loss(self, out: LaneOutput, t: torch.Tensor, b, q) -> torch.Tensor:
        if self.bound_loss == "l1":
            return (out.bounds[b, q] - t).abs().sum()
        if out.bound_logits is None:
            raise ValueError("bound_loss='kl' needs the lane output's bound_logits (LaneHead sets them)")
        y = (t / BOUND_MAX).clamp(1e-4, 1 - 1e-4)
        z = out.bound_logits[b, q].float()
        entropy = -(y * y.log() + (1 - y) * torch.log1p(-y))
        return (F.binary_cross_entropy_with_logits(z, y, reduction="none") - entropy).sum()

    def pose_losses(self, h, phi, targets: dict) -> dict:
        eh = (h - targets["h"]).abs()
        ep = (phi - targets["phi"]).abs()
        return {"cam_h": eh.mean(), "cam_phi": ep.mean(), "err_h_m": eh.mean().detach(),
                "err_phi_deg": torch.rad2deg(ep).mean().detach()}

    def geometry_losses(self, out: LaneOutput, h, phi, targets: dict, indices) -> dict:
        """L_grd (flat ground via the exact G) and L_img (image via H o G), predicted pose vs GT pose."""
        b, q, g = self._gather(indices)
        n_lanes = max(1, len(b))
        if len(b) == 0:
            zero = h.sum() * 0
            return {"grd": zero, "img": zero}
        X, Z = lane_points(out, targets["y"])
        Y = targets["y"].expand(len(b), -1)
        pred = torch.stack([X[b, q], Y, Z[b, q]], -1)  # [L, K, 3]
        gt = torch.stack([targets["xz"][b, g, :, 0], Y, targets["xz"][b, g, :, 1]], -1)
        hp, pp = h[b][:, None], phi[b][:, None]
        hg, pg = targets["h"][b][:, None], targets["phi"][b][:, None]
        _, czp = geometry.camera_centre(hp, pp)
        _, czg = geometry.camera_centre(hg, pg)
        valid = targets["valid"][b, g] & ((czg - gt[..., 2]) > MIN_RAY_DEPTH) & ((czp - pred[..., 2]) > MIN_RAY_DEPTH)
        valid = valid.float()
        nv = valid.sum(-1).clamp(min=1)
        # clamp Z into the safe range so masked-out points cannot produce inf/nan gradients
        pred_safe = torch.cat([pred[..., :2], torch.minimum(pred[..., 2:], czp[..., None] - MIN_RAY_DEPTH)], -1)
        gp = geometry.flat_ground(pred_safe, hp, pp)
        with torch.no_grad():
            gg = geometry.flat_ground(gt, hg, pg)
        gg = torch.where(valid[..., None] > 0, gg, gp.detach())
        loss_grd = (((gp - gg).abs().sum(-1) * valid).sum(-1) / nv).sum() / n_lanes
        Hp = geometry.homography_ground_to_image(h[b], phi[b], self.K)
        Hg = geometry.homography_ground_to_image(targets["h"][b], targets["phi"][b], self.K)
        up = geometry.apply_homography(Hp, gp)
        ug = geometry.apply_homography(Hg, gg)
        scale = torch.tensor([10.0 / self.K.width, 10.0 / self.K.height], dtype=up.dtype, device=up.device)
        loss_img = ((((up - ug) * scale).abs().sum(-1) * valid).sum(-1) / nv).sum() / n_lanes
        return {"grd": loss_grd, "img": loss_img}

    def aux_losses(self, out: LaneOutput, targets: dict) -> dict:
        losses = {}
        for i, a in enumerate(out.aux):
            losses.update({f"{k}@{i}": v for k, v in self.lane_losses(a, targets, self.matcher(a, targets)).items()})
        return losses

    def stage1(self, out: LaneOutput, h, phi, targets: dict) -> dict:
        idx = self.matcher(out, targets)
        losses = self.lane_losses(out, targets, idx)
        losses.update(self.pose_losses(h, phi, targets))
        losses.update(self.geometry_losses(out, h, phi, targets, idx))
        losses.update(self.aux_losses(out, targets))
        return losses

    def stage2(self, out: LaneOutput, targets: dict) -> dict:
        losses = self.lane_losses(out, targets, self.matcher(out, targets))
        losses.update(self.aux_losses(out, targets))
        return losses

    @torch.no_grad()
    def lane_metrics(self, out: LaneOutput, targets: dict, threshold: float = 0.5) -> dict:
        """Diagnostics of a lane output against its targets: ``pts`` = mean ``|dX| + |dZ|`` [m] of the
        matched queries over their valid samples (``pts_near``: over the samples at Y <= 20 m); ``precision`` / ``recall`` of ``p >= threshold``
        (a positive query counts as right when it is matched to a GT lane); ``ghosts`` = positive
        queries per frame that :meth:`ghost_mask` calls ghosts; ``end_m`` = mean
        ``|far end - target far end|`` [m] of the matched queries (an overlong lane fails the metric's
        precision test however well it fits)."""
        b, q, g = self._gather(self.matcher(out, targets))
        X, Z = lane_points(out, targets["y"])
        valid = targets["valid"][b, g].float()
        d = (X[b, q] - targets["xz"][b, g, :, 0]).abs() + (Z[b, q] - targets["xz"][b, g, :, 1]).abs()
        pts = float(((d * valid).sum(-1) / valid.sum(-1).clamp(min=1)).mean()) if len(b) else float("nan")
        near = valid * (targets["y"] <= 20.0).float()
        pts_near = float((d * near).sum() / near.sum().clamp(min=1)) if len(b) else float("nan")
        positive = out.prob >= threshold
        hits = int(positive[b, q].sum())
        end = float((out.bounds[b, q, 1] - targets["bounds"][b, g, 1]).abs().mean() * 100) if len(b) else float("nan")
        matched = torch.zeros_like(positive)
        matched[b, q] = True
        ghosts = self.ghost_mask(X, targets, matched) * positive.float()
        return {"pts": pts, "pts_near": pts_near, "end_m": end, "precision": hits / max(1, int(positive.sum())),
                "recall": hits / max(1, int(targets["lane_mask"].sum())),
                "ghosts": float(ghosts.sum()) / max(1, positive.shape[0])}


def total(losses: dict, weights: dict = WEIGHTS) -> torch.Tensor:
    """The weighted sum; ``key@i`` (auxiliary layer ``i``) takes the weight of ``key``."""
    return sum(weights[k.split("@")[0]] * v for k, v in losses.items() if k.split("@")[0] in weights)
