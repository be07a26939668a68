"""Ride-height sensors at the axles, as automatic headlamp levelling uses, and the levelling
computation that turns their two readings into the camera's pose relative to the road.

**What they measure** (``info["ride_height"]``): the suspension travel of each axle [m, positive
= extended], the distance from the chassis to the wheel's centre against its design (static,
unloaded) length, as the angle sensor on a control arm reads it. A gyro on the chassis sees the
body turn; it cannot see the road plane under the car turn when one axle rides over a bump or onto
a grade, nor a load that settles the car. The two travels see both: the chassis' pitch relative to
the line through the tyres' contact points is what the camera's pitch relative to the road is made
of (:meth:`clgo_env.vehicle.Vehicle.state`).

**The levelling computation** (:func:`levelling_pose`, what a levelling ECU does with the car's
geometry): the tyres are springs too, carrying the suspension's force, so each contact point lies
``travel * (1 + k_susp / k_tyre)`` below its design position in the chassis frame; the contact line
through both gives the chassis' pitch relative to the road and the camera's distance from it. The
car's own calibration (``calibration_height``/``calibration_pitch``) is the camera at rest; the
output is the camera's pitch and height above the road plane now (``pitch``, ``height`` in
``info["ride_height"]``). What it cannot know: a mount that shifted (the camera moved on the
chassis), a wrong calibration, and the dampers' and wheels' dynamic forces on bumps (it assumes the
springs' static balance); a filter that fuses it with the vision's pose learns the first two as an
offset (``tracked-rh``, :mod:`perception.ride_height_tracker`).

**Errors** (:class:`RideHeightSpec`): white noise of 0.5 mm per reading, the order of one step
of a 12-bit Hall-effect angle sensor on a 0.3 m lever arm (0.3 m x 2 pi / 4096 = 0.46 mm), and a
turn-on offset per sensor and episode, uniform within +-2 mm (the levelling system's calibration
tolerance, assumed: a few millimetres over a 2.8 m wheelbase is the 0.1 deg order that headlamp
aim tolerates). The draws come from the episode's seed.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

KEYS = ("front", "rear")


@dataclass(frozen=True)
class RideHeightSpec:
    noise_mm: float = 0.5  # white, per reading
    turn_on_offset_mm: float = 2.0  # per sensor and episode, uniform within +-

    @classmethod
    def exact(cls) -> "RideHeightSpec":
        """Error-free sensors (what the levelling computation alone reaches)."""
        return cls(0.0, 0.0)


class RideHeightSensors:
    """Readings of :class:`RideHeightSpec`'s two sensors from the true travels."""

    def __init__(self, spec: RideHeightSpec = RideHeightSpec()):
        self.spec = spec
        self.reset(np.random.default_rng(0))

    def reset(self, rng: np.random.Generator) -> None:
        self.rng = rng
        self.offset = {k: self.spec.turn_on_offset_mm * 1e-3 * rng.uniform(-1, 1) for k in KEYS}

    def read(self, travels: tuple[float, float]) -> dict:
        noise = self.spec.noise_mm * 1e-3
        return {k: float(v + self.offset[k] + (noise * self.rng.standard_normal() if noise else 0.0))
                for k, v in zip(KEYS, travels)}


def levelling_pose(front_m: float, rear_m: float, params, calibration: tuple[float, float]) -> tuple[float, float]:
    """The camera's (height [m], pitch [rad, positive down]) above the road plane under the car,
    from the two axles' travels, the car's geometry (``params``: a
    :class:`clgo_env.vehicle.VehicleParams`) and the camera's calibrated pose at rest
    ``calibration`` (height, pitch): the same construction as the true pose's, with the contact
    points placed by the springs' static balance."""
    cal_h, cal_phi = calibration
    stretch = 1.0 + params.k_susp_npm / params.k_tyre_npm
    # the contact points in the chassis frame (x forward, z up, origin the chassis' reference point)
    xf, zf = params.l_front_m, -params.cg_height_m - front_m * stretch
    xr, zr = -params.l_rear_m, -params.cg_height_m - rear_m * stretch
    alpha = math.atan2(zf - zr, xf - xr)  # the road plane's angle seen from the chassis
    phi = cal_phi + alpha
    cx, cz = params.camera_x_m, cal_h - params.cg_height_m
    nx, nz = -(zf - zr), xf - xr
    perp = ((cx - xr) * nx + (cz - zr) * nz) / math.hypot(nx, nz)
    return perp / math.cos(phi), phi
