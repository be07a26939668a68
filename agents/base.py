"""Shared agent machinery: speed keeping from the scenario's profile and the hold / decay /
slow-down behaviour when detections are missing or absurd."""
from __future__ import annotations

import math

import numpy as np

from clgo_env.vehicle import VehicleParams

from perception.centreline import FAR_GRID, Y_GRID, Centreline, ego_centreline
from perception.road_model import RoadModel

MAX_JUMP_M = 1.0  # a centreline moving more than this between frames is treated as absurd


class LaneAgent:
    """Base for controllers steering on the ego-lane centreline of a filtered road model.

    Each frame's detected lines (of probability >= ``min_prob``, each cut at its first implausible
    point: :func:`perception.centreline.clean_line`) give a centreline; it updates the
    :class:`perception.road_model.RoadModel`, which between frames moves with the car's speed and
    yaw (from its own commands through the actuator and bicycle models: never the env's truth)
    and gates each point, so a wild point or one frame's jump does not reach the wheel. The agent
    steers on the model's centreline. Missing detections never crash it: the model coasts for
    ``hold_s``, then the steering decays towards straight, and the car slows to ``slow_factor`` of
    the target speed while blind for more than ``slow_after_s``.

    Like production lane keeping (ISO 11270; UN R79 lets it ask about 3 m/s^2), the steering is
    limited by speed: at most the road-wheel angle of a steady turn at ``max_lat_accel_mps2``
    (kinematic angle plus the understeer of the vehicle's axle loads and cornering stiffness).
    Geometry and limits come from ``vehicle`` (the env's :class:`VehicleParams`)."""

    name = "base"

    def __init__(self, scenario=None, dt: float = 0.05, hold_s: float = 1.0, slow_after_s: float = 0.5,
                 slow_factor: float = 0.6, speed_gain: float = 1.5, min_prob: float = 0.5,
                 vehicle: VehicleParams | None = None, max_lat_accel_mps2: float = 3.0, filtered: bool = True):
        if not (math.isfinite(max_lat_accel_mps2) and 0.5 <= max_lat_accel_mps2 <= 15.0):
            raise ValueError(f"{self.name}: max_lat_accel_mps2 must be in [0.5, 15] m/s^2, got {max_lat_accel_mps2}")
        self.scenario, self.dt, self.min_prob = scenario, dt, min_prob
        self.vehicle = vehicle or VehicleParams()
        self.wheelbase_m = self.vehicle.wheelbase_m
        self.camera_to_rear_axle_m = self.vehicle.camera_to_rear_axle_m
        self.front_axle_y = self.wheelbase_m - self.camera_to_rear_axle_m  # front axle ahead of the camera [m]
        self.hold_s, self.slow_after_s, self.slow_factor, self.speed_gain = hold_s, slow_after_s, slow_factor, speed_gain
        self.max_lat_accel = max_lat_accel_mps2
        v = self.vehicle
        c = 2 * v.cornering_stiffness_npr
        #: understeer gradient [rad per m/s^2]: m / L (b / C_f - a / C_r) (Gillespie, Fundamentals
        #: of Vehicle Dynamics, eq. 6-15), with the static axle loads
        self.understeer_rad_per_mps2 = v.mass_kg / v.wheelbase_m * (v.l_rear_m / c - v.l_front_m / c)
        self.filtered = filtered
        self.own_road = RoadModel()
        self.road = self.own_road  # or, with tracked lanes, the lane tracker's (Detection.road_model)
        self.reset()

    def reset(self) -> None:
        self.t = 0.0
        self.last: Centreline | None = None
        self.blind_s = 0.0
        self.steer = 0.0
        self.wheel_angle = 0.0  # the road-wheel angle the commands reached (the actuator's model) [rad]
        self.demand = 0.0  # the last steering demand over the speed's limit (above 1: the steering saturates)
        self.width = 3.5
        self.invalid_frames = 0
        self.own_road.reset()
        self.road = self.own_road

    def target_speed(self) -> float:
        return self.scenario.target_speed(self.t + self.dt) if self.scenario is not None else 15.0

    def speed_command(self, target: float, speed: float) -> float:
        """Longitudinal acceleration [m/s^2] towards ``target`` [m/s]."""
        return self.speed_gain * (target - speed)

    def steering(self, c: Centreline, speed: float) -> float:  # pragma: no cover - abstract
        raise NotImplementedError

    def steer_limit(self, speed: float) -> float:
        """The largest road-wheel angle [rad] the agent commands at ``speed`` [m/s]: a steady turn
        at ``max_lat_accel_mps2``, within the actuator's mechanical range."""
        v = max(speed, 1.0)
        kappa = self.max_lat_accel / (v * v)
        delta = math.atan(self.wheelbase_m * kappa) + self.understeer_rad_per_mps2 * self.max_lat_accel
        return min(delta, self.vehicle.max_steer_rad)

    def centreline(self, lanes) -> Centreline | None:
        """This frame's centreline from ``lanes`` out to 100 m (:data:`FAR_GRID`), or None when
        there is none or it jumped more than 1 m at 8 m since the last one."""
        c = ego_centreline(lanes, self.width, grid=FAR_GRID)
        if c is not None and self.last is not None:
            x_now, x_then = c.x_at(8.0), self.last.x_at(8.0)
            if not math.isfinite(x_now) or (math.isfinite(x_then) and abs(x_now - x_then) > MAX_JUMP_M + 0.5 * self.blind_s * 2):
                c = None
        return c

    def move_road(self, speed: float) -> None:
        """Carry the road model over the last frame's motion: the distance from the wheel speed,
        the yaw from the road-wheel angle the last command reached (the actuator's rate limit and
        lag, known from the vehicle's parameters) through the steady-state bicycle (yaw rate
        ``v delta / (L + K_us v^2)``). Nothing of the env's truth is read."""
        v = self.vehicle
        rate = (self.steer - self.wheel_angle) / max(v.steer_lag_s, self.dt)
        self.wheel_angle += min(max(rate, -v.steer_rate_rad_s), v.steer_rate_rad_s) * self.dt
        ds = speed * self.dt
        self.own_road.predict(ds, ds * math.tan(self.wheel_angle) / (self.wheelbase_m + self.understeer_rad_per_mps2 * speed * speed))

    def filtered_centreline(self, c: Centreline | None, speed: float, road: RoadModel | None = None) -> Centreline | None:
        """The road model's centreline (on :data:`Y_GRID`) after fusing this frame's ``c``; None
        when the model is not initialised, or has coasted without a measurement beyond ``hold_s``.
        With ``road`` (the lane tracker's, already moved and updated this frame: one filter, not
        two) the agent reads that model instead of running its own."""
        if road is not None:
            self.move_road(0.0)  # the tracker moved its model; the actuator's model still steps
            self.road = road
            seen = road.accepted > 0
        else:
            self.move_road(speed)
            self.road = self.own_road
            seen = c is not None and self.road.update(c.y, c.x, c.width if c.both else None)
        if not self.road.initialised or (not seen and self.blind_s + self.dt > self.hold_s):
            return None
        return Centreline(Y_GRID, self.road.x_at(Y_GRID), self.road.width)

    def observe_road(self, c: Centreline | None) -> None:
        """Called each frame after the road model's update (``c``: this frame's raw centreline)."""

    @staticmethod
    def near(c: Centreline) -> Centreline:
        """``c`` within :data:`Y_GRID`'s range (what the unfiltered agents steer on)."""
        keep = c.y <= Y_GRID[-1]
        return Centreline(c.y[keep], c.x[keep], c.width, c.both) if keep.sum() >= 2 else c

    def act(self, detection, obs: dict, info: dict | None = None) -> np.ndarray:
        speed = float(obs["speed"][0])
        lanes = [l.points for l in detection.lanes if l.prob >= self.min_prob] if detection is not None else []
        c = self.centreline(lanes)
        tracked = getattr(detection, "road_model", None) if detection is not None else None
        model = self.filtered_centreline(c, speed, tracked) if self.filtered else (self.near(c) if c else None)
        self.observe_road(c)
        if c is not None:
            self.last, self.blind_s = c, 0.0
            self.width = 0.9 * self.width + 0.1 * c.width
        else:
            self.invalid_frames += 1
            self.blind_s += self.dt
        lim = self.steer_limit(speed)
        self.demand = 0.0
        if model is not None:
            raw = self.steering(model, speed)
            self.demand = abs(raw) / lim
            self.steer = float(np.clip(raw, -lim, lim))
        elif self.last is not None and self.blind_s <= self.hold_s:
            self.steer *= 0.9  # hold the last command, decaying
        else:
            self.steer *= 0.7
        target = self.target_speed()
        if self.blind_s > self.slow_after_s:
            target *= self.slow_factor
        accel = self.speed_command(target, speed)
        self.t += self.dt
        return self.vehicle.action(self.steer, accel)
