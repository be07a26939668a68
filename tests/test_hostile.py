"""What a hostile newcomer found: nothing stale, nothing merged, nothing lost. Each test failed
before its fix (docs/bad_input.md lists the cases)."""
import fcntl
import json
import os
import stat
import textwrap

import numpy as np
import pytest

import run_eval
from perception.detector import FrameInput, GroundTruth, Lane3D, Pose, run_detector

from tests.test_bad_input import run_cli
from tests.test_scenarios import GOOD

FAST = ["--detector", "oracle", "--pose", "gt", "--max-steps", "3", "--seeds", "1"]


def scenario(tmp_path, text=GOOD, name="s.toml"):
    p = tmp_path / name
    p.write_text(text)
    return str(p)


# --- scenarios ---------------------------------------------------------------------------------
def test_two_scenario_files_with_one_name_are_refused(tmp_path, capsys):
    a = scenario(tmp_path, name="a.toml")
    b = scenario(tmp_path, name="b.toml")
    line = run_cli(run_eval.main, ["--scenarios", a, b, *FAST, "--out", str(tmp_path / "o")], capsys)
    assert "both named 't'" in line and "a.toml" in line and "b.toml" in line


@pytest.mark.parametrize("dash, gap", [(2e-5, 2e-5), (0, 0), (-1.0, 9.0), ("3", 9.0)])
def test_marking_lengths_are_bounded(tmp_path, capsys, dash, gap):
    marks = ", ".join([f'{{ kind = "dashed", dash_m = {json.dumps(dash)}, gap_m = {json.dumps(gap)} }}'] * 4)
    text = GOOD.replace("pieces = [", f"markings = [{marks}]\npieces = [")
    line = run_cli(run_eval.main, ["--scenarios", scenario(tmp_path, text), *FAST, "--out", str(tmp_path / "o")], capsys)
    assert "road.markings[0]" in line and ("dash_m" in line or "gap_m" in line)


@pytest.mark.parametrize("edit, key", [
    (("[[0.0, 20.0]]", "[[0.0, 20.0], [nan, 10.0]]"), "ego.speed_profile[1]"),
    (("{ length_m = 600.0 }", "{ length_m = 600.0, radius_m = nan }"), "radius_m"),
    (('name = "t"', 'name = "a\\u0000b"'), "name"),
])
def test_nan_and_control_characters_in_a_scenario_are_refused(tmp_path, capsys, edit, key):
    line = run_cli(run_eval.main, ["--scenarios", scenario(tmp_path, GOOD.replace(*edit)), *FAST,
                                   "--out", str(tmp_path / "o")], capsys)
    assert key in line


def test_non_regular_and_huge_scenario_files_are_refused(tmp_path, capsys):
    line = run_cli(run_eval.main, ["--scenarios", "/dev/zero", *FAST, "--out", str(tmp_path / "o")], capsys)
    assert "not a regular file" in line
    fifo = tmp_path / "f.toml"
    os.mkfifo(fifo)
    assert "not a regular file" in run_cli(run_eval.main, ["--scenarios", str(fifo), *FAST], capsys)
    big = tmp_path / "big.toml"
    big.write_text(GOOD + "#" * (2 << 20))
    assert "bytes, expected a scenario TOML file of at most" in run_cli(run_eval.main, ["--scenarios", str(big), *FAST], capsys)


def test_a_scenario_name_never_leaves_out_and_links_survive(tmp_path):
    text = GOOD.replace('name = "t"', 'name = "../../ESCAPED #1?"')
    out = tmp_path / "deep" / "out"
    assert run_eval.main(["--scenarios", scenario(tmp_path, text), *FAST, "--out", str(out)]) == 0
    assert not list(tmp_path.rglob("ESCAPED*.png")) or all(out in p.parents for p in tmp_path.rglob("*ESCAPED*"))
    plots = list((out / "plots").glob("*.png"))
    assert plots and all("/" not in p.name and "#" not in p.name and "?" not in p.name for p in plots)
    html = (out / "index.html").read_text()
    assert "ESCAPED #1?" in html.replace("&#34;", '"') or "ESCAPED #1?" in html
    assert 'src="plots/' in html and "#1?.png" not in html


# --- sweeps ------------------------------------------------------------------------------------
def test_sweeps_check_road_length_scenarios_poses_and_detector(tmp_path, capsys):
    # a slow scenario on a road just long enough for it; brake-decel drives it at 20 m/s
    short = scenario(tmp_path, GOOD.replace('name = "t"', 'name = "short"').replace("duration_s = 10.0", "duration_s = 30.0")
                     .replace("[[0.0, 20.0]]", "[[0.0, 10.0]]"))
    line = run_cli(run_eval.main, ["--sweep", "brake-decel", "--scenarios", short, *FAST], capsys)
    assert "the road is" in line and "brake-decel" in line
    line = run_cli(run_eval.main, ["--sweep", "pose-latency", "--detector", "oracle-2d", "--pose", "fixed"], capsys)
    assert "changes nothing for pose source(s) fixed" in line
    line = run_cli(run_eval.main, ["--sweep", "calibration-pitch", "--detector", "oracle", "--pose", "gt", "fixed"], capsys)
    assert "changes nothing for detector 'oracle'" in line
    line = run_cli(run_eval.main, ["--sweep", "load", "--check-headroom", "--detector", "oracle-2d",
                                   "--pose", "gt", "fixed"], capsys)
    assert "--check-headroom" in line and "--sweep" in line
    # several scenarios: each gets its curve
    jobs = run_eval.build_jobs(run_eval.parse_args(["--sweep", "pose-noise", "--detector", "oracle-2d", "--pose",
                                                    "predicted", "--scenarios", "hard/brake_into_curve",
                                                    "hard/tight_curves", "--seeds", "1"]))
    assert {j.scenario for j in jobs} == {"hard/brake_into_curve", "hard/tight_curves"} and len(jobs) == 10
    assert dict(jobs[1].detector_args)["pose_noise_pitch_deg"] == 0.1


# --- the command line and its outputs -----------------------------------------------------------
def test_bad_seed_and_out_answer_before_any_work(tmp_path, capsys):
    with pytest.raises(SystemExit) as e:
        run_eval.parse_args(["--seed", "-1"])
    assert e.value.code == 2 and "--seed must be >= 0" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        run_eval.parse_args(["--out", ""])
    assert "--out: is empty" in capsys.readouterr().err
    f = tmp_path / "file"
    f.write_text("x")
    assert "is a file" in run_cli(run_eval.main, ["--scenarios", "flat_straight", *FAST, "--out", str(f / "sub")], capsys)
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o555)
    # root ignores mode bits: /proc refuses every user a new directory
    unwritable = "/proc/clgo-out" if os.access(ro, os.W_OK) else str(ro / "x")
    try:
        assert "cannot write there" in run_cli(run_eval.main, ["--scenarios", "flat_straight", *FAST, "--out",
                                                               unwritable], capsys)
    finally:
        ro.chmod(0o755)


@pytest.mark.parametrize("detector, arg, says", [
    ("oracle", "lane_noise_m=NaN", "oracle lane_noise_m must be a finite number in [0, 10], got nan"),
    ("oracle-2d", "pose_noise_pitch_deg=Infinity", "oracle-2d pose_noise_pitch_deg must be a finite number in [0, 10], got inf"),
    ("oracle-2d", "seed=-5", "detector 'oracle-2d' (seed=-5) could not be created"),
])
def test_a_bad_detector_argument_answers_in_one_line_before_any_episode(tmp_path, capsys, detector, arg, says):
    """JSON's NaN and Infinity parse as numbers and a negative seed as an int: each used to run every
    episode into the same error and exit 0; now exit 2, one line naming the argument, nothing written."""
    out = tmp_path / "o"
    argv = ["--scenarios", "flat_straight", "--detector", detector, "--detector-arg", arg, "--pose", "predicted",
            "--max-steps", "3", "--out", str(out)]
    assert says in run_cli(run_eval.main, argv, capsys)
    assert not out.exists() or not any(out.rglob("*.json"))


def test_a_second_run_on_the_same_out_is_refused(tmp_path, capsys):
    out = tmp_path / "o"
    out.mkdir()
    with open(out / ".lock", "a+") as held:
        fcntl.flock(held, fcntl.LOCK_EX | fcntl.LOCK_NB)
        line = run_cli(run_eval.main, ["--scenarios", "flat_straight", *FAST, "--out", str(out)], capsys)
    assert "is in use by another run_eval.py" in line
    assert run_eval.main(["--scenarios", "flat_straight", *FAST, "--out", str(out)]) == 0  # released: runs


def test_outputs_honour_the_umask(tmp_path):
    old = os.umask(0o022)
    try:
        assert run_eval.main(["--scenarios", "flat_straight", *FAST, "--out", str(tmp_path / "o")]) == 0
    finally:
        os.umask(old)
    for f in ("results.json", "results.csv", "scorecard.json", "index.html"):
        assert stat.S_IMODE((tmp_path / "o" / f).stat().st_mode) == 0o644, f


AGENT = """
from agents.pure_pursuit import PurePursuitAgent

class Exiting(PurePursuitAgent):
    def act(self, detection, obs, info=None):
        raise SystemExit(3)
"""


def test_a_run_where_every_episode_failed_exits_non_zero(tmp_path, monkeypatch, capsys):
    monkeypatch.syspath_prepend(str(tmp_path))
    (tmp_path / "exiting_agent.py").write_text(textwrap.dedent(AGENT))
    code = run_eval.main(["--scenarios", "flat_straight", *FAST, "--agent", "exiting_agent:Exiting",
                          "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err
    assert code == 1 and "every episode failed" in err and "exit(3)" in err
    assert "exit(3)" in (tmp_path / "o" / "index.html").read_text()  # the page lists it


@pytest.mark.parametrize("content", ['{"key": "x", "trunc', "", "{}", "[]", "other"])
def test_a_corrupt_episode_file_is_set_aside_and_rerun(tmp_path, capsys, content):
    out = tmp_path / "o"
    args = ["--scenarios", "flat_straight", *FAST, "--out", str(out)]
    assert run_eval.main(args) == 0
    (ep,) = (out / "episodes").glob("*.json")
    good = json.loads(ep.read_text())
    if content == "other":
        content = json.dumps({**good, "key": "flat_straight__someone_else"})
    ep.write_text(content)
    capsys.readouterr()
    # the report alone cannot rerun an episode: it names the file and says how to recover, exit 2
    from evaluation import report

    line = run_cli(report.main, [str(out)], capsys)
    assert str(ep) in line and ("unreadable episode file" in line or "not the episode" in line)
    assert run_eval.main(args) == 0
    err = capsys.readouterr().err
    assert str(ep) in err and "corrupt" in err
    assert (out / "episodes" / "corrupt" / ep.name).exists()
    assert json.loads(ep.read_text())["composite"] == good["composite"]  # rerun, same result


# --- the detector contract at the pipeline's boundary -------------------------------------------
class Hostile:
    name, estimates_pose, reads_truth = "hostile", True, False

    def __init__(self, pose=None, lanes=None):
        self.pose, self.lanes = pose, lanes

    def reset(self):
        pass

    def estimate_pose(self, frame):
        return self.pose

    def detect(self, frame, pose):
        return self.lanes


def _frame():
    return FrameInput(np.zeros((8, 8, 3), np.uint8), None, 0)


@pytest.mark.parametrize("pose", [(1.5, 0.03), Pose(1e6, 100.0), Pose(float("nan"), 0.0), "x"])
def test_a_bad_pose_estimate_is_recorded_not_used(pose):
    d = run_detector(Hostile(pose, []), _frame(), None)
    assert d.error and d.lanes == [] and d.estimated_pose is None and d.pose is None


def test_bad_lanes_are_repaired_or_dropped_and_recorded():
    y = np.arange(3.0, 40.0)
    line = np.column_stack([np.full_like(y, 1.7), y, 0 * y])
    lanes = [Lane3D(line[::-1].copy(), 0.9), Lane3D(line * 1e9, 1.0), Lane3D(line.copy(), 7.5),
             Lane3D(line.copy(), -3.0), "not a lane"]
    d = run_detector(Hostile(Pose(1.5, 0.03), lanes), _frame(), None)
    assert len(d.lanes) == 3 and d.error
    assert np.all(np.diff(d.lanes[0].points[:, 1]) > 0)
    assert [l.prob for l in d.lanes] == [0.9, 1.0, 0.0]
    for what in ("sorted by Y", "coordinate", "clipped", "not a Lane3D"):
        assert what in d.error


def test_a_tuple_pose_estimate_does_not_end_the_episode(tmp_path, monkeypatch):
    monkeypatch.syspath_prepend(str(tmp_path))
    (tmp_path / "tuple_pose.py").write_text(textwrap.dedent("""
        from perception.types import DetectorBase, Lane3D
        class TuplePose(DetectorBase):
            estimates_pose = True
            reads_truth = True
            def estimate_pose(self, frame):
                return (1.5, 0.03)
            def detect(self, frame, pose):
                return [Lane3D(l, 1.0) for l in frame.truth.lanes]
    """))
    for pose in ("predicted", "tracked"):
        job = run_eval.Job("flat_straight", "tuple_pose:TuplePose", pose, 0, 0, max_steps=5)
        r = run_eval.run_episode(job, image_size=(48, 64))
        assert r["detector_errors"] == 5 and r["steps"] == 5


# --- messages --------------------------------------------------------------------------------
def test_messages_name_what_was_wrong(tmp_path, capsys, monkeypatch):
    from clgo_env.env import LaneKeepingEnv
    from perception import benchmark

    bad = scenario(tmp_path, GOOD.replace("n_lanes = 3", "n_lanes = 3\nlane_width_m = 2.0"))
    line = run_cli(run_eval.main, ["--scenarios", bad, *FAST], capsys)
    assert line.count(bad) == 1 and "road.lane_width_m" in line
    with pytest.raises(SystemExit):
        benchmark.main(["--frames", "0"])
    assert "--frames must be >= 1" in capsys.readouterr().err
    env = LaneKeepingEnv("flat_straight", render_mode="rgb_array")
    with pytest.raises(RuntimeError, match=r"call reset\(\) before render\(\)"):
        env.render()
    with pytest.raises(TypeError, match="scenario must be a built-in name, a TOML path or a Scenario, got None"):
        LaneKeepingEnv(None)
    monkeypatch.syspath_prepend(str(tmp_path))
    (tmp_path / "boom_plugin.py").write_text("class Boom:\n    def __init__(self):\n        raise RuntimeError('boom in init')\n")
    line = run_cli(run_eval.main, ["--scenarios", "flat_straight", "--detector", "boom_plugin:Boom", "--pose", "gt"], capsys)
    assert "boom_plugin:Boom" in line and "boom in init" in line


def test_struck_from_behind_is_not_the_egos_fault(tmp_path):
    rear_ender = GOOD.replace("start_s_m", "x") + "[[traffic]]\nlane = 1\ns_m = 0.0\nspeed_mps = 40.0\n"
    rear_ender = rear_ender.replace("[ego]\n", "[ego]\nstart_s_m = 60.0\n")
    job = run_eval.Job(scenario(tmp_path, rear_ender), "oracle", "gt", 0, 0)
    r = run_eval.run_episode(job, image_size=(48, 64))
    assert r["termination"] == "struck" and not r["collided"]
    assert r["composite"] > 80 and r["route_completion"] > 0.9  # scored on the part driven
    # running into a slower car ahead is the ego's doing: 0
    ahead = GOOD + "[[traffic]]\nlane = 1\ns_m = 60.0\nspeed_mps = 0.0\n"
    r = run_eval.run_episode(run_eval.Job(scenario(tmp_path, ahead, "b.toml"), "oracle", "gt", 0, 0), image_size=(48, 64))
    assert r["termination"] == "collision" and r["collided"] and r["composite"] == 0


@pytest.mark.parametrize("cli", ["evaluate", "ab", "benchmark"])
def test_json_outputs_are_checked_before_the_work(tmp_path, capsys, cli):
    from evaluation import ab
    from perception import benchmark, evaluate

    f = tmp_path / "file"
    f.write_text("x")
    for target, says in ((tmp_path, "is a directory"), (f / "out.json", "is a file, not a directory")):
        argv = {"evaluate": [str(tmp_path / "gt.json"), str(tmp_path / "p.json")],
                "ab": [str(tmp_path / "a"), str(tmp_path / "b")],
                "benchmark": ["--detector", "oracle", "--frames", "1"]}[cli] + ["--json", str(target)]
        main = {"evaluate": evaluate.main, "ab": ab.main, "benchmark": benchmark.main}[cli]
        assert says in run_cli(main, argv, capsys)
