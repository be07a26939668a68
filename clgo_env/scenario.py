"""A scenario: road, elevation, ego start and speed profile, traffic, appearance, camera mount.

Scenarios are files (TOML) under ``scenarios/``; :mod:`scenarios` loads and validates them into
this frozen dataclass, which is all the env needs.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .appearance import Appearance
from .road import RoadConfig


@dataclass(frozen=True)
class TrafficVehicle:
    lane: int
    s_m: float  # start position along the road [m]
    speed_mps: float  # constant speed [m/s]


@dataclass(frozen=True)
class Scenario:
    name: str
    road: RoadConfig
    duration_s: float = 30.0
    seed: int = 0
    policy_hz: float = 20.0
    ego_lane: int = 1
    start_s_m: float = 20.0
    start_offset_m: float = 0.0
    #: piecewise-linear target speed: ((t [s], speed [m/s]), ...)
    speed_profile: tuple[tuple[float, float], ...] = ((0.0, 20.0),)
    traffic: tuple[TrafficVehicle, ...] = ()
    appearance: Appearance = Appearance()
    mount_height_m: float = 1.55
    mount_pitch_rad: float = math.radians(2.0)
    source: str = ""  # the file it came from

    def target_speed(self, t: float) -> float:
        """Target speed [m/s] at time ``t`` [s]."""
        ts = [p[0] for p in self.speed_profile]
        vs = [p[1] for p in self.speed_profile]
        return float(np.interp(t, ts, vs))

    @property
    def route_length_m(self) -> float:
        """Distance the ego is expected to cover: the integral of the speed profile."""
        t = np.linspace(0.0, self.duration_s, 400)
        v = np.array([self.target_speed(x) for x in t])
        return float(np.trapezoid(v, t))
