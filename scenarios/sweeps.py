"""Scenario families for robustness sweeps: from no disturbance to strong.

The disturbance families vary the world (bumps, roughness, braking); the pose-fault families
(``calibration-pitch``, ``calibration-height``, ``load``, ``mount-shift``, ``drift``,
``pose-latency``) replace the scenario's pose faults by the one swept, all in one direction: the
car believes its camera looks further down (or sits lower) than it does, as after a boot load, a
mount that tilts up during the drive or a drift upwards; so the bend ahead looks tighter and
nearer, and the curve-speed agent slows down more than it needs to (the other direction makes it
run bends too fast, which costs less score: see docs/benchmark.md). And a late pose. Their base is
a hard-suite scenario that reads the far field (braking into a 150 m bend).

The pose-error families (``pose-noise``, ``pose-noise-corr``, ``pose-bias``) leave the scenario as
it is and set the error of the detector's own pose estimate instead (``detector_args``: oracle-2d's
``pose_noise_*`` / ``pose_bias_*``), so they act on the ``predicted`` and ``tracked`` sources only:
the pose-error budget of closed-loop lane keeping. Height errors scale with the pitch error at
``HEIGHT_PER_PITCH_M_PER_DEG`` (CLGo's own errors: 0.41 deg and 5 cm).

A sweep runs on every scenario given with ``--scenarios`` (each its own curve), else on its base.
"""
from __future__ import annotations

import math
from dataclasses import replace

from clgo_env.elevation import Bump
from clgo_env.faults import PoseFaults
from clgo_env.scenario import Scenario

FAULT_BASE = "hard/brake_into_curve"
SHIFT_T_S = 6.0  # when the mount shifts in the mount-shift family: on the straight before the bend

#: family -> (base scenario, disturbance values)
SWEEPS = {
    "bump-height": ("speed_bumps", (0.0, 0.03, 0.06, 0.09, 0.12)),  # [m]
    "roughness": ("rough_road", (0.0, 16e-6, 64e-6, 256e-6, 1024e-6)),  # ISO 8608 Gd(n0) [m^3]
    "brake-decel": ("hard_accel_brake", (0.0, 2.0, 4.0, 6.0, 8.0)),  # [m/s^2]
    "calibration-pitch": (FAULT_BASE, (0.0, 0.5, 1.0, 1.5, 2.0)),  # believed pitch above the mount's [deg]
    "calibration-height": (FAULT_BASE, (0.0, 0.1, 0.2, 0.3, 0.4)),  # believed height below the mount's [m]
    "load": (FAULT_BASE, (0.0, 100.0, 200.0, 300.0, 400.0)),  # in the boot [kg]
    "mount-shift": (FAULT_BASE, (0.0, 0.5, 1.0, 1.5, 2.0)),  # upwards at 6 s [deg]
    "drift": (FAULT_BASE, (0.0, 1.0, 2.0, 3.0, 4.0)),  # upwards [deg/min]
    "pose-latency": (FAULT_BASE, (0.0, 2.0, 4.0, 8.0, 16.0)),  # [frames]
    "pose-noise": (FAULT_BASE, (0.0, 0.1, 0.2, 0.4, 0.8)),  # white pitch noise of the estimate [deg]
    "pose-noise-corr": (FAULT_BASE, (0.0, 0.1, 0.2, 0.4, 0.8)),  # the same, correlated over CORR_TAU_S
    "pose-bias": (FAULT_BASE, (0.0, 0.1, 0.2, 0.4, 0.8)),  # pitch bias of the estimate [deg]
}
HEIGHT_PER_PITCH_M_PER_DEG = 0.1  # height error swept alongside: 1 cm per 0.1 deg
CORR_TAU_S = 1.0  # the correlated family's correlation time [s]
#: the families that set the detector's pose error rather than the scenario
DETECTOR_SWEEPS = ("pose-noise", "pose-noise-corr", "pose-bias")
#: the pose sources each family can change (a sweep with none of them among --pose is refused):
#: the calibration is what ``fixed`` reads (and ``tracked`` starts from); latency delays a pose
#: that moves; the pose-error families act on the detector's own estimate
AFFECTS = {"calibration-pitch": {"fixed", "tracked"}, "calibration-height": {"fixed", "tracked"},
           "pose-latency": {"gt", "predicted", "tracked", "tracked-imu", "tracked-rh"},
           **{f: {"predicted", "tracked", "tracked-imu", "tracked-rh"} for f in DETECTOR_SWEEPS}}
#: the families that act through the pose given to the detector (refused for a pose-blind one)
POSE_GIVEN = ("calibration-pitch", "calibration-height", "pose-latency", *DETECTOR_SWEEPS)
UNITS = {"bump-height": "bump height [m]", "roughness": "roughness Gd(n0) [m^3]", "brake-decel": "braking [m/s^2]",
         "calibration-pitch": "calibration pitch error [deg]", "calibration-height": "calibration height error [m]",
         "load": "boot load [kg]", "mount-shift": "mount shift at 6 s [deg]", "drift": "mount drift [deg/min]",
         "pose-latency": "pose latency [frames]", "pose-noise": "pose estimate's white pitch noise [deg]",
         "pose-noise-corr": f"pose estimate's pitch noise, tau {CORR_TAU_S:g} s [deg]",
         "pose-bias": "pose estimate's pitch bias [deg]"}


def detector_args(family: str, value: float) -> dict:
    """The detector arguments of a pose-error sweep point (empty for the scenario families)."""
    v, h = float(value), float(value) * HEIGHT_PER_PITCH_M_PER_DEG
    if family == "pose-noise":
        return {"pose_noise_pitch_deg": v, "pose_noise_h_m": h}
    if family == "pose-noise-corr":
        return {"pose_noise_pitch_deg": v, "pose_noise_h_m": h, "pose_noise_tau_s": CORR_TAU_S}
    if family == "pose-bias":
        return {"pose_bias_pitch_deg": v, "pose_bias_h_m": h}
    return {}


def _fault(sc: Scenario, family: str, v: float) -> PoseFaults:
    if family == "calibration-pitch":
        return PoseFaults(calibration_pitch_rad=sc.mount_pitch_rad + math.radians(v)) if v else PoseFaults()
    if family == "calibration-height":
        return PoseFaults(calibration_height_m=sc.mount_height_m - v) if v else PoseFaults()
    if family == "load":
        return PoseFaults(boot_kg=v)
    if family == "mount-shift":
        return PoseFaults(shift_t_s=SHIFT_T_S, shift_pitch_rad=-math.radians(v)) if v else PoseFaults()
    if family == "drift":
        return PoseFaults(drift_pitch_rad_per_min=-math.radians(v))
    return PoseFaults(latency_frames=int(round(v)))  # pose-latency


def apply_sweep(sc: Scenario, family: str, value: float) -> Scenario:
    if family not in SWEEPS:
        raise ValueError(f"unknown sweep {family!r}; choose from {', '.join(SWEEPS)}")
    if family in DETECTOR_SWEEPS:
        return sc
    if family not in ("bump-height", "roughness", "brake-decel"):
        return replace(sc, faults=_fault(sc, family, float(value)))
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
