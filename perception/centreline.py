"""The ego-lane centreline from detected 3D lanes, and what a detected line can plausibly be: shared
by the agents (which steer on it) and the lane tracker (which tracks the lines it is made of)."""
from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np

Y_GRID = np.arange(3.0, 41.0, 1.0)  # [m] where the centreline is evaluated for steering
FAR_GRID = np.arange(3.0, 101.0, 1.0)  # [m] where it is read for the road model and speed planning
Y_REF = 8.0  # [m] where lanes are classified left/right of the ego
#: what a detected line can be: within the range any camera here sees, Y increasing, no steeper
#: than 45 deg to the car (a lane at 0.1 rad/m of curvature reaches that only past 100 m), no gap
#: longer than a dashed line's
MAX_RANGE_M = 105.0
MAX_SLOPE = 1.0
MAX_GAP_M = 20.0


@dataclass
class Centreline:
    y: np.ndarray  # [K] ego Y [m]
    x: np.ndarray  # [K] ego X [m] of the lane centre
    width: float  # estimated lane width [m]
    both: bool = True  # both of the ego lane's lines were seen (else ``width`` is the default)

    @functools.cached_property
    def near_quadratic(self) -> np.ndarray | None:
        """``np.polyfit`` coefficients (quadratic first) of the centreline's first 20 m, or None
        with fewer than 3 points there: fitted once, read by the steering laws."""
        near = self.y <= self.y[0] + 20.0
        return np.polyfit(self.y[near], self.x[near], 2) if near.sum() >= 3 else None

    def x_at(self, y: float) -> float:
        return float(np.interp(y, self.y, self.x, left=np.nan, right=np.nan)) if not (
            y < self.y[0] or y > self.y[-1]) else float(_extrap(self.y, self.x, y))


def line_at(y: np.ndarray, x: np.ndarray, q: float) -> float:
    """The least-squares line through ``(y, x)`` (two points or more) evaluated at ``q``, in closed
    form (``np.polyval(np.polyfit(y, x, 1), q)`` to rounding, without its least-squares solver)."""
    y = np.asarray(y, float)
    x = np.asarray(x, float)
    ym, xm = y.mean(), x.mean()
    dy = y - ym
    syy = float(dy @ dy)
    slope = float(dy @ (x - xm)) / syy if syy > 0 else 0.0
    return float(xm + slope * (q - ym))


def _extrap(y, x, q):
    if q < y[0]:
        k = (x[1] - x[0]) / (y[1] - y[0])
        return x[0] + k * (q - y[0])
    k = (x[-1] - x[-2]) / (y[-1] - y[-2])
    return x[-1] + k * (q - y[-1])


def clean_line(points: np.ndarray) -> np.ndarray:
    """A detected line's plausible near part: its points up to the first that is not finite, lies
    beyond :data:`MAX_RANGE_M`, is not further than the one before, leaves it at a slope over
    :data:`MAX_SLOPE` or after a gap over :data:`MAX_GAP_M`. One wild far point (a lane lifted
    near the horizon with a slightly wrong pose) cuts the line there instead of bending it."""
    p = np.asarray(points, float)
    if p.ndim != 2 or p.shape[1] < 2 or len(p) < 2:
        return p[:0] if p.ndim == 2 else np.zeros((0, 3))
    if p[-1, 1] < p[0, 1]:  # listed far to near
        p = p[::-1]
    y, x = p[:, 1], p[:, 0]
    with np.errstate(invalid="ignore", divide="ignore"):
        dy, dx = np.diff(y), np.diff(x)
        step_ok = (dy > 0) & (dy <= MAX_GAP_M) & (np.abs(dx) <= MAX_SLOPE * dy)
    ok = np.all(np.isfinite(p), axis=1) & (y <= MAX_RANGE_M) & np.concatenate([[True], step_ok])
    bad = np.flatnonzero(~ok)
    return p[: bad[0]] if bad.size else p


def _sample(points: np.ndarray, grid: np.ndarray) -> np.ndarray:
    p = points[np.argsort(points[:, 1], kind="mergesort")]
    y = p[:, 1]
    out = np.interp(grid, y, p[:, 0])
    out[(grid < y[0] - 2.0) | (grid > y[-1] + 2.0)] = np.nan
    return out


def ego_centreline(lanes: list[np.ndarray], default_width: float = 3.5, max_width: float = 5.0,
                   grid: np.ndarray = Y_GRID) -> Centreline | None:
    """Centreline between the nearest detected lines left and right of the ego, on ``grid`` [m];
    with only one side seen, offset by half of ``default_width``. ``None`` when nothing usable is
    there."""
    left = right = None
    for pts in lanes:
        pts = clean_line(pts)
        if len(pts) < 2:
            continue
        xs = _sample(pts, grid)
        xr = np.interp(Y_REF, grid, xs)
        if not np.isfinite(xr):
            valid = np.flatnonzero(np.isfinite(xs))
            if valid.size == 0:
                continue
            xr = xs[valid[0]]
        if xr < 0 and (left is None or xr > left[0]):
            left = (xr, xs)
        elif xr >= 0 and (right is None or xr < right[0]):
            right = (xr, xs)
    if left is None and right is None:
        return None
    both = left is not None and right is not None and 2.0 < right[0] - left[0] < max_width
    if both:
        x = 0.5 * (left[1] + right[1])
        width = float(right[0] - left[0])
        # where only one side reaches, continue from it with the measured width
        x = np.where(np.isfinite(x), x, np.where(np.isfinite(left[1]), left[1] + width / 2, right[1] - width / 2))
    else:
        side, sign = (left, 1) if left is not None and (right is None or -left[0] < right[0]) else (right, -1)
        width = default_width
        x = side[1] + sign * width / 2
    ok = np.isfinite(x)
    if ok.sum() < 2:
        return None
    return Centreline(grid[ok], x[ok], width, both)


# -- what one frame's lanes do to the agent (perception.benchmark, evaluation.perception_measures) --
#: [1/m] a road (or a true centre line) that curves tighter than this (300 m) is a bend, for the
#: closed-loop measures' frame classes and the bias towards a bend's outside
BEND_CURVATURE = 1 / 300.0
GHOST_NEAR_Y = np.arange(5.0, 31.0, 5.0)  # [m] where a line is tested for being a ghost
GHOST_CLEAR_M, GHOST_MARGIN_M = 0.5, 0.5


def x_along(points, y) -> np.ndarray:
    """A line's X at ``y`` (NaN outside its range)."""
    p = np.asarray(points, float)
    p = p[np.argsort(p[:, 1], kind="mergesort")]
    return np.interp(y, p[:, 1], p[:, 0], left=np.nan, right=np.nan)


def count_ghosts(lines, true_lines, true_centre, width: float) -> int:
    """Detected ``lines`` inside the ego lane's corridor (their mean X over 5-30 m nearer the true
    centre line than half the lane ``width`` less 0.5 m) with no true line within 0.5 m there: the
    false lines that steer a car."""
    centre = x_along(true_centre, GHOST_NEAR_Y)
    truth = np.array([x_along(t, GHOST_NEAR_Y) for t in true_lines if len(t) >= 2]).reshape(-1, len(GHOST_NEAR_Y))
    n = 0
    for pts in lines:
        if len(pts) < 2:
            continue
        xn = x_along(pts, GHOST_NEAR_Y)
        ok = np.isfinite(xn) & np.isfinite(centre)
        if ok.sum() < 2 or np.mean(np.abs(xn[ok] - centre[ok])) >= width / 2 - GHOST_MARGIN_M:
            continue
        if len(truth):
            with np.errstate(invalid="ignore"):
                d = np.nanmean(np.abs(truth[:, ok] - xn[ok][None]), axis=1)
            if np.isfinite(d).any() and np.nanmin(d) <= GHOST_CLEAR_M:
                continue
        n += 1
    return n


def centre_errors(lines, true_centre, ys=(8.0,), width: float = 3.5) -> list[float]:
    """The agents' ego centre (:func:`ego_centreline` of ``lines``) minus the true one at each of
    ``ys`` [m]; NaN where either is missing."""
    c = ego_centreline(list(lines), width) if len(lines) else None
    if c is None or len(true_centre) < 2:
        return [float("nan")] * len(ys)
    return [c.x_at(y) - float(x_along(true_centre, y)) for y in ys]
