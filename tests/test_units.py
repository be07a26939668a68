"""Units that the closed loop relies on: the episode score, sweeps, the tracked pose source and the
tracker fit."""
import math

import numpy as np
import pytest

from clgo_env.scoring import score_episode
from perception.detector import Pose, create
from perception.pipeline import PerceptionPipeline
from scenarios import load
from scenarios.sweeps import SWEEPS, apply_sweep


def test_score_of_a_perfect_episode_is_100():
    t = np.arange(1, 201) * 0.05
    s = score_episode(t, np.zeros(200), 3.5, np.zeros(200), 200.0, 200.0, False, 0.05)
    assert s.composite == pytest.approx(100.0) and s.departures == 0 and s.rms_offset_m == 0 and not s.collided


def test_score_counts_departures_offsets_and_collisions():
    t = np.arange(1, 201) * 0.05
    e = np.where((t > 2) & (t < 3), 1.2, 0.1)  # one excursion past the 0.85 m margin of a 3.5 m lane
    s = score_episode(t, e, 3.5, np.zeros(200), 200.0, 200.0, False, 0.05)
    assert s.departures == 1 and s.time_out_of_lane_s == pytest.approx(0.95, abs=0.06)
    assert s.rms_offset_m == pytest.approx(np.sqrt(np.mean(e ** 2)))
    assert 0 < s.composite < 100
    half = score_episode(t[:100], e[:100], 3.5, np.zeros(100), 100.0, 200.0, True, 0.05, "off_road")
    assert half.route_completion == pytest.approx(0.5) and half.termination == "off_road"
    crash = score_episode(t, np.zeros(200), 3.5, np.zeros(200), 200.0, 200.0, True, 0.05, "collision")
    assert crash.collided and crash.composite == 0.0


def test_sweeps_change_only_their_disturbance():
    for family, (base, values) in SWEEPS.items():
        sc = load(base)
        for v in values:
            out = apply_sweep(sc, family, v)
            assert out.name == sc.name and out.road.pieces == sc.road.pieces
    bumps = apply_sweep(load("speed_bumps"), "bump-height", 0.09)
    assert bumps.road.elevation.bumps and all(b.height_m == 0.09 for b in bumps.road.elevation.bumps)
    assert apply_sweep(load("speed_bumps"), "bump-height", 0.0).road.elevation.bumps == ()
    assert apply_sweep(load("rough_road"), "roughness", 64e-6).road.elevation.roughness_m3 == 64e-6
    brake = apply_sweep(load("hard_accel_brake"), "brake-decel", 4.0)
    v = np.array([brake.target_speed(t) for t in np.arange(0, brake.duration_s, 0.05)])
    assert np.diff(v).min() / 0.05 == pytest.approx(-4.0, rel=1e-6)
    with pytest.raises(ValueError, match="unknown sweep"):
        apply_sweep(load("flat_straight"), "gravity", 1.0)


def _info(pose: Pose) -> dict:
    y = np.arange(3.0, 60.0)
    lane = np.stack([np.full_like(y, -1.75), y, 0 * y], 1)
    return {"lane_lines": [lane], "lane_visibility": [np.ones(len(y))], "cam_height": pose.height_m,
            "cam_pitch": pose.pitch_rad, "mount_height": 1.55, "mount_pitch": math.radians(2.0), "accel": 0.0,
            "t": 0.0}


def test_tracked_means_the_estimate_filtered_over_time():
    """oracle has no tracker fit of its own, so ``tracked`` learns its noise from its first frames
    (the first fit after 20 frames); from 2 s on it is well under the raw estimate's error."""
    true = Pose(1.55, math.radians(2.0))
    obs = {"image": np.zeros((360, 480, 3), np.uint8)}
    pipes = {src: PerceptionPipeline(create("oracle", pose_noise_pitch_deg=0.5, seed=1), src)
             for src in ("gt", "predicted", "tracked")}
    err = {src: [] for src in pipes}
    for src, pipe in pipes.items():
        pipe.reset()
        for k in range(120):
            info = dict(_info(true), t=0.05 * k)
            d = pipe(obs, info)
            err[src].append(abs(d.pose.pitch_rad - true.pitch_rad))
            if src == "tracked" and k > 0:  # the detector's own estimate rides along, unfiltered
                assert d.estimated_pose is not None and d.estimated_pose != d.pose
    assert max(err["gt"]) == 0.0
    assert np.mean(err["tracked"][40:]) < 0.5 * np.mean(err["predicted"][40:])


def test_pose_dependent_detector_is_refused_for_estimated_pose_sources():
    for src in ("predicted", "tracked"):
        with pytest.raises(ValueError, match="does not estimate the camera pose"):
            PerceptionPipeline(create("ipm-classic"), src)


def test_tracker_fit_recovers_a_known_suspension_model():
    from evaluation.tracker_fit import fit

    rng = np.random.default_rng(0)
    a_true, b_true = 0.9, 0.002
    traces = []
    for _ in range(3):
        u = rng.normal(0, 2.0, 400)
        dev = np.zeros((400, 2))
        for k in range(399):  # u[k + 1]: the acceleration achieved over the step, reported with frame k + 1
            dev[k + 1] = a_true * dev[k] + b_true * u[k + 1] + rng.normal(0, 1e-4, 2)
        traces.append((np.column_stack([dev, u]), 0.05))
    dt, F, B, Q = fit(traces)
    assert dt == 0.05
    for axis in (0, 1):
        assert F[2 * axis + 1, 2 * axis + 1] == pytest.approx(a_true, abs=0.02)
        assert B[2 * axis + 1, 0] == pytest.approx(b_true, rel=0.05)
        assert Q[2 * axis + 1, 2 * axis + 1] == pytest.approx(1e-8, rel=0.3)
