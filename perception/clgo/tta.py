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

    The mirrored view's lines are reflected back (``X -> -X``), then matched one to one with the
    frame's (Hungarian assignment on the mean ``|dX|`` over the first :data:`MATCH_NEAR_M` of the
    Y both lines cover; a pair is one line if that is below :data:`MATCH_MAX_M` and the two are
    nowhere :data:`MATCH_FAR_M` apart). A matched pair becomes one line with the mean polynomial,
    bounds and probability; an unmatched line keeps its polynomial at half its probability (the
    other view gives it none). Without the far-apart test, pairs that agree near and part far out
    cost the metric's F 2-4 points (round 33); with it, F rises above either view's alone."""
    out = {k: [] for k in ("logits", "x_coef", "z_coef", "bounds")}
    for b in range(arrays["logits"].shape[0]):
        p1 = lane_probabilities(np.asarray(arrays["logits"][b], np.float32))
        p2 = lane_probabilities(np.asarray(mirrored["logits"][b], np.float32))
        x1, x2 = np.asarray(arrays["x_coef"][b], np.float32), -np.asarray(mirrored["x_coef"][b], np.float32)
        z1, z2 = np.asarray(arrays["z_coef"][b], np.float32), np.asarray(mirrored["z_coef"][b], np.float32)
        b1, b2 = np.asarray(arrays["bounds"][b], np.float32), np.asarray(mirrored["bounds"][b], np.float32)
        pairs = _match(x1, b1, p1, x2, b2, p2)
        prob = np.concatenate([p1, p2]) / 2  # an unmatched line: the other view gives it none
        xc, zc, bd = np.concatenate([x1, x2]), np.concatenate([z1, z2]), np.concatenate([b1, b2])
        for i, j in pairs:  # the pair lives in slot i; its partner's slot M + j is emptied
            prob[i], prob[len(p1) + j] = (p1[i] + p2[j]) / 2, 0.0
            xc[i], zc[i], bd[i] = (x1[i] + x2[j]) / 2, (z1[i] + z2[j]) / 2, (b1[i] + b2[j]) / 2
        for k, v in (("logits", _logits(prob)), ("x_coef", xc), ("z_coef", zc), ("bounds", bd)):
            out[k].append(v)
    return {k: np.stack(v) for k, v in out.items()}


def _match(x1, b1, p1, x2, b2, p2) -> list[tuple[int, int]]:
    """The one-to-one pairs (i, j) of the two views' likely lines that are the same line."""
    i_idx, j_idx = np.flatnonzero(p1 >= MATCH_MIN_PROB), np.flatnonzero(p2 >= MATCH_MIN_PROB)
    if not len(i_idx) or not len(j_idx):
        return []
    lo = np.maximum(b1[i_idx, :1], b2[j_idx, :1].T) * Y_SCALE  # [I, J]: the Y both lines cover
    hi = np.minimum(b1[i_idx, 1:], b2[j_idx, 1:].T) * Y_SCALE
    y = lo[..., None] + np.arange(0.0, 150.0, 5.0)  # [I, J, K]
    inside = y <= hi[..., None]
    powers = (y / Y_SCALE)[..., None] ** np.arange(x1.shape[-1])  # [I, J, K, R]
    X1 = (powers * x1[i_idx][:, None, None]).sum(-1) * X_SCALE
    X2 = (powers * x2[j_idx][None, :, None]).sum(-1) * X_SCALE
    d = np.abs(X1 - X2)
    near = inside & (y - lo[..., None] <= MATCH_NEAR_M)
    n = near.sum(-1)
    cost = np.where(n > 0, (d * near).sum(-1) / np.maximum(n, 1), np.inf)
    cost[np.where(inside, d, 0.0).max(-1) >= MATCH_FAR_M] = np.inf  # one line near, two apart far out
    rows, cols = linear_sum_assignment(np.where(np.isfinite(cost), cost, 1e6))
    return [(int(i_idx[r]), int(j_idx[c])) for r, c in zip(rows, cols) if cost[r, c] < MATCH_MAX_M]
