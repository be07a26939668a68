"""The split sampler: frame ``i`` of a split is a pure function of ``(split, part, seed, i)``.

A frame is a *scene* (a random road and its renderer: the costly part) and a *view* of it (a
position, heading, camera pose and traffic); training draws many views per scene. The ranges of
each split are named below; lane widths are standard in the common splits so that camera height
is observable from the image, as in Apollo.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from .. import geometry
from ..appearance import HELD_OUT_LIGHTING, Appearance, random_appearance
from ..elevation import ElevationConfig, Feature, Hill
from ..render import Obstacle, RenderConfig, Renderer
from ..road import Marking, Piece, Road, RoadConfig
from ..truth import Frame, annotate

#: appended only: a split's index seeds its frames, so the frames of the earlier splits never change
SPLITS = ("balanced", "rare", "visual", "hills", "curves", "broad", "bends")
PARTS = ("train", "test")
HEIGHT_RANGE = (1.4, 1.8)  # Apollo's [m]
PITCH_RANGE_DEG = (0.0, 10.0)  # Apollo's
VIEW_S_M = (5.0, 80.0)  # where along the road a view is taken
LANE_JITTER_M = 0.5  # lateral offset from the lane centre
HEADING_STD_DEG = 1.5  # heading relative to the road
VEHICLE_AHEAD_M, MAX_VEHICLES = (12.0, 90.0), 3  # other vehicles: distance ahead, how many at most


def check_split(split: str) -> str:
    if split not in SPLITS:
        raise ValueError(f"split must be one of {', '.join(SPLITS)}, got {split!r}")
    return split


def parse_size(text: str) -> tuple[int, int]:
    """``'360x480'`` -> (360, 480) as (height, width)."""
    try:
        h, w = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise ValueError(f"--size must look like HEIGHTxWIDTH, e.g. 1080x1920, got {text!r}") from None
    geometry.validate_size(h, w, "--size")
    return h, w


def frame_rng(split: str, part: str, seed: int, index: int) -> np.random.Generator:
    if part not in PARTS:
        raise ValueError(f"part must be train or test, got {part!r}")
    return np.random.default_rng([SPLITS.index(check_split(split)), PARTS.index(part), int(seed), int(index)])


@dataclass(frozen=True)
class RoadRanges:
    """The ranges a split draws its roads from (``lanes`` as numpy's ``integers``: high exclusive)."""

    lanes: tuple[int, int]
    p_curve: float  # chance that the middle piece curves
    curvature: tuple[float, float]  # |1 / radius| [1/m]
    grade: tuple[float, float]  # peak grade of the hill component [-]
    wavelength_m: tuple[float, float]  # of the hill component
    p_feature: float  # chance of a crest or dip
    feature_height_m: tuple[float, float]  # |height|
    lane_width_m: tuple[float, float]  # (low, high) uniform, or (mean, std) normal when ``normal_width``
    normal_width: bool
    max_turn_rad: float = float("inf")  # the curve piece ends after this much heading change


#: the balanced and visual splits: gentle curves and hills, standard lane widths (so that camera
#: height is observable from the image, as in Apollo)
COMMON_ROADS = RoadRanges(lanes=(2, 5), p_curve=0.6, curvature=(0.0, 1 / 300), grade=(0.0, 0.04),
                          wavelength_m=(250.0, 700.0), p_feature=0.25, feature_height_m=(0.5, 1.5),
                          lane_width_m=(3.6, 0.08), normal_width=True)
#: the rare split: tight curves, steep short hills, big crests and dips, any lane width
RARE_ROADS = RoadRanges(lanes=(4, 6), p_curve=1.0, curvature=(1 / 150, 1 / 40), grade=(0.05, 0.08),
                        wavelength_m=(120.0, 300.0), p_feature=0.6, feature_height_m=(0.5, 3.0),
                        lane_width_m=(3.0, 4.0), normal_width=False)
#: the hills split: the common roads (standard widths, gentle curves) over the built-in scenarios'
#: kind of terrain: long steep hills and, mostly, a crest or dip on top (rolling_hills: 6 %, a 2 m
#: crest; mixed: 5 %, a 1.5 m dip), where the road ahead leaves the plane under the car the most
HILLS_ROADS = RoadRanges(lanes=(2, 5), p_curve=0.6, curvature=(0.0, 1 / 300), grade=(0.04, 0.07),
                         wavelength_m=(250.0, 500.0), p_feature=0.8, feature_height_m=(1.0, 2.5),
                         lane_width_m=(3.6, 0.08), normal_width=True)
#: the curves split: the common roads on 2-3 lanes through a tight curve (radius 50-300 m) of at most
#: 120 degrees, the curves a car meets on rural and urban roads (the other common splits curve no
#: tighter than 300 m; rare's tight curves come only with 4-5 lanes and steep hills)
CURVES_ROADS = dataclasses.replace(COMMON_ROADS, lanes=(2, 4), p_curve=1.0, curvature=(1 / 300, 1 / 50),
                                   max_turn_rad=float(np.radians(120.0)))
#: the broad split, for training: every road a car drives, tight curves on any number of lanes over
#: gentle or steep hills with crests and dips, any lane width
BROAD_ROADS = RoadRanges(lanes=(2, 6), p_curve=0.8, curvature=(0.0, 1 / 50), grade=(0.0, 0.07),
                         wavelength_m=(150.0, 600.0), p_feature=0.5, feature_height_m=(0.5, 2.5),
                         lane_width_m=(3.0, 4.0), normal_width=False, max_turn_rad=float(np.radians(150.0)))
#: the bends split, for training: the 100-200 m bends where a closed loop drifts and brakes (2-3
#: lanes, the common roads' hills), taken for up to 120 degrees
BENDS_ROADS = dataclasses.replace(CURVES_ROADS, curvature=(1 / 200, 1 / 100))
ROADS = {"balanced": COMMON_ROADS, "visual": COMMON_ROADS, "rare": RARE_ROADS, "hills": HILLS_ROADS,
         "curves": CURVES_ROADS, "broad": BROAD_ROADS,
         "bends": BENDS_ROADS}
FIRST_PIECE_M = (0.0, 60.0)  # a straight of random length, then a 260 m curve, then 100 m straight
CURVE_PIECE_M, LAST_PIECE_M = 260.0, 100.0
FEATURE_START_M, FEATURE_LENGTH_M = (20.0, 120.0), (60.0, 150.0)
ROUGHNESS_CHOICES_M3 = (0.0, 16e-6)  # smooth, or ISO 8608 class A
P_WORN, WEAR = 0.3, (0.0, 0.6)
P_DIVIDED = 0.25  # a divided road: double yellow on the left
SHOULDER_M = (0.5, 3.0)


def sample_road(rng: np.random.Generator, split: str,
                lane_width_m: tuple[float, float] | None = None) -> RoadConfig:
    """A random road of ``split``; ``lane_width_m`` (low, high), if given, draws the lane width
    uniformly from it in place of the split's own draw (training: a model that only ever sees
    standard widths learns the width and not the lines, docs/training.md round 30); low == high
    gives that width to the very road the split would draw (every other draw the same)."""
    r = ROADS[check_split(split)]
    n_lanes = int(rng.integers(*r.lanes))
    curved = r.p_curve >= 1.0 or rng.random() < r.p_curve
    curv = rng.choice([-1, 1]) * rng.uniform(*r.curvature) if curved else 0.0
    grades = rng.uniform(*r.grade)
    wl = rng.uniform(*r.wavelength_m)
    first = rng.uniform(*FIRST_PIECE_M)
    curve_len = CURVE_PIECE_M if curv == 0 else min(CURVE_PIECE_M, r.max_turn_rad / abs(curv))
    pieces = (Piece(first), Piece(float(curve_len), float(curv)), Piece(LAST_PIECE_M))
    feats = ()
    if rng.random() < r.p_feature:
        feats = (Feature(float(rng.uniform(*FEATURE_START_M)), float(rng.uniform(*FEATURE_LENGTH_M)),
                         float(rng.choice([-1, 1]) * rng.uniform(*r.feature_height_m))),)
    elev = ElevationConfig(hills=(Hill(float(grades), float(wl), float(rng.uniform(0, 2 * np.pi))),),
                           features=feats, roughness_m3=float(rng.choice(list(ROUGHNESS_CHOICES_M3))),
                           seed=int(rng.integers(2**31)))
    wear = float(rng.uniform(*WEAR)) if rng.random() < P_WORN else 0.0
    markings = ()
    if rng.random() < P_DIVIDED:
        base = [Marking("double", "yellow", 0.12, wear=wear)]
        base += [Marking("dashed", "white", 0.15, wear=wear)] * (n_lanes - 1)
        markings = tuple(base + [Marking("solid", "white", 0.2, wear=wear)])
    if lane_width_m is not None and lane_width_m[0] != lane_width_m[1]:
        width = float(rng.uniform(*lane_width_m))
    else:  # the split's own draw; one width asked for replaces it, the road's other draws unchanged
        if r.normal_width:
            width = float(np.clip(rng.normal(*r.lane_width_m), 3.0, 4.0))
        else:
            width = float(rng.uniform(*r.lane_width_m))
        if lane_width_m is not None:
            width = float(lane_width_m[0])
    return RoadConfig(pieces=pieces, n_lanes=n_lanes, lane_width_m=width,
                      shoulder_m=float(rng.uniform(*SHOULDER_M)), elevation=elev, markings=markings,
                      wear=wear, seed=int(rng.integers(2**31)))


def sample_appearance(rng: np.random.Generator, split: str) -> Appearance:
    if split == "visual":
        return random_appearance(rng, HELD_OUT_LIGHTING, strong=True)
    return random_appearance(rng)


@dataclass
class Scene:
    """A road and its renderer: what many views of one scene share (the costly part to build)."""

    split: str
    road: Road
    renderer: Renderer


def sample_scene(rng: np.random.Generator, split: str, size: tuple[int, int] = geometry.DEFAULT_SIZE,
                 lane_width_m: tuple[float, float] | None = None) -> Scene:
    """A random road and appearance of ``split`` (``lane_width_m``: as :func:`sample_road`'s)."""
    road = Road(sample_road(rng, split, lane_width_m))
    renderer = Renderer(road, sample_appearance(rng, split), RenderConfig(*size), seed=int(rng.integers(2**31)))
    return Scene(split, road, renderer)


@dataclass(frozen=True)
class ViewState:
    """Where a view's camera is, relative to its lane: what a recorded closed-loop drive gives
    (:mod:`perception.clgo.states`) in place of the sampled ranges."""

    offset_m: float  # from the lane's centre, right positive
    heading_rad: float  # off the road's heading, positive = left
    height_m: float
    pitch_rad: float


def render_view(scene: Scene, rng: np.random.Generator, centre_lines: bool = True,
                lane_jitter_m: float = LANE_JITTER_M, heading_std_deg: float = HEADING_STD_DEG,
                state: ViewState | None = None) -> Frame:
    """One view of ``scene``: a random position, heading, camera pose and traffic, with its truth
    (without centre lines when ``centre_lines`` is false: training does not use them); the camera
    within ``lane_jitter_m`` of a lane's centre, heading N(0, ``heading_std_deg``) off the road's
    (the test splits keep the defaults; wider views train for the states a drifting car visits).
    ``state`` replaces the sampled offset, heading and camera pose (the lane and place stay random)."""
    road, renderer = scene.road, scene.renderer
    s0 = float(rng.uniform(*VIEW_S_M))
    lane = int(rng.integers(road.n_lanes))
    d0 = float(road.lane_offsets()[lane] + rng.uniform(-lane_jitter_m, lane_jitter_m))
    heading = float(np.radians(rng.normal(0, heading_std_deg)))
    h = float(rng.uniform(*HEIGHT_RANGE))
    phi = float(np.radians(rng.uniform(*PITCH_RANGE_DEG)))
    if state is not None:
        d0 = float(road.lane_offsets()[lane] + state.offset_m)
        heading, h = state.heading_rad, float(np.clip(state.height_m, *geometry.HEIGHT_RANGE_M))
        phi = float(np.clip(state.pitch_rad, *geometry.PITCH_RANGE_RAD))
    frame = road.frame_at(s0, d0, heading)
    obstacles = [Obstacle(s0 + float(rng.uniform(*VEHICLE_AHEAD_M)),
                          float(road.lane_offsets()[rng.integers(road.n_lanes)]),
                          color=tuple(int(c) for c in rng.integers(20, 230, 3)))
                 for _ in range(int(rng.integers(0, MAX_VEHICLES + 1)))]
    out = renderer.render(frame, s0, h, phi, obstacles, rng=rng, masks=True)
    return annotate(road, frame, s0, h, phi, renderer.K, out.image, out.occluder_mask, centre_lines)


def render_sample(split: str, part: str, seed: int, index: int,
                  size: tuple[int, int] = geometry.DEFAULT_SIZE, lane_width_m: float | None = None) -> Frame:
    """Frame ``index`` of ``split``/``part``: a random road, pose, appearance and traffic (every
    lane ``lane_width_m`` wide, if given, in place of the split's draw)."""
    rng = frame_rng(split, part, seed, index)
    widths = None if lane_width_m is None else (float(lane_width_m), float(lane_width_m))
    return render_view(sample_scene(rng, split, size, widths), rng)
