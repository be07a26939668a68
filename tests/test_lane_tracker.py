"""The lane tracker (perception.lane_tracker): ghosts never confirmed, lines coasting through
misses, the ego motion from the car's gyro, and the pipeline stage the agents read."""
import math

import numpy as np
import pytest

from perception.lane_tracker import LaneTracker, LaneTrackerParams
from perception.types import Detection, Lane3D

DT = 0.05
Y = np.arange(3.0, 61.0, 2.0)


def line(x0: float, curvature: float = 0.0, y=Y, prob: float = 0.9) -> Lane3D:
    return Lane3D(np.stack([x0 + 0.5 * curvature * y * y, y, np.zeros(len(y))], -1), prob)


def frame(lanes, t: float, speed: float = 20.0, yaw_rate: float = 0.0) -> tuple[Detection, dict]:
    return Detection(list(lanes), None), {"t": t, "speed": speed, "imu": {"yaw_rate": yaw_rate}}


def road_lines():
    return [line(-5.25), line(-1.75), line(1.75), line(5.25)]


def xs_at(det: Detection, y: float = 8.0) -> list[float]:
    return sorted(float(np.interp(y, l.points[:, 1], l.points[:, 0])) for l in det.lanes)


def run(tracker, frames):
    out = None
    for k, lanes in enumerate(frames):
        out = tracker(*frame(lanes, k * DT), DT)
    return out


def test_a_ghost_of_two_frames_never_reaches_the_output_and_a_new_line_is_confirmed_after_three():
    tr = LaneTracker()
    run(tr, [road_lines()] * 5)
    ghost = line(0.3)  # through the ego corridor, where no line is
    for k in range(2):
        out = tr(*frame(road_lines() + [ghost], (5 + k) * DT), DT)
        assert all(abs(x - 0.3) > 0.5 for x in xs_at(out)), "a tentative line was output"
    out = run(tr, [road_lines()] * 3)
    assert len(out.lanes) == 4 and tr.ghosts_suppressed == 2  # refused in both frames
    # a real new line (a lane opening on the right) is used once seen three frames in a row
    extra = line(8.75)
    outs = [tr(*frame(road_lines() + [extra], (10 + k) * DT), DT) for k in range(3)]
    assert len(outs[0].lanes) == 4 and len(outs[-1].lanes) == 5


def test_a_missed_line_coasts_at_its_offset_and_is_dropped_after_the_coasting_frames():
    p = LaneTrackerParams(coast_frames=8)
    tr = LaneTracker(p)
    run(tr, [road_lines()] * 10)
    no_right = [line(-5.25), line(-1.75), line(5.25)]
    for k in range(p.coast_frames):
        out = tr(*frame(no_right, (10 + k) * DT), DT)
        assert min(abs(x - 1.75) for x in xs_at(out)) < 0.05  # still there, where it was
        assert out.road_model is not None
    out = tr(*frame(no_right, 30 * DT), DT)
    assert min(abs(x - 1.75) for x in xs_at(out)) > 0.5


def test_a_line_whose_offset_drifts_across_the_centre_line_is_not_a_lane():
    """A ghost in a bend crosses the ego corridor: its offset from the road model changes along
    it, so it pairs with no track and starts none."""
    tr = LaneTracker()
    run(tr, [road_lines()] * 5)
    crossing = Lane3D(np.stack([-1.5 + 0.15 * Y, Y, np.zeros(len(Y))], -1), 0.95)
    out = run(tr, [road_lines() + [crossing]] * 6)
    assert len(out.lanes) == 4


def test_the_road_model_turns_with_the_gyro_not_with_the_truth():
    """The tracker reads the IMU's yaw rate: the same frames with a yaw of 0.1 rad/s turn the
    predicted heading by that rate x dt (the lines re-measure it, so look at one prediction)."""
    tr = LaneTracker()
    run(tr, [road_lines()] * 3)
    psi = tr.road.state[1]
    tr._predict({"speed": 20.0, "imu": {"yaw_rate": 0.1}, "yaw_rate": -5.0}, DT)
    assert tr.road.state[1] - psi == pytest.approx(0.1 * DT, abs=1e-9)


def test_the_tracked_bend_follows_the_lines_curvature():
    tr = LaneTracker()
    kappa = 1 / 150
    out = run(tr, [[line(x, kappa) for x in (-5.25, -1.75, 1.75, 5.25)]] * 30)
    assert float(np.median(tr.road.curvature_at(np.arange(5.0, 50.0, 5.0)))) == pytest.approx(kappa, rel=0.15)
    assert xs_at(out, 40.0)[1] == pytest.approx(-1.75 + 0.5 * kappa * 40 ** 2, abs=0.3)


def test_the_pipeline_stage_hands_the_agents_its_road_model():
    """``PerceptionPipeline(lanes='tracked')``: the detection carries the tracker's road model,
    the agent steers on it and leaves its own unused; a bad mode is refused."""
    import agents
    from clgo_env.env import LaneKeepingEnv
    from perception.detector import create
    from perception.pipeline import PerceptionPipeline
    from scenarios import load

    sc = load("highway_curves")
    env = LaneKeepingEnv(sc, image_size=(48, 64))
    pipe = PerceptionPipeline(create("oracle"), "gt", lanes="tracked")
    agent = agents.create("pure-pursuit", scenario=sc, dt=1.0 / sc.policy_hz)
    obs, info = env.reset(seed=0)
    pipe.reset(0)
    agent.reset()
    for _ in range(20):
        det = pipe(obs, info)
        obs, _, term, _, info = env.step(agent.act(det, obs, info))
        assert not term
    assert det.road_model is not None and det.raw_lanes is not None
    assert agent.road is det.road_model and not agent.own_road.initialised
    with pytest.raises(ValueError, match="lanes must be one of raw, tracked"):
        PerceptionPipeline(create("oracle"), "gt", lanes="smoothed")
    assert math.isfinite(agent.road.x_at(8.0))


def test_the_closed_loop_measures_read_the_road_as_the_road_does():
    """Road.curvature at an array of places (what the closed-loop measures read) is each piece's
    curvature (straights, the bend, 0 past the end), and the frame classes follow the road."""
    from clgo_env.env import LaneKeepingEnv
    from evaluation.perception_measures import frame_class
    from scenarios import load

    road = LaneKeepingEnv(load("hard/brake_into_curve"), image_size=(48, 64)).road
    s = np.linspace(-10.0, road.length + 50.0, 997)
    starts = list(road.piece_start) + [np.inf]
    want = [0.0 if v > road.length else next(p.curvature for p, a, b in zip(road.config.pieces, starts, starts[1:])
                                              if v < b or b == np.inf) for v in s]
    assert np.array_equal(road.curvature(s), np.array(want))
    assert road.curvature(float(s[500])) == want[500] and isinstance(road.curvature(float(s[500])), float)
    classes = {frame_class(road, float(v)) for v in np.linspace(0.0, road.length, 200)}
    assert {"straight", "bend"} <= classes


def test_closed_loop_measures_count_ghosts_flips_and_centre_errors():
    """evaluation.perception_measures on a straight road, frames built by hand: the true lines
    give no error, ghost or flip; a false line in every other frame is a ghost rate of 0.5; the
    left line taken from the next lane for one frame is two identity flips; lanes 0.2 m right are
    a centre error of 0.2 m."""
    from clgo_env.env import LaneKeepingEnv
    from evaluation.perception_measures import ClosedLoopMeasures
    from scenarios import load

    road = LaneKeepingEnv(load("flat_straight"), image_size=(48, 64)).road
    truth = [np.stack([np.full(len(Y), x), Y, np.zeros(len(Y))], -1) for x in (-5.25, -1.75, 1.75, 5.25)]
    centre = np.stack([np.zeros(len(Y)), Y, np.zeros(len(Y))], -1)

    def info(k):
        return {"ego_centre": centre, "ego_centre_points": len(Y), "lane_lines": truth, "speed": 20.0,
                "s": 50.0 + k, "t": k * DT, "lane_index": 1}

    def measure(lanes_of):
        m = ClosedLoopMeasures(road, 3.5)
        for k in range(100):
            m.add(info(k), lanes_of(k))
        return m.summary()

    exact = measure(lambda k: [Lane3D(t, 0.9) for t in truth])
    assert exact["centre_err_8m"] < 1e-9 and exact["ghost_rate"] == 0 and exact["identity_flips_per_km"] == 0
    assert exact["by_class"]["straight"]["frames"] == 100
    ghosty = measure(lambda k: [Lane3D(t, 0.9) for t in truth] + ([line(0.2)] if k % 2 else []))
    assert ghosty["ghost_rate"] == pytest.approx(0.5)
    flip = measure(lambda k: [Lane3D(t, 0.9) for t in (truth if k != 50 else [truth[0], truth[2], truth[3]])])
    assert flip["identity_flips_per_km"] == pytest.approx(2 / 0.099, rel=0.01)
    shifted = measure(lambda k: [Lane3D(t + [0.2, 0, 0], 0.9) for t in truth])
    assert shifted["centre_err_8m"] == pytest.approx(0.2, abs=1e-6) and shifted["centre_jitter_8m"] < 1e-9


def test_the_centre_jitter_is_split_into_its_jumps_and_the_rest():
    """A centre error of 2 cm noise with one frame 1.5 m off (a frame whose lines all moved): the
    jitter is mostly that frame's two changes, which the jump rate counts, and the jitter of the
    rest is the noise's own; a missing frame (NaN) breaks the sequence instead of making a change."""
    from evaluation.perception_measures import jitter_split

    rng = np.random.default_rng(3)
    e = 0.02 * rng.standard_normal(400)
    noise = float(np.std(np.diff(e)))
    e[200] += 1.5
    s = jitter_split(e)
    assert s["jitter"] > 3 * noise
    assert s["jump_rate"] == pytest.approx(2 / 399)
    assert s["jitter_smooth"] == pytest.approx(noise, rel=0.05)
    e[200] = np.nan
    gap = jitter_split(e)
    assert gap["jump_rate"] == 0 and gap["jitter"] == pytest.approx(noise, rel=0.05)
    assert jitter_split([0.1, np.nan, 0.2]) == {"jitter": None, "jump_rate": None, "jitter_smooth": None}


def test_closed_loop_measures_tell_a_bend_cut_from_one_run_wide():
    """Lanes drawn 0.2 m to the right of the truth are 0.2 m towards the outside of a left bend and
    0.2 m towards the inside of a right one (hard/tight_curves: left at s = 206 m, right at 435 m);
    straight frames add nothing to the bend's figure."""
    from clgo_env.env import LaneKeepingEnv
    from evaluation.perception_measures import ClosedLoopMeasures
    from scenarios import load

    road = LaneKeepingEnv(load("hard/tight_curves"), image_size=(48, 64)).road
    assert road.curvature(216.0) > 1 / 300 and road.curvature(445.0) < -1 / 300 and road.curvature(295.0) == 0
    truth = [np.stack([np.full(len(Y), x), Y, np.zeros(len(Y))], -1) for x in (-1.75, 1.75)]
    centre = np.stack([np.zeros(len(Y)), Y, np.zeros(len(Y))], -1)

    def outward(s0):
        m = ClosedLoopMeasures(road, 3.5)
        for k in range(20):
            s = s0 + k * 0.5 if k < 10 else 285.0 + k * 0.5  # ten frames in the bend, ten on the straight
            m.add({"ego_centre": centre, "lane_lines": truth, "speed": 20.0, "s": s, "t": k * DT, "lane_index": 1},
                  [Lane3D(t + [0.2, 0, 0], 0.9) for t in truth])
        out = m.summary()
        assert out["by_class"]["straight"]["bend_outward_8m"] is None
        return out["by_class"]["bend"]["bend_outward_8m"], out["bend_outward_la"]

    assert outward(206.0) == pytest.approx((0.2, 0.2), abs=1e-6)
    assert outward(435.0) == pytest.approx((-0.2, -0.2), abs=1e-6)


def test_closed_loop_measures_before_the_first_departure_leave_out_what_followed_it():
    from clgo_env.env import LaneKeepingEnv
    from evaluation.perception_measures import ClosedLoopMeasures
    from scenarios import load

    road = LaneKeepingEnv(load("flat_straight"), image_size=(48, 64)).road
    truth = [np.stack([np.full(len(Y), x), Y, np.zeros(len(Y))], -1) for x in (-1.75, 1.75)]
    centre = np.stack([np.zeros(len(Y)), Y, np.zeros(len(Y))], -1)
    m = ClosedLoopMeasures(road, 3.5, margin_m=0.85)
    for k in range(100):
        off = 0.0 if k < 60 else 1.2  # a wheel over the line from frame 60 on
        lanes = [Lane3D(t, 0.9) for t in truth] + ([line(0.2)] if k >= 60 else [])
        m.add({"ego_centre": centre, "lane_lines": truth, "speed": 20.0, "s": 50.0 + k, "t": k * DT,
               "lane_index": 0, "lateral_offset": off}, lanes)
    s = m.summary()
    assert s["ghost_rate"] == pytest.approx(0.4) and s["before_departure"]["ghost_rate"] == 0.0
    assert s["departed_at_s"] == pytest.approx(60 * DT)


def test_the_road_is_updated_from_the_ego_lines_in_the_frame_another_track_is_dropped():
    """When a track ends (here the outer left line after its coasting frames), the ego lane's
    lines seen in that frame still update the road model: a track knows the detection it was
    paired with, whatever became of the list of tracks."""
    p = LaneTrackerParams(coast_frames=3)
    tr = LaneTracker(p)
    run(tr, [road_lines()] * 5)
    assert min(abs(t.offset + 5.25) for t in tr.tracks) < 0.05
    inner = [line(-1.75), line(1.75), line(5.25)]
    for k in range(p.coast_frames + 1):
        n = len(tr.tracks)
        tr(*frame(inner, (5 + k) * DT), DT)
        assert tr.road.accepted > 0, f"frame {k}: the ego lines were not used"
    assert len(tr.tracks) == n - 1  # the outer line's track ended in the last frame
    assert abs(tr.road.x_at(8.0)) < 0.05


def test_centre_error_measures_tracked_lanes_on_every_frame(tmp_path):
    """``evaluation.centre_error --lanes tracked``: the lane tracker sees every frame (``--every``
    only thins the comparison) and, fed perfect lanes, gives the true centre to within centimetres
    with no frame missing."""
    import json

    import scenarios
    from evaluation import centre_error

    out = tmp_path / "rows.json"
    assert centre_error.main(["--detector", "oracle", "--scenarios", "flat_straight", "--every", "5",
                              "--lanes", "tracked", "--json", str(out)]) == 0
    (row,) = json.loads(out.read_text())
    sc = scenarios.load("flat_straight")
    assert row["frames"] == round(sc.duration_s * sc.policy_hz / 5) and row["missing"] == 0
    assert row["oracle_left_road"] is False
    assert row["mean_abs_m"] < 0.03
    assert row["identity_flips"] == 0


def test_centre_error_counts_identity_flips_along_the_oracles_path():
    """``evaluation.centre_error`` counts an identity flip where the line the agent takes as its
    left becomes another true line: perfect lanes whose ego-left line is drawn one lane further
    left (onto the next lane's line) on every other compared frame flip on every compared frame
    after the first; the same lanes untouched do not flip at all."""
    from evaluation.centre_error import scenario_errors
    from perception.oracle import OracleDetector

    class DropsLeftLine(OracleDetector):
        calls = 0

        def detect(self, frame, pose):
            lanes = super().detect(frame, pose)
            self.calls += 1
            if self.calls % 2:
                return lanes
            left = [-2.5 < np.interp(8.0, lane.points[:, 1], lane.points[:, 0]) < 0 for lane in lanes]
            return [Lane3D(lane.points - [3.5, 0, 0], lane.prob) if is_left else lane
                    for lane, is_left in zip(lanes, left)]

    clean = scenario_errors("flat_straight", OracleDetector(), every=10, seed=0)
    dropping = DropsLeftLine()
    flipped = scenario_errors("flat_straight", dropping, every=10, seed=0)
    assert clean["identity_flips"] == 0
    assert flipped["identity_flips"] == dropping.calls - 1


def test_centre_error_y_is_a_distance_or_pure_pursuits_lookahead():
    """``--y lookahead`` compares at pure pursuit's lookahead (0.6 s of travel, 8-25 m); a distance
    must be positive and finite."""
    import argparse

    import pytest

    from agents.pure_pursuit import PurePursuitAgent
    from evaluation.centre_error import parse_y
    from evaluation.perception_measures import lookahead_m

    assert parse_y("lookahead") is None and parse_y("15") == 15.0
    assert (lookahead_m(5.0), lookahead_m(25.0), lookahead_m(60.0)) == (8.0, 15.0, 25.0)
    agent = PurePursuitAgent()  # the same lookahead as the agent's own defaults
    assert (agent.gain, agent.lmin, agent.lmax) == (0.6, 8.0, 25.0)
    for bad in ("-1", "0", "nan", "inf"):
        with pytest.raises(argparse.ArgumentTypeError, match="--y"):
            parse_y(bad)


def test_gate_flags_a_candidate_whose_centre_moves_and_passes_equal_weights(tmp_path):
    """``evaluation.gate``: a candidate whose lane centre sits 1 cm further from the truth on every
    frame is a predicted loss with an interval that excludes 0, and so is one that loses frames;
    the shipped weights against themselves differ by exactly 0 and pass (exit 0)."""
    import json

    from evaluation.gate import block_bootstrap, main, paired_row

    rng = np.random.default_rng(0)
    base = np.cumsum(rng.normal(0, 0.003, 400)) * 0.2 + 0.02  # correlated, positive
    worse = paired_row("s", "gt", {"signed_errors": base}, {"signed_errors": base + 0.01}, 20.0, 1, 0.003)
    assert worse["loss"] and abs(worse["delta_abs_m"] - 0.01) < 1e-9 and worse["interval_m"][0] > 0
    same = paired_row("s", "gt", {"signed_errors": base}, {"signed_errors": base.copy()}, 20.0, 1, 0.003)
    assert not same["loss"] and same["delta_abs_m"] == 0.0
    lost = base.copy()
    lost[::10] = np.nan
    assert paired_row("s", "gt", {"signed_errors": base}, {"signed_errors": lost}, 20.0, 1, 0.003)["loss"]
    # blocks carry the series' correlation: a random walk's interval is wider with 2 s blocks than with single frames
    walk = np.cumsum(rng.normal(0, 0.01, 400))
    lo1, hi1 = block_bootstrap(walk, 1)
    lo40, hi40 = block_bootstrap(walk, 40)
    assert hi40 - lo40 > 2 * (hi1 - lo1) and lo40 < walk.mean() < hi40

    out = tmp_path / "gate.json"
    shipped = "perception/clgo/weights/clgo.pt"
    assert main([shipped, "--base", shipped, "--scenarios", "flat_straight", "--pose", "gt", "--every", "40",
                 "--json", str(out)]) == 0
    (row,) = json.loads(out.read_text())["rows"]
    assert row["delta_abs_m"] == 0.0 and row["paired"] == row["frames"] > 0


def test_gate_refuses_bad_input_in_one_line_before_any_drive(tmp_path, capsys):
    """``evaluation.gate``: a missing weights file, ``--every 0``, a negative tolerance, ``--json``
    naming a directory, a ``weights=`` detector argument and ``--y -1`` exit 2 with one line that
    names what was wrong, before any scenario is driven."""
    from evaluation.gate import main

    shipped = "perception/clgo/weights/clgo.pt"
    cases = [([str(tmp_path / "nope.pt")], "nope.pt"), ([shipped, "--every", "0"], "--every"),
             ([shipped, "--tolerance-cm", "-1"], "--tolerance-cm"), ([shipped, "--json", str(tmp_path)], "--json"),
             ([shipped, "--detector-arg", "weights=x.pt"], "weights"), ([shipped, "--y", "-1"], "--y")]
    for argv, needle in cases:
        try:
            rc = main(argv + ["--scenarios", "flat_straight"])
        except SystemExit as e:  # argparse's own errors
            rc = e.code
        err = capsys.readouterr().err.strip().splitlines()
        assert rc == 2 and needle in err[-1], (argv, err)
        assert not any("scenarios:" in line for line in err), argv


def test_gate_check_pairs_the_gates_rows_with_the_closed_loops_ab(tmp_path):
    """``evaluation.gate_check``: each gate row meets the closed loop's paired composite difference
    of its scenario and pose; a gate whose error changes order the loop's losses exactly has
    Kendall's tau 1, and a Holm-significant loss the gate flagged is counted as caught."""
    import json

    from evaluation.gate_check import main, pair_rows, summary

    def run(name, shift):
        eps = [{"scenario": s, "pose": "gt", "agent": "pure-pursuit", "sweep": None, "seed": k,
                "composite": 95.0 + shift.get(s, 0.0) + 0.01 * k} for s in ("a", "b", "c") for k in range(3)]
        (tmp_path / name).mkdir()
        (tmp_path / name / "results.json").write_text(json.dumps({"episodes": eps}))
        return str(tmp_path / name)

    base, cand = run("base", {}), run("cand", {"a": -2.0, "b": -0.5, "c": +0.3})
    gate = tmp_path / "gate.json"
    gate.write_text(json.dumps({"base": "w0.pt", "candidate": "w1.pt", "rows": [
        {"scenario": "a", "pose": "gt", "delta_abs_m": 0.012, "loss": True},
        {"scenario": "b", "pose": "gt", "delta_abs_m": 0.002, "loss": False},
        {"scenario": "c", "pose": "gt", "delta_abs_m": -0.004, "loss": False}]}))
    rows = pair_rows(base, str(gate), cand)
    assert [round(r["loop_diff"], 6) for r in rows] == [-2.0, -0.5, 0.3]
    assert [r["loop_loss_holm"] for r in rows] == [True, True, False]  # constant differences: p = 0
    s = summary(rows)
    assert s["tau"] == 1.0 and s["loop_losses"] == 2 and s["loop_losses_flagged"] == 1
    assert s["gate_flags"] == 1 and s["gate_flags_without_loss"] == 0
    strict = summary(rows, boot=0, tolerance_m=0.001)  # recounted as if the gate had been run at 0.1 cm
    assert strict["loop_losses_flagged"] == 2 and strict["gate_flags"] == 2
    out = tmp_path / "check.json"
    assert main([base, f"{gate}={cand}", "--json", str(out)]) == 0
    assert json.loads(out.read_text())["summary"]["tau"] == 1.0
    assert main([base, f"{gate}"]) == 2  # no '=RUN'
    assert main([base, f"{gate}={cand}", "--json", str(tmp_path)]) == 2  # a directory, refused before any work


def test_the_drive_along_tool_reads_the_ego_lanes_width_as_the_agents_do():
    """``evaluation.centre_error``'s width error: perfect lanes read the lane's own width; lines
    each drawn 0.15 m outward read it 0.30 m too wide, while the centre stays put (the error the
    F-score and the centre error both miss)."""
    from evaluation.centre_error import scenario_errors
    from perception.oracle import OracleDetector

    class Wider(OracleDetector):
        def detect(self, frame, pose):
            out = []
            for lane in super().detect(frame, pose):
                side = np.sign(np.interp(8.0, lane.points[:, 1], lane.points[:, 0]))
                out.append(Lane3D(lane.points + [0.15 * side, 0, 0], lane.prob))
            return out

    exact = scenario_errors("speed_bumps", OracleDetector(), every=20, seed=0)
    wide = scenario_errors("speed_bumps", Wider(), every=20, seed=0)
    assert abs(exact["width_err_m"]) < 0.02
    assert wide["width_err_m"] == pytest.approx(0.30, abs=0.02)
    assert abs(wide["mean_signed_m"] - exact["mean_signed_m"]) < 0.02
    # where the excess lies: each line 0.15 m outward (X right: the left one negative)
    assert abs(exact["left_err_m"]) < 0.02 and abs(exact["right_err_m"]) < 0.02
    assert wide["left_err_m"] == pytest.approx(-0.15, abs=0.02) and wide["right_err_m"] == pytest.approx(0.15, abs=0.02)
