import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import clgo_env  # noqa: F401  (registers the env)
import scenarios
from clgo_env.env import LaneKeepingEnv


@pytest.mark.parametrize("name", scenarios.list_scenarios())
def test_check_env_every_scenario(name):
    env = gym.make(clgo_env.ENV_ID, scenario=name)
    check_env(env.unwrapped, skip_render_check=True)


def test_render_rgb_array_and_steering_only_control():
    env = LaneKeepingEnv("mixed", render_mode="rgb_array", control="steering")
    assert env.action_space.shape == (1,)
    env.reset(seed=0)
    for _ in range(5):
        env.step(np.zeros(1, np.float32))
    frame = env.render()
    assert frame.ndim == 3 and frame.shape[1] == 480 and frame.shape[0] > 360 and frame.dtype == np.uint8
    with pytest.raises(ValueError, match="action"):
        env.step(np.array([np.nan], np.float32))


def rollout(seed, steps=40):
    env = LaneKeepingEnv("speed_bumps")
    obs, info = env.reset(seed=seed)
    frames, rewards = [obs["image"].tobytes()], []
    for k in range(steps):
        obs, r, term, trunc, info = env.step(np.array([0.02 * np.sin(k / 5), 0.1], np.float32))
        frames.append(obs["image"].tobytes())
        rewards.append(r)
    return frames, rewards, info["cam_pitch"]


def test_same_seed_same_episode():
    a, b = rollout(3), rollout(3)
    assert a[0] == b[0] and a[1] == b[1] and a[2] == b[2]
    c = rollout(4)
    assert c[0] != a[0]


def test_leaving_the_road_terminates():
    env = LaneKeepingEnv("flat_straight")
    env.reset(seed=0)
    for _ in range(200):
        _, r, term, trunc, info = env.step(np.array([0.6, 0.0], np.float32))
        if term:
            break
    assert term and r == 0.0 and not trunc


def test_async_vector_env():
    envs = gym.vector.AsyncVectorEnv([lambda: gym.make(clgo_env.ENV_ID, scenario="flat_straight")] * 2)
    obs, _ = envs.reset(seed=[1, 2])
    assert obs["image"].shape == (2, 360, 480, 3)
    obs, r, term, trunc, _ = envs.step(np.zeros((2, 2), np.float32))
    assert r.shape == (2,)
    envs.close()


def test_ppo_example_trains_on_small_frames_with_a_tiny_budget(tmp_path, capsys):
    pytest.importorskip("stable_baselines3", reason="the rl extra (pip install -e '.[rl]') is not installed")
    import json
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "examples"))
    import train_ppo

    assert train_ppo.main(["--steps", "64", "--n-steps", "32", "--size", "48x64", "--out", str(tmp_path)]) == 0
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["steps"] == 64 and summary["steps_per_s"] > 0 and summary["eval_steps"] > 0
    assert (tmp_path / "ppo_policy.zip").exists()


def test_small_camera_frames_show_the_same_scene():
    big, small = LaneKeepingEnv("flat_straight"), LaneKeepingEnv("flat_straight", image_size=(96, 128))
    ob, _ = big.reset(seed=0)
    os_, _ = small.reset(seed=0)
    assert os_["image"].shape == (96, 128, 3) and small.observation_space["image"].shape == (96, 128, 3)
    import cv2

    down = cv2.resize(ob["image"], (128, 96), interpolation=cv2.INTER_AREA).astype(float)
    assert np.abs(down - os_["image"].astype(float)).mean() < 20  # the same road, horizon and lanes


def test_skipping_the_ground_truth_changes_nothing_else():
    from clgo_env.env import LaneKeepingEnv

    runs = []
    for truth in (True, False):
        env = LaneKeepingEnv("speed_bumps", image_size=(48, 64), ground_truth=truth)
        obs, info = env.reset(seed=2)
        frames, infos, rewards = [obs["image"]], [info], []
        for _ in range(15):
            obs, r, _, _, info = env.step(np.array([0.05, 0.3], np.float32))
            frames.append(obs["image"])
            infos.append(info)
            rewards.append(r)
        runs.append((frames, infos, rewards))
    (f1, i1, r1), (f2, i2, r2) = runs
    assert all(np.array_equal(a, b) for a, b in zip(f1, f2)) and r1 == r2
    assert "lane_lines" in i1[0] and "lane_lines" not in i2[0] and "ego_centre" not in i2[-1]
    for a, b in zip(i1, i2):
        assert all(np.array_equal(a[k], b[k]) for k in b)
