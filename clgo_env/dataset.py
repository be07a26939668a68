"""Rendered frames with ground truth in the Apollo 3D Lane Synthetic format, and a reader for both
these exports and the real dataset.

Usage::

    python -m clgo_env.dataset export --out DIR --split balanced|rare|visual --frames N --seed S
                                      [--part test|train] [--size 1080x1920]

writes ``DIR/images/<split>_<part>/NNNNNN.jpg`` and ``DIR/data_splits/<split>/<part>.json`` (JSON
lines). The JSON file appears only when the export is complete; an interrupted export leaves
``<part>.json.partial`` holding only whole lines, and running the same command again resumes it.

Frame ``i`` of a split is a pure function of ``(split, part, seed, i)``, so training can render
the same distribution on the fly and the test split is reproducible without shipping images.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from . import geometry
from .appearance import HELD_OUT_LIGHTING, Appearance, random_appearance
from .elevation import ElevationConfig, Feature, Hill
from .render import Obstacle, RenderConfig, Renderer
from .road import Marking, Piece, Road, RoadConfig
from .truth import EXPORT_STEP_M, Frame, annotate  # noqa: F401  (re-exported)

SPLITS = ("balanced", "rare", "visual")
PARTS = ("train", "test")
HEIGHT_RANGE = (1.4, 1.8)  # Apollo's [m]
PITCH_RANGE_DEG = (0.0, 10.0)  # Apollo's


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


# ---------------------------------------------------------------------------------------------
# Scene sampling per split
# ---------------------------------------------------------------------------------------------
def sample_road(rng: np.random.Generator, split: str) -> RoadConfig:
    rare = split == "rare"
    n_lanes = int(rng.integers(4, 6) if rare else rng.integers(2, 5))
    if rare:
        curv = rng.choice([-1, 1]) * rng.uniform(1 / 150, 1 / 40)
        grades = rng.uniform(0.05, 0.08)
        wl = rng.uniform(120, 300)
    else:
        curv = rng.choice([-1, 1]) * rng.uniform(0, 1 / 300) if rng.random() < 0.6 else 0.0
        grades = rng.uniform(0.0, 0.04)
        wl = rng.uniform(250, 700)
    first = rng.uniform(0, 60)
    pieces = (Piece(first), Piece(260.0, float(curv)), Piece(100.0))
    feats = ()
    if rng.random() < (0.6 if rare else 0.25):
        feats = (Feature(float(rng.uniform(20, 120)), float(rng.uniform(60, 150)),
                         float(rng.choice([-1, 1]) * rng.uniform(0.5, 3.0 if rare else 1.5))),)
    elev = ElevationConfig(hills=(Hill(float(grades), float(wl), float(rng.uniform(0, 2 * np.pi))),),
                           features=feats, roughness_m3=float(rng.choice([0.0, 16e-6])),
                           seed=int(rng.integers(2**31)))
    wear = float(rng.uniform(0, 0.6)) if rng.random() < 0.3 else 0.0
    markings = ()
    if rng.random() < 0.25:  # a divided road: double yellow on the left
        base = [Marking("double", "yellow", 0.12, wear=wear)]
        base += [Marking("dashed", "white", 0.15, wear=wear)] * (n_lanes - 1)
        markings = tuple(base + [Marking("solid", "white", 0.2, wear=wear)])
    # lane widths: standard highway lanes in the common splits (so that camera height is observable
    # from the image, as in Apollo), the full 3.0-4.0 m range in the rare split
    width = float(rng.uniform(3.0, 4.0)) if rare else float(np.clip(rng.normal(3.6, 0.08), 3.0, 4.0))
    return RoadConfig(pieces=pieces, n_lanes=n_lanes, lane_width_m=width,
                      shoulder_m=float(rng.uniform(0.5, 3.0)), elevation=elev, markings=markings,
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


def sample_scene(rng: np.random.Generator, split: str, size: tuple[int, int] = geometry.DEFAULT_SIZE) -> Scene:
    """A random road and appearance of ``split``."""
    road = Road(sample_road(rng, split))
    renderer = Renderer(road, sample_appearance(rng, split), RenderConfig(*size), seed=int(rng.integers(2**31)))
    return Scene(split, road, renderer)


def render_view(scene: Scene, rng: np.random.Generator, centre_lines: bool = True) -> Frame:
    """One view of ``scene``: a random position, heading, camera pose and traffic, with its truth
    (without centre lines when ``centre_lines`` is false: training does not use them)."""
    road, renderer = scene.road, scene.renderer
    s0 = float(rng.uniform(5, 80))
    lane = int(rng.integers(road.n_lanes))
    d0 = float(road.lane_offsets()[lane] + rng.uniform(-0.5, 0.5))
    frame = road.frame_at(s0, d0, float(np.radians(rng.normal(0, 1.5))))
    h = float(rng.uniform(*HEIGHT_RANGE))
    phi = float(np.radians(rng.uniform(*PITCH_RANGE_DEG)))
    obstacles = [Obstacle(s0 + float(rng.uniform(12, 90)), float(road.lane_offsets()[rng.integers(road.n_lanes)]),
                          color=tuple(int(c) for c in rng.integers(20, 230, 3)))
                 for _ in range(int(rng.integers(0, 4)))]
    out = renderer.render(frame, s0, h, phi, obstacles, rng=rng, masks=True)
    return annotate(road, frame, s0, h, phi, renderer.K, out.image, out.occluder_mask, centre_lines)


def render_sample(split: str, part: str, seed: int, index: int,
                  size: tuple[int, int] = geometry.DEFAULT_SIZE) -> Frame:
    """Frame ``index`` of ``split``/``part``: a random road, pose, appearance and traffic."""
    rng = frame_rng(split, part, seed, index)
    return render_view(sample_scene(rng, split, size), rng)


# ---------------------------------------------------------------------------------------------
# Export and reading
# ---------------------------------------------------------------------------------------------
def export(out: Path, split: str, frames: int, seed: int, part: str = "test",
           size: tuple[int, int] = geometry.DEFAULT_SIZE, progress: bool = True) -> Path:
    """Render ``frames`` frames; returns the JSON lines file. Resumes a ``.partial`` file."""
    check_split(split)
    if frames < 1:
        raise ValueError(f"--frames must be >= 1, got {frames}")
    from tqdm import tqdm

    out = Path(out)
    img_dir = out / "images" / f"{split}_{part}"
    json_path = out / "data_splits" / split / f"{part}.json"
    img_dir.mkdir(parents=True, exist_ok=True)
    json_path.parent.mkdir(parents=True, exist_ok=True)
    partial = json_path.with_suffix(".json.partial")
    done = 0
    if partial.exists():
        data = partial.read_bytes()
        data = data[: data.rfind(b"\n") + 1]  # drop any torn last line
        partial.write_bytes(data)
        done = data.count(b"\n")
    fd = os.open(partial, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o644)
    try:
        for i in tqdm(range(done, frames), desc=f"export {split}/{part}", disable=not progress, initial=done, total=frames):
            f = render_sample(split, part, seed, i, size)
            f.raw_file = f"images/{split}_{part}/{i:06d}.jpg"
            cv2.imwrite(str(out / f.raw_file), f.image, [cv2.IMWRITE_JPEG_QUALITY, 95])
            os.write(fd, (json.dumps(f.record(), separators=(",", ":")) + "\n").encode())
        os.fsync(fd)
    finally:
        os.close(fd)
    os.replace(partial, json_path)
    return json_path


def read_records(json_path: Path, required: tuple[str, ...] = ("raw_file", "laneLines"),
                 kind: str = "annotation") -> list[dict]:
    """JSON lines of objects (Apollo format); a clear error naming the file and line for a missing
    file, a binary file, a malformed line, a line that is not an object or lacks a ``required``
    field. The one reader of such files, for the dataset and the metric alike."""
    json_path = Path(json_path)
    if not json_path.is_file():
        raise FileNotFoundError(f"no such {kind} file: {json_path}")
    try:
        text = json_path.read_bytes().decode("utf-8")
    except UnicodeDecodeError:
        raise ValueError(f"{json_path}: not a text file (expected JSON lines)") from None
    records = []
    for n, line in enumerate(text.splitlines(), 1):
        if not line.strip():
            continue
        try:
            rec = json.loads(line)
        except json.JSONDecodeError as e:
            raise ValueError(f"{json_path}:{n}: not valid JSON ({e.msg})") from None
        if not isinstance(rec, dict):
            raise ValueError(f"{json_path}:{n}: expected a JSON object, got {type(rec).__name__}")
        for key in required:
            if key not in rec:
                raise ValueError(f"{json_path}:{n}: missing field {key!r}")
        records.append(rec)
    return records


class ApolloDataset:
    """Frames of an Apollo-layout directory (``ROOT/data_splits/<split>/<part>.json`` with
    ``raw_file`` relative to ROOT): the real 1080x1920 dataset or an export of this module.
    Images are resized to ``size``; intrinsics are always Apollo's scaled to ``size``."""

    def __init__(self, root: Path, split: str, part: str = "test", size=geometry.DEFAULT_SIZE):
        self.root = Path(root)
        self.size = size
        json_path = self.root / "data_splits" / split / f"{part}.json"
        self.records = read_records(json_path)

    def __len__(self) -> int:
        return len(self.records)

    def __getitem__(self, i: int) -> Frame:
        rec = self.records[i]
        path = self.root / rec["raw_file"]
        img = cv2.imread(str(path), cv2.IMREAD_COLOR)
        if img is None:
            raise FileNotFoundError(f"cannot read image {path} (record {i})")
        if img.shape[:2] != tuple(self.size):
            img = cv2.resize(img, (self.size[1], self.size[0]), interpolation=cv2.INTER_AREA)
        lanes = [np.asarray(l, float).reshape(-1, 3) for l in rec["laneLines"]]
        vis = [np.asarray(v, float) for v in rec.get("laneLines_visibility", [np.ones(len(l)) for l in lanes])]
        cl = [np.asarray(l, float).reshape(-1, 3) for l in rec.get("centerLines", [])]
        cv = [np.asarray(v, float) for v in rec.get("centerLines_visibility", [np.ones(len(l)) for l in cl])]
        return Frame(img, float(rec.get("cam_height", geometry.MOUNT_HEIGHT_M)), float(rec.get("cam_pitch", 0.0)),
                     lanes, vis, cl, cv, rec["raw_file"])


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m clgo_env.dataset", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = p.add_subparsers(dest="cmd", required=True)
    e = sub.add_parser("export", help="render frames + Apollo-format JSON lines")
    e.add_argument("--out", required=True, type=Path)
    e.add_argument("--split", required=True, help="balanced | rare | visual")
    e.add_argument("--frames", type=int, default=100)
    e.add_argument("--seed", type=int, default=0)
    e.add_argument("--part", default="test", help="test | train")
    e.add_argument("--size", default="360x480", help="HEIGHTxWIDTH, e.g. 1080x1920")
    args = p.parse_args(argv)
    try:
        check_split(args.split)
        path = export(args.out, args.split, args.frames, args.seed, args.part, parse_size(args.size))
    except ValueError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    print(path)
    return 0


if __name__ == "__main__":
    sys.exit(main())
