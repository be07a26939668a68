"""Scenario families for robustness sweeps: from no disturbance to strong."""
from __future__ import annotations

from dataclasses import replace

from clgo_env.elevation import Bump
from clgo_env.scenario import Scenario

#: family -> (base scenario, disturbance values)
SWEEPS = {
    "bump-height": ("speed_bumps", (0.0, 0.03, 0.06, 0.09, 0.12)),  # [m]
    "roughness": ("rough_road", (0.0, 16e-6, 64e-6, 256e-6, 1024e-6)),  # ISO 8608 Gd(n0) [m^3]
    "brake-decel": ("hard_accel_brake", (0.0, 2.0, 4.0, 6.0, 8.0)),  # [m/s^2]
}
UNITS = {"bump-height": "bump height [m]", "roughness": "roughness Gd(n0) [m^3]", "brake-decel": "braking [m/s^2]"}


def apply_sweep(sc: Scenario, family: str, value: float) -> Scenario:
    if family not in SWEEPS:
        raise ValueError(f"unknown sweep {family!r}; choose from {', '.join(SWEEPS)}")
    road = sc.road
    if family == "bump-height":
        bumps = tuple(Bump(b.s_m, value, b.length_m) for b in road.elevation.bumps) if value > 0 else ()
        road = replace(road, elevation=replace(road.elevation, bumps=bumps))
        return replace(sc, road=road)
    if family == "roughness":
        return replace(sc, road=replace(road, elevation=replace(road.elevation, roughness_m3=float(value))))
    # brake-decel: cruise at 20 m/s, brake to 8 m/s at `value`, cruise, accelerate back; repeat
    if value <= 0:
        return replace(sc, speed_profile=((0.0, 20.0),))
    tb = 12.0 / value
    prof, t = [(0.0, 20.0)], 0.0
    while t + 3 + tb + 3 + 4 < sc.duration_s:
        prof += [(t + 3.0, 20.0), (t + 3.0 + tb, 8.0), (t + 6.0 + tb, 8.0), (t + 10.0 + tb, 20.0)]
        t += 10.0 + tb
    return replace(sc, speed_profile=tuple(prof))
