"""End to end: oracle perception + agents + run_eval.py."""
import json

import numpy as np
import pytest

import run_eval
import scenarios
from agents import create as create_agent
from perception.centreline import ego_centreline
from perception.detector import Detection, Lane3D


@pytest.mark.parametrize("name", scenarios.list_scenarios())
def test_oracle_pure_pursuit_keeps_every_lane(name):
    # the oracle reads the truth, not the frame: a tiny camera keeps the test fast
    r = run_eval.run_episode(run_eval.Job(name, "oracle", "gt", 0, 0), image_size=(48, 64))
    assert r["departures"] == 0 and not r["terminated"]
    assert r["rms_offset_m"] < 0.15
    assert r["route_completion"] > 0.9


class Flaky:
    """Raises on every third frame, returns NaN lanes on every fifth."""
    name, estimates_pose, reads_truth = "flaky", True, True

    def __init__(self):
        self.n = 0

    def reset(self):
        self.n = 0

    def estimate_pose(self, frame):
        return frame.truth.pose

    def detect(self, frame, pose):
        self.n += 1
        if self.n % 3 == 0:
            raise RuntimeError("sensor glitch")
        if self.n % 5 == 0:
            return [Lane3D(np.full((4, 3), np.nan))]
        return [Lane3D(np.asarray(p)[np.asarray(v) > 0]) for p, v in zip(frame.truth.lanes, frame.truth.visibility)
                if (np.asarray(v) > 0).sum() >= 2]


def test_failing_detector_is_recorded_and_the_episode_goes_on():
    r = run_eval.run_episode(run_eval.Job("flat_straight", "tests.test_closed_loop:Flaky", "predicted", 0, 0,
                                          max_steps=60))
    assert r["steps"] == 60 and r["detector_errors"] >= 25
    assert "sensor glitch" in json.dumps(r["detector_error_examples"]) or "NaN" in json.dumps(r["detector_error_examples"])
    assert r["departures"] == 0


def test_agents_survive_missing_nan_and_jumping_detections():
    sc = scenarios.load("flat_straight")
    y = np.arange(3.0, 40.0)
    good = [Lane3D(np.stack([np.full_like(y, x), y, 0 * y], 1)) for x in (-1.75, 1.75)]
    jump = [Lane3D(np.stack([np.full_like(y, x), y, 0 * y], 1)) for x in (2.0, 5.5)]
    obs = {"speed": np.array([20.0], np.float32)}
    for name in ("pure-pursuit", "stanley"):
        ag = create_agent(name, scenario=sc)
        a0 = ag.act(Detection(good, None), obs)
        assert abs(a0[0]) < 0.05
        for det in (None, Detection([], None), Detection([Lane3D(np.full((3, 3), np.nan))], None), Detection(jump, None)):
            a = ag.act(det, obs)
            assert np.all(np.isfinite(a)) and abs(a[0]) < 0.05  # held, not yanked towards the jump
        for _ in range(30):
            a = ag.act(None, obs)
        assert a[1] < 0  # blind for 1.5 s: slowing down


def test_centreline_from_one_side():
    y = np.arange(3.0, 40.0)
    c = ego_centreline([np.stack([np.full_like(y, -1.6), y, 0 * y], 1)], default_width=3.5)
    assert c.x_at(10.0) == pytest.approx(0.15)
    assert ego_centreline([]) is None


def test_run_eval_smoke_resume_and_workers(tmp_path, capsys):
    args = ["--scenarios", "speed_bumps", "--detector", "oracle", "--pose", "gt", "fixed", "--max-steps", "30"]
    assert run_eval.main(args + ["--out", str(tmp_path / "a")]) == 0
    res = json.loads((tmp_path / "a" / "results.json").read_text())
    assert len(res["summary"]) == 2 and (tmp_path / "a" / "results.csv").exists()
    assert (tmp_path / "a" / "plots" / "speed_bumps.png").exists()
    # resume: episode files are reused, not recomputed
    ep = next((tmp_path / "a" / "episodes").glob("*gt*.json"))
    stamp = ep.stat().st_mtime_ns
    assert run_eval.main(args + ["--out", str(tmp_path / "a")]) == 0
    assert ep.stat().st_mtime_ns == stamp
    assert run_eval.main(args + ["--out", str(tmp_path / "b"), "--workers", "2"]) == 0
    one = json.loads((tmp_path / "a" / "results.json").read_text())["summary"]
    two = json.loads((tmp_path / "b" / "results.json").read_text())["summary"]
    assert one == two
    assert run_eval.main(["--scenarios", "nowhere", "--detector", "oracle"]) == 2
    assert "unknown scenario" in capsys.readouterr().err


def test_pose_plumbing_every_source_hands_the_detector_the_pose_it_names():
    def run(pose, **args):
        job = run_eval.Job("hard_accel_brake", "oracle", pose, 0, 0, max_steps=120,
                           detector_args=tuple(sorted(args.items())))
        return run_eval.run_episode(job, image_size=(48, 64))["pitch_rms_error_deg"]

    assert run("gt") == 0.0  # the true pose of the frame the lanes were detected in
    assert run("fixed") > 0.2  # braking and accelerating pitch the camera away from the mount
    noisy, tracked = run("predicted", pose_noise_pitch_deg=0.5), run("tracked", pose_noise_pitch_deg=0.5)
    assert 0.25 < noisy < 0.8 and tracked < noisy


def test_closed_form_line_fit_is_numpys_least_squares():
    """Pure pursuit's near-offset line (closed form) is ``np.polyfit(y, x, 1)`` at the query, for
    two points and more, and a vertical set of points gives the mean instead of a division by 0."""
    from perception.centreline import line_at

    rng = np.random.default_rng(3)
    for n in (2, 3, 8, 11):
        y = np.sort(rng.uniform(3.0, 13.0, n)) + np.arange(n) * 1e-3
        x = rng.normal(0.0, 0.5, n)
        assert line_at(y, x, 1.2) == pytest.approx(float(np.polyval(np.polyfit(y, x, 1), 1.2)), abs=1e-9)
    assert line_at(np.full(3, 5.0), np.array([0.1, 0.2, 0.3]), 1.2) == pytest.approx(0.2)


def _bend_offsets(agent_args):
    """Mean lateral offset [m, right positive] of pure pursuit on perfect lanes in
    highway_curves' left and right bends (lateral acceleration beyond 1 m/s^2)."""
    r = run_eval.run_episode(run_eval.Job("highway_curves", "oracle", "gt", 0, 0, agent_args=agent_args),
                             image_size=(48, 64))
    off, lat = np.asarray(r["trace"]["offset"]), np.asarray(r["trace"]["lat_accel"])
    return off[lat > 1.0].mean(), off[lat < -1.0].mean()


def test_pure_pursuit_holds_the_lane_centre_through_a_motorway_bend():
    # the rear tyres' slip carries a kinematic chord outwards of every bend by about lookahead x
    # alpha_r (7-9 cm at 22 m/s on 300-400 m radii); steering along the rear axle's velocity
    # (slip_ff) removes it
    left, right = _bend_offsets((("slip_ff", False),))
    assert left > 0.04 and right < -0.04  # outwards: right in a left bend, left in a right one
    left, right = _bend_offsets(())
    assert abs(left) < 0.02 and abs(right) < 0.03
