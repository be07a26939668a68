"""CLGo's lane parametrisation and post-processing, on NumPy arrays (no torch: the ONNX Runtime
path of the detector runs without importing it).

Per query: ``X(Y) = X_SCALE * sum_r a_r y^r``, ``Z(Y) = sum_r b_r y^r`` with ``y = Y / Y_SCALE``
(r = 0..3), bounds ``t1 <= t2`` (in units of ``Y_SCALE``) and (no-lane, lane) logits.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

Y_SCALE = 100.0  # [m] lane polynomials take y = Y / Y_SCALE
X_SCALE = 10.0  # [m] predicted X coefficients are in units of X_SCALE
BOUND_MAX = 1.05  # lane bounds (Y / Y_SCALE) are squashed into (0, BOUND_MAX)
SAMPLE_STEP_M = 1.0  # [m] the detector's lanes are sampled every metre between their bounds
DEFAULT_WEIGHTS = Path(__file__).parent / "weights" / "clgo.pt"


def weights_path(weights: str | Path | None) -> Path:
    """The weights file ``weights`` names: None gives the default; a path that exists is taken as
    it is; else the bare name of a file shipped beside the default (``clgo_bends.pt``), so that an
    installed package's checkpoints need no site-packages path. Anything else is returned as given
    (the loader then names it in its error)."""
    if weights is None or str(weights) == "":
        return DEFAULT_WEIGHTS
    p = Path(weights)
    shipped = DEFAULT_WEIGHTS.parent / p.name
    return shipped if not p.exists() and p.name == str(weights) and shipped.is_file() else p


def lane_probabilities(logits: np.ndarray) -> np.ndarray:
    """softmax(logits)[..., 1], the lane probability of each query."""
    z = logits - logits.max(-1, keepdims=True)
    e = np.exp(z)
    return e[..., 1] / e.sum(-1)


def lanes_from_arrays(logits: np.ndarray, x_coef: np.ndarray, z_coef: np.ndarray, bounds: np.ndarray, b: int,
                      min_prob: float = 0.0) -> list:
    """Batch element ``b``'s queries (``[B, M, ...]`` arrays of a lane output) as
    :class:`perception.types.Lane3D`: each polynomial sampled every metre between its bounds (at
    least 1 m ahead, at most 150 m, at least 2 m long), in the ego ground frame, with its
    probability."""
    from ..types import Lane3D

    prob = lane_probabilities(np.asarray(logits[b], np.float32))
    xc, zc = np.asarray(x_coef[b], np.float32), np.asarray(z_coef[b], np.float32)
    keep = [m for m in range(prob.shape[0]) if not float(prob[m]) < min_prob]  # a NaN one is kept: check_lanes reports it
    if not keep:
        return []
    ys = []
    for m in keep:
        t1, t2 = (float(v) * Y_SCALE for v in bounds[b, m])
        t1, t2 = max(t1, 1.0), min(max(t2, t1 + 2.0), 150.0)
        y = np.arange(t1, t2 + 1e-6, SAMPLE_STEP_M, dtype=np.float32)
        ys.append(y if y.size >= 2 else np.array([t1, t2], np.float32))
    # every kept query's samples at once, the same float32 arithmetic as one query at a time
    y = np.concatenate(ys)
    of = np.repeat(np.arange(len(keep)), [len(v) for v in ys])
    powers = (y / np.float32(Y_SCALE))[:, None] ** np.arange(xc.shape[-1], dtype=np.float32)  # [K, R]
    X = (powers * xc[keep][of]).sum(-1) * np.float32(X_SCALE)
    Z = (powers * zc[keep][of]).sum(-1)
    points = np.split(np.stack([X, y, Z], -1).astype(np.float64), np.cumsum([len(v) for v in ys])[:-1])
    return [Lane3D(pts, float(prob[m])) for m, pts in zip(keep, points)]
