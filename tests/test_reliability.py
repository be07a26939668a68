"""Nothing stale, nothing silent: resume keyed on the configuration, vector envs, collisions, the
camera pose range, Ctrl-C, and parity details of the metric."""
import json
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

import clgo_env  # noqa: F401  (registers the env)
import run_eval
from clgo_env.env import LaneKeepingEnv
from clgo_env.scenario import TrafficVehicle
from clgo_env.vehicle import VehicleParams
from perception import metrics
from scenarios import load

ROOT = Path(__file__).resolve().parents[1]


def _episodes(out: Path) -> set[str]:
    return {p.name for p in (out / "episodes").glob("*.json")}


def test_rerun_with_other_detector_args_never_reuses_episodes(tmp_path):
    out = tmp_path / "out"
    common = ["--scenarios", "flat_straight", "--detector", "oracle", "--pose", "gt", "--out", str(out)]
    base = common + ["--max-steps", "12"]
    assert run_eval.main(base + ["--detector-arg", "lane_noise_m=0.0"]) == 0
    first = _episodes(out)
    r1 = json.loads((out / "results.json").read_text())
    assert run_eval.main(base + ["--detector-arg", "lane_noise_m=0.5"]) == 0
    second = _episodes(out) - first
    assert len(second) == 1  # a new episode beside the old one
    r2 = json.loads((out / "results.json").read_text())
    assert r2["episodes"][0]["config"]["detector_args"] == {"lane_noise_m": 0.5}
    assert r2["command"]["detector_arg"] == ["lane_noise_m=0.5"]
    assert r1["episodes"][0]["lane_x_error_near"] != r2["episodes"][0]["lane_x_error_near"]
    # and another step cap is another episode too
    assert run_eval.main(common + ["--max-steps", "8", "--detector-arg", "lane_noise_m=0.5"]) == 0
    assert len(_episodes(out)) == 3


def test_fingerprint_follows_the_weights_file_contents(tmp_path):
    import shutil

    from perception.clgo.checkpoint import DEFAULT_WEIGHTS

    w = tmp_path / "w.pt"
    shutil.copy(DEFAULT_WEIGHTS, w)
    job = run_eval.Job("flat_straight", "clgo", "gt", 0, 0, detector_args=(("weights", str(w)),))
    a = run_eval.fingerprint(run_eval.job_config(job))
    with open(w, "ab") as fh:
        fh.write(b"\0")
    assert run_eval.fingerprint(run_eval.job_config(job)) != a


@pytest.mark.parametrize("mode", ["sync", "async"])
def test_vector_envs_stack_infos(mode):
    envs = gym.make_vec(clgo_env.ENV_ID, num_envs=2, vectorization_mode=mode, scenario="highway_curves")
    try:
        envs.reset(seed=[0, 1])
        for _ in range(25):
            obs, _, _, _, info = envs.step(np.zeros((2, 2), np.float32))
        assert obs["image"].shape == (2, 360, 480, 3)
        assert info["ego_centre"].shape == (2, 130, 3) and info["cam_pitch"].shape == (2,)
        assert info["lane_lines"].dtype == object and len(info["lane_lines"]) == 2
    finally:
        envs.close()


def test_driving_into_a_stopped_car_is_a_collision():
    sc = load("flat_straight")
    import dataclasses

    sc = dataclasses.replace(sc, traffic=(TrafficVehicle(lane=sc.ego_lane, s_m=sc.start_s_m + 10.0, speed_mps=0.0),))
    r = run_eval.run_episode(run_eval.Job("flat_straight", "oracle", "gt", 0, 0), scenario=sc)
    assert r["terminated"] and r["termination"] == "collision" and r["collided"]
    assert r["composite"] == 0.0 and r["steps"] < 40


def test_camera_pose_out_of_range_ends_the_episode_with_a_reason():
    env = LaneKeepingEnv("flat_straight", vehicle=VehicleParams(mount_pitch_rad=math.radians(26.0)))
    env.reset(seed=0)
    _, _, terminated, _, info = env.step(np.zeros(2, np.float32))
    assert terminated and info["termination"] == "camera_pose_out_of_range"


@pytest.mark.skipif(sys.platform == "win32", reason="POSIX signals")
def test_ctrl_c_keeps_finished_episodes_and_says_how_to_resume(tmp_path):
    out = tmp_path / "out"
    cmd = [sys.executable, str(ROOT / "run_eval.py"), "--scenarios", "flat_straight", "hard_accel_brake", "mixed",
           "--detector", "oracle", "--pose", "gt", "--max-steps", "150", "--out", str(out)]
    # a shell that runs this suite in the background ignores SIGINT, and children inherit that:
    # restore the default, as a terminal's Ctrl-C would find it
    proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env={**os.environ, "PYTHONPATH": str(ROOT)},
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    deadline = time.time() + 120
    while time.time() < deadline and not ((out / "episodes").exists() and _episodes(out)):
        time.sleep(0.1)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err
    assert "Traceback" not in err and "run the same command again to resume" in err
    assert 1 <= len(_episodes(out)) < 3 and not (out / "results.json").exists()
    assert not list(out.rglob("*.tmp*"))
    assert run_eval.main(cmd[2:]) == 0
    assert len(_episodes(out)) == 3


def test_centre_lines_are_reported_at_the_lane_line_threshold():
    y = np.arange(3.0, 60.0)

    def lane(x):
        return np.stack([np.full_like(y, x), y, 0 * y], 1).tolist()

    gt = {"raw_file": "a", "laneLines": [lane(-1.8), lane(1.8)], "laneLines_visibility": [[1] * len(y)] * 2,
          "centerLines": [lane(0.0)], "centerLines_visibility": [[1] * len(y)]}
    # lane lines are right at any threshold below 0.9; the centre line only below 0.3
    pred = {"raw_file": "a", "laneLines": [lane(-1.8), lane(1.8)], "laneLines_prob": [0.9, 0.9],
            "centerLines": [lane(0.0)], "centerLines_prob": [0.3]}
    r = metrics.evaluate_records([gt], [pred])
    assert r["laneLines"]["f_score"] > 0.99 and r["laneLines"]["best_threshold"] == pytest.approx(0.05)
    assert r["centerLines"]["best_threshold"] == r["laneLines"]["best_threshold"]
    assert r["centerLines"]["f_score"] > 0.99
    pred["laneLines_prob"] = [0.95, 0.95]
    pred["centerLines_prob"] = [0.1]
    r = metrics.evaluate_records([gt], [pred])
    # the centre line's own best threshold would be 0.05; the lane lines' is also the first one
    assert r["centerLines"]["best_threshold"] == r["laneLines"]["best_threshold"]


def test_a_detector_that_predicts_nothing_has_zero_ap():
    y = np.arange(3.0, 60.0)
    gt = {"raw_file": "a", "laneLines": [np.stack([0 * y, y, 0 * y], 1).tolist()], "laneLines_visibility": [[1] * len(y)]}
    r = metrics.evaluate_records([gt], [{"raw_file": "a", "laneLines": [], "laneLines_prob": []}])
    assert r["laneLines"]["f_score"] == 0 and r["laneLines"]["ap"] == 0


def test_benchmark_files_carry_centre_lines_and_read_back(tmp_path):
    from perception import benchmark

    out = tmp_path / "b"
    summary = benchmark.run("oracle", "balanced", 3, ("gt",), out=out)
    recs = [json.loads(line) for line in (out / "pred_gt.json").read_text().splitlines()]
    assert all("centerLines" in r and len(r["centerLines"]) == len(r["centerLines_prob"]) for r in recs)
    assert sum(len(r["centerLines"]) for r in recs) >= 3
    again = metrics.evaluate_files(out / "gt.json", out / "pred_gt.json")
    assert again["laneLines"]["f_score"] * 100 == pytest.approx(summary["results"]["gt"]["f_score"])
    assert "centerLines" in again
