"""3D roads: highway-env's lane network for the plan view, an elevation profile, lane markings.

World frame: highway-env's plane ``(x, y)`` [m] with ``z`` up (right-handed). highway-env's lateral
coordinate points to the *left* of the direction of travel in this frame; this module's public
lateral offset ``d`` [m] points to the **right** (like the ego X axis), ``d = -lateral_highway_env``.
Lanes are indexed left to right, 0 = leftmost. Lane line ``k`` (0..n_lanes) is the boundary left
of lane ``k``; line ``n_lanes`` is the right road edge.
"""
from __future__ import annotations

import bisect
import math
from dataclasses import dataclass

import numpy as np

from .elevation import ElevationConfig, ElevationProfile
from .spec import bounded, check_bounds

TABLE_STEP_M = 0.1
WEAR_CHUNK_M = 2.0  # worn paint comes and goes in chunks of this length, aligned to multiples of it


#: the road goes on at least this far beyond the ego: what the camera draws ahead (the renderer's
#: ``far_m``); the env truncates an episode this far before the road ends, and the scenario loader
#: asks for a road this much longer than the drive
ROAD_END_MARGIN_M = 150.0

@dataclass(frozen=True)
class Piece:
    """One piece of the plan-view centreline: ``length_m`` [m] at constant ``curvature`` [1/m]
    (positive = left turn, 0 = straight; |curvature| <= 1/30)."""

    length_m: float = bounded(lo=1.0, hi=1e5)
    curvature: float = bounded(0.0, -1 / 30, 1 / 30)


@dataclass(frozen=True)
class Marking:
    """How one lane line is painted."""

    kind: str = "dashed"  # solid | dashed | double
    color: str = "white"  # white | yellow
    width_m: float = 0.15
    dash_m: float = 3.0
    gap_m: float = 9.0
    wear: float = 0.0  # 0 = new paint, 1 = mostly worn away

    def __post_init__(self):
        if self.kind not in ("solid", "dashed", "double"):
            raise ValueError(f"marking kind must be solid, dashed or double, got {self.kind!r}")
        if self.color not in ("white", "yellow"):
            raise ValueError(f"marking color must be white or yellow, got {self.color!r}")
        for key, lo, hi in (("width_m", 0.08, 0.4), ("dash_m", 0.5, 30.0), ("gap_m", 0.5, 50.0), ("wear", 0.0, 1.0)):
            v = getattr(self, key)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not lo <= v <= hi:  # NaN fails too
                raise ValueError(f"marking {key} must be a number in [{lo:g}, {hi:g}]{' m' if key != 'wear' else ''}, "
                                 f"got {v!r}")


@dataclass(frozen=True)
class RoadConfig:
    pieces: tuple[Piece, ...] = (Piece(1000.0),)
    n_lanes: int = bounded(3, 2, 5, integer=True)
    lane_width_m: float = bounded(3.5, 3.0, 4.0)
    shoulder_m: float = bounded(2.0, 0.0, 10.0)
    elevation: ElevationConfig = ElevationConfig()
    #: markings of lines 0..n_lanes; empty = standard (solid yellow left edge, dashed white inner,
    #: solid white right edge)
    markings: tuple[Marking, ...] = ()
    wear: float = bounded(0.0, 0.0, 1.0)  # applied to the standard markings
    #: tyre-road friction coefficient (dry asphalt 1.0; wet 0.5-0.7; packed snow 0.2-0.3)
    friction: float = bounded(1.0, 0.1, 1.2)
    seed: int = 0

    def __post_init__(self):
        if not self.pieces:
            raise ValueError("road pieces must not be empty")
        for p in self.pieces:
            if p.length_m <= 0:
                raise ValueError(f"piece length_m must be > 0, got {p.length_m}")
            if abs(p.curvature) > 1 / 30:
                raise ValueError(f"piece curvature must be within +-1/30 1/m (radius >= 30 m), got {p.curvature}")
        check_bounds(self, ("n_lanes", "lane_width_m", "friction"))
        if self.markings and len(self.markings) != self.n_lanes + 1:
            raise ValueError(f"markings must list n_lanes + 1 = {self.n_lanes + 1} lines, got {len(self.markings)}")


@dataclass(frozen=True)
class EgoFrame:
    """The ego ground frame in the world: origin [m], yaw [rad] (CCW from world x) and road-plane
    slope [rad] (positive = rising ahead)."""

    x: float
    y: float
    z: float
    yaw: float
    slope: float

    def to_ego(self, pts: np.ndarray) -> np.ndarray:
        """World points ``[..., 3]`` -> ego ground frame ``[..., 3]``."""
        d = pts - np.array([self.x, self.y, self.z])
        cy, sy = math.cos(self.yaw), math.sin(self.yaw)
        ct, st = math.cos(self.slope), math.sin(self.slope)
        fwd = d[..., 0] * cy + d[..., 1] * sy
        right = d[..., 0] * sy - d[..., 1] * cy
        up = d[..., 2]
        return np.stack([right, ct * fwd + st * up, -st * fwd + ct * up], axis=-1)

    def to_world(self, pts: np.ndarray) -> np.ndarray:
        """Ego ground frame ``[N, 3]`` -> world ``[N, 3]``."""
        cy, sy = math.cos(self.yaw), math.sin(self.yaw)
        ct, st = math.cos(self.slope), math.sin(self.slope)
        right, Y, Z = pts[:, 0], pts[:, 1], pts[:, 2]
        fwd = ct * Y - st * Z
        up = st * Y + ct * Z
        return np.stack([self.x + fwd * cy + right * sy, self.y + fwd * sy - right * cy, self.z + up], axis=1)


@dataclass
class LaneLine3D:
    """A polyline in the ego ground frame with per-point flags."""

    points: np.ndarray  # [N, 3] ego ground frame [m]
    visible: np.ndarray  # [N] bool: in front of the camera and not hidden by the terrain
    painted: np.ndarray  # [N] bool: paint present there (dash, not a gap, not worn away)
    marking: Marking | None  # None for centre lines
    index: int


class Road:
    """A multi-lane 3D road.

    ``network`` is a highway-env :class:`RoadNetwork` (nodes ``n0 -> n1 -> ...``, one lane per
    lane index), usable by highway-env's vehicle models through :attr:`highway_road`.
    """

    def __init__(self, config: RoadConfig):
        self.config = config
        self.n_lanes = config.n_lanes
        self.lane_width = config.lane_width_m
        self.half_width = 0.5 * config.n_lanes * config.lane_width_m
        self.markings = config.markings or standard_markings(config.n_lanes, config.wear)
        # highway-env is imported where a road is built, not with the module: the scenario files'
        # loader (and run_eval's checks of them) need the configs here, not highway-env's ~1 s import
        from highway_env.road.lane import LineType
        from highway_env.road.road import Road as HighwayRoad
        from highway_env.road.road import RoadNetwork

        self.centre_pieces: list = []
        self.network = RoadNetwork()
        self.piece_start = []
        x, y, yaw, s0 = 0.0, 0.0, 0.0, 0.0
        for i, piece in enumerate(config.pieces):
            lanes, centre, (x, y, yaw) = _build_piece(piece, (x, y, yaw), self.lane_offsets(), config.lane_width_m)
            for k, lane in enumerate(lanes):
                lane.line_types = [LineType.CONTINUOUS if k == 0 else LineType.STRIPED,
                                   LineType.CONTINUOUS if k == self.n_lanes - 1 else LineType.NONE]
                self.network.add_lane(f"n{i}", f"n{i + 1}", lane)
            self.centre_pieces.append(centre)
            self.piece_start.append(s0)
            s0 += piece.length_m
        self.piece_start = np.array(self.piece_start)
        self._piece_starts = self.piece_start.tolist()  # for bisect (frenet runs every sub-step)
        self.length = s0
        self.highway_road = HighwayRoad(network=self.network, np_random=np.random.default_rng(config.seed))
        self.elevation = ElevationProfile(config.elevation, self.length)
        self._tabulate()
        rng = np.random.default_rng(config.seed + 7919)
        self._wear_s = np.arange(0.0, self.length + 400.0, WEAR_CHUNK_M)
        self._wear_noise = rng.random((config.n_lanes + 1, self._wear_s.size))

    # ------------------------------------------------------------------ plan view
    def lane_offsets(self) -> np.ndarray:
        """Lateral offsets ``d`` [m, right positive] of the lane centres from the road centreline."""
        return (np.arange(self.n_lanes) - (self.n_lanes - 1) / 2) * self.lane_width

    def line_offsets(self) -> np.ndarray:
        """Lateral offsets ``d`` [m] of the lane lines 0..n_lanes (left edge to right edge)."""
        return (np.arange(self.n_lanes + 1) - self.n_lanes / 2) * self.lane_width

    def _tabulate(self):
        """Dense table of the centreline (x, y, yaw) every TABLE_STEP_M, from the lanes' own geometry."""
        s = np.arange(0.0, self.length + 400.0, TABLE_STEP_M)
        x, y, yaw = np.empty_like(s), np.empty_like(s), np.empty_like(s)
        for i, lane in enumerate(self.centre_pieces):
            last = i == len(self.centre_pieces) - 1
            sel = (s >= self.piece_start[i]) & ((s < self.piece_start[i] + lane.length) | last)
            x[sel], y[sel], yaw[sel] = _sample_lane(lane, s[sel] - self.piece_start[i])
        self._s, self._x, self._y = s, x, y
        self._yaw = np.unwrap(yaw)

    def position(self, s, d) -> np.ndarray:
        """World plan-view points ``[..., 2]`` at arc length ``s`` and right offset ``d`` [m]."""
        s = np.asarray(s, dtype=float)
        x, y, yaw = (np.interp(s, self._s, t) for t in (self._x, self._y, self._yaw))
        return np.stack([x + d * np.sin(yaw), y - d * np.cos(yaw)], axis=-1)

    def yaw(self, s) -> np.ndarray:
        """Centreline heading [rad, CCW from world x] at ``s``."""
        return np.interp(s, self._s, self._yaw)

    def curvature(self, s):
        """Centreline curvature [1/m, positive = left] at ``s`` (a float, or an array at every
        element of an array); 0 past the road's end."""
        k = np.array([p.curvature for p in self.config.pieces], float)
        i = np.clip(np.searchsorted(self.piece_start, s, side="right") - 1, 0, len(k) - 1)
        out = np.where(np.asarray(s) <= self.length, k[i], 0.0)
        return float(out) if np.ndim(s) == 0 else out

    def frenet(self, xy, hint_s: float | None = None) -> tuple[float, float]:
        """Exact Frenet coordinates ``(s, d)`` [m] of a world point (highway-env's local_coordinates).

        ``hint_s`` restricts the search to the pieces around it (for speed)."""
        xy = np.asarray(xy, dtype=float)
        if hint_s is None:
            candidates = range(len(self.centre_pieces))
        else:
            i = min(max(bisect.bisect_right(self._piece_starts, hint_s) - 1, 0), len(self.centre_pieces) - 1)
            candidates = [j for j in (i, i + 1, i - 1) if 0 <= j < len(self.centre_pieces)]
        best = None
        for j in candidates:
            lane = self.centre_pieces[j]
            s_loc, lat = lane.local_coordinates(xy)
            over = max(0.0, -s_loc, s_loc - lane.length) if j != len(self.centre_pieces) - 1 else max(0.0, -s_loc)
            score = (over, abs(lat))
            if best is None or score < best[0]:
                best = (score, self._piece_starts[j] + s_loc, -lat)
        return float(best[1]), float(best[2])

    # ------------------------------------------------------------------ 3D
    def frame_at(self, s: float, d: float, heading_rel: float = 0.0) -> EgoFrame:
        """Ego frame on the road surface at ``(s, d)`` with yaw ``road yaw + heading_rel``."""
        x, y = self.position(s, d)
        return EgoFrame(float(x), float(y), float(self.elevation.z(s)),
                        float(self.yaw(s) + heading_rel), float(math.atan(self.elevation.grade(s))))

    def sample_lines(self, frame: EgoFrame, s_ref: float, camera_centre: tuple[float, float],
                     ahead_m: float = 125.0, behind_m: float = 2.0, step_m: float = 0.5,
                     centre: bool = False, offsets: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Every lane line (or centre line) around ``s_ref`` at once: arc lengths ``s [N]``, points in
        ``frame`` ``[n_lines, N, 3]`` and their terrain visibility ``[n_lines, N]``.

        ``camera_centre`` = ``(C_y, C_z)`` of the camera in the ego frame, for visibility.
        ``offsets``: lines at these lateral offsets instead (e.g. lane and centre lines in one pass).
        """
        s = np.arange(s_ref - behind_m, s_ref + ahead_m + 1e-9, step_m)
        if offsets is None:
            offsets = self.lane_offsets() if centre else self.line_offsets()
        xy = self.position(s[None, :], offsets[:, None])
        z = np.broadcast_to(self.elevation.z(s), xy.shape[:2])
        ego = frame.to_ego(np.concatenate([xy, z[..., None]], axis=-1))
        return s, ego, terrain_visible(ego, camera_centre)

    def lane_lines(self, frame: EgoFrame, s_ref: float, camera_centre: tuple[float, float],
                   ahead_m: float = 125.0, behind_m: float = 2.0, step_m: float = 0.5,
                   centre: bool = False) -> list[LaneLine3D]:
        """:meth:`sample_lines` as one :class:`LaneLine3D` per line, with its paint."""
        s, ego, visible = self.sample_lines(frame, s_ref, camera_centre, ahead_m, behind_m, step_m, centre)
        out = []
        for k in range(len(ego)):
            marking = None if centre else self.markings[k]
            painted = np.ones(s.size, bool) if centre else self.painted(k, s)
            out.append(LaneLine3D(ego[k], visible[k], painted, marking, k))
        return out

    def painted(self, line: int, s: np.ndarray) -> np.ndarray:
        """Whether paint is present on lane line ``line`` at arc lengths ``s``."""
        m = self.markings[line]
        on = np.ones(np.shape(s), bool)
        if m.kind == "dashed":
            on = np.mod(s, m.dash_m + m.gap_m) < m.dash_m
        if m.wear > 0:
            idx = np.clip(np.floor(np.asarray(s) / WEAR_CHUNK_M).astype(int), 0, self._wear_s.size - 1)
            on &= self._wear_noise[line, idx] >= 0.35 * m.wear
        return on


def standard_markings(n_lanes: int, wear: float = 0.0) -> tuple[Marking, ...]:
    inner = Marking("dashed", "white", 0.15, wear=wear)
    return (Marking("solid", "yellow", 0.15, wear=wear),) + (inner,) * (n_lanes - 1) + (
        Marking("solid", "white", 0.2, wear=wear),)


def terrain_visible(ego: np.ndarray, camera_centre: tuple[float, float]) -> np.ndarray:
    """Points in front of the camera whose line of sight clears the road surface before them.

    ``ego`` is one line ``[N, 3]`` or several ``[..., N, 3]``, each ordered near to far; the
    result has the shape ``ego.shape[:-1]``."""
    cy, cz = camera_centre
    rho = np.hypot(ego[..., 0], ego[..., 1] - cy)
    ahead = ego[..., 1] - cy > 1.0
    elev = np.arctan2(ego[..., 2] - cz, rho)
    elev_masked = np.where(ahead, elev, -np.inf)
    horizon = np.maximum.accumulate(elev_masked, axis=-1)
    return ahead & (elev >= horizon - 1e-3 * np.maximum(1.0, 30.0 / np.maximum(rho, 1.0)))


def _sample_lane(lane, s_local: np.ndarray):
    """Vectorised ``lane.position(s, 0)`` and ``heading_at(s)``; straight beyond the lane's end."""
    from highway_env.road.lane import StraightLane

    if isinstance(lane, StraightLane):
        p = lane.start[None, :] + s_local[:, None] * lane.direction[None, :]
        return p[:, 0], p[:, 1], np.full(s_local.shape, lane.heading)
    inside = np.minimum(s_local, lane.length)
    phi = lane.direction * inside / lane.radius + lane.start_phase
    x = lane.center[0] + lane.radius * np.cos(phi)
    y = lane.center[1] + lane.radius * np.sin(phi)
    yaw = phi + np.pi / 2 * lane.direction
    extra = s_local - inside
    return x + extra * np.cos(yaw), y + extra * np.sin(yaw), yaw


def _build_piece(piece: Piece, start, lane_offsets: np.ndarray, width: float):
    """highway-env lanes (left to right) and the centreline lane for one piece; returns the end pose."""
    from highway_env.road.lane import CircularLane, StraightLane

    x, y, yaw = start
    left = np.array([-math.sin(yaw), math.cos(yaw)])
    p0 = np.array([x, y])
    if piece.curvature == 0.0:
        fwd = np.array([math.cos(yaw), math.sin(yaw)])
        p1 = p0 + piece.length_m * fwd
        lanes = [StraightLane(p0 - d * left, p1 - d * left, width=width) for d in lane_offsets]
        centre = StraightLane(p0, p1, width=width)
        return lanes, centre, (p1[0], p1[1], yaw)
    R = 1.0 / abs(piece.curvature)
    dphi = piece.length_m / R
    if piece.curvature > 0:  # left turn: centre on the left, phase increasing (highway-env "clockwise")
        c = p0 + R * left
        phase0, sign, cw = yaw - math.pi / 2, 1.0, True
    else:
        c = p0 - R * left
        phase0, sign, cw = yaw + math.pi / 2, -1.0, False
    lanes = [CircularLane(c, R + sign * d, phase0, phase0 + sign * dphi, clockwise=cw, width=width)
             for d in lane_offsets]
    centre = CircularLane(c, R, phase0, phase0 + sign * dphi, clockwise=cw, width=width)
    end = centre.position(centre.length, 0.0)
    return lanes, centre, (end[0], end[1], yaw + sign * dphi)
