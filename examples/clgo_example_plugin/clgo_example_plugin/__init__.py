"""An example plug-in: a detector and an agent that clgo-env finds through entry points.

    pip install ./examples/clgo_example_plugin
    python run_eval.py --detector noisy-oracle --agent cautious --scenarios speed_bumps
    python -m perception.benchmark --detector noisy-oracle --split balanced --frames 50
"""
from __future__ import annotations

import math

import numpy as np

from agents.pure_pursuit import PurePursuitAgent
from perception.detector import FrameInput, Lane3D, Pose


class NoisyOracle:
    """Ground-truth lanes with a pose estimate whose pitch error grows with the true pitch rate:
    a toy model of a detector that struggles when the car pitches quickly."""

    name = "noisy-oracle"
    estimates_pose = True
    reads_truth = True  # an oracle: handed frame.truth

    def __init__(self, gain_s: float = 0.3, seed: int = 0):
        self.gain, self.seed = gain_s, seed
        self.reset()

    def reset(self) -> None:
        self.rng = np.random.default_rng(self.seed)
        self.prev = None

    def estimate_pose(self, frame: FrameInput) -> Pose:
        true = frame.truth.pose
        rate = 0.0 if self.prev is None else (true.pitch_rad - self.prev) * 20.0
        self.prev = true.pitch_rad
        return Pose(true.height_m + self.rng.normal(0, 0.02),
                    true.pitch_rad + self.gain * rate + self.rng.normal(0, math.radians(0.2)))

    def detect(self, frame: FrameInput, pose: Pose) -> list[Lane3D]:
        return [Lane3D(np.asarray(p)[np.asarray(v) > 0], 0.9) for p, v in zip(frame.truth.lanes, frame.truth.visibility)
                if (np.asarray(v) > 0).sum() >= 2]


class CautiousAgent(PurePursuitAgent):
    """Pure pursuit that drives 20 % below the scenario's speed profile."""

    name = "cautious"

    def target_speed(self) -> float:
        return 0.8 * super().target_speed()
