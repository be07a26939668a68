"""OpenCV rasteriser of the forward camera frame.

Everything is projected with :mod:`clgo_env.geometry`, so pixels agree with the ground truth.
The road is drawn as polygons of the visible runs of a sampled strip (parts hidden behind a crest
are culled), far runs first; per run: terrain, shoulder, asphalt, patches, markings, shadows,
then the vehicles standing on it (so a crest hides the vehicles behind it).
"""
from __future__ import annotations

import functools
from dataclasses import dataclass

import cv2
import numpy as np

from . import geometry
from .appearance import Appearance
from .road import EgoFrame, Road, terrain_visible

SHIFT = 4  # sub-pixel bits for OpenCV polygon vertices
SCALE = 1 << SHIFT
DOUBLE_GAP_M = 0.12


@dataclass(frozen=True)
class Obstacle:
    """Another vehicle, an occluder: a box on the road at arc length ``s_m`` and right offset ``d_m``."""

    s_m: float
    d_m: float
    length_m: float = 4.5
    width_m: float = 1.8
    height_m: float = 1.5
    color: tuple[int, int, int] = (70, 60, 150)


@dataclass(frozen=True)
class RenderConfig:
    height: int = geometry.DEFAULT_SIZE[0]
    width: int = geometry.DEFAULT_SIZE[1]
    far_m: float = 150.0  # how far ahead the road is drawn [m]
    terrain_m: float = 40.0  # terrain drawn this far beside the road [m]

    def __post_init__(self):
        geometry.validate_size(self.height, self.width, "render size")
        if not 30.0 <= self.far_m <= 400.0:
            raise ValueError(f"far_m must be in [30, 400] m, got {self.far_m}")


@dataclass
class RenderOutput:
    image: np.ndarray  # [H, W, 3] uint8, BGR
    marking_mask: np.ndarray | None = None  # [H, W] uint8, 255 where paint (double lines: footprint)
    occluder_mask: np.ndarray | None = None  # [H, W] uint8, 255 where a vehicle is


class Renderer:
    """Draws frames of one road with one appearance. ``seed`` fixes textures and shadow casters."""

    def __init__(self, road: Road, appearance: Appearance = Appearance(), config: RenderConfig = RenderConfig(),
                 seed: int = 0):
        self.road, self.app, self.config = road, appearance, config
        self.K = geometry.Intrinsics.apollo(config.height, config.width)
        rng = np.random.default_rng(seed)
        L = appearance.preset
        g = L.gain * appearance.exposure
        col = lambda c, k=1.0: tuple(int(np.clip(v * g * k, 0, 255)) for v in c)  # noqa: E731
        jitter = appearance.asphalt_jitter
        self.c_terrain, self.c_shoulder = col(L.terrain), col(L.shoulder)
        self.c_asphalt = col(tuple(v + jitter for v in L.asphalt))
        self.c_patch = (col(L.asphalt, 0.8), col(L.asphalt, 1.15))
        self.c_white, self.c_yellow = col(L.white), col(L.yellow)
        self.shadow_keep = L.shadow
        self._background = self._make_background(col(L.sky_top), col(L.sky_horizon), self.c_terrain)
        self._noise = self._make_noise(rng, appearance.noise_std if appearance.noise_std is not None else L.noise_std)
        self._shadows = _casters(rng, road, appearance.shadows, across=True)
        self._patches = _casters(rng, road, appearance.patches, across=False)
        self._paint_edges = self._marking_edges()

    # ------------------------------------------------------------------ setup
    def _make_background(self, top, horizon, terrain) -> np.ndarray:
        H, W = self.config.height, self.config.width
        t = np.linspace(0.0, 1.0, int(1.5 * H))[:, None] ** 0.6
        sky = (1 - t) * np.array(top) + t * np.array(horizon)
        t2 = np.linspace(0.0, 1.0, int(1.5 * H))[:, None] ** 0.3
        ground = (1 - t2) * (0.6 * np.array(horizon) + 0.4 * np.array(terrain)) + t2 * np.array(terrain)
        column = np.concatenate([sky, ground]).astype(np.uint8)
        return np.ascontiguousarray(np.repeat(column[:, None, :], W, axis=1))

    def _make_noise(self, rng, std: float):
        if std <= 0:
            return None
        n = _unit_noise(self.config.height, self.config.width) * std
        return np.clip(n, 0, 255).astype(np.uint8), np.clip(-n, 0, 255).astype(np.uint8)

    def _marking_edges(self):
        """Per lane line: list of (d_left, d_right) stripes [m] and the footprint."""
        out = []
        for d, m in zip(self.road.line_offsets(), self.road.markings):
            w = m.width_m
            if m.kind == "double":
                g = DOUBLE_GAP_M / 2
                stripes = [(d - g - w, d - g), (d + g, d + g + w)]
                out.append((stripes, (d - g - w, d + g + w)))
            else:
                out.append(([(d - w / 2, d + w / 2)], (d - w / 2, d + w / 2)))
        return out

    # ------------------------------------------------------------------ per frame
    def sample_s(self, s_ref: float) -> np.ndarray:
        """Arc lengths of the strip samples: 0.5 m near, 1 m to 60 m, 2 m beyond, plus dash ends."""
        far = s_ref + self.config.far_m
        parts = [np.arange(np.ceil(s_ref / 0.5) * 0.5, s_ref + 20.0, 0.5),
                 np.arange(np.ceil((s_ref + 20.0)), s_ref + 60.0, 1.0),
                 np.arange(np.ceil((s_ref + 60.0) / 2) * 2, far, 2.0)]
        for m in self.road.markings:
            if m.kind == "dashed":
                p = m.dash_m + m.gap_m
                k = np.arange(np.floor(s_ref / p), np.ceil(far / p) + 1) * p
                parts += [k, k + m.dash_m]
        s = np.unique(np.concatenate(parts))
        return s[(s >= s_ref) & (s <= far)]

    def render(self, frame: EgoFrame, s_ref: float, h: float, phi: float, obstacles=(),
               rng: np.random.Generator | None = None, masks: bool = False) -> RenderOutput:
        """Render the view of a camera at pose (h [m], phi [rad]) over ``frame`` (ego origin near ``s_ref``).

        Painter's order: the road is cut into stretches that the camera sees (crests hide what lies
        behind them), drawn far first; each stretch gets its terrain, shoulder and asphalt, repair
        patches, lane paint, shadows, then the vehicles standing on it. Then the sensor: blur, noise.
        ``masks``: also the lane-paint and vehicle masks (255 where drawn)."""
        geometry.validate_pose(h, phi)
        H, W = self.config.height, self.config.width
        img = self._sky_and_terrain(frame, phi)
        paint_mask = np.zeros((H, W), np.uint8) if masks else None
        vehicle_mask = np.zeros((H, W), np.uint8) if masks else None
        s = self.sample_s(s_ref)
        surface, markings = self._project_edges(frame, s, h, phi)
        stretches = self._visible_stretches(frame, s, h, phi)
        for k, (a, b) in enumerate(stretches):
            seg = np.zeros(len(s) - 1, bool)
            seg[a:b] = True
            for strip, color in zip(surface, (self.c_terrain, self.c_shoulder, self.c_asphalt)):
                strip.fill(img, seg, color)
            self._draw_casters(img, frame, h, phi, self._patches, s[a], s[b], shade=None)
            self._draw_markings(img, paint_mask, markings, seg, 0.5 * (s[:-1] + s[1:]))
            if self.shadow_keep < 1.0:
                self._draw_casters(img, frame, h, phi, self._shadows, s[a], s[b], shade=self.shadow_keep)
            # vehicles whose rear stands on this stretch (the farthest stretch also takes those beyond)
            s_near = s[a] if k < len(stretches) - 1 else -np.inf
            s_far = s[b] if k > 0 else np.inf
            for o in sorted(obstacles, key=lambda o: -(o.s_m - s_ref)):
                rear = o.s_m - o.length_m / 2
                if s_near <= rear < s_far or (k == 0 and rear >= s_far):
                    self._draw_vehicle(img, vehicle_mask, frame, h, phi, o)
        return RenderOutput(self._sensor(img, rng), paint_mask, vehicle_mask)

    # ------------------------------------------------------------------ the steps of render()
    def _sky_and_terrain(self, frame: EgoFrame, phi: float) -> np.ndarray:
        """The background (sky gradient over terrain) with its horizon where the camera sees it."""
        H = self.config.height
        v_h = geometry.horizon_row(phi - frame.slope, self.K)
        off = int(np.clip(round(1.5 * H - v_h), 0, self._background.shape[0] - H))
        return self._background[off:off + H].copy()

    def _project_edges(self, frame: EgoFrame, s: np.ndarray, h: float, phi: float):
        """Every edge of the road's strips (lines of constant lateral offset), sampled at ``s`` and
        projected in one go: the terrain, shoulder and asphalt strips, and per lane line its paint
        stripes and its footprint (what the paint mask records)."""
        road = self.road
        half = road.half_width
        sh = half + road.config.shoulder_m
        surface = [(-sh - self.config.terrain_m, sh + self.config.terrain_m), (-sh, sh), (-half - 0.3, half + 0.3)]
        offsets = [d for pair in surface for d in pair]
        for stripes, foot in self._paint_edges:
            offsets += [d for pair in stripes + [foot] for d in pair]
        z = road.elevation.z(s)
        xy = road.position(s[None, :], np.array(offsets)[:, None])  # [n_edges, n_s, 2]
        world = np.concatenate([xy, np.broadcast_to(z, xy.shape[:2])[..., None]], axis=-1)
        ego = frame.to_ego(world.reshape(-1, 3)).reshape(world.shape)
        with np.errstate(divide="ignore", invalid="ignore"):
            uv, depth = geometry.project(ego, h, phi, self.K)
        pix = np.round(uv * SCALE)
        pix = np.where(np.isfinite(pix), np.clip(pix, -2**26, 2**26), 0).astype(np.int32)
        front = depth > geometry.MIN_DEPTH_M
        front_seg = front[:, :-1] & front[:, 1:]  # both ends of a segment in front of the camera
        edges = iter(range(len(offsets)))

        def strip() -> _Strip:
            i, j = next(edges), next(edges)
            return _Strip(pix[i], pix[j], front_seg[i] & front_seg[j], depth[i])

        surface_strips = [strip() for _ in surface]
        markings = []
        for line, (stripes, _) in enumerate(self._paint_edges):
            markings.append((self.road.markings[line], [strip() for _ in stripes], strip()))
        return surface_strips, markings

    def _visible_stretches(self, frame: EgoFrame, s: np.ndarray, h: float, phi: float) -> list[tuple[int, int]]:
        """Runs ``(a, b)`` of segments ``a..b-1`` of the road that the camera sees, far first."""
        centre = self.road.position(s, 0.0)
        c_ego = frame.to_ego(np.column_stack([centre, self.road.elevation.z(s)]))
        vis = terrain_visible(c_ego, geometry.camera_centre(h, phi))
        return _runs(vis[:-1] & vis[1:])[::-1]

    def _marking_colour(self, marking) -> tuple[int, int, int]:
        color = self.c_yellow if marking.color == "yellow" else self.c_white
        if marking.wear > 0:  # worn paint fades towards the asphalt
            color = tuple(int(c * (1 - 0.5 * marking.wear) + a * 0.5 * marking.wear)
                          for c, a in zip(color, self.c_asphalt))
        return color

    def _draw_markings(self, img, paint_mask, markings, seg: np.ndarray, s_mid: np.ndarray) -> None:
        """The lane paint on the segments ``seg``: each stripe where the line is painted, and a
        one-pixel centre line where the footprint is thinner than 2 px (sub-pixel far paint)."""
        for line, (marking, stripes, foot) in enumerate(markings):
            painted = self.road.painted(line, s_mid) & seg
            color = self._marking_colour(marking)
            for stripe in stripes:
                stripe.fill(img, painted, color)
            if paint_mask is not None:
                foot.fill(paint_mask, painted, 255)
            m = painted & foot.front
            width_px = self.K.fx * marking.width_m / np.maximum(foot.depth_left, 1e-3)
            thin = m & (width_px[:-1] < 2.0)
            centre_pix = (foot.left + foot.right) // 2
            polys = [centre_pix[i0:i1 + 1] for i0, i1 in _runs(thin)]
            if polys:
                cv2.polylines(img, polys, False, color, 1, cv2.LINE_8, SHIFT)
                if paint_mask is not None:
                    cv2.polylines(paint_mask, polys, False, 255, 1, cv2.LINE_8, SHIFT)

    def _sensor(self, img: np.ndarray, rng: np.random.Generator | None) -> np.ndarray:
        """Lens blur, then sensor noise (a random crop of the precomputed noise bank)."""
        H, W = self.config.height, self.config.width
        if self.app.blur_px:
            img = cv2.GaussianBlur(img, (self.app.blur_px, self.app.blur_px), 0)
        if self._noise is not None and rng is not None:
            oy, ox = int(rng.integers(0, H)), int(rng.integers(0, W))
            pos, neg = self._noise
            cv2.add(img, pos[oy:oy + H, ox:ox + W], dst=img)
            cv2.subtract(img, neg[oy:oy + H, ox:ox + W], dst=img)
        return img

    # ------------------------------------------------------------------ pieces
    def _draw_casters(self, img, frame, h, phi, casters, s0, s1, shade):
        if casters is None or len(casters) == 0:
            return
        sel = casters[(casters[:, 0] > s0 - 10) & (casters[:, 0] < s1 + 10)]
        if len(sel) == 0:
            return
        ang = np.linspace(0, 2 * np.pi, 9)[:-1]
        ss = sel[:, 0:1] + sel[:, 2:3] * np.cos(ang)  # [n, 8] outline of every ellipse at once
        dd = sel[:, 1:2] + sel[:, 3:4] * np.sin(ang)
        xy = self.road.position(ss.ravel(), dd.ravel())
        ego = frame.to_ego(np.column_stack([xy, self.road.elevation.z(ss.ravel())]))
        uv, dep = geometry.project(ego, h, phi, self.K)
        uv, dep = uv.reshape(len(sel), len(ang), 2), dep.reshape(len(sel), len(ang))
        front = np.all(dep > geometry.MIN_DEPTH_M, axis=1)
        polys = list(np.round(uv[front] * SCALE).astype(np.int32))
        kinds = sel[front, 4].astype(int).tolist()
        if not polys:
            return
        if shade is None:
            for p, kind in zip(polys, kinds):
                cv2.fillPoly(img, [p], self.c_patch[kind % 2], cv2.LINE_8, SHIFT)
            return
        mask = np.zeros(img.shape[:2], np.uint8)
        cv2.fillPoly(mask, polys, 255, cv2.LINE_8, SHIFT)
        dark = cv2.convertScaleAbs(img, alpha=shade)
        cv2.copyTo(dark, mask, img)

    def _draw_vehicle(self, img, omask, frame, h, phi, o: Obstacle):
        ss = np.array([o.s_m - o.length_m / 2, o.s_m + o.length_m / 2])
        dd = np.array([o.d_m - o.width_m / 2, o.d_m + o.width_m / 2])
        S, D = np.meshgrid(ss, dd, indexing="ij")
        xy = self.road.position(S.ravel(), D.ravel())
        zb = self.road.elevation.z(S.ravel())
        base = np.column_stack([xy, zb])
        top = base + np.array([0.0, 0.0, o.height_m])
        ego = frame.to_ego(np.vstack([base, top]))
        uv, dep = geometry.project(ego, h, phi, self.K)
        if not np.all(dep > geometry.MIN_DEPTH_M):
            return
        p = np.round(uv * SCALE).astype(np.int32)
        hull = cv2.convexHull(p)
        cv2.fillConvexPoly(img, hull, o.color, cv2.LINE_8, SHIFT)
        rear = p[[0, 1, 5, 4]]  # near face: base (s0,d0),(s0,d1), top (s0,d1),(s0,d0)
        cv2.fillConvexPoly(img, rear, tuple(int(c * 0.6) for c in o.color), cv2.LINE_8, SHIFT)
        glass = np.array([rear[3] + (rear[0] - rear[3]) * 0.1, rear[2] + (rear[1] - rear[2]) * 0.1,
                          rear[2] + (rear[1] - rear[2]) * 0.4, rear[3] + (rear[0] - rear[3]) * 0.4]).astype(np.int32)
        cv2.fillConvexPoly(img, glass, (40, 35, 30), cv2.LINE_8, SHIFT)
        if omask is not None:
            cv2.fillConvexPoly(omask, hull, 255, cv2.LINE_8, SHIFT)


@functools.lru_cache(maxsize=4)
def _unit_noise(height: int, width: int) -> np.ndarray:
    """A fixed bank of unit Gaussian sensor noise, twice the frame size (frames take random crops)."""
    return np.random.default_rng(12345).standard_normal((2 * height, 2 * width, 3), dtype=np.float32)


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """Runs of True segments: (first sample, last sample) with segments first..last-1 True."""
    m = np.concatenate([[0], mask.astype(np.int8), [0]])
    d = np.diff(m)
    return list(zip(np.flatnonzero(d == 1), np.flatnonzero(d == -1)))


@dataclass
class _Strip:
    """The band between two projected road edges: fixed-point pixels ``[n_s, 2]`` of each edge,
    ``front [n_s - 1]`` (segments with all four corners in front of the camera) and the left edge's
    depth ``[n_s]``."""

    left: np.ndarray
    right: np.ndarray
    front: np.ndarray
    depth_left: np.ndarray

    def fill(self, img: np.ndarray, seg: np.ndarray, color) -> None:
        _fill_strip(img, self.left, self.right, seg & self.front, color)


def _fill_strip(img, left: np.ndarray, right: np.ndarray, seg_mask: np.ndarray, color) -> None:
    """Fill the strip between two sampled edges ``[n_s, 2]`` (fixed-point) over runs of ``seg_mask``."""
    polys = [np.concatenate([left[a:b + 1], right[a:b + 1][::-1]]) for a, b in _runs(seg_mask)]
    if polys:
        cv2.fillPoly(img, polys, color, cv2.LINE_8, SHIFT)


def _casters(rng, road: Road, per_100m: int, across: bool) -> np.ndarray:
    """World-fixed ellipses (s, d, semi-axis along s, semi-axis along d, kind) for shadows/patches."""
    n = int(per_100m * road.length / 100.0)
    if n == 0:
        return np.zeros((0, 5))
    s = rng.uniform(0, road.length + 150.0, n)
    half = road.half_width + road.config.shoulder_m
    if across:  # tree and pole shadows reaching across the road from one side
        d = rng.uniform(-half - 2, half + 2, n)
        a_s, a_d = rng.uniform(0.5, 3.0, n), rng.uniform(1.0, 6.0, n)
    else:  # repairs and stains on the asphalt
        d = rng.uniform(-road.half_width, road.half_width, n)
        a_s, a_d = rng.uniform(0.5, 4.0, n), rng.uniform(0.3, 1.5, n)
    return np.column_stack([s, d, a_s, a_d, rng.integers(0, 2, n)])
