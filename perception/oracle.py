"""The oracle detector: ground truth with optional pose noise, lane noise, dropout and latency.

With ``flat_ground=True`` it behaves like an ideal pose-dependent detector: it sees the true lanes
in the image (true pose) and lifts them back to 3D with the pose it is *given*, assuming a flat
road, so pose errors and hills distort its lanes as they would a real IPM detector's.

``oracle-2d`` (:class:`Oracle2DDetector`) is the reference of the benchmark: the true lanes in the
image, lifted with the pose it is given onto the true road surface (at each point, the road's own
height and grade there), so that with the true pose it returns the truth exactly, hills included,
and every difference under another pose is what that pose error alone does.
"""
from __future__ import annotations

import math
from collections import deque

import numpy as np

from clgo_env import geometry

from .types import DetectorBase, FrameInput, Lane3D, Pose


class OracleDetector(DetectorBase):
    name = "oracle"
    estimates_pose = True
    reads_truth = True  # an oracle: handed frame.truth

    def __init__(self, pose_noise_h_m: float = 0.0, pose_noise_pitch_deg: float = 0.0, lane_noise_m: float = 0.0,
                 dropout: float = 0.0, latency_frames: int = 0, flat_ground: bool = False, seed: int = 0):
        for n, v in (("pose_noise_h_m", pose_noise_h_m), ("pose_noise_pitch_deg", pose_noise_pitch_deg),
                     ("lane_noise_m", lane_noise_m)):
            if v < 0:
                raise ValueError(f"oracle {n} must be >= 0, got {v}")
        if not 0 <= dropout <= 1:
            raise ValueError(f"oracle dropout must be in [0, 1], got {dropout}")
        if latency_frames < 0:
            raise ValueError(f"oracle latency_frames must be >= 0, got {latency_frames}")
        self.sh, self.sp = pose_noise_h_m, math.radians(pose_noise_pitch_deg)
        self.lane_noise, self.dropout, self.latency = lane_noise_m, dropout, int(latency_frames)
        self.flat_ground, self.seed = flat_ground, seed
        self.reset()

    def reset(self) -> None:
        self.rng = np.random.default_rng(self.seed)
        self._history: deque = deque(maxlen=self.latency + 1)

    def _truth(self, frame: FrameInput):
        if frame.truth is None:
            raise ValueError("the oracle detector needs the frame's ground truth")
        self._history.append(frame.truth)
        return self._history[0]

    def estimate_pose(self, frame: FrameInput) -> Pose:
        t = self._truth(frame)
        return Pose(t.pose.height_m + self.rng.normal(0, self.sh) if self.sh else t.pose.height_m,
                    t.pose.pitch_rad + self.rng.normal(0, self.sp) if self.sp else t.pose.pitch_rad)

    def detect(self, frame: FrameInput, pose: Pose) -> list[Lane3D]:
        t = self._history[0] if self._history and self._history[-1] is frame.truth else self._truth(frame)
        K = geometry.Intrinsics.apollo(*frame.image.shape[:2])
        out = []
        for pts, vis in zip(t.lanes, t.visibility):
            p = np.asarray(pts, float)[np.asarray(vis) > 0]
            if len(p) < 2 or (self.dropout and self.rng.random() < self.dropout):
                continue
            if self.lane_noise:
                p = p + np.array([self.rng.normal(0, self.lane_noise), 0.0, 0.0])
            if self.flat_ground:
                uv, _ = geometry.project(p, t.pose.height_m, t.pose.pitch_rad, K)
                Hinv = np.linalg.inv(geometry.homography_ground_to_image(pose.height_m, pose.pitch_rad, K))
                g = geometry.apply_homography(Hinv, uv)
                p = np.column_stack([g, np.zeros(len(g))])
                p = p[(p[:, 1] > 0) & (p[:, 1] < 200)]
                if len(p) < 2:
                    continue
            out.append(Lane3D(p, 1.0))
        return out


class Oracle2DDetector(DetectorBase):
    """``oracle-2d``: a perfect image-space detector that needs a pose. Its lanes are the true
    lanes projected with the true pose and lifted with the given pose onto the true surface
    (:func:`clgo_env.geometry.lift_to_slopes`); its pose estimate is the truth, so ``predicted``
    and ``tracked`` serve as checks (they equal ``gt``, but for the tracker's smoothing)."""

    name = "oracle-2d"
    estimates_pose = True
    reads_truth = True

    def estimate_pose(self, frame: FrameInput) -> Pose:
        if frame.truth is None:
            raise ValueError("oracle-2d needs the frame's ground truth")
        return frame.truth.pose

    def detect(self, frame: FrameInput, pose: Pose) -> list[Lane3D]:
        t = frame.truth
        if t is None:
            raise ValueError("oracle-2d needs the frame's ground truth")
        K = geometry.Intrinsics.apollo(*frame.image.shape[:2])
        out = []
        for pts, vis in zip(t.lanes, t.visibility):
            pts = np.asarray(pts, float)
            seen = pts[np.asarray(vis) > 0]
            if len(seen) < 2:
                continue
            uv, _ = geometry.project(seen, t.pose.height_m, t.pose.pitch_rad, K)
            # the road's grade along the lane at each point (the lane is sampled every metre)
            with np.errstate(divide="ignore", invalid="ignore"):
                slope = np.gradient(pts[:, 2]) / np.gradient(pts[:, 1])
            slope = np.nan_to_num(slope, nan=0.0, posinf=0.0, neginf=0.0)[np.asarray(vis) > 0]
            p = geometry.lift_to_slopes(uv, pose.height_m, pose.pitch_rad, K, seen, slope)
            p = p[np.all(np.isfinite(p), axis=1)]  # beyond the horizon of the pose given
            if len(p) >= 2:
                out.append(Lane3D(p, 1.0))
        return out
