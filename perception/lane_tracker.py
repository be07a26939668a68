"""Lanes tracked across frames: a pipeline stage any detector can use (``--lanes tracked``).

One filter carries the road: the ego road model of :mod:`perception.road_model` (the ego lane's
centre line as offset, heading and a curvature spline to 100 m, and the lane width), which the
agents would otherwise run on their own. Each detected line is a *track* on top of it: its lateral
offset from that centre line (lines of one road are parallel to its centre), a scalar Kalman state.

Per frame:

1. **Ego motion** from the car's own sensors: the distance from the wheel speed, the yaw from the
   IMU's yaw-rate gyro (``info["imu"]["yaw_rate"]``; without an IMU, the env's yaw rate with a
   gyro's noise added here). Never the true pose or position.
2. **Association**: each detected line (p >= ``min_prob``, cut at its first implausible point) is
   measured as its offset from the predicted centre line over its near 20 m, fitted by a straight
   line: the offset at 8 m, its slope and the fit's scatter. Every true line shares the model's
   heading error, so their slopes agree; a line whose slope differs from the frame's median (one
   that crosses the road, as a ghost in a bend does) or that scatters is not a lane of this road.
   Lines and tracks are paired greedily by offset within ``gate_m``, one to one.
3. **Confirmation**: an unpaired line at least ``min_spacing_m`` from every confirmed track (the
   lines of a road lie a lane apart) starts a tentative track; it is confirmed after
   ``confirm_hits`` paired frames, and dropped if it misses before that. Only confirmed tracks are
   output and steer the road model: a ghost that lives one or two frames never reaches the wheel.
4. **Coasting**: a confirmed track that is not seen keeps its offset and is output (with its
   probability decaying and its far end drawn in by the distance driven) for ``coast_frames``
   frames, then dropped.
5. **Road update**: the two confirmed tracks nearest the car on either side are the ego lane's
   lines; when both were paired this frame, the centre line between their detections (and its
   width) is the road model's measurement, as the agents would take it; with one, that line
   shifted by its track's offset. The road model gates it point by point.

The output lanes are the confirmed tracks drawn along the filtered centre line (X) with the last
paired detection's height profile (Z): parallel by construction, so a detector's jitter, a missing
line and a ghost are smoothed away, but so is a line that really diverges (an exit lane). The
detection also carries the road model itself (``Detection.road_model``), which the agents then
steer and plan on instead of filtering the lanes a second time.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from .road_model import RoadModel, RoadModelParams
from .types import LANE_MODES, Detection, Lane3D  # noqa: F401 (LANE_MODES: the modes, named here too)
GYRO_NOISE_RAD_S = math.radians(0.1)  # a MEMS gyro's per-frame noise, when the env gives no IMU


@dataclass(frozen=True)
class LaneTrackerParams:
    min_prob: float = 0.5  # detections below this are not used
    gate_m: float = 0.9  # a line pairs with a track whose offset is within this [m]
    max_spread_m: float = 0.3  # a line whose offset from the centre line scatters more is not a lane
    max_slope_dev: float = 0.04  # ... nor one whose offset's slope differs more from the frame's median [rad]
    measure_range_m: float = 20.0  # where a line's offset is measured [m] (the near field, where the
    # road model's curvature matters least)
    offset_std_m: float = 0.08  # a paired line's offset noise [m]
    q_offset_m: float = 0.002  # a track offset's random walk per metre driven [m / sqrt(m)]: lines of
    # one road keep their spacing, so the road model, not the offsets, takes up what moves
    confirm_hits: int = 3  # paired frames before a new track is used
    coast_frames: int = 20  # frames a confirmed track lives unseen
    coast_decay: float = 0.95  # its probability's factor per unseen frame
    min_spacing_m: float = 2.5  # a new line this near a confirmed one is not another lane's line
    min_width_m: float = 2.0
    max_width_m: float = 5.0
    road: RoadModelParams = field(default_factory=RoadModelParams)


@dataclass
class Track:
    offset: float  # from the centre line [m], right positive
    var: float
    hits: int = 1
    misses: int = 0
    confirmed: bool = False
    prob: float = 1.0
    y_range: tuple[float, float] = (3.0, 40.0)
    z_profile: tuple[np.ndarray, np.ndarray] = (np.array([0.0, 100.0]), np.zeros(2))
    points: np.ndarray | None = None  # the last detection paired with it (this frame's when misses == 0)


class LaneTracker:
    """See the module docstring. ``__call__(detection, info, dt)`` -> the tracked detection."""

    def __init__(self, params: LaneTrackerParams = LaneTrackerParams(), seed: int = 0):
        self.p = params
        self.road = RoadModel(params.road)
        self.tracks: list[Track] = []
        self._rng = np.random.default_rng(seed)
        self.ghosts_suppressed = 0  # detected lines never used (refused, or dropped unconfirmed), over the episode

    def reset(self, seed: int | None = None) -> None:
        self.road.reset()
        self.tracks = []
        self.ghosts_suppressed = 0
        if seed is not None:
            self._rng = np.random.default_rng([int(seed), 97])

    # -- ego motion ----------------------------------------------------------------------------
    def _yaw_rate(self, info: dict) -> float:
        imu = info.get("imu") or {}
        if "yaw_rate" in imu and math.isfinite(imu["yaw_rate"]):
            return float(imu["yaw_rate"])
        return float(info.get("yaw_rate", 0.0)) + float(self._rng.normal(0.0, GYRO_NOISE_RAD_S))

    def _predict(self, info: dict, dt: float) -> float:
        ds = max(0.0, float(info.get("speed", 0.0))) * dt
        self.road.predict(ds, self._yaw_rate(info) * dt)
        q = self.p.q_offset_m ** 2 * max(ds, 0.05)
        for t in self.tracks:
            t.var += q
        return ds

    # -- measurement ---------------------------------------------------------------------------
    def _measure(self, pts: np.ndarray) -> tuple[float, float, float] | None:
        """A line's offset from the predicted centre line: the residual ``x_line - x_centre`` over
        its near range, fitted by a straight line: (its value at 8 m, its slope, the fit's
        residual spread). A slope shared by every line is the model's heading error (the road
        update corrects it); a slope of its own marks a line that is not parallel to the road."""
        near = pts[pts[:, 1] <= self.p.measure_range_m]
        if len(near) < 3:
            near = pts[: max(3, len(near))]
        if len(near) < 2:
            return None
        y = near[:, 1]
        r = near[:, 0] - self.road.x_at(y)
        ym, rm = float(y.mean()), float(r.mean())
        dy = y - ym
        syy = float(dy @ dy)
        slope = float(dy @ (r - rm)) / syy if len(y) >= 3 and syy > 1.0 else 0.0  # least squares, closed form
        spread = float(np.std(r - rm - slope * dy))
        return rm + slope * (8.0 - ym), slope, spread

    def _bootstrap(self, lines: list[np.ndarray]) -> None:
        """The first frame with lines: the road model from the raw ego centreline, every line a
        confirmed track (nothing to confirm against yet)."""
        from .centreline import FAR_GRID, ego_centreline

        c = ego_centreline(lines, grid=FAR_GRID)
        if c is None or not self.road.update(c.y, c.x, c.width if c.both else None):
            return
        for pts in lines:
            m = self._measure(pts)
            if m is not None and m[2] <= self.p.max_spread_m:
                self._new_track(m[0], pts, confirmed=True)

    def _new_track(self, offset: float, pts: np.ndarray, confirmed: bool = False) -> Track:
        t = Track(offset, self.p.offset_std_m ** 2, confirmed=confirmed)
        self._see(t, pts, 1.0)
        self.tracks.append(t)
        return t

    @staticmethod
    def _see(t: Track, pts: np.ndarray, prob: float) -> None:
        t.points = pts
        t.y_range = (float(pts[0, 1]), float(pts[-1, 1]))
        t.z_profile = (pts[:, 1].copy(), pts[:, 2].copy() if pts.shape[1] > 2 else np.zeros(len(pts)))
        t.prob = prob

    def _pair(self, meas: list) -> dict[int, int]:
        """Greedy one-to-one pairing of lines and tracks by offset, nearest first, within the gate."""
        cand = sorted((abs(m[0] - t.offset), i, j) for i, m in enumerate(meas) if m is not None
                      for j, t in enumerate(self.tracks) if abs(m[0] - t.offset) <= self.p.gate_m)
        pairs, used = {}, set()
        for _, i, j in cand:
            if i not in pairs and j not in used:
                pairs[i] = j
                used.add(j)
        return pairs

    # -- the stage -----------------------------------------------------------------------------
    def __call__(self, detection: Detection, info: dict, dt: float) -> Detection:
        from .centreline import clean_line

        lines, probs = [], []
        for lane in detection.lanes:
            if lane.prob < self.p.min_prob:
                continue
            pts = clean_line(lane.points)
            if len(pts) >= 2:
                lines.append(pts)
                probs.append(float(lane.prob))
        ds = self._predict(info, dt)
        if not self.road.initialised:
            self.tracks = []
            if lines:
                self._bootstrap(lines)
            return self._output(detection)
        meas = [self._measure(pts) for pts in lines]
        slopes = [m[1] for m in meas if m is not None]
        common = float(np.median(slopes)) if slopes else 0.0
        meas = [m if m is not None and m[2] <= self.p.max_spread_m and abs(m[1] - common) <= self.p.max_slope_dev
                else None for m in meas]
        pairs = self._pair(meas)
        seen = set(pairs.values())
        for i, j in pairs.items():
            t, o = self.tracks[j], meas[i][0]
            r = self.p.offset_std_m ** 2
            k = t.var / (t.var + r)
            t.offset += k * (o - t.offset)
            t.var *= 1 - k
            t.hits += 1
            t.misses = 0
            t.confirmed = t.confirmed or t.hits >= self.p.confirm_hits
            self._see(t, lines[i], probs[i])
        kept = []
        for j, t in enumerate(self.tracks):
            if j in seen:
                kept.append(t)
                continue
            t.misses += 1
            t.prob *= self.p.coast_decay
            t.y_range = (t.y_range[0], max(t.y_range[0] + 2.0, t.y_range[1] - ds))
            if t.confirmed and t.misses <= self.p.coast_frames:
                kept.append(t)
            elif not t.confirmed:
                self.ghosts_suppressed += 1
        self.tracks = kept
        for i, m in enumerate(meas):
            if i in pairs:
                continue
            if m is not None and all(
                    abs(m[0] - t.offset) > (self.p.min_spacing_m if t.confirmed else self.p.gate_m) for t in self.tracks):
                self._new_track(m[0], lines[i])
            else:  # not parallel to the road, or inside a lane: not used
                self.ghosts_suppressed += 1
        self._update_road()
        return self._output(detection)

    def _ego_pair(self) -> tuple[Track | None, Track | None]:
        """The confirmed tracks nearest the car on its left and right (X of the line at the car)."""
        x0 = self.road.x_at(0.0)
        left = right = None
        for t in self.tracks:
            if not t.confirmed:
                continue
            x = x0 + t.offset
            if x < 0 and (left is None or x > x0 + left.offset):
                left = t
            elif x >= 0 and (right is None or x < x0 + right.offset):
                right = t
        return left, right

    def _update_road(self) -> None:
        """The road model's measurement: the centre line between the ego pair's paired lines when
        both were seen this frame (as the agents take it, with the measured width), else the one
        seen shifted by its track's offset."""
        from .centreline import FAR_GRID, ego_centreline

        seen = [(t, t.points) for t in self._ego_pair() if t is not None and not t.misses]
        if len(seen) == 2:
            c = ego_centreline([pts for _, pts in seen], self.road.width, self.p.max_width_m, FAR_GRID)
            if c is not None and c.both:
                self.road.update(c.y, c.x, c.width)
                self._recentre()
                return
        if seen:
            t, pts = seen[0] if len(seen) == 1 else min(seen, key=lambda tp: abs(tp[0].offset))
            self.road.update(pts[:, 1], pts[:, 0] - t.offset)
        else:  # nothing of the ego lane seen: the model coasts (and is lost after its misses)
            self.road.update(np.zeros(0), np.zeros(0))
        self._recentre()

    def _recentre(self) -> None:
        """Keep the centre line midway between the ego pair: a shift of the pair's mid-point moves
        the road model's offset and every track the other way (the picture is unchanged)."""
        left, right = self._ego_pair()
        if left is None or right is None:
            return
        mid = 0.5 * (left.offset + right.offset)
        if abs(mid) < 1e-3:
            return
        self.road.kf.x[0, 0] += mid
        for t in self.tracks:
            t.offset -= mid

    def _output(self, detection: Detection) -> Detection:
        lanes = []
        if self.road.initialised:
            for t in self.tracks:
                if not t.confirmed:
                    continue
                y0, y1 = t.y_range
                y = np.arange(max(3.0, math.floor(y0)), min(self.road.p.range_m, y1) + 1e-9, 2.0)
                if len(y) < 2:
                    continue
                x = self.road.x_at(y) + t.offset
                zy, zz = t.z_profile
                z = np.interp(y, zy, zz) if len(zy) >= 2 else np.zeros(len(y))
                lanes.append(Lane3D(np.stack([x, y, z], -1), float(min(1.0, t.prob))))
        return Detection(lanes, detection.pose, detection.estimated_pose, detection.error,
                         road_model=self.road if self.road.initialised else None, raw_lanes=detection.lanes)
