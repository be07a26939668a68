"""Shared agent machinery: speed keeping from the scenario's profile and the hold / decay /
slow-down behaviour when detections are missing or absurd."""
from __future__ import annotations

import math

import numpy as np

from clgo_env.vehicle import VehicleParams

from .centreline import Centreline, ego_centreline

MAX_JUMP_M = 1.0  # a centreline moving more than this between frames is treated as absurd


class LaneAgent:
    """Base for controllers steering on the detected ego-lane centreline.

    Missing or absurd detections (no lanes, NaN, a jump of > 1 m) never crash it: it holds the
    last good centreline for ``hold_s``, decaying the steering towards straight, and slows to
    ``slow_factor`` of the target speed while blind for more than ``slow_after_s``. Geometry and
    limits come from ``vehicle`` (the env's :class:`VehicleParams`, default the standard car)."""

    name = "base"

    def __init__(self, scenario=None, dt: float = 0.05, hold_s: float = 1.0, slow_after_s: float = 0.5,
                 slow_factor: float = 0.6, speed_gain: float = 1.5, min_prob: float = 0.5,
                 vehicle: VehicleParams | None = None):
        self.scenario, self.dt, self.min_prob = scenario, dt, min_prob
        self.vehicle = vehicle or VehicleParams()
        self.wheelbase_m = self.vehicle.wheelbase_m
        self.camera_to_rear_axle_m = self.vehicle.camera_to_rear_axle_m
        self.front_axle_y = self.wheelbase_m - self.camera_to_rear_axle_m  # front axle ahead of the camera [m]
        self.hold_s, self.slow_after_s, self.slow_factor, self.speed_gain = hold_s, slow_after_s, slow_factor, speed_gain
        self.reset()

    def reset(self) -> None:
        self.t = 0.0
        self.last: Centreline | None = None
        self.blind_s = 0.0
        self.steer = 0.0
        self.width = 3.5
        self.invalid_frames = 0

    def target_speed(self) -> float:
        return self.scenario.target_speed(self.t + self.dt) if self.scenario is not None else 15.0

    def speed_command(self, target: float, speed: float) -> float:
        """Longitudinal acceleration [m/s^2] towards ``target`` [m/s]."""
        return self.speed_gain * (target - speed)

    def steering(self, c: Centreline, speed: float) -> float:  # pragma: no cover - abstract
        raise NotImplementedError

    def centreline(self, lanes) -> Centreline | None:
        c = ego_centreline(lanes, self.width)
        if c is not None and self.last is not None:
            x_now, x_then = c.x_at(8.0), self.last.x_at(8.0)
            if not math.isfinite(x_now) or (math.isfinite(x_then) and abs(x_now - x_then) > MAX_JUMP_M + 0.5 * self.blind_s * 2):
                c = None
        return c

    def act(self, detection, obs: dict, info: dict | None = None) -> np.ndarray:
        speed = float(obs["speed"][0])
        lanes = [l.points for l in detection.lanes if l.prob >= self.min_prob] if detection is not None else []
        c = self.centreline(lanes)
        if c is not None:
            self.last, self.blind_s = c, 0.0
            self.width = 0.9 * self.width + 0.1 * c.width
            lim = self.vehicle.max_steer_rad
            self.steer = float(np.clip(self.steering(c, speed), -lim, lim))
        else:
            self.invalid_frames += 1
            self.blind_s += self.dt
            if self.last is not None and self.blind_s <= self.hold_s:
                self.steer *= 0.9  # hold the last command, decaying
            else:
                self.steer *= 0.7
        target = self.target_speed()
        if self.blind_s > self.slow_after_s:
            target *= self.slow_factor
        accel = self.speed_command(target, speed)
        self.t += self.dt
        return self.vehicle.action(self.steer, accel)
