"""Closed-loop perception measures: what a detector's lanes do to the agent, frame by frame, in the
states the car itself drives into (docs/metric.md, "Closed-loop perception measures").

The standard F-score counts a line as found when 75 % of its points lie within 1.5 m: a centre
line 0.4 m off, jumping by 0.3 m from frame to frame, a false line through the ego lane in one
frame of ten, or a left line that becomes the next lane's line for a moment all pass it, and all
steer the car. Per episode, over every frame and per frame class:

* ``centre_err_8m`` / ``centre_err_la``: mean |error| [m] of the ego-lane centre the agents take
  from the lanes (:func:`perception.centreline.ego_centreline`, lanes of p >= 0.5) against the
  true centre, at 8 m and at pure pursuit's lookahead (0.6 s x speed, 8-25 m);
* ``centre_jitter_8m``: the standard deviation of that error's change between frames [m];
  ``centre_jump_rate``: the share of those changes over :data:`JUMP_M` (a frame whose lines all
  moved, or where a ghost became the agent's left or right: the true centre moves a few cm a frame),
  and ``centre_jitter_smooth_8m``: the jitter of the other changes. A few jumps make most of a
  jitter (CLGo's raw lanes along the oracle's path on hard/tight_curves: 0.127 m, 0.031 m without
  its 4 jumps in 799 changes), and a lane tracker's gate takes them out where smoothing the rest
  would lag the bends;
* ``bend_outward_8m`` / ``bend_outward_la``: over the bend frames, the mean *signed* centre error
  towards the bend's outside [m] (negative: towards its inside). A detector that draws a bend's
  near part too straight or too tight moves the agents' target sideways in every frame of the bend,
  the same way: the car then runs the bend that far off its centre, which a mean |error| mixed with
  jitter does not tell apart from noise;
* ``ghost_rate``: the share of frames with a detected line (p >= 0.5) inside the ego lane's
  corridor (its mean X over 5-30 m nearer the true centre than half the lane width less 0.5 m)
  with no true line within 0.5 m of it;
* ``identity_flips_per_km``: how often the line the agent takes as its left or right becomes
  another true line (the nearest true line at 8 m changes) while the car stays in its lane;
* ``missing``: the share of frames without a centre line;
* with a planner that caps the speed (curve-speed's ``cap``): ``cap_error_mps``, the median
  |cap - the cap the true road's curvature gives| on the frames where either is below the
  scenario's speed, and ``cap_lag_s``, per bend, the time from the true cap falling below the
  speed to the agent's doing so (positive: seen late).

The per-frame tests are :func:`perception.centreline.centre_errors` and
:func:`perception.centreline.count_ghosts`, which ``perception.benchmark`` reports on single frames.

Each figure is also given over the frames before the car's first departure
(``before_departure``): once a wheel is over a line the car sees the road from where no detector
was meant to, and those frames would make every measure look predictive of the departure they
follow.

Frame classes, from the road under and ahead of the car: ``bend`` (|curvature| > 1/300 1/m at
10 m ahead), ``crest_dip`` (the grade changing by more than 0.0005 per metre over 30 m, i.e. a
vertical radius under 2 km), else ``straight``.
"""
from __future__ import annotations

import math

import numpy as np

from agents.curve_speed import planned_speed
from clgo_env.scoring import VEHICLE_WIDTH_M
from perception.centreline import BEND_CURVATURE, centre_errors, count_ghosts
from perception.centreline import x_along as _x_at

CLASSES = ("straight", "bend", "crest_dip")
BEND_AHEAD_M = 10.0  # a frame's class is the road's this far ahead of the car
CREST_GRADE_RATE = 5e-4  # [1/m]
MIN_PROB = 0.5
JUMP_M = 0.25  # [m] a centre error's change between frames above this is a jump, not jitter


def jitter_split(errors, jump_m: float = JUMP_M) -> dict:
    """The jitter of consecutive centre ``errors`` (NaN breaks the sequence) split into its jumps
    (changes over ``jump_m``) and the rest: ``jitter`` (std of every change), ``jump_rate`` (the
    share of changes that are jumps), ``jitter_smooth`` (std of the others). None where fewer than
    two changes exist."""
    d = np.diff(np.asarray(errors, float))
    d = d[np.isfinite(d)]
    if len(d) < 2:
        return {"jitter": None, "jump_rate": None, "jitter_smooth": None}
    small = np.abs(d) <= jump_m
    return {"jitter": float(np.std(d)), "jump_rate": float(np.mean(~small)),
            "jitter_smooth": float(np.std(d[small])) if small.sum() >= 2 else None}


def lookahead_m(speed: float) -> float:
    """Pure pursuit's lookahead [m] ahead of the camera at ``speed`` [m/s] with its default
    arguments (0.6 s of travel, 8-25 m; ``agents.pure_pursuit``): where the default suite's agent aims."""
    return float(np.clip(0.6 * speed, 8.0, 25.0))


def bend_sign(road, s: float) -> float:
    """+1 where the road :data:`BEND_AHEAD_M` ahead bends left tighter than :data:`BEND_CURVATURE`,
    -1 right, 0 off the bends: the sign that turns a centre error (X positive to the right; the
    road's curvature positive to the left) into one towards the bend's outside."""
    k = road.curvature(s + BEND_AHEAD_M)
    return float(np.sign(k)) if abs(k) > BEND_CURVATURE else 0.0


def frame_class(road, s: float) -> str:
    if bend_sign(road, s):
        return "bend"
    g = road.elevation.grade
    if abs(float(g(s + 15.0)) - float(g(s - 15.0))) / 30.0 > CREST_GRADE_RATE:
        return "crest_dip"
    return "straight"


def true_cap(road, s: float, a_lat: float, decel: float, preview=(20.0, 80.0)) -> float:
    """The speed cap curve-speed's formula gives on the true road ahead (the same preview)."""
    y = np.arange(preview[0], preview[1] + 1e-9, 4.0)
    return planned_speed(y, np.abs(road.curvature(s + y)), a_lat, decel, preview[0])


def count_flips(seq) -> int:
    """Identity flips in ``seq``, one ``((left id, right id), lane index)`` per frame in order (the
    ids from :meth:`ClosedLoopMeasures.identities`): a side whose true line changes from one frame
    to the next while the car stays in its lane. A side without a line (-1) in either frame is no flip."""
    flips, prev = 0, None
    for ids, lane in seq:
        if prev is not None and lane == prev[1]:
            flips += sum(1 for a, b in zip(ids, prev[0]) if a >= 0 and b >= 0 and a != b)
        prev = (ids, lane)
    return flips


class ClosedLoopMeasures:
    """Fed every frame (:meth:`add`), summarised per episode (:meth:`summary`)."""

    def __init__(self, road, lane_width: float, margin_m: float | None = None):
        self.road, self.width = road, lane_width
        #: |offset| beyond which a wheel is over a line (the first departure ends ``before_departure``)
        self.margin = margin_m if margin_m is not None else (lane_width - VEHICLE_WIDTH_M) / 2
        self.rows = []  # per frame: class, err8, err_la, ghost, true left/right ids, s, t, lane, caps
        self.departed_at: int | None = None  # the first frame past the margin

    def add(self, info: dict, lanes, agent=None, target_speed: float = math.inf) -> None:
        lines = [np.asarray(l.points, float) for l in lanes if l.prob >= MIN_PROB and len(l.points) >= 2]
        truth = np.asarray(info["ego_centre"], float)[: int(info.get("ego_centre_points", len(info["ego_centre"])))]
        truth = truth[np.all(np.isfinite(truth), axis=1)]
        speed = float(info["speed"])
        la = lookahead_m(speed)
        err8, err_la = centre_errors(lines, truth, (8.0, la), self.width)
        true_lines = [np.asarray(t, float) for t in info["lane_lines"] if len(t) >= 2]
        ghost = len(truth) >= 2 and count_ghosts(lines, true_lines, truth, self.width) > 0
        ids = self.identities(lines, true_lines)
        cap = getattr(agent, "cap", math.nan) if agent is not None else math.nan
        tcap = math.nan
        if agent is not None and hasattr(agent, "cap_from"):
            tcap = true_cap(self.road, float(info["s"]), agent.a_lat, agent.decel, agent.preview)
        if self.departed_at is None and abs(float(info.get("lateral_offset", 0.0))) > self.margin:
            self.departed_at = len(self.rows)
        s = float(info["s"])
        self.rows.append((frame_class(self.road, s), err8, err_la, ghost, ids, s, float(info["t"]),
                          int(info.get("lane_index", -1)), cap, tcap, target_speed, bend_sign(self.road, s)))

    @staticmethod
    def identities(lines, true_lines) -> tuple[int, int]:
        """The true lines (indices) nearest at 8 m to the detected lines the agent takes as its
        left and right (the nearest left and right of the car at 8 m): -1 where none."""
        if not lines or not true_lines:
            return -1, -1
        tx = np.array([float(_x_at(t, 8.0)) for t in true_lines])
        left = right = None
        for pts in lines:
            x = float(_x_at(pts, 8.0))
            if not math.isfinite(x):
                continue
            if x < 0 and (left is None or x > left):
                left = x
            elif x >= 0 and (right is None or x < right):
                right = x
        out = []
        for x in (left, right):
            if x is None or not np.isfinite(tx).any():
                out.append(-1)
                continue
            d = np.abs(np.where(np.isfinite(tx), tx, np.inf) - x)
            out.append(int(np.argmin(d)) if d.min() < 1.0 else -1)
        return out[0], out[1]

    def summary(self) -> dict:
        """Over every frame, per class (``by_class``) and over the frames before the first
        departure (``before_departure``: what led to it, not what the car saw once off its lane)."""
        out = self._summary(self.rows)
        if out:
            departed = self.departed_at is not None
            pre = self._summary(self.rows[: self.departed_at]) if departed else dict(out)
            pre.pop("by_class", None)
            out["before_departure"] = pre
            out["departed_at_s"] = self.rows[self.departed_at][6] if departed else None
        return out

    def _summary(self, rows) -> dict:
        if len(rows) < 2:
            return {}
        cls = np.array([r[0] for r in rows])
        e8 = np.array([r[1] for r in rows], float)
        ela = np.array([r[2] for r in rows], float)
        ghost = np.array([r[3] for r in rows], bool)
        outward = np.array([r[11] for r in rows], float)
        out = self._block(np.ones(len(cls), bool), e8, ela, ghost, outward)
        out["identity_flips_per_km"] = self._flips_per_km(rows)
        out.update(self._caps(rows))
        out["by_class"] = {k: self._block(cls == k, e8, ela, ghost, outward) for k in CLASSES if (cls == k).any()}
        return out

    @staticmethod
    def _block(m, e8, ela, ghost, outward) -> dict:
        def mean_abs(e):
            e = e[m]
            e = e[np.isfinite(e)]
            return float(np.mean(np.abs(e))) if len(e) else None

        def mean_outward(e):
            b = m & (outward != 0) & np.isfinite(e)
            return float(np.mean(e[b] * outward[b])) if b.any() else None

        e = e8.copy()
        e[~m] = np.nan
        jit = jitter_split(e)  # consecutive frames of the class only
        return {"frames": int(m.sum()), "centre_err_8m": mean_abs(e8), "centre_err_la": mean_abs(ela),
                "centre_jitter_8m": jit["jitter"], "centre_jump_rate": jit["jump_rate"],
                "centre_jitter_smooth_8m": jit["jitter_smooth"],
                "bend_outward_8m": mean_outward(e8), "bend_outward_la": mean_outward(ela),
                "ghost_rate": float(ghost[m].mean()) if m.any() else None,
                "missing": float(np.mean(~np.isfinite(e8[m]))) if m.any() else None}

    @staticmethod
    def _flips_per_km(rows) -> float | None:
        flips = count_flips([(r[4], r[7]) for r in rows])
        km = (rows[-1][5] - rows[0][5]) / 1000.0
        return float(flips / km) if km > 0.05 else None

    @staticmethod
    def _caps(rows) -> dict:
        caps = np.array([r[8] for r in rows], float)
        tcaps = np.array([r[9] for r in rows], float)
        target = np.array([r[10] for r in rows], float)
        t = np.array([r[6] for r in rows], float)
        if not np.isfinite(tcaps).any() and not np.isfinite(caps).any():
            return {}
        low_true, low_det = tcaps < target, caps < target
        m = (low_true | low_det) & np.isfinite(target)
        err = np.abs(np.where(np.isfinite(caps), caps, target) - np.where(np.isfinite(tcaps), tcaps, target))[m]
        lags = []
        for k in np.flatnonzero(low_true[1:] & ~low_true[:-1]) + 1:  # each bend's entry in the truth
            later = np.flatnonzero(low_det[k - min(k, 40):])  # from up to 2 s before
            if later.size:
                lags.append(float(t[k - min(k, 40) + later[0]] - t[k]))
        return {"cap_error_mps": float(np.median(err)) if err.size else None,
                "cap_lag_s": float(np.median(lags)) if lags else None, "bend_entries": len(lags)}
