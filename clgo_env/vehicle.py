"""The ego vehicle: planar motion from highway-env's dynamic bicycle model, pitch and heave from a
pymunk side-view model (chassis, two wheels, damped suspension springs, tyre springs on z(s)).

Side-view frame (pymunk): x forward [m], y up [m], angle CCW = nose up. The road is moved under a
chassis that stays at x = 0; each wheel's tyre spring is anchored to a kinematic contact body that
follows the road height under that wheel. Longitudinal acceleration ``a`` enters as the inertial
force ``-m a`` at the centre of gravity reacted at the tyre contacts, i.e. the pitch moment
``m a h_cg`` on the chassis, so braking dips the nose and acceleration lifts it.

Camera pose (the camera model of ``geometry.py``): relative to the plane through the two wheel contacts. ``pitch`` =
mount pitch minus the chassis pitch relative to that plane (positive = looking down); ``height``
is such that the camera centre is at ``(0, h sin(phi), h cos(phi))`` in the ego ground frame, i.e.
``h = perpendicular distance / cos(phi)``.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pymunk
from highway_env.vehicle.dynamics import BicycleVehicle

from . import geometry
from .faults import BOOT_POSITION_M, ROOF_POSITION_M
from .road import EgoFrame, Road

G = 9.81


@dataclass(frozen=True)
class VehicleParams:
    """A mid-size saloon."""

    mass_kg: float = 1500.0  # total
    sprung_fraction: float = 0.9  # chassis share of the mass
    inertia_yaw_kgm2: float = 2500.0
    inertia_pitch_kgm2: float = 2100.0
    l_front_m: float = 1.2  # CG to front axle
    l_rear_m: float = 1.6  # CG to rear axle
    cornering_stiffness_npr: float = 80000.0  # per tyre [N/rad]
    cg_height_m: float = 0.55  # above the road
    wheel_radius_m: float = 0.32
    k_susp_npm: float = 40000.0  # per axle (both sides) [N/m]
    c_susp_nspm: float = 3800.0  # per axle [N s/m]
    k_tyre_npm: float = 400000.0  # per axle
    c_tyre_nspm: float = 800.0
    max_steer_rad: float = 0.5
    max_accel_mps2: float = 3.0
    max_decel_mps2: float = 8.0
    camera_x_m: float = 0.6  # camera ahead of the CG
    mount_height_m: float = geometry.MOUNT_HEIGHT_M  # camera above the road at rest
    mount_pitch_rad: float = geometry.MOUNT_PITCH_RAD  # at rest, positive = down

    @property
    def wheelbase_m(self) -> float:
        return self.l_front_m + self.l_rear_m

    @property
    def camera_to_rear_axle_m(self) -> float:
        return self.camera_x_m + self.l_rear_m

    def action(self, steer_rad: float, accel_mps2: float) -> np.ndarray:
        """The env's normalised action ``[-1, 1]^2`` for a front-wheel angle and an acceleration."""
        a = accel_mps2 / self.max_accel_mps2 if accel_mps2 >= 0 else accel_mps2 / self.max_decel_mps2
        return np.array([steer_rad / self.max_steer_rad, np.clip(a, -1, 1)], np.float32)

    def physical(self, action) -> tuple[float, float]:
        """``(front-wheel angle [rad], acceleration [m/s^2])`` of a normalised action (clipped)."""
        a = np.clip(np.asarray(action, dtype=np.float64).reshape(-1), -1.0, 1.0)
        steer = float(a[0]) * self.max_steer_rad
        if len(a) < 2:
            return steer, float("nan")
        return steer, float(a[1]) * (self.max_accel_mps2 if a[1] >= 0 else self.max_decel_mps2)


def _derivative(self, time, state, **kwargs) -> np.ndarray:
    """``BicycleVehicle.derivative_func`` (Rajamani's dynamic bicycle, as highway-env writes it) on
    Python floats: the same numbers to the last bit (``benchmarks/step_hashes.py``), in less time
    a call (it runs four times per 10 ms sub-step). NumPy stays where its results differ from ``math``'s in the last
    bit: the slip angles' ``arctan2`` and the rotation into the world frame (a matrix product)."""
    heading, speed, lateral_speed, yaw_rate = state[2:, 0].tolist()
    a, b = self.LENGTH_A, self.LENGTH_B
    theta_vf = _arctan2(lateral_speed + a * yaw_rate, speed)
    theta_vr = _arctan2(lateral_speed - b * yaw_rate, speed)
    f_yf = 2 * self.FRICTION_FRONT * (float(self.action["steering"]) - theta_vf)
    f_yr = 2 * self.FRICTION_REAR * (0 - theta_vr)
    if abs(speed) < 1:  # highway-env's low-speed damping of the lateral speed and yaw rate
        f_yf = -self.MASS * lateral_speed - self.INERTIA_Z / a * yaw_rate
        f_yr = -self.MASS * lateral_speed + self.INERTIA_Z / a * yaw_rate
    d_lateral_speed = 1 / self.MASS * (f_yf + f_yr) - yaw_rate * speed
    d_yaw_rate = 1 / self.INERTIA_Z * (a * f_yf - b * f_yr)
    c, s = math.cos(heading), math.sin(heading)
    v = np.array(((c, -s), (s, c))) @ np.array((speed, lateral_speed))
    return np.array([[v[0]], [v[1]], [yaw_rate], [self.action["acceleration"]], [d_lateral_speed], [d_yaw_rate]])


_arctan2 = np.arctan2
_HALF_PI = np.pi / 2


def _clip_actions(self) -> None:
    """``BicycleVehicle.clip_actions`` with ``min``/``max`` for ``np.clip`` on scalars (equal
    results)."""
    a = self.action
    if self.crashed:
        a["steering"], a["acceleration"] = 0, -1.0 * self.speed
    a["steering"], a["acceleration"] = float(a["steering"]), float(a["acceleration"])
    if self.speed > self.MAX_SPEED:
        a["acceleration"] = min(a["acceleration"], 1.0 * (self.MAX_SPEED - self.speed))
    elif self.speed < self.MIN_SPEED:
        a["acceleration"] = max(a["acceleration"], 1.0 * (self.MIN_SPEED - self.speed))
    a["steering"] = min(max(a["steering"], -_HALF_PI), _HALF_PI)
    self.yaw_rate = min(max(self.yaw_rate, -self.MAX_ANGULAR_SPEED), self.MAX_ANGULAR_SPEED)


def _bicycle_class(p: VehicleParams):
    """highway-env's BicycleVehicle (its RK4 integrator) with this vehicle's parameters, the
    derivative and the action clipping on Python scalars."""
    return type("EgoBicycle", (BicycleVehicle,), {
        "derivative_func": _derivative, "clip_actions": _clip_actions,
        "MASS": p.mass_kg, "LENGTH_A": p.l_front_m, "LENGTH_B": p.l_rear_m, "INERTIA_Z": p.inertia_yaw_kgm2,
        "FRICTION_FRONT": p.cornering_stiffness_npr, "FRICTION_REAR": p.cornering_stiffness_npr,
        "MAX_SPEED": 45.0, "MIN_SPEED": 0.0, "LENGTH": 4.6, "WIDTH": 1.8,
        # the env tracks lanes itself (with exact Frenet coordinates); skip highway-env's lane search
        "on_state_update": lambda self: None,
    })


_set_velocity = pymunk.Body.velocity.fset
_get_position = pymunk.Body.position.fget
_set_torque = pymunk.Body.torque.fset


class PitchModel:
    """pymunk side view of the sprung chassis on two wheels."""

    SUBSTEP_S = 0.0025

    def __init__(self, p: VehicleParams, boot_kg: float = 0.0, roof_kg: float = 0.0):
        self.p = p
        self.space = pymunk.Space()
        self.space.gravity = (0.0, -G)
        ms = p.mass_kg * p.sprung_fraction
        mw = 0.5 * p.mass_kg * (1 - p.sprung_fraction)  # per axle
        L = p.wheelbase_m
        # load: point masses on the chassis; the springs keep the unloaded car's rest lengths, so
        # the loaded car settles lower and (with a boot load) nose up, as a real one does
        loads = [(m, x, z) for m, (x, z) in ((boot_kg, BOOT_POSITION_M), (roof_kg, ROOF_POSITION_M)) if m > 0]
        total = ms + sum(m for m, _, _ in loads)
        cx = sum(m * x for m, x, _ in loads) / total
        cz = sum(m * z for m, _, z in loads) / total
        inertia = p.inertia_pitch_kgm2 + ms * (cx ** 2 + cz ** 2) + sum(m * ((x - cx) ** 2 + (z - cz) ** 2)
                                                                       for m, x, z in loads)
        self.chassis = pymunk.Body(total, inertia)
        self.chassis.position = (0.0, p.cg_height_m)
        if loads:
            self.chassis.center_of_gravity = (cx, cz)
        self.cg_height_m = p.cg_height_m + cz
        self.space.add(self.chassis)
        self.wheels, self.contacts = [], []
        for x, load in ((p.l_front_m, ms * G * p.l_rear_m / L), (-p.l_rear_m, ms * G * p.l_front_m / L)):
            wheel = pymunk.Body(mw, mw * p.wheel_radius_m ** 2 / 2)
            wheel.position = (x, p.wheel_radius_m)
            contact = pymunk.Body(body_type=pymunk.Body.KINEMATIC)
            contact.position = (x, 0.0)
            d_s = p.cg_height_m - p.wheel_radius_m
            susp = pymunk.DampedSpring(self.chassis, wheel, (x, 0.0), (0, 0), d_s + load / p.k_susp_npm,
                                       p.k_susp_npm, p.c_susp_nspm)
            tyre = pymunk.DampedSpring(contact, wheel, (0, 0), (0, 0), p.wheel_radius_m + (load + mw * G) / p.k_tyre_npm,
                                       p.k_tyre_npm, p.c_tyre_nspm)
            groove = pymunk.GrooveJoint(self.chassis, wheel, (x, -2.0), (x, 0.5), (0, 0))
            self.space.add(wheel, contact, susp, tyre, groove)
            if not self.wheels:  # pin the car horizontally at the front axle only (two pins over-constrain pitch)
                self.space.add(pymunk.GrooveJoint(contact, wheel, (0, -2.0), (0, 2.0), (0, 0)))
            self.wheels.append(wheel)
            self.contacts.append(contact)
        self.ms = total

    def step(self, dt: float, accel: float, z_front: float, z_rear: float, vz_front: float, vz_rear: float) -> None:
        """Advance ``dt`` [s] with longitudinal acceleration ``accel`` [m/s^2] and road heights/rates
        under the front and rear wheels at the *end* of the step (linearly approached)."""
        n = max(1, int(round(dt / self.SUBSTEP_S)))
        h = dt / n
        # pymunk's properties called directly: Body.__setattr__ is a Python-level wrapper that
        # costs as much as the physics at this rate (same calls, same numbers)
        wheels = ((self.contacts[0], z_front, vz_front), (self.contacts[1], z_rear, vz_rear))
        torque = self.ms * accel * self.cg_height_m
        for i in range(n):
            for c, z, vz in wheels:
                target = z - vz * (dt - (i + 1) * h)
                _set_velocity(c, (0.0, (target - _get_position(c).y) / h))
            # the inertial force -m a at the CG height, reacted at the tyre contacts: a pitch moment
            _set_torque(self.chassis, torque)
            self.space.step(h)

    def place_road(self, z_front: float, z_rear: float) -> None:
        """Move the car (at rest) onto road heights (z_front, z_rear); settle it with :meth:`step`."""
        dz = 0.5 * (z_front + z_rear) - 0.5 * (self.contacts[0].position.y + self.contacts[1].position.y)
        for body in (self.chassis, *self.wheels):
            body.position = (body.position.x, body.position.y + dz)
            body.velocity = (0.0, 0.0)
        self.chassis.angular_velocity = 0.0
        for c, z in zip(self.contacts, (z_front, z_rear)):
            c.position = (c.position.x, z)
            c.velocity = (0.0, 0.0)

    def camera(self, height_offset_m: float = 0.0) -> tuple[float, float, float, float, float]:
        """(camera x, camera y) in the side frame, chassis angle, road-plane angle, contact-line height
        at x=0; ``height_offset_m`` moves the camera up its mount."""
        p = self.p
        cam = self.chassis.local_to_world((p.camera_x_m, p.mount_height_m + height_offset_m - p.cg_height_m))
        (xf, zf), (xr, zr) = self.contacts[0].position, self.contacts[1].position
        plane = math.atan2(zf - zr, xf - xr)
        return cam.x, cam.y, self.chassis.angle, plane, zr + (zf - zr) * (cam.x - xr) / (xf - xr)


@dataclass
class VehicleState:
    s: float  # arc length along the road [m]
    d: float  # right offset from the road centreline [m]
    heading_error: float  # vehicle yaw minus road yaw [rad]
    speed: float  # [m/s]
    accel: float  # longitudinal acceleration applied [m/s^2]
    yaw_rate: float  # [rad/s]
    cam_height: float  # [m]
    cam_pitch: float  # [rad]
    frame: EgoFrame  # the ego ground frame under the camera


class Vehicle:
    """Planar bicycle (highway-env) + pitch model (pymunk) on a :class:`Road`."""

    #: a loaded car starts from further off its static equilibrium: it settles longer at reset
    LOADED_SETTLE_S = 4.0

    def __init__(self, road: Road, params: VehicleParams = VehicleParams(), boot_kg: float = 0.0,
                 roof_kg: float = 0.0):
        self.road, self.p = road, params
        self.boot_kg, self.roof_kg = boot_kg, roof_kg
        self._cls = _bicycle_class(params)
        #: (height [m], pitch [rad]) added to the camera mount now (a shifted or drifting mount)
        self.mount_offset = (0.0, 0.0)

    def reset(self, s: float, d: float, speed: float, heading_error: float = 0.0, settle_s: float = 1.0) -> VehicleState:
        xy = self.road.position(s, d)
        self.bike = self._cls(self.road.highway_road, xy, float(self.road.yaw(s) + heading_error), speed)
        self.bike.act({"steering": 0.0, "acceleration": 0.0})
        self.pitch = PitchModel(self.p, self.boot_kg, self.roof_kg)
        if self.boot_kg or self.roof_kg:
            settle_s = max(settle_s, self.LOADED_SETTLE_S)
        self.s, self.accel = s, 0.0
        zf, zr = self._wheel_heights(s)
        self.pitch.place_road(zf, zr)
        for _ in range(int(settle_s / 0.02)):
            self.pitch.step(0.02, 0.0, zf, zr, 0.0, 0.0)
        return self.state()

    def _wheel_heights(self, s: float, heading_error: float = 0.0):
        c = math.cos(heading_error)
        zf, zr = self.road.elevation.z(np.array([s + self.p.l_front_m * c, s - self.p.l_rear_m * c])).tolist()
        return zf, zr

    def step(self, dt: float, steering: float, accel: float) -> VehicleState:
        """Advance ``dt`` with steering [rad, positive = left] and acceleration [m/s^2] (clipped);
        the state after it."""
        self.advance(dt, steering, accel)
        return self.state()

    def advance(self, dt: float, steering: float, accel: float) -> None:
        """:meth:`step` without computing the state (for sub-steps whose state nobody reads)."""
        steering = min(max(float(steering), -self.p.max_steer_rad), self.p.max_steer_rad)
        accel = min(max(float(accel), -self.p.max_decel_mps2), self.p.max_accel_mps2)
        if self.bike.speed <= 0.0 and accel < 0:
            accel = 0.0
        # gravity along a grade slows the car going uphill
        grade = float(self.road.elevation.grade(self.s))
        a_eff = accel - G * grade / math.sqrt(1 + grade * grade)
        self.bike.act({"steering": steering, "acceleration": a_eff})
        self.bike.step(dt)
        self.bike.speed = max(0.0, self.bike.speed)
        self.s, _ = self.road.frenet(self.bike.position, hint_s=self.s)
        self.accel = accel
        he = self.bike.heading - float(self.road.yaw(self.s))
        v = self.bike.speed * math.cos(he)
        zf, zr = self._wheel_heights(self.s, he)
        gf, gr = self.road.elevation.grade(np.array([self.s + self.p.l_front_m, self.s - self.p.l_rear_m])).tolist()
        self.pitch.step(dt, accel, zf, zr, gf * v, gr * v)

    def state(self) -> VehicleState:
        s, d = self.road.frenet(self.bike.position, hint_s=self.s)
        road_yaw = float(self.road.yaw(s))
        he = (self.bike.heading - road_yaw + math.pi) % (2 * math.pi) - math.pi
        dh, dphi = self.mount_offset
        cx, cy, chassis, plane, _ = self.pitch.camera(dh)
        (xf, zf), (xr, zr) = self.pitch.contacts[0].position, self.pitch.contacts[1].position
        # perpendicular distance of the camera from the contact line
        nx, nz = -(zf - zr), (xf - xr)
        norm = math.hypot(nx, nz)
        perp = ((cx - xr) * nx + (cy - zr) * nz) / norm
        phi = self.p.mount_pitch_rad + dphi - (chassis - plane)
        h = perp / math.cos(phi)
        # ego origin: camera centre minus (0, h sin phi, h cos phi) in the plane's axes
        fwd = -h * math.sin(phi) * math.cos(plane) + h * math.cos(phi) * math.sin(plane)
        up = -h * math.sin(phi) * math.sin(plane) - h * math.cos(phi) * math.cos(plane)
        yaw = self.bike.heading
        px = self.bike.position[0] + (cx + fwd) * math.cos(yaw)
        py = self.bike.position[1] + (cx + fwd) * math.sin(yaw)
        frame = EgoFrame(px, py, cy + up, yaw, plane)
        return VehicleState(s, d, he, float(self.bike.speed), self.accel, float(self.bike.yaw_rate), h, phi, frame)
