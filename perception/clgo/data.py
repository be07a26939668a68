"""Training targets from ground truth, and the on-the-fly rendered training stream."""
from __future__ import annotations

import numpy as np
import torch

from clgo_env.dataset import Frame, render_sample

#: the paper's resampling Y positions [m]
Y_STEPS = (3.0, 5.0, 10.0, 15.0, 20.0, 30.0, 40.0, 50.0, 65.0, 80.0, 100.0)
MAX_LANES = 7


def lane_targets(lanes: list[np.ndarray], visibility: list[np.ndarray], y_steps=Y_STEPS, max_lanes=MAX_LANES):
    """Per GT lane: X, Z at ``y_steps`` (``xz [N, K, 2]``), ``valid [N, K]``, ``bounds [N, 2]`` (Y/100).

    Only visible points count; a lane is cut where its Y stops increasing; lanes with fewer than two
    visible points or no sample inside their Y range are dropped; at most ``max_lanes`` lanes, those
    nearest the camera laterally."""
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
        valid = (y >= p[0, 1]) & (y <= p[-1, 1])
        if not valid.any():
            continue
        x = np.interp(y, p[:, 1], p[:, 0])
        z = np.interp(y, p[:, 1], p[:, 2])
        out.append((np.stack([x, z], -1), valid, np.array([p[0, 1], p[-1, 1]]) / 100.0))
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
    """Colour jitter: per-channel gain, brightness, contrast (lighting augmentation)."""
    img = image.astype(np.float32)
    gain = rng.uniform(0.85, 1.15, 3) * rng.uniform(0.7, 1.3)
    mean = img.mean()
    contrast = rng.uniform(0.75, 1.25)
    img = (img - mean) * contrast + mean
    return np.clip(img * gain, 0, 255).astype(np.uint8)


def frame_to_sample(frame: Frame) -> dict:
    xz, valid, bounds, mask = lane_targets(frame.lane_lines, frame.lane_visibility)
    return {"image": torch.from_numpy(np.ascontiguousarray(frame.image.transpose(2, 0, 1))),
            "xz": torch.from_numpy(xz), "valid": torch.from_numpy(valid), "bounds": torch.from_numpy(bounds),
            "lane_mask": torch.from_numpy(mask), "h": torch.tensor(frame.cam_height, dtype=torch.float32),
            "phi": torch.tensor(frame.cam_pitch, dtype=torch.float32)}


def collate(samples: list[dict]) -> dict:
    batch = {k: torch.stack([s[k] for s in samples]) for k in samples[0]}
    batch["y"] = torch.tensor(Y_STEPS, dtype=torch.float32)
    return batch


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
