"""Training targets from ground truth, and the on-the-fly rendered training stream."""
from __future__ import annotations

import math

import cv2
import numpy as np
import torch

from clgo_env.dataset import Frame, render_sample, render_view, sample_scene
from clgo_env.dataset.sampling import HEADING_STD_DEG, LANE_JITTER_M

from .states import draw as draw_state
from .tta import mirror_image

#: the paper's resampling Y positions [m]
Y_STEPS = (3.0, 5.0, 10.0, 15.0, 20.0, 30.0, 40.0, 50.0, 65.0, 80.0, 100.0)
#: the paper's positions with the near field filled in. The camera sees the road from about 5.5 m;
#: on the paper's grid the first sample a line's visible part reaches is then 10 m, so nothing
#: supervises the stretch at 6-10 m that the agents steer by (their centre at 8 m, pure pursuit's
#: lookahead from 8 m), and in a bend the cubic's shape there is free (docs/training.md, round 15)
NEAR_Y_STEPS = (3.0, 5.0, 6.0, 7.0, 8.0, 9.0, 10.0, 12.5, 15.0, 20.0, 30.0, 40.0, 50.0, 65.0, 80.0, 100.0)
Y_GRIDS = {"paper": Y_STEPS, "near": NEAR_Y_STEPS}
MAX_LANES = 7
X_LIMIT_M = 10.0  # the top view's and the metric's lateral range
#: [m] the farthest lane end a target asks for: the metric's last Y sample (102 m). The ground truth
#: runs 125 m ahead, beyond what the bounds head can output (1.05 x 100 m) and what the top view
#: shows (101 m); an unreachable target saturated the head's sigmoid, and every lane then ended at
#: 104 m whatever the image showed (docs/training.md, "The far end of the lanes")
FAR_END_M = 102.0


def inside_span(p: np.ndarray, x_limit: float = X_LIMIT_M) -> tuple[float, float] | None:
    """The Y range of the first stretch of the line ``p [N, >=2]`` (Y increasing) within
    ``|X| <= x_limit``, its ends interpolated where the line crosses the limit; None if it never
    is within."""
    inside = np.abs(p[:, 0]) <= x_limit
    if not inside.any():
        return None
    i0 = int(np.argmax(inside))
    left = np.flatnonzero(~inside[i0:])
    i1 = i0 + int(left[0]) - 1 if left.size else len(p) - 1

    def crossing(a: int, b: int) -> float:  # a outside, b inside
        lim = math.copysign(x_limit, p[a, 0])
        t = (lim - p[a, 0]) / (p[b, 0] - p[a, 0])
        return float(p[a, 1] + t * (p[b, 1] - p[a, 1]))

    y0 = crossing(i0 - 1, i0) if i0 > 0 else float(p[0, 1])
    y1 = crossing(i1 + 1, i1) if i1 < len(p) - 1 else float(p[-1, 1])
    return y0, y1


def lane_targets(lanes: list[np.ndarray], visibility: list[np.ndarray], y_steps=Y_STEPS, max_lanes=MAX_LANES,
                 x_limit: float = X_LIMIT_M):
    """Per GT lane: X, Z at ``y_steps`` (``xz [N, K, 2]``), ``valid [N, K]``, ``bounds [N, 2]`` (Y/100,
    where the lane's visible part enters and leaves the top view's ``|X| <= x_limit``, the far one
    at most :data:`FAR_END_M`).

    Only visible points count, and only the lane's first stretch within ``|X| <= x_limit``
    (outside the top view there is nothing to see, and the metric ignores it): a bend's line that
    curves out of the range at 50 m ends there, however far the camera still sees it, or the
    bounds head learns to run the line on, unseen and too straight, inside the range where the
    metric counts it against the line (docs/metric.md, "What a split's F loses"). A lane is cut
    where its Y stops increasing; lanes with fewer than two visible points or no valid sample are
    dropped; at most ``max_lanes`` lanes, those nearest the camera laterally."""
    y = np.asarray(y_steps)
    out = []
    for pts, vis in zip(lanes, visibility):
        p = np.asarray(pts, float)[np.asarray(vis) > 0]
        if len(p) < 2:
            continue
        inc = np.flatnonzero(np.diff(p[:, 1]) <= 0)
        if inc.size:
            p = p[: inc[0] + 1]
        if len(p) < 2:
            continue
        span = inside_span(p, x_limit)
        if span is None:
            continue
        x = np.interp(y, p[:, 1], p[:, 0])
        z = np.interp(y, p[:, 1], p[:, 2])
        valid = (y >= span[0]) & (y <= span[1]) & (np.abs(x) <= x_limit)
        if not valid.any():
            continue
        out.append((np.stack([x, z], -1), valid, np.minimum(span, FAR_END_M) / 100.0))
    out.sort(key=lambda t: abs(t[0][t[1]][0, 0]))
    out = out[:max_lanes]
    n, K = len(out), len(y)
    xz = np.zeros((max_lanes, K, 2), np.float32)
    valid = np.zeros((max_lanes, K), bool)
    bounds = np.zeros((max_lanes, 2), np.float32)
    for i, (a, v, bd) in enumerate(out):
        xz[i], valid[i], bounds[i] = a, v, bd
    mask = np.zeros(max_lanes, bool)
    mask[:n] = True
    return xz, valid, bounds, mask


def augment(image: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Colour jitter: per-channel gain, brightness, contrast (lighting augmentation).

    Each channel's map ``v -> ((v - mean) * contrast + mean) * gain_c`` is applied as a lookup table."""
    gain = rng.uniform(0.85, 1.15, 3) * rng.uniform(0.7, 1.3)
    mean = float(image.mean())
    contrast = rng.uniform(0.75, 1.25)
    v = np.arange(256, dtype=np.float32)[:, None]
    lut = np.clip(((v - mean) * contrast + mean) * gain[None].astype(np.float32), 0, 255).astype(np.uint8)
    return cv2.LUT(image, lut.reshape(256, 1, 3))


def mirror(frame: Frame) -> Frame:
    """``frame`` seen in a mirror through the camera's optical axis: the image flipped about the
    principal point's column (``u -> 2 cx - u``; a plain ``image[:, ::-1]`` mirrors about
    ``(W - 1) / 2``, one pixel off at ``cx = W / 2``: 1.6 cm at 8 m, the size of the biases this
    augmentation is there to remove), every line's X negated, the camera pose kept (it has no roll
    and no yaw offset). The left-right augmentation of lane detectors: a model trained on both
    sides of every scene has no reason to lean to one side (docs/training.md, round 30)."""
    image = mirror_image(frame.image)
    neg = lambda lines: [np.asarray(p, float) * np.array([-1.0, 1.0, 1.0]) for p in lines]  # noqa: E731
    return Frame(image, frame.cam_height, frame.cam_pitch, neg(frame.lane_lines),
                 [np.asarray(v).copy() for v in frame.lane_visibility], neg(frame.centre_lines),
                 [np.asarray(v).copy() for v in frame.centre_visibility], frame.raw_file)


def frame_to_sample(frame: Frame, y_steps=Y_STEPS) -> dict:
    """A training sample: the image, the lanes' targets at ``y_steps`` (one of :data:`Y_GRIDS`),
    the camera pose."""
    xz, valid, bounds, mask = lane_targets(frame.lane_lines, frame.lane_visibility, y_steps)
    return {"image": torch.from_numpy(np.ascontiguousarray(frame.image)),  # [H, W, 3]; collate makes it CHW
            "y": tuple(float(v) for v in y_steps),
            "xz": torch.from_numpy(xz), "valid": torch.from_numpy(valid), "bounds": torch.from_numpy(bounds),
            "lane_mask": torch.from_numpy(mask), "h": torch.tensor(frame.cam_height, dtype=torch.float32),
            "phi": torch.tensor(frame.cam_pitch, dtype=torch.float32)}


def collate(samples: list[dict]) -> dict:
    """Stacked samples; ``image`` becomes ``[B, 3, H, W]`` uint8 in channels-last memory (a view of
    the stacked HWC frames, no transposing copy); ``y`` the samples' one grid of Y positions."""
    grids = {s["y"] for s in samples}
    if len(grids) != 1:
        raise ValueError(f"a batch's samples have {len(grids)} different Y grids; one is needed")
    batch = {k: torch.stack([s[k] for s in samples]) for k in samples[0] if k not in ("image", "y")}
    batch["image"] = torch.from_numpy(np.stack([s["image"].numpy() for s in samples])).permute(0, 3, 1, 2)
    batch["y"] = torch.tensor(grids.pop(), dtype=torch.float32)
    return batch


class SceneStream(torch.utils.data.IterableDataset):
    """The training stream, batched: each batch is ``batch`` frames of ``batch`` different scenes,
    and every scene gives ``views`` frames (one per batch over ``views`` consecutive batches:
    another position, heading, pose, traffic and colour jitter; with ``states``, a share
    ``states_p`` of the views takes its offset, heading and camera pose from recorded closed-loop
    drives instead; a share ``mirror_p`` is mirrored left-right, :func:`mirror`; ``lane_width_m``
    (low, high) draws every road's lane width uniformly in place of its split's), so that building
    a road and its renderer (~35 ms) is paid once per ``views`` frames instead of once per frame.

    Batch ``n`` is a pure function of ``(seed, n, workers)``: with ``W`` DataLoader workers, batch
    ``n`` comes from worker ``n % W`` (the DataLoader's round robin) as its local batch
    ``t = n // W``; worker ``w``'s local batch ``t`` shows view ``t % views`` of the scenes of its
    block ``(t // views) * W + w``. ``start`` (a batch index) resumes the stream exactly; the stream
    depends on ``W``, which a resumed run must keep. Use with ``DataLoader(batch_size=None)``."""

    def __init__(self, seed: int = 0, start: int = 0, batch: int = 8, views: int = 16,
                 mix=(("balanced", 0.7), ("rare", 0.3)), augment_p: float = 0.8, lane_jitter_m: float = LANE_JITTER_M,
                 heading_std_deg: float = HEADING_STD_DEG, states=None, states_p: float = 0.0, y_steps=Y_STEPS,
                 mirror_p: float = 0.0, lane_width_m: tuple[float, float] | None = None):
        self.seed, self.start, self.batch, self.views = seed, start, batch, views
        self.mirror_p, self.lane_width_m = mirror_p, lane_width_m
        self.y_steps = tuple(y_steps)
        self.states, self.states_p = states, states_p  # recorded closed-loop states (perception.clgo.states)
        self.mix, self.augment_p = mix, augment_p
        self.lane_jitter_m = lane_jitter_m
        self.heading_std_deg = heading_std_deg
        self._scenes: tuple[int, list] | None = None

    def _scene(self, scene_id: int):
        rng = np.random.default_rng([self.seed, scene_id, 7])
        names, probs = zip(*self.mix)
        split = names[int(rng.choice(len(names), p=np.array(probs) / sum(probs)))]
        return sample_scene(rng, split, lane_width_m=self.lane_width_m)

    def local_batch(self, t: int, worker: int = 0, workers: int = 1) -> dict:
        block, view = (t // self.views) * workers + worker, t % self.views
        if self._scenes is None or self._scenes[0] != block:
            self._scenes = (block, [self._scene(block * self.batch + b) for b in range(self.batch)])
        samples = []
        for b, scene in enumerate(self._scenes[1]):
            rng = np.random.default_rng([self.seed, block * self.batch + b, view, 11])
            state = None
            if self.states is not None and self.states_p > 0:
                srng = np.random.default_rng([self.seed, block * self.batch + b, view, 13])
                if srng.random() < self.states_p:
                    state = draw_state(self.states, srng)
            frame = render_view(scene, rng, centre_lines=False, lane_jitter_m=self.lane_jitter_m,
                                heading_std_deg=self.heading_std_deg, state=state)
            if rng.random() < self.augment_p:
                frame.image = augment(frame.image, rng)
            # its own generator: a run without mirroring draws the stream it always drew
            if self.mirror_p > 0 and np.random.default_rng([self.seed, block * self.batch + b, view, 17]).random() \
                    < self.mirror_p:
                frame = mirror(frame)
            samples.append(frame_to_sample(frame, self.y_steps))
        return collate(samples)

    def __iter__(self):
        info = torch.utils.data.get_worker_info()
        w, W = (info.id, info.num_workers) if info else (0, 1)
        t = max(0, (self.start - w + W - 1) // W)  # the first local batch whose global index >= start
        while True:
            yield self.local_batch(t, w, W)
            t += 1


class RenderedStream(torch.utils.data.IterableDataset):
    """Sample ``i`` (from ``start``) = training frame ``i`` of a split mixture, augmented with a
    generator seeded by ``(seed, i)``: resuming at a sample index reproduces the stream exactly."""

    def __init__(self, seed: int = 0, start: int = 0, mix=(("balanced", 0.7), ("rare", 0.3)), augment_p: float = 0.8):
        self.seed, self.start, self.mix, self.augment_p = seed, start, mix, augment_p

    def sample(self, i: int) -> dict:
        rng = np.random.default_rng([self.seed, i, 99])
        names, probs = zip(*self.mix)
        split = names[int(rng.choice(len(names), p=np.array(probs) / sum(probs)))]
        frame = render_sample(split, "train", self.seed, i)
        if rng.random() < self.augment_p:
            frame.image = augment(frame.image, rng)
        return frame_to_sample(frame)

    def __iter__(self):
        i = self.start
        while True:
            yield self.sample(i)
            i += 1
