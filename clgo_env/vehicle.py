"""The ego vehicle: planar motion from a dynamic bicycle with saturating tyres (a brush model per
axle under a friction ellipse, integrated by highway-env's RK4), pitch and heave from a pymunk
side-view model (chassis, two wheels, damped suspension springs, tyre springs on z(s)) whose tyre
springs give each axle's normal load; a steering actuator (rate limit, lag) and a force lag.

Side-view frame (pymunk): x forward [m], y up [m], angle CCW = nose up. The road is moved under a
chassis that stays at x = 0; each wheel's tyre spring is anchored to a kinematic contact body that
follows the road height under that wheel. The tyres' achieved longitudinal acceleration ``a`` enters as
the inertial force ``-m a`` at the centre of gravity reacted at the tyre contacts, i.e. the pitch moment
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
    # tyres (clgo_env.vehicle.fiala): the road's friction coefficient mu scales every axle's grip
    load_sensitivity: float = 0.1
    """peak friction's fall per nominal load: mu_axle = mu (1 - k (F_z - F_z0) / F_z0), F_z0 =
    ``nominal_axle_load_n``. Pacejka's p_Dy2 of passenger-car tyres is about -0.05 to -0.15
    (Tire and Vehicle Dynamics, 3rd ed., sect. 4.3.2); it is what makes the heavier front axle
    saturate first: limit understeer"""
    nominal_axle_load_n: float = 8000.0  # two tyres of 4 kN, a mid-size saloon's rated load
    sliding_ratio: float = 0.9  # force past the peak: sliding over peak friction (typ. 0.8-0.95)
    brake_front_share: float = 0.65  # a saloon's brake balance (front-heavy, 60-70 % front)
    # actuators
    steer_rate_rad_s: float = 0.45
    """road-wheel rate limit: electric power steering turns the hand wheel at up to about
    400 deg/s, 0.44 rad/s at the road wheels through a 16:1 ratio"""
    steer_lag_s: float = 0.05  # first-order lag of the road-wheel angle (EPS: tens of ms)
    force_lag_s: float = 0.12  # first-order lag of the drive/brake force (brake pressure: 0.1-0.2 s)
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
    """The planar two-axle bicycle with saturating tyres (:func:`axle_forces`), on Python floats.

    State ``[x, y, heading, v_x, v_y, r]`` (highway-env's: ``speed`` is the body-forward speed).
    Body-frame equations (Rajamani, *Vehicle Dynamics and Control*, 2nd ed., sect. 2.3, with the
    longitudinal forces and the steered wheel's force components kept):

        m (v_x' - r v_y) = F_xf cos d - F_yf sin d + F_xr - m g sin(grade)
        m (v_y' + r v_x) = F_yf cos d + F_xf sin d + F_yr
        I_z r'           = a (F_yf cos d + F_xf sin d) - b F_yr

    Below 1 m/s the lateral speed and yaw rate are damped as highway-env does (slip angles are
    ill-defined there). Scalars throughout (four calls per 10 ms sub-step)."""
    heading, speed, lateral_speed, yaw_rate = state[2:, 0].tolist()
    a, b, m = self.LENGTH_A, self.LENGTH_B, self.MASS
    delta = float(self.action["steering"])
    fxf, fyf, fxr, fyr = axle_forces(self, speed, lateral_speed, yaw_rate, delta)
    cd, sd = math.cos(delta), math.sin(delta)
    f_lat_front = fyf * cd + fxf * sd
    if abs(speed) < 1:  # highway-env's low-speed damping of the lateral speed and yaw rate
        f_lat_front = -m * lateral_speed - self.INERTIA_Z / a * yaw_rate
        fyr = -m * lateral_speed + self.INERTIA_Z / a * yaw_rate
        fyf = 0.0
    d_speed = (fxf * cd - fyf * sd + fxr) / m + yaw_rate * lateral_speed - self.grade_accel
    d_lateral_speed = (f_lat_front + fyr) / m - yaw_rate * speed
    d_yaw_rate = (a * f_lat_front - b * fyr) / self.INERTIA_Z
    c, s = math.cos(heading), math.sin(heading)
    return np.array([[c * speed - s * lateral_speed], [s * speed + c * lateral_speed], [yaw_rate], [d_speed],
                     [d_lateral_speed], [d_yaw_rate]])


def fiala(alpha: float, stiffness: float, f_max: float, sliding_ratio: float) -> float:
    """Lateral force [N] of an axle at slip angle ``alpha`` [rad] (brush model, Fiala 1954, as in
    Pacejka, *Tire and Vehicle Dynamics*, 3rd ed., sect. 3.2.2): cornering stiffness ``stiffness``
    [N/rad] at small slip, rising to the friction limit ``f_max`` [N] at the full-sliding slip angle
    ``atan(3 f_max / C)``; past it the force falls linearly to ``sliding_ratio * f_max`` by twice
    that angle (sliding friction below the peak) and stays there."""
    if f_max <= 0.0:
        return 0.0
    a_sl = math.atan(3.0 * f_max / stiffness)
    if abs(alpha) < a_sl:
        z = stiffness * math.tan(alpha)
        return z - z * abs(z) / (3.0 * f_max) + z * z * z / (27.0 * f_max * f_max)
    fall = min(1.0, (abs(alpha) - a_sl) / a_sl)
    return math.copysign(f_max * (1.0 - (1.0 - sliding_ratio) * fall), alpha)


def axle_forces(bike, speed: float, lateral_speed: float, yaw_rate: float, delta: float):
    """``(F_xf, F_yf, F_xr, F_yr)`` [N] in each axle's wheel frame: the longitudinal force the
    drive or the brakes ask of each axle (``bike.fx_demand``, front drive, brakes split by
    ``brake_front_share``), limited to ``ABS_LIMIT`` of the axle's grip, and the lateral force of the
    brush model within what the friction ellipse leaves, ``sqrt((mu F_z)^2 - F_x^2)``. ``F_z`` per
    axle comes from the pymunk suspension (``bike.fz``), ``mu`` per axle falls with load
    (``load_sensitivity``; ``bike.grip`` = mu_axle F_z per axle, set with the loads). Records the largest share of the grip used (``bike.grip_used``)."""
    p = bike.params
    a, b = bike.LENGTH_A, bike.LENGTH_B
    gf, gr = bike.grip
    fx = bike.fx_demand
    if fx >= 0:
        fxf, fxr = fx, 0.0  # front-wheel drive
    else:
        fxf, fxr = fx * p.brake_front_share, fx * (1.0 - p.brake_front_share)
    fxf = min(max(fxf, -ABS_LIMIT * gf), ABS_LIMIT * gf)
    fxr = min(max(fxr, -ABS_LIMIT * gr), ABS_LIMIT * gr)
    if abs(speed) < 1e-3:
        return fxf, 0.0, fxr, 0.0
    alpha_f = delta - math.atan2(lateral_speed + a * yaw_rate, speed)
    alpha_r = -math.atan2(lateral_speed - b * yaw_rate, speed)
    c = 2.0 * p.cornering_stiffness_npr
    fyf = fiala(alpha_f, c, math.sqrt(max(gf * gf - fxf * fxf, 0.0)), p.sliding_ratio)
    fyr = fiala(alpha_r, c, math.sqrt(max(gr * gr - fxr * fxr, 0.0)), p.sliding_ratio)
    if gf > 0 and gr > 0:
        used = max(math.hypot(fxf, fyf) / gf, math.hypot(fxr, fyr) / gr)
        if used > bike.grip_used:
            bike.grip_used = used
    return fxf, fyf, fxr, fyr


#: anti-lock brakes and traction control keep an axle's longitudinal force below this share of its
#: grip, leaving some for cornering
ABS_LIMIT = 0.95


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


def _mu_axle(self, fz: float) -> float:
    """The peak friction coefficient of an axle carrying ``fz`` [N] (load sensitivity)."""
    p = self.params
    k = 1.0 - p.load_sensitivity * (fz - p.nominal_axle_load_n) / p.nominal_axle_load_n
    return self.mu * min(max(k, 0.5), 1.0 + p.load_sensitivity)


def _bicycle_class(p: VehicleParams, mass_kg: float, mu: float):
    """highway-env's BicycleVehicle (its RK4 integrator) with this vehicle's parameters, the
    saturating-tyre derivative and the action clipping on Python scalars. ``fz`` (axle loads [N]),
    ``fx_demand`` (longitudinal force asked of the tyres [N]) and ``grade_accel`` (gravity along
    the grade [m/s^2]) are set by :class:`Vehicle` before each step."""
    static = (mass_kg * G * p.l_rear_m / p.wheelbase_m, mass_kg * G * p.l_front_m / p.wheelbase_m)
    return type("EgoBicycle", (BicycleVehicle,), {
        "derivative_func": _derivative, "clip_actions": _clip_actions, "mu_axle": _mu_axle,
        "params": p, "mu": mu, "fz": static, "grip": (mu * static[0], mu * static[1]), "fx_demand": 0.0, "grade_accel": 0.0, "grip_used": 0.0,
        "MASS": mass_kg, "LENGTH_A": p.l_front_m, "LENGTH_B": p.l_rear_m, "INERTIA_Z": p.inertia_yaw_kgm2,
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
        self.wheels, self.contacts, self.tyres = [], [], []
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
            self.tyres.append(tyre)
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

    def axle_loads(self) -> tuple[float, float]:
        """Normal loads [N] of the front and rear axles: the tyre springs' forces (0 when a wheel
        leaves the road). Braking loads the front and unloads the rear, a crest unloads both."""
        out = []
        for wheel, contact, tyre in zip(self.wheels, self.contacts, self.tyres):
            length = wheel.position.y - contact.position.y
            rate = wheel.velocity.y - contact.velocity.y
            out.append(max(0.0, tyre.stiffness * (tyre.rest_length - length) - tyre.damping * rate))
        return out[0], out[1]

    def travels(self) -> tuple[float, float]:
        """Each axle's suspension travel [m, positive = extended]: the chassis-to-wheel-centre
        distance (along the chassis' vertical, the suspension's groove) minus its design length
        (the unloaded car at rest), what a ride-height sensor reads (:mod:`clgo_env.ride_height`)."""
        design = self.p.cg_height_m - self.p.wheel_radius_m
        out = [-self.chassis.world_to_local(w.position).y - design for w in self.wheels]
        return out[0], out[1]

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
    accel: float  # longitudinal acceleration the tyres achieve (their force over the mass) [m/s^2]
    yaw_rate: float  # [rad/s]
    cam_height: float  # [m]
    cam_pitch: float  # [rad]
    frame: EgoFrame  # the ego ground frame under the camera
    lat_accel: float = 0.0  # lateral acceleration an accelerometer at the CG reads (tyre forces / m) [m/s^2]
    steer: float = 0.0  # the road-wheel angle the actuator reached [rad]


class Vehicle:
    """Planar bicycle with saturating tyres (highway-env's integrator) + pitch model (pymunk) on a
    :class:`Road`, behind a steering actuator (rate limit and lag) and a drive/brake force lag.

    The two models are coupled both ways: the tyres' longitudinal force pitches the chassis, and the
    suspension's tyre springs give each axle's normal load, hence its grip."""

    #: a loaded car starts from further off its static equilibrium: it settles longer at reset
    LOADED_SETTLE_S = 4.0

    def __init__(self, road: Road, params: VehicleParams = VehicleParams(), boot_kg: float = 0.0,
                 roof_kg: float = 0.0):
        self.road, self.p = road, params
        self.boot_kg, self.roof_kg = boot_kg, roof_kg
        self.mass_kg = params.mass_kg + boot_kg + roof_kg
        self.mu = float(getattr(road.config, "friction", 1.0))
        self._cls = _bicycle_class(params, self.mass_kg, self.mu)
        #: (height [m], pitch [rad]) added to the camera mount now (a shifted or drifting mount)
        self.mount_offset = (0.0, 0.0)

    def reset(self, s: float, d: float, speed: float, heading_error: float = 0.0, settle_s: float = 1.0) -> VehicleState:
        xy = self.road.position(s, d)
        self.bike = self._cls(self.road.highway_road, xy, float(self.road.yaw(s) + heading_error), speed)
        self.bike.act({"steering": 0.0, "acceleration": 0.0})
        self.pitch = PitchModel(self.p, self.boot_kg, self.roof_kg)
        if self.boot_kg or self.roof_kg:
            settle_s = max(settle_s, self.LOADED_SETTLE_S)
        self.s, self.accel, self.lat_accel = s, 0.0, 0.0
        self.steer, self.force = 0.0, 0.0  # actuator states: road-wheel angle [rad], force demand [N]
        zf, zr = self._wheel_heights(s)
        self.pitch.place_road(zf, zr)
        for _ in range(int(settle_s / 0.02)):
            self.pitch.step(0.02, 0.0, zf, zr, 0.0, 0.0)
        self._load_tyres()
        self.bike.grip_used = 0.0
        self._vertical_accel = 0.0  # the chassis' vertical acceleration over the last sub-step [m/s^2]
        return self.state()

    def _wheel_heights(self, s: float, heading_error: float = 0.0):
        c = math.cos(heading_error)
        zf, zr = self.road.elevation.z(np.array([s + self.p.l_front_m * c, s - self.p.l_rear_m * c])).tolist()
        return zf, zr

    def step(self, dt: float, steering: float, accel: float) -> VehicleState:
        """Advance ``dt`` with a commanded steering [rad, positive = left] and acceleration
        [m/s^2] (clipped); the state after it."""
        self.advance(dt, steering, accel)
        return self.state()

    def advance(self, dt: float, steering: float, accel: float) -> None:
        """:meth:`step` without computing the state (for sub-steps whose state nobody reads).

        The actuators act first: the road wheels move towards the command with lag
        ``steer_lag_s`` at no more than ``steer_rate_rad_s``; the drive/brake force follows the
        commanded ``mass x accel`` with lag ``force_lag_s``. The tyres then give what their grip
        allows (:func:`axle_forces`), and the achieved longitudinal force pitches the chassis."""
        p = self.p
        steering = min(max(float(steering), -p.max_steer_rad), p.max_steer_rad)
        accel = min(max(float(accel), -p.max_decel_mps2), p.max_accel_mps2)
        if self.bike.speed <= 0.0 and accel < 0:
            accel = 0.0
        rate = (steering - self.steer) / max(p.steer_lag_s, dt)
        rate = min(max(rate, -p.steer_rate_rad_s), p.steer_rate_rad_s)
        self.steer += rate * dt
        self.force += (self.mass_kg * accel - self.force) * min(1.0, dt / max(p.force_lag_s, 1e-9))
        if self.bike.speed <= 0.0 and self.force < 0:
            self.force = 0.0
        # gravity along a grade slows the car going uphill
        grade = float(self.road.elevation.grade(self.s))
        bike = self.bike
        bike.grade_accel = G * grade / math.sqrt(1 + grade * grade)
        self._load_tyres()
        bike.fx_demand = self.force
        bike.act({"steering": self.steer, "acceleration": 0.0})
        bike.step(dt)
        bike.speed = max(0.0, bike.speed)
        fxf, fyf, fxr, fyr = axle_forces(bike, bike.speed, bike.lateral_speed, bike.yaw_rate, self.steer)
        cd, sd = math.cos(self.steer), math.sin(self.steer)
        self.accel = (fxf * cd - fyf * sd + fxr) / self.mass_kg
        self.lat_accel = (fyf * cd + fxf * sd + fyr) / self.mass_kg
        self.s, _ = self.road.frenet(bike.position, hint_s=self.s)
        he = bike.heading - float(self.road.yaw(self.s))
        v = bike.speed * math.cos(he)
        zf, zr = self._wheel_heights(self.s, he)
        gf, gr = self.road.elevation.grade(np.array([self.s + p.l_front_m, self.s - p.l_rear_m])).tolist()
        vz0 = self.pitch.chassis.velocity.y
        self.pitch.step(dt, self.accel, zf, zr, gf * v, gr * v)
        self._vertical_accel = (self.pitch.chassis.velocity.y - vz0) / dt

    def _load_tyres(self) -> None:
        """Each axle's normal load from the suspension, and the grip it gives (load-sensitive mu)."""
        bike = self.bike
        bike.fz = fz = self.pitch.axle_loads()
        bike.grip = (bike.mu_axle(fz[0]) * fz[0], bike.mu_axle(fz[1]) * fz[1])

    def travels(self) -> tuple[float, float]:
        """The front and rear suspension travels [m] (:meth:`PitchModel.travels`)."""
        return self.pitch.travels()

    def inertial(self) -> dict:
        """What an ideal IMU at the centre of gravity on the chassis reads now (body axes x
        forward, y left, z up; :mod:`clgo_env.imu`): the body's pitch rate (nose up) and yaw rate
        [rad/s], and the specific force, gravity included [m/s^2]: along x the speed's derivative
        plus ``g sin(theta)`` (theta the chassis' absolute pitch, nose up), along y the tyres'
        lateral force over the mass, along z the vertical acceleration plus ``g cos(theta)``."""
        th = self.pitch.chassis.angle
        st, ct = math.sin(th), math.cos(th)
        bike = self.bike
        v_dot = self.accel + bike.yaw_rate * bike.lateral_speed - bike.grade_accel
        az = self._vertical_accel
        return {"pitch_rate": float(self.pitch.chassis.angular_velocity), "yaw_rate": float(bike.yaw_rate),
                "accel_x": v_dot * ct + az * st + G * st, "accel_y": self.lat_accel,
                "accel_z": -v_dot * st + az * ct + G * ct}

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
        return VehicleState(s, d, he, float(self.bike.speed), self.accel, float(self.bike.yaw_rate), h, phi, frame,
                            self.lat_accel, self.steer)
