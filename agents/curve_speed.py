"""Curve-speed planning from the far field of the detected lanes, steering by pure pursuit.

What drivers and curve-speed assistants do before a bend: read the curvature of the road ahead
(here the detected ego-lane centreline over a preview window, 20-80 m by default) and slow down
so that the car takes it at a lateral acceleration of at most ``a_lat_max``:

    v_curve(y) = sqrt(a_lat_max / |kappa(y)|)
    v_now(y)   = sqrt(v_curve(y)^2 + 2 * decel * (y - y_min))   # braking in time for it
    target     = min(the scenario's profile, min over y of v_now(y))

The curvature comes from the road model filtered over frames (:mod:`perception.road_model`:
offset, heading, curvature and its rate, moved with the car's speed and yaw), read at each
preview point as far as the model's points reached; one frame's fit does not decide the speed.
With ``filtered=False`` it comes from local quadratic fits x(y) of the frame's centreline over
``window_m`` around each preview point: kappa = x'' / (1 + x'^2)^1.5. This
is where a pose error bites: a pitch or height error scales far distances, and with them the
curvature the planner reads, by large factors, while pure pursuit's steering a few metres ahead
barely changes. When the far field is not seen, the last cap is held for ``hold_s``, then released.

A second cap comes from the turn the car is making now, as the yaw-rate term of production curve
speed control does: the path's curvature from the IMU's yaw-rate gyro (``info["imu"]["yaw_rate"]``
over the wheel speed; a sensor, not the env's truth) taken at ``turn_margin`` of the steering's
lateral-acceleration limit:

    v_turn = sqrt(turn_margin * max_lat_accel * v / |yaw_rate|)

Inside a bend the preview's cap may rise (the far field reads the bend straighter than it is, or
the bend's exit ahead): the car must not speed up while its steering is at the limit the lane
keeper allows (3 m/s^2), or it runs wide. At the planned 2.5 m/s^2 this cap stays above the speed
(``turn_margin`` 0.9 of 3 m/s^2 is 2.7) and changes nothing. Without an IMU reading there is no
turn cap.

A third cap acts when the steering saturates: pure pursuit asks for more road-wheel angle than
the limit allows (``demand`` = the asked angle over the limit, above 1), as when the car has come
into a bend too fast or off its line. At a given path curvature the lateral acceleration goes with
the speed squared, so the speed at which the asked path takes ``turn_margin`` of the limit is

    v_sat = v * sqrt(turn_margin / demand)

and the car brakes for it (at most 1.6 ``decel``, as for a bend), where the yaw-rate cap, which
sees only the turn the saturated steering achieves, lets it run wide at the limit. What a lane
keeper with a bounded steering does with its speed controller; with true lanes it hardly acts
(oracle-2d's true-pose rows of the hard suite are unchanged by it, docs/agents.md).
"""
from __future__ import annotations

import math

import numpy as np

from perception.centreline import FAR_GRID, ego_centreline
from .pure_pursuit import PurePursuitAgent

PREVIEW_STEP_M = 4.0  # [m] between the preview points whose curvature is read


def planned_speed(y: np.ndarray, kappa: np.ndarray, a_lat: float, decel: float, y_start: float) -> float:
    """The speed [m/s] now that takes the curvatures ``|kappa|`` [1/m] at distances ``y`` [m] at
    ``a_lat``, braking at ``decel`` from ``y_start`` (inf where the road is straight)."""
    with np.errstate(divide="ignore"):
        v_curve = np.sqrt(a_lat / kappa)
    return float(np.sqrt(v_curve ** 2 + 2 * decel * (y - y_start)).min())


class CurveSpeedAgent(PurePursuitAgent):
    """Pure pursuit plus a target speed planned from the curvature of the detected road ahead."""

    name = "curve-speed"

    def __init__(self, scenario=None, dt: float = 0.05, a_lat_max: float = 2.5, preview_min_m: float = 20.0,
                 preview_max_m: float = 80.0, decel_mps2: float = 2.5, min_speed_mps: float = 5.0,
                 hold_s: float = 2.0, window_m: float = 24.0, offset_integral_gain: float = 0.03,
                 turn_margin: float = 0.9, offset_integral_leak_s: float = 4.0, **kw):
        if not 0 < a_lat_max <= 10 or not 0 < decel_mps2 <= 8:
            raise ValueError(f"curve-speed: a_lat_max must be in (0, 10] and decel_mps2 in (0, 8], "
                             f"got {a_lat_max}, {decel_mps2}")
        if not 0 <= preview_min_m < preview_max_m <= FAR_GRID[-1]:
            raise ValueError(f"curve-speed: need 0 <= preview_min_m < preview_max_m <= {FAR_GRID[-1]:.0f}, "
                             f"got {preview_min_m}, {preview_max_m}")
        self.a_lat, self.decel = a_lat_max, decel_mps2
        self.preview = (preview_min_m, preview_max_m)
        self.min_speed, self.cap_hold_s, self.half_window = min_speed_mps, hold_s, window_m / 2
        if not (math.isfinite(turn_margin) and 0 < turn_margin <= 1.5):
            raise ValueError(f"curve-speed: turn_margin must be in (0, 1.5], got {turn_margin}")
        if not offset_integral_leak_s > 0:  # inf: a pure integral
            raise ValueError(f"curve-speed: offset_integral_leak_s must be > 0 (inf: no leak), got {offset_integral_leak_s}")
        self.k_int, self.turn_margin = offset_integral_gain, turn_margin
        self.int_keep = math.exp(-dt / offset_integral_leak_s)  # the integral's share kept over a frame
        super().__init__(scenario, dt, **kw)

    def reset(self) -> None:
        super().reset()
        self.cap = math.inf  # the planned speed limit [m/s]
        self.cap_age_s = 0.0
        self.curvature = 0.0  # the largest |curvature| read in the preview window [1/m]
        self.offset_integral = 0.0  # [m s] of the centreline's offset beside the centre of gravity
        self.speed = 0.0  # [m/s] the wheel speed of the last frame
        self.yaw_rate = 0.0  # [rad/s] the IMU's yaw rate of the last frame (0 without one)

    def cap_from(self, y: np.ndarray, kappa: np.ndarray) -> float | None:
        """The speed [m/s] that takes curvatures ``kappa`` [1/m] at distances ``y`` [m] at
        ``a_lat_max``, braking at ``decel`` from the preview's start."""
        ok = np.isfinite(kappa)
        if not ok.any():
            return None
        y, kappa = y[ok], np.abs(kappa[ok])
        self.curvature = float(kappa.max())
        return max(self.min_speed, planned_speed(y, kappa, self.a_lat, self.decel, self.preview[0]))

    def model_cap(self) -> float | None:
        """The cap from the filtered road model, read out to where its points reached."""
        lo, hi = self.preview
        reach = min(hi, self.road.max_seen_y)
        if not self.road.initialised or reach < lo + 10.0:
            return None
        y = np.arange(lo, reach + 1e-9, PREVIEW_STEP_M)
        return self.cap_from(y, self.road.curvature_at(y))

    def curve_cap(self, lanes) -> float | None:
        """The speed [m/s] the road ahead allows now from one frame's lanes, or None when the far
        field is not seen."""
        c = ego_centreline(lanes, self.width, grid=FAR_GRID)
        lo, hi = self.preview
        if c is None or c.y[-1] < lo + 10.0:
            return None
        y = np.arange(lo, min(hi, float(c.y[-1]) - self.half_window / 2) + 1e-9, PREVIEW_STEP_M)
        return self.cap_from(y, np.array([self._local_curvature(c, yi) for yi in y]))

    def _local_curvature(self, c, y: float) -> float:
        """|curvature| [1/m] of the centreline at ``y`` from a quadratic fit over the window."""
        sel = np.abs(c.y - y) <= self.half_window
        if sel.sum() < 6:
            return math.nan
        a, b, _ = np.polyfit(c.y[sel] - y, c.x[sel], 2)
        return abs(2 * a) / (1 + b * b) ** 1.5

    def turn_cap(self) -> float:
        """The speed [m/s] at which the turn the car is making now (its yaw rate over its speed)
        takes ``turn_margin`` of the steering's lateral-acceleration limit, at least
        ``min_speed_mps`` (inf when it drives straight or has no yaw rate)."""
        v = max(self.speed, 1.0)
        kappa = abs(self.yaw_rate) / v
        return max(self.min_speed, math.sqrt(self.turn_margin * self.max_lat_accel / kappa)) if kappa > 1e-6 else math.inf

    def act(self, detection, obs: dict, info: dict | None = None) -> np.ndarray:
        self.speed = float(obs["speed"][0])
        imu = (info or {}).get("imu") or {}
        rate = imu.get("yaw_rate", 0.0)
        self.yaw_rate = float(rate) if rate is not None and math.isfinite(rate) else 0.0
        self._lanes = [l.points for l in detection.lanes if l.prob >= self.min_prob] if detection is not None else []
        return super().act(detection, obs, info)

    def observe_road(self, c) -> None:
        cap = (self.model_cap() if self.road.accepted else None) if self.filtered else self.curve_cap(self._lanes)
        if cap is not None:
            self.cap, self.cap_age_s = cap, 0.0
        else:
            self.cap_age_s += self.dt
            if self.cap_age_s > self.cap_hold_s:
                self.cap = math.inf

    def steering(self, c, speed: float) -> float:
        # pure pursuit, plus an integral of the centreline's offset beside the centre of gravity: at
        # speed in a tight bend the tyres' slip carries the car outwards by a steady 0.1-0.2 m. It
        # leaks (time constant offset_integral_leak_s): a pure integral of a detector's few cm of
        # near-field bias through a 20 s bend winds up and carries the car off centre for seconds
        # after the bend's exit
        delta = super().steering(c, speed)
        q = c.near_quadratic  # a quadratic: a line would read the bend itself as an offset
        cg_offset = float(np.polyval(q, -self.vehicle.camera_x_m)) if q is not None else float(c.x[0])
        self.offset_integral = float(np.clip(self.int_keep * self.offset_integral + cg_offset * self.dt, -2.0, 2.0))
        return delta - self.k_int * self.speed_schedule(speed) * self.offset_integral

    def saturation_cap(self) -> float:
        """With the steering at its limit (the demand over it above 1), the speed at which the
        demanded path would take ``turn_margin`` of the limit (lateral acceleration goes with the
        speed squared at a given path curvature), at least ``min_speed_mps``; inf otherwise."""
        d = self.demand
        if d <= 1.0:
            return math.inf
        return max(self.min_speed, self.speed * math.sqrt(self.turn_margin / d))

    def target_speed(self) -> float:
        return min(super().target_speed(), self.cap, self.turn_cap(), self.saturation_cap())

    def speed_command(self, target: float, speed: float) -> float:
        # brake for a curve no harder than planned (with a margin for late detections)
        return max(super().speed_command(target, speed), -1.6 * self.decel)
