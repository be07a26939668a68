"""The oracle agents: the reference controllers steering on the true ego-lane centre line
(``info['ego_centre']``): ``oracle`` (pure pursuit at the scenario's speed profile) and
``oracle-curve-speed`` (the curve-speed agent's planner and turn cap on the same truth, as the hard
suite's bends need: at its set speeds pure pursuit alone cannot take a 100-150 m bend within the
steering's 3 m/s^2 and leaves the road)."""
from __future__ import annotations

import numpy as np

from .curve_speed import CurveSpeedAgent
from .pure_pursuit import PurePursuitAgent


def true_detection(info: dict | None):
    """The ego lane's two lines from the env's true centre line, 1-60 m ahead, as a Detection."""
    if info is None:
        raise ValueError("the oracle agent needs the env's info (ground truth)")
    from perception.detector import Detection, Lane3D

    pts = np.asarray(info["ego_centre"], float)
    pts = pts[np.all(np.isfinite(pts), axis=1)]
    pts = pts[(pts[:, 1] > 1.0) & (pts[:, 1] < 60.0)]
    half = np.array([info["lane_width"] / 2, 0, 0])
    return Detection([Lane3D(pts - half), Lane3D(pts + half)], None)


class OracleAgent(PurePursuitAgent):
    name = "oracle"
    uses_truth = True

    def act(self, detection, obs, info=None):
        return super().act(true_detection(info), obs, info)


class OracleCurveSpeedAgent(CurveSpeedAgent):
    name = "oracle-curve-speed"
    uses_truth = True

    def act(self, detection, obs, info=None):
        return super().act(true_detection(info), obs, info)
