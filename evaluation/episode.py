"""One closed-loop episode: env + perception pipeline + agent, scored on ground truth."""
from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from gymnasium.wrappers import TimeLimit

import agents
from clgo_env.atomic import atomic_path
from clgo_env.draw import DETECTED_COLOUR, draw_lanes
from clgo_env.env import LaneKeepingEnv
from clgo_env.imu import ImuSpec
from clgo_env.scenario import realise
from clgo_env.scoring import VEHICLE_WIDTH_M, score_episode
from perception.metrics import Accumulator, frame_f
from perception.pipeline import PerceptionPipeline
from perception.tracker import innovation_whiteness, nis_consistency
from scenarios import load
from scenarios.sweeps import apply_sweep

from .detectors import make_detector
from .gallery import Gallery
from .jobs import Job, job_config
from .loop import drive
from .perception_measures import ClosedLoopMeasures
from .scorecard import lat_accel_exceed_s

def load_scenario(job: Job):
    """The job's scenario file, at its sweep point, realised for the job's seed (another start
    offset, roughness, textures and traffic for every seed: :func:`clgo_env.scenario.realise`)."""
    sc = load(job.scenario)
    if job.sweep:
        sc = apply_sweep(sc, *job.sweep)
    return realise(sc, job.seed)


def lagged(x: np.ndarray, first: float) -> np.ndarray:
    """The truth of the frame each step's pose was used on: ``x[k]`` is recorded after the k-th
    physics step, but the pose used at step k came from the frame before it (``first`` = the
    frame at reset)."""
    return np.concatenate([[first], x[:-1]]) if len(x) else x


@dataclass
class Recording:
    """What one drive recorded, step by step (:func:`record`); :func:`summarise` scores it."""

    trace: dict
    errors: list
    lanes: Accumulator
    steps: int
    distance_m: float
    terminated: bool
    termination: str
    pitch0: float  # the true pose of the frame at reset
    height0: float
    frames: list  # video frames, when asked for
    gallery: list  # the worst moments (evaluation.gallery), JSON-ready
    perception: dict  # the closed-loop perception measures (evaluation.perception_measures)
    tracker_nis: list  # the pose tracker's normalised innovations squared, one per measured frame
    tracker_innovations: dict | None  # perception.tracker.innovation_whiteness of its innovations


#: per frame; ``accel`` (the achieved acceleration), ``gyro_pitch_rate`` and the accelerometer's
#: longitudinal and vertical specific force (``imu_accel_x``, ``imu_accel_z``), the wheel speed
#: (``speed``, recorded after the step: the frame's is the step's before), the levelling's pose from
#: the ride-height sensors (``rh_pitch``, ``rh_height``) and the raw estimate (``pitch_est``,
#: ``height_est``) are what the pose trackers were given, so a tracker can be replayed on a recorded
#: episode (evaluation.tracker_replay)
TRACE_KEYS = ("t", "offset", "heading", "pitch_true", "pitch_used", "pitch_est", "height_true", "height_used",
              "height_est", "accel", "gyro_pitch_rate", "imu_accel_x", "imu_accel_z", "rh_pitch", "rh_height",
              "lat_accel", "speed", "frame_f")


def record(job: Job, sc, base: LaneKeepingEnv, env, pipe: PerceptionPipeline, agent) -> Recording:
    """Drive one episode: perception, agent and env, step by step, recording the traces, the
    detector's errors, the lane metric, the video frames and the gallery's worst moments."""
    pipe.reset(job.seed)
    agent.reset()
    acc = Accumulator()
    gallery = Gallery((base.road.lane_width - VEHICLE_WIDTH_M) / 2)
    tr = {k: [] for k in TRACE_KEYS}
    errors, frames = [], []
    measures = ClosedLoopMeasures(base.road, base.road.lane_width)

    def act(obs, info):
        d = pipe(obs, info)
        if d.error:
            errors.append({"t": info["t"], "error": d.error})
        lanes = [l.points for l in d.lanes]
        f = frame_f(acc.add(lanes, [l.prob for l in d.lanes], info["lane_lines"], info["lane_visibility"]))
        gallery.offer(obs["image"], info, lanes, d.pose, f)
        tr["frame_f"].append(f)
        pose = d.pose
        tr["pitch_used"].append(pose.pitch_rad if pose else math.nan)
        tr["height_used"].append(pose.height_m if pose else math.nan)
        tr["pitch_est"].append(d.estimated_pose.pitch_rad if d.estimated_pose else math.nan)
        tr["height_est"].append(d.estimated_pose.height_m if d.estimated_pose else math.nan)
        tr["accel"].append(float(info.get("accel", 0.0)))
        imu = info.get("imu") or {}
        tr["gyro_pitch_rate"].append(float(imu.get("pitch_rate", math.nan)))
        tr["imu_accel_x"].append(float(imu.get("accel_x", math.nan)))
        tr["imu_accel_z"].append(float(imu.get("accel_z", math.nan)))
        rh = info.get("ride_height") or {}
        tr["rh_pitch"].append(float(rh.get("pitch", math.nan)))
        tr["rh_height"].append(float(rh.get("height", math.nan)))
        if job.video:
            frames.append(_overlay(obs["image"], info, lanes, base.K))
        action = agent.act(d, obs, info)
        measures.add(info, d.lanes, agent, info.get("target_speed", math.inf))
        return action

    def after_step(info):
        for k, v in (("t", info["t"]), ("offset", info["lateral_offset"]), ("heading", info["heading_error"]),
                     ("pitch_true", info["cam_pitch"]),
                     ("height_true", info["cam_height"]), ("lat_accel", info["lat_accel"]), ("speed", info["speed"])):
            tr[k].append(float(v))

    run = drive(env, job.seed, act, after_step)
    first, last = run.first_info, run.last_info
    return Recording(tr, errors, acc, run.steps, last["s"] - first["s"], run.terminated, last.get("termination", ""),
                     first["cam_pitch"], first["cam_height"], frames, gallery.records(base.K), measures.summary(),
                     list(getattr(pipe.tracker, "nis", ())),
                     innovation_whiteness(getattr(pipe.tracker, "innovations", ()), getattr(pipe.tracker, "noise_source", None)))


def summarise(job: Job, sc, base: LaneKeepingEnv, rec: Recording) -> dict:
    """The episode's result: the lane-keeping score, pose and lane errors, and the traces."""
    tr = rec.trace
    route = sc.safe_route_length_m
    # a step cap, or being struck from behind (not the ego's fault), scores the part driven
    partial = job.max_steps or rec.termination == "struck"
    expected = route if not partial else route * min(1.0, rec.steps / (sc.duration_s * sc.policy_hz))
    score = score_episode(tr["t"], tr["offset"], base.road.lane_width, tr["lat_accel"], rec.distance_m, expected,
                          rec.terminated, base.dt, rec.termination)
    pu, pt = np.array(tr["pitch_used"]), np.array(tr["pitch_true"])
    hu, ht = np.array(tr["height_used"]), np.array(tr["height_true"])
    pt_prev, ht_prev = lagged(pt, rec.pitch0), lagged(ht, rec.height0)
    lane_metric = rec.lanes.summary()
    return {
        "key": job.key, "scenario": sc.name, "detector": job.label, "lanes": job.lanes, "pose": job.pose,
        "agent": job.agent,
        "episode": job.episode, "seed": job.seed, "sweep": list(job.sweep) or None,
        "config": job_config(job), **score.to_dict(),
        "pitch_rms_error_deg": float(np.degrees(np.sqrt(np.nanmean((pu - pt_prev) ** 2)))) if len(pu) else math.nan,
        "height_rms_error_m": float(np.sqrt(np.nanmean((hu - ht_prev) ** 2))) if len(hu) else math.nan,
        "lane_f_score": lane_metric["f_score"] * 100, "lane_x_error_near": lane_metric["x_error_near"],
        "lane_x_error_far": lane_metric["x_error_far"], "lane_z_error_near": lane_metric["z_error_near"],
        "lane_z_error_far": lane_metric["z_error_far"],
        "lat_accel_exceed_s": lat_accel_exceed_s(tr, base.dt), "faults": sc.faults.describe(),
        "detector_errors": len(rec.errors), "detector_error_examples": rec.errors[:5], "gallery": rec.gallery,
        "perception": rec.perception, "tracker_nis": nis_consistency(rec.tracker_nis),
        "tracker_innovations": rec.tracker_innovations,
        "reset_pose": {"pitch": rec.pitch0, "height": rec.height0},  # the truth of the frame at reset (the trace's start after a step)
        "trace": {k: [None if isinstance(v, float) and math.isnan(v) else v for v in vals] if k == "frame_f" else vals
                  for k, vals in tr.items()},
    }


def run_episode(job: Job, out_dir: Path | None = None, scenario=None, image_size=None) -> dict:
    """One episode; returns its summary and per-step traces (JSON-ready). ``scenario`` replaces
    the job's scenario file (tests build scenarios in code); ``image_size`` (H, W) the camera's
    (a detector that never looks at the frame, like the oracle, runs as well on 48 x 64)."""
    sc = scenario or load_scenario(job)
    imu = ImuSpec.exact() if job.imu == "exact" else None
    base = LaneKeepingEnv(sc, image_size=image_size, imu=imu) if image_size else LaneKeepingEnv(sc, imu=imu)
    env = TimeLimit(base, job.max_steps) if job.max_steps else base
    pipe = PerceptionPipeline(make_detector(job.detector, job.detector_args), job.pose,
                              latency_frames=sc.faults.latency_frames, lanes=job.lanes)
    agent = agents.create(job.agent, scenario=sc, dt=1.0 / sc.policy_hz, **dict(job.agent_args))
    rec = record(job, sc, base, env, pipe, agent)
    result = summarise(job, sc, base, rec)
    if job.video and out_dir is not None and rec.frames:
        _write_video(out_dir / "videos" / f"{job.key}.mp4", rec.frames, int(sc.policy_hz))
    return result


def _overlay(image, info, lanes, K):
    """True lanes (green) and detected lanes (red), both drawn with the true pose: where they lie."""
    img = draw_lanes(image.copy(), info["lane_lines"], info["cam_height"], info["cam_pitch"], K,
                     visibility=info["lane_visibility"])
    return draw_lanes(img, lanes, info["cam_height"], info["cam_pitch"], K, DETECTED_COLOUR)


def _write_video(path: Path, frames, fps: int) -> None:
    import cv2

    h, w = frames[0].shape[:2]
    with atomic_path(path) as tmp:
        vw = cv2.VideoWriter(str(tmp), cv2.VideoWriter_fourcc(*"mp4v"), fps, (w, h))
        for f in frames:
            vw.write(f)
        vw.release()
