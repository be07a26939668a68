"""Closed-loop lane keeping with a forward camera that pitches and heaves.

Registered as ``clgo_env/LaneKeeping-v0``::

    env = gymnasium.make("clgo_env/LaneKeeping-v0", scenario="speed_bumps")
"""
from __future__ import annotations

import os

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from . import geometry
from .render import Obstacle, RenderConfig, Renderer
from .road import ROAD_END_MARGIN_M, Road
from .imu import ACCEL_KEYS, GYRO_KEYS, Imu, ImuSpec
from .ride_height import RideHeightSensors, RideHeightSpec, levelling_pose
from .scenario import Scenario
from .truth import annotate
from .vehicle import Vehicle, VehicleParams

SIM_HZ = 100.0
IMU_KEYS = (*GYRO_KEYS, *ACCEL_KEYS)
OFF_ROAD_MARGIN_M = 0.5  # the centre of gravity this far beyond the road's outer line ends the episode
EGO_CENTRE_POINTS = 130  # rows of info["ego_centre"] (padded), so that vector envs can stack it
EGO_LENGTH_M, EGO_WIDTH_M = 4.6, 1.8  # the ego's footprint for collisions


def _fixed_rows(points: np.ndarray, n: int = EGO_CENTRE_POINTS) -> np.ndarray:
    """``points`` cut or padded to ``n`` rows; padding repeats the last point (NaN padding would make
    two equal infos compare unequal)."""
    p = np.asarray(points, float).reshape(-1, 3)
    if len(p) == 0:
        return np.zeros((n, 3))
    return np.concatenate([p[:n], np.repeat(p[-1:], max(0, n - len(p)), axis=0)])


class LaneKeepingEnv(gym.Env):
    """Keep the lane of a 3D road from camera frames while the car pitches over bumps, hills and braking.

    **Action space** ``Box(-1, 1, (2,), float32)``: ``[steering, acceleration]``. Steering x
    ``max_steer`` (0.5 rad) is the front-wheel angle, positive = left. Acceleration >= 0 scales
    ``max_accel`` (3 m/s^2), < 0 scales ``max_decel`` (8 m/s^2). With ``control="steering"`` the
    space is ``(1,)`` and the env follows the scenario's speed profile itself.

    **Observation space** ``Dict``:

    ========  =====================================  =========================
    key       content                                space
    ========  =====================================  =========================
    image     forward camera frame, BGR (OpenCV)     Box(0, 255, (H, W, 3), uint8), 360x480 default
    speed     ego speed [m/s]                        Box(0, 50, (1,), float32)
    ========  =====================================  =========================

    **Reward** per step: ``1 - min(1, (e / (w / 2))^2)`` with ``e`` the lateral offset from the
    ego lane's centre [m] (true Frenet coordinates) and ``w`` the lane width: 1 on the centre line,
    0 at or beyond a lane line; 0 on the step that leaves the road.

    **Starting state**: the scenario's start position, lane and speed (its profile at t = 0), the
    suspension settled; a random lateral jitter of up to +-0.1 m from ``np_random``.

    **Episode end**: ``terminated`` when the ego's centre leaves the road (|d| > road half width
    + 0.5 m), when its footprint (4.6 x 1.8 m) overlaps a traffic vehicle's, or when the camera
    pose leaves the camera model's range (:func:`geometry.validate_pose`; the frame of that step is
    rendered with the pose clipped into the range); ``info["termination"]`` says which
    (``"off_road"``, ``"collision"``, ``"camera_pose_out_of_range"``; ``""`` otherwise); a faster
    vehicle that runs into the ego from behind while it keeps its lane ends it as ``"struck"`` (not
    the ego's fault: the scripted traffic never brakes).
    ``truncated`` at the scenario's ``duration_s`` or 150 m before the road ends.

    **info** (ground truth, never used to score perception): ``t`` [s], ``s`` [m],
    ``lateral_offset`` [m, right positive], ``heading_error`` [rad, positive = left of the road],
    ``lane_index``, ``speed``, ``accel`` (the longitudinal acceleration the tyres achieve: their
    force over the mass, gravity's pull along a grade excluded) [m/s^2], ``yaw_rate``,
    ``lat_accel`` (what a lateral accelerometer at the centre of gravity reads: the tyres' lateral
    force over the mass, not speed x yaw rate, which a skid inflates) [m/s^2], ``steering`` (the
    commanded road-wheel angle) and ``road_wheel_angle`` (what the actuator reached) [rad], ``imu``
    (the car's IMU: ``pitch_rate``, ``yaw_rate`` [rad/s], ``accel_x``, ``accel_y``, ``accel_z``
    [m/s^2, specific force], with a MEMS unit's errors, seeded: :mod:`clgo_env.imu`), ``ride_height``
    (the axles' ride-height sensors: ``front``, ``rear`` suspension travel [m, positive = extended],
    and the headlamp-levelling computation's camera ``pitch`` [rad] and ``height`` [m] from them at
    the car's calibration, seeded: :mod:`clgo_env.ride_height`), ``cam_height`` [m],
    ``cam_pitch`` [rad, positive = down], ``lane_lines``/``lane_visibility`` and
    ``centre_lines``/``centre_visibility`` (ego ground frame, Apollo style), ``ego_centre``
    (the ego lane's centre line in the ego frame, ``[130, 3]``; ``ego_centre_points`` rows are
    the line, the rest repeat its last point),
    ``target_speed``, ``lane_width``, ``mount_height``, ``mount_pitch`` (the true mount at rest),
    ``calibration_height``, ``calibration_pitch`` (what the car believes: the ``fixed`` pose), ``termination``.
    The sign convention: ``lateral_offset`` and every X are positive to the right.

    ``imu`` (an :class:`ImuSpec`) sets the IMU's errors (``ImuSpec.exact()``: none);
    ``ride_height`` (a :class:`RideHeightSpec`) the ride-height sensors' (``RideHeightSpec.exact()``: none).

    ``ground_truth=False`` skips the ground truth of the view (``lane_lines``, ``lane_visibility``,
    ``centre_lines``, ``centre_visibility``, ``ego_centre``, ``ego_centre_points`` are absent), which
    an RL agent trained on the frames does not read: the frames, the dynamics, the reward and every
    other info value are the same (``tests/test_env.py``).

    *Ragged keys*: ``lane_lines``, ``lane_visibility``, ``centre_lines`` and
    ``centre_visibility`` are lists of arrays of varying length (one per line); gymnasium's vector
    envs stack them as object arrays. Every other value has a fixed shape and stacks as numbers.

    **Arguments**: ``scenario`` (a name, a TOML path or a :class:`Scenario`), ``render_mode``
    (``"rgb_array"``: the camera view with the true lanes overlaid and a top-down/side debug
    strip), ``control`` (``"steering+accel"`` or ``"steering"``), ``image_size`` (H, W).

    **Version history**: v0 — initial release.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 20}

    def __init__(self, scenario: str | Scenario = "flat_straight", render_mode: str | None = None,
                 control: str = "steering+accel", image_size: tuple[int, int] = geometry.DEFAULT_SIZE,
                 vehicle: VehicleParams | None = None, ground_truth: bool = True, imu: ImuSpec | None = None,
                 ride_height: RideHeightSpec | None = None):
        if isinstance(scenario, Scenario):
            self.scenario = scenario
        elif isinstance(scenario, (str, os.PathLike)):
            from .scenario import load

            self.scenario = load(scenario)
        else:
            raise TypeError(f"scenario must be a built-in name, a TOML path or a Scenario, got {scenario!r}")
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        if control not in ("steering+accel", "steering"):
            raise ValueError(f"control must be 'steering+accel' or 'steering', got {control!r}")
        geometry.validate_size(*image_size, "image_size")
        self.render_mode, self.control = render_mode, control
        self.ground_truth = bool(ground_truth)
        sc = self.scenario
        self.params = vehicle or VehicleParams(mount_height_m=sc.mount_height_m, mount_pitch_rad=sc.mount_pitch_rad)
        self.road = Road(sc.road)
        self.renderer = Renderer(self.road, sc.appearance, RenderConfig(*image_size), seed=sc.seed)
        self.K = self.renderer.K
        self.vehicle = Vehicle(self.road, self.params, sc.faults.boot_kg, sc.faults.roof_kg)
        self.imu = Imu(imu or ImuSpec())
        self._imu: dict = {}
        self.ride_height = RideHeightSensors(ride_height or RideHeightSpec())
        self.calibration = sc.faults.calibration(self.params.mount_height_m, self.params.mount_pitch_rad)
        self.dt = 1.0 / sc.policy_hz
        self.n_sub = max(1, int(round(SIM_HZ / sc.policy_hz)))
        self.metadata = dict(self.metadata, render_fps=int(sc.policy_hz))
        H, W = image_size
        self.observation_space = spaces.Dict({
            "image": spaces.Box(0, 255, (H, W, 3), np.uint8),
            "speed": spaces.Box(0.0, 50.0, (1,), np.float32),
        })
        n_act = 2 if control == "steering+accel" else 1
        self.action_space = spaces.Box(-1.0, 1.0, (n_act,), np.float32)
        self._state = None
        self._image = None
        self._info: dict = {}

    # ------------------------------------------------------------------ gymnasium API
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        sc = self.scenario
        self.t = 0.0
        d0 = float(self.road.lane_offsets()[sc.ego_lane] + sc.start_offset_m + self.np_random.uniform(-0.1, 0.1))
        self.vehicle.mount_offset = sc.faults.mount_offset(0.0)
        self._state = self.vehicle.reset(sc.start_s_m, d0, sc.target_speed(0.0))
        self._prev_yaw_rate = 0.0
        self._steer = 0.0
        # the IMU's errors come from a stream of their own (the renderer's draws stay as they were)
        self.imu.reset(self._sensor_stream(0x494D55, seed))
        self._imu = self.imu.read(self.vehicle.inertial(), self.dt)
        self.ride_height.reset(self._sensor_stream(0x524854, seed))
        obs = self._observe()
        return obs, dict(self._info)

    def step(self, action):
        if self._state is None:
            raise RuntimeError("call reset() before step()")
        a = np.asarray(action, dtype=np.float64).reshape(-1)
        if a.shape != self.action_space.shape or not np.all(np.isfinite(a)):
            raise ValueError(f"action must be {self.action_space.shape[0]} finite numbers, got {action!r}")
        p = self.params
        steer, accel = p.physical(a)
        if self.control == "steering":
            accel = speed_control(self._state.speed, self.scenario.target_speed(self.t + self.dt), p)
        h = self.dt / self.n_sub
        acc = dict.fromkeys(IMU_KEYS, 0.0)
        for _ in range(self.n_sub):
            self.vehicle.advance(h, steer, accel)
            for k, v in self.vehicle.inertial().items():
                acc[k] += v
        self._imu = self.imu.read({k: v / self.n_sub for k, v in acc.items()}, self.dt)
        self.t += self.dt
        self.vehicle.mount_offset = self.scenario.faults.mount_offset(self.t)
        self._state = self.vehicle.state()
        self._steer = steer
        st = self._state
        half = self.road.half_width
        reason = ""
        if abs(st.d) > half + OFF_ROAD_MARGIN_M:
            reason = "off_road"
        elif (hit := self._collision(st)):
            reason = hit
        elif not self._pose_in_range(st):
            reason = "camera_pose_out_of_range"
        terminated = bool(reason)
        truncated = bool(not terminated and (self.t >= self.scenario.duration_s - 1e-9
                                             or st.s > self.road.length - ROAD_END_MARGIN_M))
        obs = self._observe()
        self._info["termination"] = reason
        e = self._info["lateral_offset"]
        reward = 0.0 if terminated else 1.0 - min(1.0, (e / (self.road.lane_width / 2)) ** 2)
        return obs, float(reward), terminated, truncated, dict(self._info)

    def render(self):
        if self.render_mode != "rgb_array":
            return None  # Gymnasium's contract: no render mode, nothing rendered
        if self._image is None:
            raise RuntimeError("call reset() before render()")
        if not self.ground_truth:
            return self._image.copy()
        from .debug_view import debug_frame

        return debug_frame(self._image, self._info, self.K, self.road, self.scenario)

    # ------------------------------------------------------------------ internals
    def traffic(self) -> list[Obstacle]:
        offs = self.road.lane_offsets()
        return [Obstacle(v.s_m + v.speed_mps * self.t, float(offs[v.lane])) for v in self.scenario.traffic]

    def _collision(self, st) -> str:
        """``"collision"`` when the ego's footprint overlaps a traffic vehicle's (boxes aligned
        with the road) by its own doing; ``"struck"`` when a faster vehicle from behind ran into an
        ego that kept within its own lane (the scripted traffic never brakes: the ego is not at
        fault); ``""`` otherwise."""
        offs = self.road.lane_offsets()
        own_lane = abs(st.d - float(offs[self.scenario.ego_lane])) < (self.road.lane_width - EGO_WIDTH_M) / 2
        for o, v in zip(self.traffic(), self.scenario.traffic):
            if (abs(st.s - o.s_m) < (EGO_LENGTH_M + o.length_m) / 2
                    and abs(st.d - o.d_m) < (EGO_WIDTH_M + o.width_m) / 2):
                from_behind = o.s_m < st.s and v.speed_mps > st.speed
                return "struck" if from_behind and own_lane else "collision"
        return ""

    def _sensor_stream(self, tag: int, seed: int | None) -> np.random.Generator:
        """A sensor's error stream of its own (``tag``), from the episode's seed (or, without one,
        from the env's generator), so that the renderer's draws stay as they were."""
        return np.random.default_rng([tag, seed] if seed is not None else int(self.np_random.integers(2 ** 62)))

    def _ride_height(self) -> dict:
        """The ride-height sensors' travels and the levelling's camera pose from them."""
        out = self.ride_height.read(self.vehicle.travels())
        h, phi = levelling_pose(out["front"], out["rear"], self.params, self.calibration)
        return {**out, "height": h, "pitch": phi}

    @staticmethod
    def _pose_in_range(st) -> bool:
        try:
            geometry.validate_pose(st.cam_height, st.cam_pitch)
        except ValueError:
            return False
        return True

    def _observe(self):
        st = self._state
        s_ref = st.s + self.params.camera_x_m
        h = float(np.clip(st.cam_height, *geometry.HEIGHT_RANGE_M)) if np.isfinite(st.cam_height) else self.params.mount_height_m
        phi = float(np.clip(st.cam_pitch, *geometry.PITCH_RANGE_RAD)) if np.isfinite(st.cam_pitch) else self.params.mount_pitch_rad
        out = self.renderer.render(st.frame, s_ref, h, phi, self.traffic(), rng=self.np_random)
        self._image = out.image
        lane = int(np.argmin(np.abs(self.road.lane_offsets() - st.d)))
        ego_lane = self.scenario.ego_lane
        yaw_rate = st.yaw_rate
        self._info = {
            "t": self.t, "s": st.s, "d": st.d,
            "lateral_offset": st.d - float(self.road.lane_offsets()[ego_lane]),
            "heading_error": st.heading_error, "lane_index": lane, "speed": st.speed, "accel": st.accel,
            "yaw_rate": yaw_rate, "lat_accel": st.lat_accel,
            "cam_height": st.cam_height, "cam_pitch": st.cam_pitch, "ego_lane": ego_lane,
            "target_speed": self.scenario.target_speed(self.t), "lane_width": self.road.lane_width,
            "mount_height": self.params.mount_height_m, "mount_pitch": self.params.mount_pitch_rad,
            "calibration_height": self.calibration[0], "calibration_pitch": self.calibration[1],
            "steering": self._steer, "road_wheel_angle": st.steer, "imu": dict(self._imu), "ride_height": self._ride_height(), "termination": "",
        }
        if self.ground_truth:  # the lines of the view: what perception is scored against
            gt = annotate(self.road, st.frame, s_ref, h, phi, self.K, out.image, None)
            self._info.update({
                "lane_lines": gt.lane_lines, "lane_visibility": gt.lane_visibility,
                "centre_lines": gt.centre_lines, "centre_visibility": gt.centre_visibility,
                "ego_centre": _fixed_rows(gt.centre_lines[ego_lane]),
                "ego_centre_points": min(EGO_CENTRE_POINTS, len(gt.centre_lines[ego_lane]))})
        return {"image": out.image, "speed": np.array([min(st.speed, 50.0)], np.float32)}


def speed_control(speed: float, target: float, p: VehicleParams, gain: float = 1.5) -> float:
    """Proportional speed keeping [m/s^2], within the vehicle's limits."""
    return float(np.clip(gain * (target - speed), -p.max_decel_mps2, p.max_accel_mps2))


def hold_lane(env: "LaneKeepingEnv", info: dict) -> np.ndarray:
    """A driver from the truth, for tools that need a drive without perception (tracker fits,
    benchmarks, tests): the scenario's speed profile and a proportional steer back to the lane's
    centre; the env's action."""
    accel = speed_control(info["speed"], env.scenario.target_speed(info["t"] + env.dt), env.params)
    steer = 0.05 * info["lateral_offset"] - 0.5 * info["heading_error"]
    return env.params.action(steer, accel)
