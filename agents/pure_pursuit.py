"""Pure pursuit on the detected ego-lane centreline."""
from __future__ import annotations

import math

from .base import LaneAgent
from .centreline import line_at


class PurePursuitAgent(LaneAgent):
    """Steers the rear axle along a circle through the centreline point one look-ahead distance
    ``clip(gain * v, min, max)`` [m] ahead: ``delta = atan(2 L x / l^2)``, minus ``offset_gain``
    [rad/m] times the centreline's offset at the front axle (cancels the rear-slip bias in curves)."""

    name = "pure-pursuit"

    def __init__(self, scenario=None, dt: float = 0.05, lookahead_gain: float = 0.6, min_lookahead: float = 8.0,
                 max_lookahead: float = 25.0, offset_gain: float = 0.04, **kw):
        self.gain, self.lmin, self.lmax, self.k_off = lookahead_gain, min_lookahead, max_lookahead, offset_gain
        super().__init__(scenario, dt, **kw)

    def steering(self, c, speed: float) -> float:
        ld = min(max(self.gain * speed, self.lmin), self.lmax)
        y = ld
        x = c.x_at(y)
        if not math.isfinite(x):
            y, x = float(c.y[-1]), float(c.x[-1])
        yr = y + self.camera_to_rear_axle_m
        l2 = x * x + yr * yr
        delta = math.atan(2.0 * self.wheelbase_m * (-x) / l2)
        # the rear axle slips outwards in a curve; a small term on the near offset removes the bias
        near = (c.y <= c.y[0] + 10.0)
        x0 = line_at(c.y[near], c.x[near], self.front_axle_y) if near.sum() >= 2 else float(c.x[0])
        return delta - self.k_off * x0
