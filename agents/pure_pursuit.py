"""Pure pursuit on the detected ego-lane centreline."""
from __future__ import annotations

import math

from .base import LaneAgent
from perception.centreline import line_at


class PurePursuitAgent(LaneAgent):
    """Steers the rear axle along a circle through the centreline point one look-ahead distance
    ``clip(gain * v, min, max)`` [m] ahead: ``delta = atan(2 L x / l^2)``, plus the understeer
    the bend asks for (``K_us v^2 kappa``, kappa from a quadratic fit of the centreline's first
    20 m: the steady offset a kinematic law leaves in a bend), with the chord taken along the rear
    axle's velocity rather than the body's heading (``slip_ff``: in a steady turn the rear tyres
    run at the slip angle ``alpha_r = m l_f a_y / (L C_r)`` that carries the rear axle's share of
    the lateral force, ``a_y`` that of the turn the commands made, so the rear axle moves
    ``alpha_r`` outwards of the heading; a law that ignores it sits about ``lookahead x alpha_r``
    outside the lane centre), minus ``offset_gain`` [rad/m] times
    the centreline's offset at the front axle, scheduled as ``(offset_speed / v)^2`` above
    ``offset_speed``: an undamped offset term that helps at town speeds makes the loop ring at
    motorway speeds behind a real steering actuator's lag."""

    name = "pure-pursuit"

    def __init__(self, scenario=None, dt: float = 0.05, lookahead_gain: float = 0.6, min_lookahead: float = 8.0,
                 max_lookahead: float = 25.0, offset_gain: float = 0.04, offset_speed_mps: float = 10.0,
                 understeer_ff: bool = True, slip_ff: bool = True, **kw):
        self.gain, self.lmin, self.lmax, self.k_off = lookahead_gain, min_lookahead, max_lookahead, offset_gain
        self.offset_speed, self.understeer_ff, self.slip_ff = offset_speed_mps, understeer_ff, slip_ff
        super().__init__(scenario, dt, **kw)
        v = self.vehicle
        #: the rear axle's steady slip angle per lateral acceleration [rad per m/s^2]: its share of
        #: the lateral force (m l_f / L) over the axle's cornering stiffness
        self.rear_slip_rad_per_mps2 = v.mass_kg * v.l_front_m / (v.wheelbase_m * 2 * v.cornering_stiffness_npr)

    def speed_schedule(self, speed: float) -> float:
        """The share of the offset terms kept at ``speed``: 1 up to ``offset_speed``, then
        falling as ``(offset_speed / v)^2``."""
        return min(1.0, (self.offset_speed / max(speed, 1e-3)) ** 2)

    def lateral_accel(self, speed: float) -> float:
        """The lateral acceleration [m/s^2, positive: turning left] of the steady turn at the
        road-wheel angle the commands reached (:meth:`LaneAgent.move_road`'s model)."""
        return speed * speed * math.tan(self.wheel_angle) / (self.wheelbase_m + self.understeer_rad_per_mps2 * speed * speed)

    @staticmethod
    def near_curvature(c) -> float:
        """Curvature [1/m, positive: bending left] of the centreline's first 20 m."""
        q = c.near_quadratic
        return -2.0 * float(q[0]) if q is not None else 0.0

    def steering(self, c, speed: float) -> float:
        ld = min(max(self.gain * speed, self.lmin), self.lmax)
        y = ld
        x = c.x_at(y)
        if not math.isfinite(x):
            y, x = float(c.y[-1]), float(c.x[-1])
        yr = y + self.camera_to_rear_axle_m
        if self.slip_ff:
            # the target in the frame of the rear axle's velocity, turned alpha_r outwards; alpha_r
            # from the lateral acceleration of the turn the car is making (the road-wheel angle the
            # commands reached, through the steady-state bicycle: the agent's own model, as the
            # road model's motion), not from the detected road's curvature, whose errors it would
            # turn into steering
            x -= yr * self.rear_slip_rad_per_mps2 * self.lateral_accel(speed)
        l2 = x * x + yr * yr
        delta = math.atan(2.0 * self.wheelbase_m * (-x) / l2)
        # the rear axle slips outwards in a curve; a small term on the near offset removes the bias
        near = (c.y <= c.y[0] + 10.0)
        x0 = line_at(c.y[near], c.x[near], self.front_axle_y) if near.sum() >= 2 else float(c.x[0])
        if self.understeer_ff:
            delta += self.understeer_rad_per_mps2 * speed * speed * self.near_curvature(c)
        return delta - self.k_off * self.speed_schedule(speed) * x0
