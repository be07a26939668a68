"""The benchmark of round 3: pose faults, the 2D oracle, the curve-speed agent, the safe route,
seeds that vary the drive, and the scorecard's statistics."""
import dataclasses
import json
import math

import numpy as np
import pytest

import run_eval
import scenarios
from clgo_env import dataset
from clgo_env.env import LaneKeepingEnv
from clgo_env.faults import PoseFaults
from clgo_env.scenario import realise
from evaluation import scorecard as S
from perception.detector import FrameInput, GroundTruth, Pose, create
from perception.pipeline import PerceptionPipeline

SMALL = (48, 64)


def _drive(sc, steps=30):
    env = LaneKeepingEnv(sc, image_size=SMALL)
    obs, info = env.reset(seed=0)
    infos = [info]
    for _ in range(steps):
        obs, _, _, _, info = env.step(np.array([0.0, 0.0], np.float32))
        infos.append(info)
    return infos


def test_a_boot_load_pitches_the_body_nose_up_and_a_roof_load_lowers_it():
    sc = scenarios.load("flat_straight")
    empty = _drive(sc)[-1]
    boot = _drive(dataclasses.replace(sc, faults=PoseFaults(boot_kg=200.0)))[-1]
    roof = _drive(dataclasses.replace(sc, faults=PoseFaults(roof_kg=100.0)))[-1]
    assert math.degrees(empty["cam_pitch"]) == pytest.approx(2.0, abs=0.01)
    assert 1.0 < math.degrees(empty["cam_pitch"] - boot["cam_pitch"]) < 2.5  # nose up: looks less far down
    assert 0.005 < empty["cam_height"] - roof["cam_height"] < 0.03 and abs(roof["cam_pitch"] - empty["cam_pitch"]) < 1e-3
    # what the car believes stays the empty car's calibration
    assert boot["calibration_pitch"] == empty["calibration_pitch"] == empty["mount_pitch"]


def test_a_mount_shift_steps_at_its_time_and_a_drift_grows_linearly():
    sc = dataclasses.replace(scenarios.load("flat_straight"), faults=PoseFaults(
        shift_t_s=0.5, shift_pitch_rad=math.radians(-1.0), drift_pitch_rad_per_min=math.radians(6.0)))
    infos = _drive(sc, 20)
    pitch = {round(i["t"], 2): math.degrees(i["cam_pitch"]) for i in infos}
    assert pitch[0.45] == pytest.approx(2.0 + 0.045, abs=0.005)  # the drift: 0.1 deg/s
    assert pitch[0.5] == pytest.approx(2.0 - 1.0 + 0.05, abs=0.005)  # the step
    assert pitch[1.0] == pytest.approx(2.0 - 1.0 + 0.1, abs=0.005)


def test_fixed_reads_the_calibration_and_latency_delays_every_source():
    sc = dataclasses.replace(scenarios.load("hard_accel_brake"), faults=PoseFaults(calibration_pitch_rad=math.radians(3.0)))
    infos = _drive(sc, 12)
    det = create("oracle")
    fixed = PerceptionPipeline(det, "fixed")
    late = PerceptionPipeline(det, "gt", latency_frames=3)
    for k, info in enumerate(infos):
        obs = {"image": np.zeros((*SMALL, 3), np.uint8)}
        assert fixed(obs, info).pose.pitch_rad == pytest.approx(math.radians(3.0))
        used = late(obs, info).pose
        assert used == Pose(infos[max(0, k - 3)]["cam_height"], infos[max(0, k - 3)]["cam_pitch"])


@pytest.mark.parametrize("split", ["hills", "curves", "rare"])
def test_oracle_2d_returns_the_truth_with_the_true_pose_and_moves_the_far_field_with_a_wrong_one(split):
    from perception.oracle import MAX_RANGE_M

    f = dataset.render_sample(split, "test", 0, 1)
    truth = GroundTruth.from_frame(f)
    det = create("oracle-2d")
    lanes = det.detect(FrameInput(f.image, truth), truth.pose)
    seen = [np.asarray(p)[np.asarray(v) > 0] for p, v in zip(truth.lanes, truth.visibility)]
    seen = [p for p in seen if len(p) >= 2]
    assert len(lanes) == len(seen)
    for lane, p in zip(lanes, seen):
        # the truth, up to where it stops lifting stably (CLGo's range, a grazing ray over a crest)
        np.testing.assert_allclose(lane.points, p[:len(lane.points)], atol=1e-6)
        assert len(lane.points) == len(p) or lane.points[-1, 1] >= min(p[-1, 1], MAX_RANGE_M) - 40.0
    seen = [p[: len(lane.points)] for lane, p in zip(lanes, seen)]
    wrong = det.detect(FrameInput(f.image, truth), Pose(truth.pose.height_m, truth.pose.pitch_rad + math.radians(0.7)))
    far = [abs(w.points[-1, 1] - p[-1, 1]) for w, p in zip(wrong, seen) if p[-1, 1] > 30]
    assert far and min(far) > 3.0  # 0.7 deg moves a lane's far end by metres to tens of metres


def test_the_safe_route_slows_for_tight_bends_only():
    for name in scenarios.list_scenarios():  # no built-in bend is tight for its speed
        sc = scenarios.load(name)
        assert sc.safe_route_length_m == sc.route_length_m
    sc = scenarios.load("hard/brake_into_curve")
    assert sc.safe_route_length_m < sc.route_length_m - 30
    cap = sc.safe_speed_cap(np.arange(0.0, 600.0, 1.0))
    assert cap[300] == pytest.approx(math.sqrt(2.5 * 150.0), rel=1e-6)  # in the 150 m bend
    assert cap[200] == pytest.approx(math.sqrt(2.5 * 150.0 + 2 * 2.5 * 60.0), rel=1e-6)  # braking 60 m before


def test_the_curve_speed_agent_slows_for_a_bend_that_pure_pursuit_takes_flat_out():
    job = run_eval.Job("hard/brake_into_curve", "oracle", "gt", 0, 0, "curve-speed", max_steps=260)
    r = run_eval.run_episode(job, image_size=SMALL)
    v = np.array(r["trace"]["speed"])
    assert v[:40].min() > 27.5  # the straight at the set speed
    # the bend at 2.5 m/s^2; pure pursuit turns in at up to 2.8 m/s^2 at its entry, where the turn
    # cap (0.9 of 3 m/s^2) brakes a little more
    assert math.sqrt(2.5 * 150) - 2.0 < v.min() < math.sqrt(2.5 * 150) + 1.0
    assert r["departures"] == 0 and r["max_lat_accel_mps2"] < 3.5
    # pure pursuit keeps 28 m/s; the bend asks 5.2 m/s^2, more than lane keeping may steer for
    # (3 m/s^2): it runs wide and leaves the lane
    pp = run_eval.run_episode(dataclasses.replace(job, agent="pure-pursuit"), image_size=SMALL)
    assert min(pp["trace"]["speed"]) > 27.0 and pp["departures"] > 0 and pp["max_lat_accel_mps2"] < 3.5


def test_curve_speed_caps_the_speed_by_the_turn_its_wheels_are_making():
    """The turn cap: turning at the steering's limit the agent asks for less than its speed, at
    the planned 2.5 m/s^2 for more, straight ahead or without a yaw rate for nothing."""
    import agents

    a = agents.create("curve-speed", scenario=scenarios.load("hard/tight_curves"), dt=0.05)
    a.speed = 17.0
    assert a.turn_cap() == math.inf
    a.yaw_rate = 3.0 / 17.0  # a steady turn at 3 m/s^2
    assert a.turn_cap() == pytest.approx(17.0 * math.sqrt(0.9), rel=1e-6)
    assert a.target_speed() == pytest.approx(a.turn_cap())
    a.yaw_rate = -2.5 / 17.0
    assert a.turn_cap() == pytest.approx(17.0 * math.sqrt(2.7 / 2.5), rel=1e-6)
    with pytest.raises(ValueError, match="turn_margin"):
        agents.create("curve-speed", turn_margin=0.0)


def test_curve_speed_s_offset_integral_forgets_a_bend_within_its_leak_time():
    """The integral of the offset beside the centre of gravity leaks with its time constant: a
    steady perceived offset of 0.1 m settles at 0.1 m x the time constant instead of winding up,
    and once the offset is gone it decays by e in one time constant (a pure integral, ``inf``,
    would keep it); a time constant that is not positive is refused."""
    import agents
    from perception.centreline import Y_GRID, Centreline

    def drive(a, offset, frames):
        c = Centreline(Y_GRID, np.full(len(Y_GRID), offset), 3.5)
        for _ in range(frames):
            a.steering(c, 20.0)
        return a.offset_integral

    a = agents.create("curve-speed", scenario=scenarios.load("hard/tight_curves"), dt=0.05)
    a.reset()
    keep = math.exp(-0.05 / 4.0)
    assert drive(a, 0.1, 400) == pytest.approx(0.1 * 0.05 * (1 - keep ** 400) / (1 - keep), rel=1e-9)  # ~0.4 m s
    settled = a.offset_integral
    assert drive(a, 0.0, 80) == pytest.approx(settled * math.exp(-1.0), rel=1e-6)  # 4 s later
    pure = agents.create("curve-speed", scenario=scenarios.load("hard/tight_curves"), dt=0.05,
                         offset_integral_leak_s=math.inf)
    pure.reset()
    assert drive(pure, 0.1, 400) == pytest.approx(2.0)  # wound up to its clip
    assert drive(pure, 0.0, 80) == pytest.approx(2.0)
    with pytest.raises(ValueError, match="offset_integral_leak_s"):
        agents.create("curve-speed", offset_integral_leak_s=0.0)


def bend_job(tmp_path, name: str, duration_s: float, straight_m: float, start_s_m: float, speed_profile) -> "run_eval.Job":
    """An oracle-driven curve-speed episode on a two-lane road: ``straight_m`` of straight, then a
    600 m bend of 100 m radius; the car starts at ``start_s_m`` with ``speed_profile``."""
    path = tmp_path / f"{name}.toml"
    path.write_text(f'''name = "{name}"
seed = 1
duration_s = {duration_s}
[road]
n_lanes = 2
lane_width_m = 3.5
pieces = [{{ length_m = {straight_m} }}, {{ length_m = 600.0, radius_m = 100.0 }}]
[ego]
lane = 0
start_s_m = {start_s_m}
speed_profile = {speed_profile}
''')
    return run_eval.Job(str(path), "oracle", "gt", 0, 0, "curve-speed")


def test_curve_speed_brakes_while_its_steering_saturates(monkeypatch, tmp_path):
    """The saturation cap: asked for 1.5 x the steering's limit at 17 m/s the agent asks for
    17 sqrt(0.9 / 1.5) m/s, inside the limit for nothing. In a 100 m bend entered at a set 19 m/s
    (3.6 m/s^2 at that speed) with neither the preview nor the turn cap (both switched off), it
    alone keeps the car in lane;
    switched off too, the car runs wide."""
    import agents
    from agents.curve_speed import CurveSpeedAgent

    a = agents.create("curve-speed", scenario=scenarios.load("hard/tight_curves"), dt=0.05)
    a.speed, a.demand = 17.0, 0.8
    assert a.saturation_cap() == math.inf
    a.demand = 1.5
    assert a.saturation_cap() == pytest.approx(17.0 * math.sqrt(0.9 / 1.5), rel=1e-6)
    assert a.target_speed() == pytest.approx(a.saturation_cap())

    monkeypatch.setattr(CurveSpeedAgent, "model_cap", lambda self: None)
    monkeypatch.setattr(CurveSpeedAgent, "turn_cap", lambda self: math.inf)
    job = bend_job(tmp_path, "too_fast", 10.0, 60.0, 10.0, [[0.0, 19.0]])
    r = run_eval.run_episode(job, image_size=SMALL)
    assert r["departures"] == 0 and max(r["trace"]["speed"][-40:]) < 18.5
    monkeypatch.setattr(CurveSpeedAgent, "saturation_cap", lambda self: math.inf)
    off = run_eval.run_episode(job, image_size=SMALL)
    assert off["departures"] > 0


def test_curve_speed_does_not_speed_up_in_a_bend_its_preview_cannot_read(monkeypatch, tmp_path):
    """Inside a 100 m bend, with the far field unread (the preview's cap released) and a set speed
    of 22 m/s that the bend cannot take within the steering's 3 m/s^2, the agent holds the speed
    the turn allows and keeps its lane; without the turn cap (and the saturation cap, which
    would brake once the steering saturates) it speeds up and runs wide."""
    from agents.curve_speed import CurveSpeedAgent

    monkeypatch.setattr(CurveSpeedAgent, "model_cap", lambda self: None)
    job = bend_job(tmp_path, "in_the_bend", 12.0, 30.0, 40.0, [[0.0, 16.0], [2.0, 22.0]])
    r = run_eval.run_episode(job, image_size=SMALL)
    assert r["departures"] == 0 and max(r["trace"]["speed"][-40:]) < 17.5
    monkeypatch.setattr(CurveSpeedAgent, "saturation_cap", lambda self: math.inf)
    off = run_eval.run_episode(dataclasses.replace(job, agent_args=(("turn_margin", 1.5),)), image_size=SMALL)
    assert off["departures"] > 0 and max(off["trace"]["speed"]) > 19.0


def test_the_hard_suites_oracle_plans_its_speed_and_keeps_the_lane():
    """evaluation.centre_error drives the hard suite's scenarios with ``oracle-curve-speed``: on
    tight_curves' 100-120 m bends it keeps its lane through the whole drive, where ``oracle`` (pure
    pursuit at the set 22 m/s) leaves the road in the first bend."""
    from evaluation.centre_error import oracle_for

    assert oracle_for("hard/tight_curves") == "oracle-curve-speed" and oracle_for("flat_straight") == "oracle"
    job = run_eval.Job("hard/tight_curves", "oracle", "gt", 0, 0, "oracle-curve-speed")
    r = run_eval.run_episode(job, image_size=SMALL)
    assert r["departures"] == 0 and not r["terminated"] and r["route_completion"] > 0.95
    pp = run_eval.run_episode(dataclasses.replace(job, agent="oracle"), image_size=SMALL)
    assert pp["departures"] > 0 and pp["terminated"]


def test_a_pose_offset_reaches_the_detector_whatever_the_source_and_nan_is_refused(capsys):
    """evaluation.centre_error --pose-offset: the detector is handed its source's pose plus the
    offset (the true pose, or its own estimate), keeps its name and contract; a NaN offset exits 2
    with one line naming the option."""
    from evaluation.centre_error import PoseOffset, main
    from perception.detector import run_detector, traits
    from perception.types import FrameInput, Pose

    class Probe:
        name, estimates_pose = "probe", True

        def __init__(self):
            self.seen = []

        def estimate_pose(self, frame):
            return Pose(1.4, 0.01)

        def detect(self, frame, pose):
            self.seen.append(pose)
            return []

    probe = Probe()
    det = PoseOffset(probe, 0.05, math.radians(0.1))
    frame = FrameInput(np.zeros((4, 4, 3), np.uint8))
    assert traits(det).name == "probe" and traits(det).estimates_pose
    run_detector(det, frame, Pose(1.5, 0.0))
    run_detector(det, frame, None)
    assert probe.seen[0] == pytest.approx(Pose(1.55, math.radians(0.1)))
    assert probe.seen[1] == pytest.approx(Pose(1.45, 0.01 + math.radians(0.1)))
    assert main(["--detector", "oracle", "--scenarios", "flat_straight", "--pose-offset", "nan", "0"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--pose-offset" in err[0]


def test_seeds_vary_the_drive_and_the_same_seed_repeats_it():
    sc = scenarios.load("highway_curves")
    a, b, a2 = realise(sc, 0), realise(sc, 1), realise(sc, 0)
    assert a == a2 and a != b
    assert a.start_offset_m != b.start_offset_m and a.road.elevation.seed != b.road.elevation.seed
    assert a.traffic[0].s_m != b.traffic[0].s_m and a.road.pieces == b.road.pieces


def test_t_interval_and_paired_significance():
    lo, hi = S.t_interval([1.0, 2.0, 3.0])
    assert (lo + hi) / 2 == pytest.approx(2.0) and hi - lo == pytest.approx(2 * 4.302653 / math.sqrt(3), rel=1e-5)
    assert S.t_interval([5.0]) is None

    def ep(pose, seed, score, dep=0, sweep=None, rms=0.05):
        return {"detector": "d", "agent": "a", "scenario": "s", "pose": pose, "seed": seed, "composite": score,
                "departures": dep, "lane_f_score": 90.0, "pitch_rms_error_deg": 0.1, "lat_accel_exceed_s": 0.0,
                "sweep": sweep, "rms_offset_m": rms}

    # the fixed scores vary a lot between seeds, but always sit 10 below gt on the same seed
    res = [ep("gt", s, v) for s, v in enumerate((90.0, 70.0, 80.0))] + [ep("fixed", s, v) for s, v in enumerate((80.0, 60.0, 70.1))]
    res += [ep("predicted", s, v) for s, v in enumerate((91.0, 69.0, 80.0))]
    rows = {r["pose"]: r for r in S.rows(res)}
    assert rows["fixed"]["significant"] and rows["fixed"]["diff_vs_gt"] == pytest.approx(-9.967, abs=1e-3)
    assert rows["fixed"]["ci95"][0] < rows["gt"]["ci95"][1]  # unpaired intervals overlap ...
    assert rows["fixed"]["diff_ci95"][1] < 0  # ... the paired one excludes 0
    assert not rows["predicted"]["significant"]
    # the RMS offset: mean and interval over seeds, and the paired difference against gt
    res = [ep("gt", s, 90.0, rms=v) for s, v in enumerate((0.03, 0.05, 0.04))]
    res += [ep("predicted", s, 90.0, rms=v) for s, v in enumerate((0.02, 0.04, 0.03))]
    rows = {r["pose"]: r for r in S.rows(res)}
    assert rows["gt"]["rms_offset_m"] == pytest.approx(0.04) and rows["gt"]["rms_diff_vs_gt"] == 0.0
    assert rows["predicted"]["rms_diff_vs_gt"] == pytest.approx(-0.01)
    assert rows["predicted"]["rms_diff_ci95"] == pytest.approx([-0.01, -0.01])  # always 1 cm better
    assert rows["predicted"]["rms_offset_ci95"][0] < rows["gt"]["rms_offset_ci95"][1]
    # sweeps: AUC against gt and the first severity that breaks
    sw = [ep(p, 0, sc, dep, ["x", v]) for p, vals in (("gt", (90, 90, 90)), ("fixed", (90, 60, 40)))
          for v, sc, dep in zip((0.0, 1.0, 2.0), vals, (0, 0, 0))]
    sweeps = {s["pose"]: s for s in S.sweeps(S.rows(sw))}
    assert sweeps["gt"]["breakpoint"] is None and sweeps["fixed"]["breakpoint"] == 2.0
    assert sweeps["fixed"]["auc_norm"] == pytest.approx((75 + 50) / 180)


def test_the_scorecard_is_written_with_its_rows(tmp_path):
    out = tmp_path / "out"
    assert run_eval.main(["--scenarios", "flat_straight", "--detector", "oracle", "--pose", "gt", "fixed",
                          "--seeds", "2", "--max-steps", "10", "--out", str(out)]) == 0
    card = json.loads((out / "scorecard.json").read_text())
    assert {(r["pose"], r["n"]) for r in card["rows"]} == {("gt", 2), ("fixed", 2)}
    for r in card["rows"]:
        assert {"detector", "pose", "scenario", "n", "mean_score", "ci95", "departures", "resilience"} <= set(r)
        assert len(r["ci95"]) == 2 and r["ci95"][0] <= r["mean_score"] <= r["ci95"][1]


def test_the_agents_view_of_one_frame_sees_a_ghost_and_a_shifted_centre():
    """perception.benchmark's closed-loop columns: the true lanes as the prediction give no centre
    error and no ghost; a false line through the ego lane is a ghost in every frame; lanes 0.3 m
    to the right put the agents' centre 0.3 m off."""
    from perception.benchmark import agent_view

    gts = [dataset.render_sample("balanced", "test", 0, i).record() for i in range(3)]

    def pred(shift=0.0, ghost=False):
        out = []
        for g in gts:
            lanes = [[[x + shift, y, z] for x, y, z in l] for l in g["laneLines"]]
            if ghost:
                lanes.append([[0.3, y, 0.0] for y in range(3, 60, 3)])
            out.append({"laneLines": lanes, "laneLines_prob": [0.9] * len(lanes)})
        return out

    perfect = agent_view(gts, pred())
    assert perfect["centre_err_8m"] < 0.05 and perfect["ghost_pct"] == 0.0
    assert agent_view(gts, pred(ghost=True))["ghost_pct"] == 100.0
    assert agent_view(gts, pred(shift=0.3))["centre_err_8m"] == pytest.approx(0.3, abs=0.05)


def test_the_agents_view_reads_the_ego_lanes_width_as_they_do():
    """perception.benchmark's "Width 8m": the ego lane's lines placed outward (the left one 0.1 m,
    the right one 0.2 m) read 0.3 m too wide and put the centre 0.05 m right; lanes shifted
    together read the true width; with one of the ego lines missing no width is read."""
    from perception.benchmark import agent_view

    y = np.arange(0.0, 60.0, 1.0)

    def record(left=-1.6, right=1.6):
        lines = [[[x, v, 0.0] for v in y] for x in (left - 3.2, left, right, right + 3.2)]
        return {"laneLines": lines, "laneLines_prob": [0.9] * 4, "centerLines": [[[0.0, v, 0.0] for v in y]]}

    wide = agent_view([record()], [record(-1.7, 1.8)])
    assert wide["width_err_8m"] == pytest.approx(0.3, abs=1e-6) and wide["centre_err_8m"] == pytest.approx(0.05, abs=1e-6)
    assert agent_view([record()], [record(-1.4, 1.8)])["width_err_8m"] == pytest.approx(0.0, abs=1e-6)
    right_only = record(-1.7, 1.8)
    right_only["laneLines"], right_only["laneLines_prob"] = right_only["laneLines"][2:], [0.9, 0.9]
    assert np.isnan(agent_view([record()], [right_only])["width_err_8m"])


def test_the_agents_view_tells_a_bend_cut_from_one_run_wide():
    """perception.benchmark's "Bend out 8m": lanes 0.3 m to the right of the truth are 0.3 m towards
    the outside of a left bend (R = 100 m, X right: the lines curve to negative X) and 0.3 m towards
    the inside of a right one; a straight road has no bend frames."""
    from perception.benchmark import agent_view

    y = np.arange(0.0, 60.0, 1.0)

    def record(curv, shift=0.0):  # curv > 0: bending left
        lines = [[[x - curv * v * v / 2 + shift, v, 0.0] for v in y] for x in (-1.75, 1.75)]
        return {"laneLines": lines, "laneLines_prob": [0.9, 0.9],
                "centerLines": [[[-curv * v * v / 2 + shift, v, 0.0] for v in y]]}

    for curv, want in ((0.01, 0.3), (-0.01, -0.3)):
        got = agent_view([record(curv)], [record(curv, shift=0.3)])
        assert got["centre_err_8m"] == pytest.approx(0.3, abs=1e-6)
        assert got["bend_outward_8m"] == pytest.approx(want, abs=1e-6)
    assert np.isnan(agent_view([record(0.0)], [record(0.0, shift=0.3)])["bend_outward_8m"])


def test_the_offline_benchmark_renders_the_same_roads_at_a_lane_width_asked_for(capsys):
    """``perception.benchmark --lane-width-m W``: every rendered lane is W wide (neighbouring true
    lines W apart), the rest of the frame's draw (the camera pose) as without it, the width in the
    summary and the table; a width outside a road's bounds, or with ``--data``, is refused in one line."""
    from perception import benchmark

    def spacing(record):
        xs = sorted(float(np.interp(8.0, np.asarray(l)[:, 1], np.asarray(l)[:, 0]))
                    for l in record["laneLines"] if len(l) >= 2 and np.asarray(l)[0, 1] <= 8.0)
        return np.diff(xs)

    from clgo_env.dataset import frame_rng, sample_road

    narrow = list(benchmark.load_frames("balanced", 3, lane_width_m=3.1))
    plain = list(benchmark.load_frames("balanced", 3))
    for a, b in zip(narrow, plain):
        assert np.allclose(spacing(a.record()), 3.1, atol=0.02)
        assert (a.cam_height, a.cam_pitch) == (b.cam_height, b.cam_pitch)
    for i in range(40):  # the same road but for its width, whatever the split's own width draw consumed
        a = sample_road(frame_rng("balanced", "test", 0, i), "balanced", (3.1, 3.1))
        b = sample_road(frame_rng("balanced", "test", 0, i), "balanced")
        assert a.lane_width_m == 3.1 and a.shoulder_m == b.shoulder_m and a.seed == b.seed
    assert not np.allclose(spacing(plain[0].record()), 3.1, atol=0.02)
    summary = benchmark.run("oracle", "balanced", 2, ("gt", "fixed"), lane_width_m=3.1)
    assert summary["lane_width_m"] == 3.1 and "lane width 3.1 m" in benchmark.table(summary)
    # the pose's signed error beside the absolute one: the fixed calibration (1.6 m, 5 deg) against
    # the frames' true poses, estimate minus truth
    fixed = summary["results"]["fixed"]
    assert fixed["height_bias_cm"] == pytest.approx(100 * (1.6 - np.mean([f.cam_height for f in narrow[:2]])), abs=1e-3)
    assert fixed["pitch_bias_deg"] == pytest.approx(5.0 - np.degrees(np.mean([f.cam_pitch for f in narrow[:2]])), abs=1e-3)
    assert summary["results"]["gt"]["height_bias_cm"] == pytest.approx(0, abs=1e-3) and "H bias" in benchmark.table(summary)
    assert benchmark.main(["--detector", "oracle", "--frames", "2", "--lane-width-m", "4.5"]) == 2
    assert "--lane-width-m must be within [3.0, 4.0]" in capsys.readouterr().err


def test_a_lane_width_sweep_runs_each_width_and_ends_with_a_table(tmp_path, capsys):
    """``--lane-width-m 3.0,3.6``: one run per width (its files under --out/width_W), a sweep table
    with a row per width and pose source, the JSON a list of the runs; every width is checked before
    the first runs (a bad one later in the list writes nothing)."""
    from perception import benchmark

    out, js = tmp_path / "sweep", tmp_path / "sweep.json"
    assert benchmark.main(["--detector", "oracle", "--frames", "2", "--pose", "gt,fixed", "--lane-width-m", "3.0,3.6",
                           "--out", str(out), "--json", str(js)]) == 0
    text = capsys.readouterr().out
    assert "lane width sweep" in text
    rows = [l.split() for l in text.splitlines() if l.split()[:1] in (["3.00"], ["3.60"])]
    assert [r[:2] for r in rows] == [["3.00", "gt"], ["3.00", "fixed"], ["3.60", "gt"], ["3.60", "fixed"]]
    assert (out / "width_3" / "gt.json").is_file() and (out / "width_3.6" / "pred_fixed.json").is_file()
    sweep = json.loads(js.read_text())["sweep"]
    assert [s["lane_width_m"] for s in sweep] == [3.0, 3.6]
    assert benchmark.main(["--detector", "oracle", "--frames", "2", "--lane-width-m", "3.0,4.5",
                           "--out", str(tmp_path / "bad")]) == 2
    assert "got 4.5" in capsys.readouterr().err and not (tmp_path / "bad").exists()
    assert benchmark.main(["--frames", "2", "--lane-width-m", "3.0,3.6", "--predictions", str(out / "width_3" / "gt.json")]) == 2
    assert "give one width" in capsys.readouterr().err


def test_a_hard_scenario_run_alone_says_which_agent_drives_it(capsys):
    """``--scenarios hard/tight_curves`` without ``--suite hard`` is driven by the default suite's
    pure pursuit (which leaves the lane there, the test above): the run says so and names the
    flags that give the suite's agent; with either flag, or a default-suite scenario, it is quiet."""
    a = run_eval.parse_args(["--scenarios", "hard/tight_curves", "hard/loaded_car"])
    err = capsys.readouterr().err
    assert a.agent == "pure-pursuit" and "hard suite" in err and "--suite hard" in err and "curve-speed" in err
    for argv in (["--suite", "hard", "--scenarios", "hard/tight_curves"],
                 ["--scenarios", "hard/tight_curves", "--agent", "pure-pursuit"],
                 ["--scenarios", "hard/tight_curves", "rough_road"], ["--scenarios", "rough_road"]):
        run_eval.parse_args(argv)
        assert capsys.readouterr().err == "", argv
