"""Mirror test-time augmentation for CLGo: each frame is also seen mirrored left-right, and the two
views' lanes are merged.

A model trained on mirrored views (``--mirror-p``) has no reason to lean to one side, yet a given
checkpoint still does, by a few centimetres that change from checkpoint to checkpoint and from
road to road (docs/training.md, rounds 30-33). A lane keeper settles where the detected centre is
zero, so a lean of ``b`` moves the car by ``b / gain``. Seeing the frame mirrored too and averaging
cancels every lean that does not depend on which side the scene is on; a line one view sees and
the other does not keeps half its probability, which thins out ghosts.

The mirror is about the principal point's column (``u -> 2 cx - u``), so that it maps the ground's
``X`` to ``-X`` exactly; the camera has no roll and no yaw offset, so the pose is the same in both
views. NumPy and OpenCV only (the ONNX Runtime path of the detector runs without torch).
"""
from __future__ import annotations

import cv2
import numpy as np
from scipy.optimize import linear_sum_assignment

from clgo_env import geometry

from .lanes import X_SCALE, Y_SCALE, lane_probabilities

#: [m] two views' lines are compared over this much of the Y both cover, from its near end (the
#: near part, where a line's two readings agree best)...
MATCH_NEAR_M = 15.0
#: [m] ... and are one line if their mean |dX| there is below this (under half a lane width)...
MATCH_MAX_M = 1.0
#: [m] ... and if they are nowhere farther apart than this (the metric's match distance)
MATCH_FAR_M = 1.5
#: queries below this probability in both views are not matched (they are no-lane slots)
MATCH_MIN_PROB = 0.05
#: [m] two lines of one view nearer each other than this (mean |dX| over the near Y both cover)
#: cannot both be lane lines: no lane is that narrow...
SPLIT_SPACING_M = 2.0
#: [m] ... and when both lie within this of one line of the other view, that view saw one line and
#: this view split it in two, one either side or both to one side of it
SPLIT_NEAR_M = 1.5
#: [m] ... unless one of the two lies within this of it: then that one is the line (the other a
#: ghost beside it) and matching handles them
SPLIT_AGREE_M = 0.25
#: the split lines' probability must be at least this (likely lines), or nothing is split
SPLIT_MIN_PROB = 0.3


def mirror_image(image: np.ndarray) -> np.ndarray:
    """``image`` (H x W x C) mirrored about the column of the principal point of the camera of its
    size (:meth:`clgo_env.geometry.Intrinsics.apollo`); a plain ``image[:, ::-1]`` mirrors about
    ``(W - 1) / 2``, one pixel off at ``cx = W / 2`` (1.6 cm at 8 m)."""
    h, w = image.shape[:2]
    cx = geometry.Intrinsics.apollo(h, w).cx
    flip = np.array([[-1.0, 0.0, 2.0 * cx], [0.0, 1.0, 0.0]])
    return cv2.warpAffine(image, flip, (w, h), flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
                          borderMode=cv2.BORDER_REPLICATE)


def _logits(p: np.ndarray) -> np.ndarray:
    """(no-lane, lane) logits whose softmax gives lane probability ``p``."""
    p = np.clip(p, 1e-6, 1 - 1e-6)
    return np.stack([np.zeros_like(p), np.log(p) - np.log1p(-p)], -1).astype(np.float32)


def merge_mirrored(arrays: dict, mirrored: dict) -> dict:
    """One set of lane outputs from a frame's (``arrays``) and its mirror image's (``mirrored``),
    both ``{logits, x_coef, z_coef, bounds}`` of shape ``[B, M, ...]``; returns ``[B, 2M, ...]``.

    The mirrored view's lines are reflected back (``X -> -X``). First, splits: where one view has
    two likely lines nearer each other than :data:`SPLIT_SPACING_M` (no lane is that narrow) and
    both within :data:`SPLIT_NEAR_M` of one line of the other view, that view split the line in
    two (unless one of them agrees with it within :data:`SPLIT_AGREE_M`: a line and a ghost); the
    other view's line is kept at its own probability and the two split ones are dropped (averaged
    with either, it would land between the truth and a wrong line). Then the remaining
    lines are matched one to one (Hungarian assignment on the mean ``|dX|`` over the first
    :data:`MATCH_NEAR_M` of the Y both lines cover; a pair is one line if that is below
    :data:`MATCH_MAX_M` and the two are nowhere :data:`MATCH_FAR_M` apart). A matched pair
    becomes one line with the mean polynomial, bounds and probability; an unmatched line keeps its
    polynomial at half its probability (the other view gives it none). Without the far-apart test,
    pairs that agree near and part far out cost the metric's F 2-4 points (round 33); with it, F
    rises above either view's alone."""
    out = {k: [] for k in ("logits", "x_coef", "z_coef", "bounds")}
    for b in range(arrays["logits"].shape[0]):
        p1 = lane_probabilities(np.asarray(arrays["logits"][b], np.float32))
        p2 = lane_probabilities(np.asarray(mirrored["logits"][b], np.float32))
        x1, x2 = np.asarray(arrays["x_coef"][b], np.float32), -np.asarray(mirrored["x_coef"][b], np.float32)
        z1, z2 = np.asarray(arrays["z_coef"][b], np.float32), np.asarray(mirrored["z_coef"][b], np.float32)
        b1, b2 = np.asarray(arrays["bounds"][b], np.float32), np.asarray(mirrored["bounds"][b], np.float32)
        prob = np.concatenate([p1, p2]) / 2  # an unmatched line: the other view gives it none
        m = len(p1)
        kept1, kept2, drop1, drop2 = _splits(x1, b1, p1, x2, b2, p2)
        for j in kept2:
            prob[m + j] = p2[j]
        for i in kept1:
            prob[i] = p1[i]
        prob[list(drop1)] = 0.0
        prob[[m + j for j in drop2]] = 0.0
        free1, free2 = p1.copy(), p2.copy()
        free1[list(kept1 | drop1)] = 0.0
        free2[list(kept2 | drop2)] = 0.0
        pairs = _match(x1, b1, free1, x2, b2, free2)
        xc, zc, bd = np.concatenate([x1, x2]), np.concatenate([z1, z2]), np.concatenate([b1, b2])
        for i, j in pairs:  # the pair lives in slot i; its partner's slot M + j is emptied
            prob[i], prob[m + j] = (p1[i] + p2[j]) / 2, 0.0
            xc[i], zc[i], bd[i] = (x1[i] + x2[j]) / 2, (z1[i] + z2[j]) / 2, (b1[i] + b2[j]) / 2
        for k, v in (("logits", _logits(prob)), ("x_coef", xc), ("z_coef", zc), ("bounds", bd)):
            out[k].append(v)
    return {k: np.stack(v) for k, v in out.items()}


def _distances(xa, ba, xb, bb) -> tuple[np.ndarray, np.ndarray]:
    """For every line of ``a`` against every line of ``b`` (coefficients and bounds, normalised):
    the mean ``|dX|`` [m] over the first :data:`MATCH_NEAR_M` of the Y both cover (inf where they
    share none) and the largest ``|dX|`` over all of it; both ``[A, B]``."""
    lo = np.maximum(ba[:, :1], bb[:, :1].T) * Y_SCALE  # [A, B]: the Y both lines cover
    hi = np.minimum(ba[:, 1:], bb[:, 1:].T) * Y_SCALE
    y = lo[..., None] + np.arange(0.0, 150.0, 5.0)  # [A, B, K]
    inside = y <= hi[..., None]
    t = y / Y_SCALE
    c = np.asarray(xa, float)[:, None, :] - np.asarray(xb, float)[None, :, :]  # [A, B, R]: the difference's coefficients
    d = c[..., -1:]
    for r in range(c.shape[-1] - 2, -1, -1):  # Horner: no [A, B, K, R] powers
        d = d * t + c[..., r:r + 1]
    d = np.abs(d) * X_SCALE
    near = inside & (y - lo[..., None] <= MATCH_NEAR_M)
    n = near.sum(-1)
    mean = np.where(n > 0, (d * near).sum(-1) / np.maximum(n, 1), np.inf)
    return mean, np.where(inside, d, 0.0).max(-1)


def _split_by(xs, bs, ps, xo, bo, po) -> tuple[set, set]:
    """Lines of the other view (``o``) that view ``s`` split in two, and those split lines of ``s``."""
    s_idx, o_idx = np.flatnonzero(ps >= SPLIT_MIN_PROB), np.flatnonzero(po >= SPLIT_MIN_PROB)
    kept, dropped = set(), set()
    if len(s_idx) < 2 or not len(o_idx):
        return kept, dropped
    spacing, _ = _distances(xs[s_idx], bs[s_idx], xs[s_idx], bs[s_idx])
    own, _ = _distances(xo[o_idx], bo[o_idx], xo[o_idx], bo[o_idx])
    np.fill_diagonal(own, np.inf)
    near, _ = _distances(xs[s_idx], bs[s_idx], xo[o_idx], bo[o_idx])  # [S, O]
    for c in range(len(o_idx)):
        if own[c].min() < SPLIT_SPACING_M:  # the other view is not sure of its one line either
            continue
        close = np.flatnonzero(near[:, c] < SPLIT_NEAR_M)
        for a_, b_ in ((a, b) for a in close for b in close if a < b):
            if spacing[a_, b_] < SPLIT_SPACING_M and min(near[a_, c], near[b_, c]) >= SPLIT_AGREE_M:
                kept.add(int(o_idx[c]))
                dropped.update((int(s_idx[a_]), int(s_idx[b_])))
    return kept, dropped


def _splits(x1, b1, p1, x2, b2, p2) -> tuple[set, set, set, set]:
    """(lines of view 1 kept whole, of view 2 kept whole, of view 1 dropped, of view 2 dropped)."""
    kept2, drop1 = _split_by(x1, b1, p1, x2, b2, p2)
    kept1, drop2 = _split_by(x2, b2, p2, x1, b1, p1)
    clash = (kept1 & drop1) | (kept2 & drop2)  # a line both kept and dropped: leave it to matching
    return kept1 - clash, kept2 - clash, drop1 - clash, drop2 - clash


def _match(x1, b1, p1, x2, b2, p2) -> list[tuple[int, int]]:
    """The one-to-one pairs (i, j) of the two views' likely lines that are the same line."""
    i_idx, j_idx = np.flatnonzero(p1 >= MATCH_MIN_PROB), np.flatnonzero(p2 >= MATCH_MIN_PROB)
    if not len(i_idx) or not len(j_idx):
        return []
    cost, far = _distances(x1[i_idx], b1[i_idx], x2[j_idx], b2[j_idx])
    cost[far >= MATCH_FAR_M] = np.inf  # one line near, two apart far out
    rows, cols = linear_sum_assignment(np.where(np.isfinite(cost), cost, 1e6))
    return [(int(i_idx[r]), int(j_idx[c])) for r, c in zip(rows, cols) if cost[r, c] < MATCH_MAX_M]
