"""The standard 3D-lane metric of the Apollo 3D Lane Synthetic benchmark (Gen-LaneNet's), as
specified step by step in ``docs/metric.md``, plus camera-pose errors.

Pure functions over arrays (:func:`frame_pair_stats`, :func:`frame_result`, :func:`summarise`)
and a file-level API over Apollo-format JSON lines (:func:`evaluate_records`, :func:`evaluate_files`).

Tie rules (the only places where results may differ from the reference implementation):

* **Assignment**: the minimum-cost assignment of maximum cardinality on the integer costs is
  solved by :func:`scipy.optimize.linear_sum_assignment` on the ``[n_gt, n_pred]`` matrix (rows:
  GT lanes in file order, columns: predictions above the threshold in file order); among equal-cost
  assignments the one SciPy returns is used (deterministic for a given matrix). The reference
  solves it as a min-cost flow (OR-tools), which may pick another among tied optima; F, R and P
  are unaffected on tie-free data.
* **AP sorting**: the 21 (R, P) pairs — (1, 0), the 19 thresholds in increasing order, (0, 1) — are
  sorted by recall ascending with a *stable* sort (mergesort), so tied recalls keep that order;
  precision is then interpolated linearly (``searchsorted`` left, as ``scipy.interpolate.interp1d``).

Where this evaluator departs from the reference on purpose (``docs/metric.md``): a prediction with
a NaN or infinite coordinate or probability is an error naming the record (the reference silently
turns its errors into NaN); AP is 0 for a detector that predicts nothing at any threshold (the
reference's interpolation gives 0.5); a malformed ground truth is an error naming the record.
Centre lines are reported at the lane lines' best threshold, as the reference does.

Quirks kept on purpose (they are in the published numbers): a GT lane with 10 < |x| < 30 counts in
nGT but can never match; a matched lane ending before y = 40 m gets the 1.5 m far penalty; the
per-pair x/z errors are kept whether or not the 75 % tests pass.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import linear_sum_assignment

Y_SAMPLES = np.linspace(3, 103, 100, endpoint=False)  # 3, 4, ..., 102
X_MIN, X_MAX = -10.0, 10.0
DIST_TH = 1.5
RATIO_TH = 0.75
NEAR_IDX = int(np.flatnonzero(Y_SAMPLES > 40)[0])  # 38: samples with y <= 40 are "near"
THRESHOLDS = np.linspace(0.05, 0.95, 19)


# ---------------------------------------------------------------------------------------------
# Per lane and per frame
# ---------------------------------------------------------------------------------------------
def _sort_and_search(y: np.ndarray, v: np.ndarray, q: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``y`` and ``v`` sorted stably by ``y`` where it is not increasing already (as every true lane
    is), and for each of ``q`` the index of the segment ``[idx - 1, idx]`` it interpolates on (the
    end segments outside)."""
    if not (len(y) >= 2 and np.all(y[1:] > y[:-1])):
        order = np.argsort(y, kind="mergesort")
        y, v = y[order], v[order]
    return y, v, np.clip(np.searchsorted(y, q, side="left"), 1, len(y) - 1)


def _interp_extrap(y: np.ndarray, v: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Linear interpolation of ``v(y)`` at ``q``, extrapolating with the end segments
    (:func:`_sort_and_search`); ``v`` is ``[N]`` or ``[N, k]``, its columns interpolated together
    (one search for the lane's x and z)."""
    y, v, idx = _sort_and_search(y, v, q)
    y0, v0 = y[idx - 1], v[idx - 1]
    with np.errstate(divide="ignore", invalid="ignore"):
        w = (q - y0) / (y[idx] - y0)
        return v0 + (w if v.ndim == 1 else w[:, None]) * (v[idx] - v0)


def _checked(lane) -> np.ndarray:
    lane = np.asarray(lane, float)
    if lane.ndim != 2 or lane.shape[0] < 2 or lane.shape[1] not in (2, 3):
        raise ValueError(f"a lane needs >= 2 points of [x, y] or [x, y, z], got shape {lane.shape}")
    return lane


def resample_lane(lane: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``lane [N, 2|3]`` (x, y[, z]) -> x, z at :data:`Y_SAMPLES` and the sample visibility
    (``X_MIN <= x <= X_MAX`` and within the lane's own [min y, max y]). One lane at a time, the
    reference that :func:`resample_lanes` (a frame's lanes at once) equals bit for bit (tested)."""
    lane = _checked(lane)
    y = lane[:, 1]
    xz = _interp_extrap(y, lane[:, 0::2] if lane.shape[1] == 3 else lane[:, 0], Y_SAMPLES)
    x_s, z_s = (xz[:, 0], xz[:, 1]) if xz.ndim == 2 else (xz, np.zeros(len(Y_SAMPLES)))
    vis = (x_s >= X_MIN) & (x_s <= X_MAX) & (Y_SAMPLES >= y.min()) & (Y_SAMPLES <= y.max())
    return x_s, z_s, vis


def resample_lanes(lanes) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """:func:`resample_lane` of every lane, the arithmetic of all of them at once (a frame holds a
    dozen lines of different lengths: one search a lane, then one interpolation over the lanes
    laid end to end); the same numbers as lane by lane."""
    arrays = [_checked(l) for l in lanes]
    if not arrays:
        return []
    ys, vs, ks, start = [], [], [], 0
    for lane in arrays:
        y, v = lane[:, 1], np.zeros((len(lane), 2))
        v[:, 0] = lane[:, 0]
        if lane.shape[1] == 3:
            v[:, 1] = lane[:, 2]
        y, v, k = _sort_and_search(y, v, Y_SAMPLES)
        ks.append(k + start)
        ys.append(y)
        vs.append(v)
        start += len(y)
    y, v, k = np.concatenate(ys), np.concatenate(vs), np.stack(ks)  # k: [L, samples] into the lanes end to end
    y0, v0 = y[k - 1], v[k - 1]
    with np.errstate(divide="ignore", invalid="ignore"):
        w = (Y_SAMPLES - y0) / (y[k] - y0)
        xz = v0 + w[:, :, None] * (v[k] - v0)
    y_min = np.array([a.min() for a in ys])[:, None]  # NaN in a lane with a NaN depth, as lane by lane
    y_max = np.array([a.max() for a in ys])[:, None]
    vis = (xz[:, :, 0] >= X_MIN) & (xz[:, :, 0] <= X_MAX) & (Y_SAMPLES >= y_min) & (Y_SAMPLES <= y_max)
    return [(xz[r, :, 0], xz[r, :, 1] if a.shape[1] == 3 else np.zeros(len(Y_SAMPLES)), vis[r])
            for r, a in enumerate(arrays)]


def prepare_gt(lanes, visibility) -> list[np.ndarray]:
    """docs/metric.md, step 1: visible points, y-overlap with the samples, range pruning."""
    out = []
    for k, lane in enumerate(lanes):
        lane = np.asarray(lane, float).reshape(-1, 3)
        if visibility is not None:
            lane = lane[np.asarray(visibility[k], float) > 0]
        if len(lane) < 2 or not (lane[0, 1] < Y_SAMPLES[-1] and lane[-1, 1] > Y_SAMPLES[0]):
            continue
        keep = (lane[:, 1] > 0) & (lane[:, 1] < 200) & (lane[:, 0] > 3 * X_MIN) & (lane[:, 0] < 3 * X_MAX)
        lane = lane[keep]
        if len(lane) >= 2:
            out.append(lane)
    return out


@dataclass
class PairStats:
    """All GT x prediction comparisons of one frame (predictions unfiltered)."""

    n_gt: int
    gt_vis_count: np.ndarray  # [G]
    pred_vis_count: np.ndarray  # [P]
    n_match: np.ndarray  # [G, P]
    cost: np.ndarray  # [G, P] int
    errors: np.ndarray  # [G, P, 4] x near, x far, z near, z far


def frame_pair_stats(pred_lanes, gt_lanes, gt_visibility=None) -> PairStats:
    gts = prepare_gt(gt_lanes, gt_visibility)
    G, P = len(gts), len(pred_lanes)
    g, p = resample_lanes(gts), resample_lanes(pred_lanes)
    n_match = np.zeros((G, P))
    cost = np.zeros((G, P), dtype=np.int64)
    errors = np.zeros((G, P, 4))
    if G and P:  # every GT x prediction pair at once: [G, P, samples]
        gx, gz, gv = (np.stack(a)[:, None] for a in zip(*g))
        px, pz, pv = (np.stack(a)[None] for a in zip(*p))
        with np.errstate(invalid="ignore"):
            dx, dz = np.abs(gx - px), np.abs(gz - pz)
            d = np.sqrt(dx ** 2 + dz ** 2)
        both = gv & pv
        d[~both] = DIST_TH
        n_match = np.sum(d < DIST_TH, axis=-1).astype(float)
        cost = np.trunc(np.sum(d, axis=-1)).astype(np.int64)
        for r, sl in enumerate((slice(0, NEAR_IDX), slice(NEAR_IDX, None))):
            nb = both[..., sl].sum(axis=-1)
            with np.errstate(divide="ignore", invalid="ignore"):
                errors[..., r] = np.where(nb > 0, np.where(both[..., sl], dx[..., sl], 0.0).sum(axis=-1) / nb, DIST_TH)
                errors[..., 2 + r] = np.where(nb > 0, np.where(both[..., sl], dz[..., sl], 0.0).sum(axis=-1) / nb, DIST_TH)
    gvc = np.array([v.sum() for _, _, v in g], float)
    pvc = np.array([v.sum() for _, _, v in p], float)
    return PairStats(G, gvc, pvc, n_match, cost, errors)


def matched_pairs(stats: PairStats, keep: np.ndarray) -> list[tuple[int, int]]:
    """``(gt, prediction)`` index pairs of the minimum-cost assignment among the predictions
    ``keep``, without the pairs whose cost reaches the no-match bound."""
    cols = np.flatnonzero(keep)
    if not stats.n_gt or not len(cols):
        return []
    cost = stats.cost[:, cols]
    rows, cc = linear_sum_assignment(cost)
    return [(int(i), int(cols[jj])) for i, jj in zip(rows, cc) if cost[i, jj] < DIST_TH * len(Y_SAMPLES)]


def frame_result(stats: PairStats, keep: np.ndarray) -> tuple[int, int, int, int, list]:
    """Counts ``(r, p, n_gt, n_pred)`` and the matched pairs' errors for the predictions ``keep``."""
    r = p = 0
    errs = []
    for i, j in matched_pairs(stats, keep):
        with np.errstate(divide="ignore", invalid="ignore"):
            if stats.n_match[i, j] / stats.gt_vis_count[i] >= RATIO_TH:
                r += 1
            if stats.n_match[i, j] / stats.pred_vis_count[j] >= RATIO_TH:
                p += 1
        errs.append(stats.errors[i, j])
    return r, p, stats.n_gt, int(np.count_nonzero(keep)), errs


# ---------------------------------------------------------------------------------------------
# Over a test set
# ---------------------------------------------------------------------------------------------
@dataclass
class Accumulator:
    """Pools per-threshold counts and errors over frames."""

    counts: np.ndarray = field(default_factory=lambda: np.zeros((len(THRESHOLDS), 4)))
    errors: list = field(default_factory=lambda: [[] for _ in THRESHOLDS])

    def add(self, pred_lanes, pred_prob, gt_lanes, gt_visibility=None) -> np.ndarray:
        """Pools one frame; returns its own counts ``[len(THRESHOLDS), 4]`` (matched true lanes,
        matched predictions, true lanes, predictions) per threshold."""
        pred_prob = np.asarray(pred_prob, float)
        if len(pred_prob) != len(pred_lanes):
            raise ValueError(f"{len(pred_lanes)} predicted lanes but {len(pred_prob)} probabilities")
        stats = frame_pair_stats(pred_lanes, gt_lanes, gt_visibility)
        frame = np.zeros((len(THRESHOLDS), 4))
        done: dict[bytes, tuple] = {}  # the thresholds give at most n_pred + 1 distinct sets: solve each once
        for t, th in enumerate(THRESHOLDS):
            keep = pred_prob > th
            key = keep.tobytes()
            if key not in done:
                done[key] = frame_result(stats, keep)
            r, p, ng, npred, errs = done[key]
            frame[t] = (r, p, ng, npred)
            self.errors[t].extend(errs)
        self.counts += frame
        return frame

    def summary(self) -> dict:
        return summarise(self.counts, self.errors)


#: what :func:`frame_breakdown` counts. True lines: ``gt_matched`` (recalled), ``gt_partial`` (a
#: prediction was assigned but under 75 % of the line's samples lie within 1.5 m of it),
#: ``gt_missed`` (no prediction assigned), ``gt_outside`` (no sample inside the lateral range: counted
#: in nGT, never matchable, a quirk of the reference). Predictions: ``pred_matched``, ``pred_partial``
#: (assigned, but under 75 % of its own samples within 1.5 m), ``pred_unassigned`` (a line where there
#: is none, or one too many). The partial predictions' visible samples: ``partial_close`` (within
#: 1.5 m of their true line), ``partial_off`` (1.5 m or more), ``partial_past_end`` (beyond the true
#: line's own depth range) and ``partial_out_of_range`` (where the true line has left |x| <= 10 m: a
#: bend's line that curves out of the range while the prediction runs on inside it). Besides these
#: counts, each frame lists ``bend_ratios``: :func:`bend_ratio` of its assigned pairs on bends
BREAKDOWN_KEYS = ("gt_matched", "gt_partial", "gt_missed", "gt_outside", "pred_matched", "pred_partial",
                  "pred_unassigned", "partial_close", "partial_off", "partial_past_end", "partial_out_of_range")


def judged_predictions(pred_lanes, stats: PairStats, gts: list[np.ndarray], keep: np.ndarray):
    """Per prediction ``keep`` (index order): ``(j, g, passes, samples)``: the true line ``g`` the
    assignment gave it (None: none), whether it passes the 75 % test, and for one that is assigned
    but fails, where its visible samples lie: ``{"close", "off", "past_end", "out_of_range"}`` (within
    1.5 m of the true line; off by more; beyond the true line's own depth range; where the true line
    has left |x| <= 10 m), else None. ``gts``: :func:`prepare_gt`'s lines, as ``stats`` was made from."""
    assigned = {j: g for g, j in matched_pairs(stats, keep)}
    for j in np.flatnonzero(keep):
        g = assigned.get(j)
        if g is None:
            yield j, None, False, None
            continue
        if stats.pred_vis_count[j] and stats.n_match[g, j] / stats.pred_vis_count[j] >= RATIO_TH:
            yield j, g, True, None
            continue
        gx, gz, gv = resample_lane(gts[g])
        px, pz, pv = resample_lane(np.asarray(pred_lanes[j], float))
        lane_y = gts[g][:, 1]
        in_depth = (Y_SAMPLES >= lane_y.min()) & (Y_SAMPLES <= lane_y.max())
        with np.errstate(invalid="ignore"):
            close = np.hypot(gx - px, gz - pz) < DIST_TH
        yield j, g, False, {"close": int(np.sum(pv & gv & close)), "off": int(np.sum(pv & gv & ~close)),
                            "past_end": int(np.sum(pv & ~in_depth)), "out_of_range": int(np.sum(pv & in_depth & ~gv))}


#: :func:`bend_ratio` reads a true line as bent where its fitted radius is at most this [m], and
#: needs this many common visible samples
BEND_MAX_RADIUS_M, BEND_MIN_SAMPLES = 1000.0, 10


def bend_ratio(pred_lane, gt: np.ndarray) -> float | None:
    """How much of a bent true line's curvature an assigned prediction carries: the ratio of their
    fitted ``x = a y^2 + b y + c`` curvature terms ``a`` over the samples where both are visible
    (``gt``: one of :func:`prepare_gt`'s lines); None where the true line is straighter than
    :data:`BEND_MAX_RADIUS_M` or the common part is shorter than :data:`BEND_MIN_SAMPLES`. 1: the
    bend as it is; below 1: too straight."""
    gx, _, gv = resample_lane(gt)
    px, _, pv = resample_lane(np.asarray(pred_lane, float))
    both = gv & pv
    if both.sum() < BEND_MIN_SAMPLES:
        return None
    a_true = np.polyfit(Y_SAMPLES[both], gx[both], 2)[0]
    if 2 * abs(a_true) < 1 / BEND_MAX_RADIUS_M:
        return None
    return float(np.polyfit(Y_SAMPLES[both], px[both], 2)[0] / a_true)


def frame_breakdown(pred_lanes, pred_prob, gt_lanes, gt_visibility=None, threshold: float = 0.5) -> dict:
    """Why one frame's lines did or did not match at ``threshold`` (:data:`BREAKDOWN_KEYS`): the
    same assignment and tests as :func:`frame_result`, each failure told by its kind."""
    out = dict.fromkeys(BREAKDOWN_KEYS, 0)
    keep = np.asarray(pred_prob, float) > threshold
    stats = frame_pair_stats(pred_lanes, gt_lanes, gt_visibility)
    pairs = dict(matched_pairs(stats, keep))
    for i in range(stats.n_gt):
        if stats.gt_vis_count[i] == 0:
            out["gt_outside"] += 1
        elif i not in pairs:
            out["gt_missed"] += 1
        else:
            out["gt_matched" if stats.n_match[i, pairs[i]] / stats.gt_vis_count[i] >= RATIO_TH else "gt_partial"] += 1
    gts = prepare_gt(gt_lanes, gt_visibility)
    out["bend_ratios"] = []
    for j, g, passes, samples in judged_predictions(pred_lanes, stats, gts, keep):
        if g is None:
            out["pred_unassigned"] += 1
            continue
        if (ratio := bend_ratio(pred_lanes[j], gts[g])) is not None:
            out["bend_ratios"].append(ratio)
        if passes:
            out["pred_matched"] += 1
        else:
            out["pred_partial"] += 1
            for k, v in samples.items():
                out[f"partial_{k}"] += v
    return out


def frame_f(counts: np.ndarray, threshold: float = 0.5) -> float:
    """One frame's F-score at the probability ``threshold`` (from :meth:`Accumulator.add`'s counts;
    NaN for a frame without true lanes or predictions)."""
    r, p, ng, npred = counts[int(np.argmin(np.abs(THRESHOLDS - threshold)))]
    if ng == 0 and npred == 0:
        return float("nan")
    R, P = r / max(ng, 1), p / max(npred, 1)
    return float(2 * R * P / (R + P)) if R + P > 0 else 0.0


def summarise(counts: np.ndarray, errors: list, best: int | None = None) -> dict:
    """F-score, recall, precision at the best threshold (or at threshold index ``best``), AP and the
    x/z errors there."""
    R = counts[:, 0] / (counts[:, 2] + 1e-6)
    P = counts[:, 1] / (counts[:, 3] + 1e-6)
    F = 2 * R * P / (R + P + 1e-6)
    if best is None:
        best = int(np.argmax(F))
    e = np.array(errors[best]).reshape(-1, 4)
    err = e.mean(axis=0) if len(e) else np.full(4, float("nan"))
    return {"f_score": float(F[best]), "recall": float(R[best]), "precision": float(P[best]),
            "ap": average_precision(R, P) if counts[:, 3].any() else 0.0, "best_threshold": float(THRESHOLDS[best]),
            "x_error_near": float(err[0]), "x_error_far": float(err[1]),
            "z_error_near": float(err[2]), "z_error_far": float(err[3]),
            "n_gt": int(counts[best, 2]), "n_pred": int(counts[best, 3])}


def average_precision(R: np.ndarray, P: np.ndarray) -> float:
    r = np.concatenate([[1.0], R, [0.0]])
    p = np.concatenate([[0.0], P, [1.0]])
    order = np.argsort(r, kind="mergesort")
    r, p = r[order], p[order]
    q = np.linspace(0.05, 0.95, 19)
    return float(np.mean(_interp_sorted(r, p, q)))


def _interp_sorted(x, y, q):
    idx = np.clip(np.searchsorted(x, q, side="left"), 1, len(x) - 1)
    x0, x1, y0, y1 = x[idx - 1], x[idx], y[idx - 1], y[idx]
    return y0 + (y1 - y0) / (x1 - x0) * (q - x0)


def pose_errors(gt_h, gt_phi, pred_h, pred_phi) -> dict:
    """Mean absolute camera height error [m] and pitch error [deg] (the reference's figures), and
    their signed means, estimate minus truth (``height_bias_m``, ``pitch_bias_deg``): a detector
    that reads the height from the lanes' width reads it high on narrow lanes for every frame, which
    the absolute error shows only as a larger number."""
    gh, gp, ph, pp = (np.asarray(a, float) for a in (gt_h, gt_phi, pred_h, pred_phi))
    if gh.size == 0:
        return {k: float("nan") for k in ("height_error_m", "pitch_error_deg", "height_bias_m", "pitch_bias_deg")}
    return {"height_error_m": float(np.mean(np.abs(gh - ph))),
            "pitch_error_deg": float(np.degrees(np.mean(np.abs(gp - pp)))),
            "height_bias_m": float(np.mean(ph - gh)), "pitch_bias_deg": float(np.degrees(np.mean(pp - gp)))}


def _check_lanes(where: str, lanes, dims: tuple[int, ...], probs=None, visibility=None, vis_key: str = "") -> None:
    if not isinstance(lanes, list):
        raise ValueError(f"{where}: expected a list of lanes, got {type(lanes).__name__}")
    for k, lane in enumerate(lanes):
        try:
            a = np.asarray(lane, float)
        except (TypeError, ValueError):
            raise ValueError(f"{where}: lane {k} is not a list of numeric points") from None
        if a.ndim != 2 or a.shape[1] not in dims:
            want = " or ".join(f"[{', '.join('xyz'[:d])}]" for d in dims)
            raise ValueError(f"{where}: lane {k} has points of shape {a.shape[1:] if a.ndim == 2 else a.shape}, "
                             f"expected a list of {want} points")
        if len(a) < 2:
            raise ValueError(f"{where}: lane {k} has {len(a)} point(s), needs >= 2")
        if not np.all(np.isfinite(a)):
            raise ValueError(f"{where}: lane {k} has a NaN or infinite coordinate")
        if visibility is not None:
            if not isinstance(visibility, list) or k >= len(visibility) or np.asarray(visibility[k]).shape != (len(a),):
                got = np.asarray(visibility[k]).shape if isinstance(visibility, list) and k < len(visibility) else "none"
                raise ValueError(f"{where}: {vis_key}[{k}] has shape {got}, expected one value per point ({len(a)})")
            v = visibility[k]
            if not all(isinstance(x, (int, float)) and not isinstance(x, bool) and 0 <= x <= 1 for x in v):
                raise ValueError(f"{where}: {vis_key}[{k}] must hold numbers in [0, 1] (0 hidden, 1 visible), "
                                 f"got {next(x for x in v if not (isinstance(x, (int, float)) and not isinstance(x, bool) and 0 <= x <= 1))!r}")
    if probs is not None:
        if not isinstance(probs, list) or len(probs) != len(lanes):
            raise ValueError(f"{where}: {len(lanes)} lanes but "
                             f"{len(probs) if isinstance(probs, list) else type(probs).__name__} probabilities")
        if not all(isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) for v in probs):
            raise ValueError(f"{where}: a lane probability is NaN, infinite or not a number")
        bad = [v for v in probs if not 0 <= v <= 1]
        if bad:
            raise ValueError(f"{where}: a lane probability must be in [0, 1], got {bad[0]!r}")


def _raw_file(where: str, v) -> str:
    if not isinstance(v, str) or not v:
        raise ValueError(f"{where}: raw_file must be a non-empty string (the frame's image path), got {v!r}")
    return v


def evaluate_records(gt_records: list[dict], pred_records: list[dict], source: str = "predictions",
                     gt_source: str = "ground truth", breakdown: bool = False) -> dict:
    """Apollo-format records -> ``{"laneLines": {...}, "centerLines": {...}?, "pose": {...}}``;
    ``breakdown``: the lane lines' figures also hold ``"breakdown"``, :func:`frame_breakdown` summed
    over the frames at the best threshold, with the F that the assigned pairs would give if every one
    passed the 75 % tests (``f_if_partial_matched``: how much of the F the tests' near misses cost),
    and the quartiles of the assigned pairs' :func:`bend_ratio` (``bend_pairs``, ``bend_ratio_quartiles``)."""
    if not gt_records:
        raise ValueError(f"{gt_source}: no frames (empty file)")
    gts = {}
    for i, g in enumerate(gt_records):
        where = f"{gt_source} record {i + 1}"
        if not isinstance(g, dict):
            raise ValueError(f"{where}: expected a JSON object, got {type(g).__name__}")
        for key in ("raw_file", "laneLines", "laneLines_visibility"):
            if key not in g:
                raise ValueError(f"{where}: missing field {key!r}")
        where = f"{where} ({_raw_file(where, g['raw_file'])})"
        if g["raw_file"] in gts:
            raise ValueError(f"{where}: raw_file appears twice in the {gt_source}; every frame must be listed once")
        _check_lanes(where, g["laneLines"], (3,), visibility=g["laneLines_visibility"], vis_key="laneLines_visibility")
        if "centerLines" in g:
            _check_lanes(where, g["centerLines"], (3,), visibility=g.get("centerLines_visibility"),
                         vis_key="centerLines_visibility")
        for key in ("cam_height", "cam_pitch"):
            if key in g and (isinstance(g[key], bool) or not (isinstance(g[key], (int, float)) and math.isfinite(g[key]))):
                raise ValueError(f"{where}: {key} must be a finite number, got {g[key]!r}")
        gts[g["raw_file"]] = g
    preds = {}
    for i, p in enumerate(pred_records):
        where = f"{source} record {i + 1}"
        if not isinstance(p, dict):
            raise ValueError(f"{where}: expected a JSON object, got {type(p).__name__}")
        for key in ("raw_file", "laneLines", "laneLines_prob"):
            if key not in p:
                raise ValueError(f"{where}: missing field {key!r}")
        where = f"{where} ({_raw_file(where, p['raw_file'])})"
        if p["raw_file"] in preds:
            raise ValueError(f"{where}: raw_file appears twice in the {source}; every frame must be predicted once")
        _check_lanes(where, p["laneLines"], (2, 3), p["laneLines_prob"])
        if "centerLines" in p:
            _check_lanes(where, p["centerLines"], (2, 3), p.get("centerLines_prob", []))
        for key in ("cam_height", "cam_pitch"):
            if key in p and (isinstance(p[key], bool) or not (isinstance(p[key], (int, float)) and math.isfinite(p[key]))):
                raise ValueError(f"{where}: {key} must be a finite number, got {p[key]!r}")
        preds[p["raw_file"]] = p
    missing = sorted(set(gts) - set(preds))
    extra = sorted(set(preds) - set(gts))
    if missing or extra:
        raise ValueError(f"{source} do not match the ground-truth frames: {len(missing)} missing "
                         f"(e.g. {missing[:3]}), {len(extra)} not in the ground truth (e.g. {extra[:3]})")
    lane_acc, centre_acc = Accumulator(), Accumulator()
    has_centre = all("centerLines" in p and "centerLines_prob" in p for p in preds.values()) and \
        all("centerLines" in g for g in gts.values())
    pose = [[], [], [], []]
    for raw, g in gts.items():
        p = preds[raw]
        lane_acc.add(p["laneLines"], p["laneLines_prob"], g["laneLines"], g["laneLines_visibility"])
        if has_centre:
            centre_acc.add(p["centerLines"], p["centerLines_prob"], g["centerLines"], g.get("centerLines_visibility"))
        if "cam_height" in p and "cam_pitch" in p and "cam_height" in g:
            for lst, v in zip(pose, (g["cam_height"], g["cam_pitch"], p["cam_height"], p["cam_pitch"])):
                lst.append(v)
    out = {"laneLines": lane_acc.summary(), "frames": len(gts), "pose": pose_errors(*pose)}
    if breakdown:
        out["laneLines"]["breakdown"] = _breakdown(gts, preds, out["laneLines"]["best_threshold"])
    if has_centre:  # at the lane lines' best threshold, as the reference evaluator reports them
        best = int(np.flatnonzero(np.isclose(THRESHOLDS, out["laneLines"]["best_threshold"]))[0])
        out["centerLines"] = summarise(centre_acc.counts, centre_acc.errors, best)
    return out


def _breakdown(gts: dict, preds: dict, threshold: float) -> dict:
    total = dict.fromkeys(BREAKDOWN_KEYS, 0)
    ratios = []
    for raw, g in gts.items():
        p = preds[raw]
        frame = frame_breakdown(p["laneLines"], p["laneLines_prob"], g["laneLines"], g["laneLines_visibility"],
                                threshold)
        ratios += frame.pop("bend_ratios")
        for k, v in frame.items():
            total[k] += v
    total["bend_pairs"] = len(ratios)
    total["bend_ratio_quartiles"] = np.percentile(ratios, [25, 50, 75]).tolist() if ratios else None
    n_gt = sum(total[k] for k in ("gt_matched", "gt_partial", "gt_missed", "gt_outside"))
    n_pred = sum(total[k] for k in ("pred_matched", "pred_partial", "pred_unassigned"))
    r = (total["gt_matched"] + total["gt_partial"]) / (n_gt + 1e-6)
    pr = (total["pred_matched"] + total["pred_partial"]) / (n_pred + 1e-6)
    total["f_if_partial_matched"] = 2 * r * pr / (r + pr + 1e-6)
    total["threshold"] = threshold
    return total


def evaluate_files(gt_path, pred_path, breakdown: bool = False) -> dict:
    from clgo_env.dataset import read_records

    return evaluate_records(read_records(gt_path), read_records_any(pred_path), source=str(pred_path),
                            gt_source=str(gt_path), breakdown=breakdown)


def read_records_any(path) -> list[dict]:
    """Prediction JSON lines (fields are checked by :func:`evaluate_records`)."""
    from clgo_env.dataset import read_records

    return read_records(path, required=(), kind="prediction")


def fmt(x: float, scale: float = 1.0, digits: int = 3) -> str:
    return "nan" if x is None or (isinstance(x, float) and math.isnan(x)) else f"{x * scale:.{digits}f}"
