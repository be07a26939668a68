"""The car's IMU: what an ideal unit reads, and the errors a MEMS unit adds, as specified."""
import math

import numpy as np
import pytest

from clgo_env.env import LaneKeepingEnv
from clgo_env.imu import G, Imu, ImuSpec

CRUISE = np.array([0.0, 0.0], np.float32)


def drive(scenario, spec, seconds, action=CRUISE, seed=0):
    env = LaneKeepingEnv(scenario, imu=spec, image_size=(48, 64))
    _, info = env.reset(seed=seed)
    rows = [info]
    for _ in range(int(seconds / env.dt)):
        _, _, term, trunc, info = env.step(action)
        rows.append(info)
        if term or trunc:
            break
    return env, rows


def test_an_exact_unit_reads_gravity_at_rest_and_the_braking_it_feels():
    env, rows = drive("flat_straight", ImuSpec.exact(), 1.0)
    imu = rows[-1]["imu"]
    assert imu["accel_z"] == pytest.approx(G, abs=0.01) and abs(imu["accel_x"]) < 0.01 and abs(imu["pitch_rate"]) < 1e-9
    _, rows = drive("flat_straight", ImuSpec.exact(), 2.0, np.array([0.0, -0.5], np.float32))
    imu, chassis = rows[-1]["imu"], env.vehicle  # the tyres' braking plus gravity along the dipped nose
    assert imu["accel_x"] == pytest.approx(rows[-1]["accel"], abs=0.4) and imu["accel_x"] < -3.5


def test_an_exact_unit_reads_the_grade_on_a_hill():
    env = LaneKeepingEnv("rolling_hills", imu=ImuSpec.exact(), image_size=(48, 64), control="steering")
    env.reset(seed=0)
    rows = [env.step(np.zeros(1, np.float32))[-1] for _ in range(120)]  # the env holds the speed
    grade = float(env.road.elevation.grade(env.vehicle.s))
    th = env.vehicle.pitch.chassis.angle
    # the forward specific force is what the tyres push with (v' + g sin(theta)); holding the speed
    # on the grade, that is gravity along the body, which follows the road
    assert rows[-1]["imu"]["accel_x"] == pytest.approx(rows[-1]["accel"], abs=0.05)
    assert rows[-1]["imu"]["accel_x"] == pytest.approx(G * math.sin(th), abs=0.3)
    assert math.sin(th) == pytest.approx(grade / math.hypot(1, grade), abs=0.01)


def test_gyro_only_integration_drifts_as_the_specification_says():
    spec = ImuSpec()
    env = LaneKeepingEnv("flat_straight", imu=spec, image_size=(48, 64))
    _, info = env.reset(seed=0)
    angle0, rows = env.vehicle.pitch.chassis.angle, [info]
    for _ in range(400):
        rows.append(env.step(CRUISE)[-1])
    dt = env.dt
    integrated = sum(r["imu"]["pitch_rate"] for r in rows[1:]) * dt
    true = env.vehicle.pitch.chassis.angle - angle0
    bias = env.imu.turn_on_bias["pitch_rate"]
    t = len(rows[1:]) * dt
    assert abs(bias) <= math.radians(spec.gyro_turn_on_bias_dps)
    arw = math.radians(spec.gyro_noise_dps_rthz) / math.sqrt(2) * math.sqrt(t)  # angle random walk over t
    assert integrated - true == pytest.approx(bias * t, abs=4 * arw + 1e-4)
    # white noise of the stated density at the frame rate
    _, still = drive("flat_straight", ImuSpec(gyro_turn_on_bias_dps=0.0, gyro_bias_instability_dph=0.0), 20.0)
    rates = np.array([r["imu"]["pitch_rate"] for r in still[1:]])
    assert np.std(rates) == pytest.approx(math.radians(0.014) / math.sqrt(2 * dt), rel=0.15)


def test_readings_are_seeded_per_episode():
    _, a = drive("flat_straight", ImuSpec(), 1.0, seed=3)
    _, b = drive("flat_straight", ImuSpec(), 1.0, seed=3)
    _, c = drive("flat_straight", ImuSpec(), 1.0, seed=4)
    assert [r["imu"] for r in a] == [r["imu"] for r in b]
    assert a[-1]["imu"] != c[-1]["imu"]


def test_the_bias_instability_is_a_slow_process():
    imu = Imu(ImuSpec(gyro_noise_dps_rthz=0.0, gyro_turn_on_bias_dps=0.0))
    imu.reset(np.random.default_rng(1))
    x = np.array([imu.read({"pitch_rate": 0.0}, 0.05)["pitch_rate"] for _ in range(40000)])
    assert np.std(x) == pytest.approx(math.radians(2.0 / 3600), rel=0.5)
    assert np.corrcoef(x[:-20], x[20:])[0, 1] > 0.98  # correlated over a second


def test_run_eval_imu_exact_is_its_own_row_and_its_own_fingerprint():
    """``run_eval.py --imu exact``: the episodes drive with an error-free IMU (the bound a gyro
    allows), are named DETECTOR+exact-imu and never reuse the BMI088 run's episodes."""
    import dataclasses

    import run_eval
    from evaluation.episode import run_episode
    from evaluation.jobs import build_jobs

    a = run_eval.parse_args(["--scenarios", "flat_straight", "--detector", "oracle", "--pose", "gt",
                             "--max-steps", "3"])
    b = dataclasses.replace(a, imu="exact")
    ja, jb = build_jobs(a)[0], build_jobs(b)[0]
    assert jb.imu == "exact" and ja.fingerprint != jb.fingerprint and ja.key != jb.key
    ra, rb = run_episode(ja, image_size=(48, 64)), run_episode(jb, image_size=(48, 64))
    assert ra["detector"] == "oracle" and rb["detector"] == "oracle+exact-imu"
    assert rb["config"]["imu"] == "exact"
