"""Malformed inputs across the tool's surface: each exits with status 2 and one line that names what
was wrong, with no traceback and no partial output. The table in docs/bad_input.md lists them."""
import json
import math
import os
from pathlib import Path

import pytest
import torch

import run_eval
from perception import benchmark, evaluate
from perception.clgo import checkpoint
from perception.clgo.model import CLGo

from tests.test_scenarios import GOOD as GOOD_SCENARIO  # a valid minimal scenario


def run_cli(main, argv, capsys) -> str:
    code = main(argv)
    err = capsys.readouterr().err
    assert code == 2, f"exit {code}, stderr {err!r}"
    assert "Traceback" not in err
    lines = [line for line in err.strip().splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].startswith("error: "), err
    return lines[0]


def assert_no_output(out: Path) -> None:
    assert not out.exists() or not any(out.rglob("*")), sorted(out.rglob("*"))


# ---------------------------------------------------------------------------------------------
# Scenario files
# ---------------------------------------------------------------------------------------------
SCENARIO_CASES = {
    "binary file": (None, "not a text file"),
    "invalid TOML": ("name = \n", "not valid TOML"),
    "unknown top-level key": (GOOD_SCENARIO.replace("seed = 1", "seed = 1\ncolour = 3"), "unknown key 'colour'"),
    "missing name": (GOOD_SCENARIO.replace('name = "t"', ""), "missing required key 'name'"),
    "missing road": (GOOD_SCENARIO.replace("[road]\nn_lanes = 3\npieces = [{ length_m = 600.0 }]\n", ""),
                     "missing required key 'road'"),
    "too many lanes": (GOOD_SCENARIO.replace("n_lanes = 3", "n_lanes = 7"), "road.n_lanes: expected an integer in [2, 5]"),
    "lane width as text": (GOOD_SCENARIO.replace("n_lanes = 3", "n_lanes = 3\nlane_width_m = \"wide\""),
                           "road.lane_width_m: expected a number"),
    "tight radius": (GOOD_SCENARIO.replace("{ length_m = 600.0 }", "{ length_m = 600.0, radius_m = 10.0 }"),
                     "radius_m"),
    "empty speed profile": (GOOD_SCENARIO.replace("[[0.0, 20.0]]", "[]"), "ego.speed_profile"),
    "speed too high": (GOOD_SCENARIO.replace("[[0.0, 20.0]]", "[[0.0, 80.0]]"), "ego.speed_profile[0]"),
    "times not increasing": (GOOD_SCENARIO.replace("[[0.0, 20.0]]", "[[5.0, 20.0], [1.0, 10.0]]"),
                             "times strictly increasing"),
    "unknown lighting": (GOOD_SCENARIO + "[appearance]\nlighting = \"disco\"\n", "appearance.lighting"),
    "even blur kernel": (GOOD_SCENARIO + "[appearance]\nblur_px = 4\n", "appearance.blur_px"),
    "traffic lane out of range": (GOOD_SCENARIO + "[[traffic]]\nlane = 5\ns_m = 50.0\nspeed_mps = 10.0\n",
                                  "traffic[0].lane"),
    "cliff-like crest": (GOOD_SCENARIO + "[elevation]\nfeatures = [{ s_m = 50.0, length_m = 10.0, height_m = 10.0 }]\n",
                         "elevation.features[0]: expected a crest or dip"),
    "bump too high": (GOOD_SCENARIO + "[elevation]\nbumps = [{ s_m = 50.0, height_m = 0.5 }]\n",
                      "elevation.bumps[0].height_m"),
    "grade too steep": (GOOD_SCENARIO + "[elevation]\nhills = [{ grade = 0.3, wavelength_m = 200.0 }]\n",
                        "elevation.hills[0].grade"),
    "road too short": (GOOD_SCENARIO.replace("length_m = 600.0", "length_m = 100.0"), "road.pieces: expected a road"),
    "ego lane out of range": (GOOD_SCENARIO.replace("lane = 1", "lane = 3"), "ego.lane"),
    "wrong number of markings": (GOOD_SCENARIO.replace("n_lanes = 3", "n_lanes = 3\nmarkings = [{ kind = \"solid\" }]"),
                                 "road.markings"),
    "unknown marking kind": (GOOD_SCENARIO.replace("n_lanes = 3", "n_lanes = 2\nmarkings = [{ kind = \"solid\" }, "
                                                   "{ kind = \"zigzag\" }, { kind = \"solid\" }]"),
                             "road.markings[1]: marking kind"),
    "camera pitched too far": (GOOD_SCENARIO + "[camera]\nmount_pitch_deg = 30.0\n", "camera.mount_pitch_deg"),
    "NaN duration": (GOOD_SCENARIO.replace("duration_s = 10.0", "duration_s = nan"), "scenario.duration_s"),
}


@pytest.mark.parametrize("case", sorted(SCENARIO_CASES))
def test_malformed_scenario_file(case, tmp_path, capsys):
    text, message = SCENARIO_CASES[case]
    path = tmp_path / "bad.toml"
    if text is None:
        path.write_bytes(bytes(range(256)) * 4)
    else:
        path.write_text(text)
    out = tmp_path / "out"
    line = run_cli(run_eval.main, ["--scenarios", str(path), "--detector", "oracle", "--pose", "gt",
                                   "--out", str(out)], capsys)
    assert str(path) in line and message in line
    assert_no_output(out)


@pytest.mark.parametrize("arg, message", [
    ("no/such/file.toml", "no such scenario file"),
    ("no_such_builtin", "unknown scenario 'no_such_builtin'"),
    (".", "is a directory"),
])
def test_scenario_that_cannot_be_found(arg, message, tmp_path, capsys):
    out = tmp_path / "out"
    line = run_cli(run_eval.main, ["--scenarios", arg, "--detector", "oracle", "--out", str(out)], capsys)
    assert message in line
    assert_no_output(out)


# ---------------------------------------------------------------------------------------------
# Checkpoints
# ---------------------------------------------------------------------------------------------
def _checkpoint_case(kind: str, path: Path) -> None:
    good = checkpoint.DEFAULT_WEIGHTS.read_bytes()
    if kind == "empty":
        path.write_bytes(b"")
    elif kind == "random bytes":
        path.write_bytes(os.urandom(4096))
    elif kind == "truncated":
        path.write_bytes(good[: len(good) // 3])
    elif kind == "not a dict":
        torch.save([1, 2, 3], path)
    elif kind == "missing tensor":
        state = torch.load(checkpoint.DEFAULT_WEIGHTS, weights_only=True)
        state["model"].pop(next(iter(state["model"])))
        torch.save(state, path)
    elif kind == "wrong format tag":
        torch.save({"format": "something-else", "model": {}, "config": {}}, path)


@pytest.mark.parametrize("kind, message", [
    ("empty", "corrupt or unreadable CLGo checkpoint"),
    ("random bytes", "corrupt or unreadable CLGo checkpoint"),
    ("truncated", "corrupt or unreadable CLGo checkpoint"),
    ("not a dict", "not a CLGo checkpoint"),
    ("missing tensor", "weights do not fit the CLGo config"),
    ("wrong format tag", "not a CLGo weights file"),
    ("missing file", "CLGo checkpoint not found"),
])
def test_bad_checkpoint(kind, message, tmp_path, capsys):
    path = tmp_path / "w.pt"
    _checkpoint_case(kind, path)
    out = tmp_path / "out"
    line = run_cli(run_eval.main, ["--scenarios", "flat_straight", "--detector-arg", f"weights={path}",
                                   "--pose", "gt", "--out", str(out)], capsys)
    assert str(path) in line and message in line
    assert "weights_only" not in line
    assert_no_output(out)


# ---------------------------------------------------------------------------------------------
# Prediction and ground-truth files (perception.evaluate)
# ---------------------------------------------------------------------------------------------
GT_REC = {"raw_file": "a.jpg", "cam_height": 1.6, "cam_pitch": 0.05,
          "laneLines": [[[-1.8, 5.0, 0.0], [-1.8, 50.0, 0.0]]], "laneLines_visibility": [[1, 1]]}
PRED_REC = {"raw_file": "a.jpg", "laneLines": [[[-1.8, 5.0, 0.0], [-1.8, 50.0, 0.0]]], "laneLines_prob": [0.9]}


def _with(rec: dict, **changes) -> dict:
    return {**json.loads(json.dumps(rec)), **changes}


EVAL_CASES = {
    "both files empty": ("", "", "no frames (empty file)", "gt"),
    "duplicate GT raw_file": ([GT_REC, GT_REC], [PRED_REC], "raw_file appears twice", "gt"),
    "duplicate prediction raw_file": ([GT_REC], [PRED_REC, PRED_REC], "raw_file appears twice", "pred"),
    "raw_file a list": ([GT_REC], [_with(PRED_REC, raw_file=["a.jpg"])], "raw_file must be a non-empty string", "pred"),
    "probability 5": ([GT_REC], [_with(PRED_REC, laneLines_prob=[5])], "probability must be in [0, 1], got 5", "pred"),
    "probability -2": ([GT_REC], [_with(PRED_REC, laneLines_prob=[-2])], "probability must be in [0, 1], got -2", "pred"),
    "visibility 7": ([_with(GT_REC, laneLines_visibility=[[1, 7]])], [PRED_REC], "must hold numbers in [0, 1]", "gt"),
    "cam_pitch true": ([GT_REC], [_with(PRED_REC, cam_height=1.6, cam_pitch=True)], "cam_pitch must be a finite number", "pred"),
    "laneLines a string": ([GT_REC], [_with(PRED_REC, laneLines="abc")], "record 1 (a.jpg): expected a list of lanes", "pred"),
    "GT as 2-D points": ([_with(GT_REC, laneLines=[[[-1.8, 5.0], [-1.8, 50.0]]])], [PRED_REC],
                         "expected a list of [x, y, z] points", "gt"),
    "GT visibility too short": ([_with(GT_REC, laneLines_visibility=[[1]])], [PRED_REC],
                                "laneLines_visibility[0] has shape (1,)", "gt"),
    "GT missing visibility": ([{k: v for k, v in GT_REC.items() if k != "laneLines_visibility"}], [PRED_REC],
                              "missing field 'laneLines_visibility'", "gt"),
    "prediction NaN z": ([GT_REC], [_with(PRED_REC, laneLines=[[[-1.8, 5.0, math.nan], [-1.8, 50.0, 0.0]]])],
                         "lane 0 has a NaN or infinite coordinate", "pred"),
    "prediction inf x": ([GT_REC], [_with(PRED_REC, laneLines=[[[math.inf, 5.0, 0.0], [-1.8, 50.0, 0.0]]])],
                         "NaN or infinite coordinate", "pred"),
    "prediction NaN probability": ([GT_REC], [_with(PRED_REC, laneLines_prob=[math.nan])],
                                   "probability is NaN", "pred"),
    "probabilities do not match lanes": ([GT_REC], [_with(PRED_REC, laneLines_prob=[0.9, 0.5])],
                                         "1 lanes but 2 probabilities", "pred"),
    "prediction missing probabilities": ([GT_REC], [{k: v for k, v in PRED_REC.items() if k != "laneLines_prob"}],
                                         "missing field 'laneLines_prob'", "pred"),
    "prediction lane of one point": ([GT_REC], [_with(PRED_REC, laneLines=[[[-1.8, 5.0, 0.0]]])],
                                     "has 1 point(s), needs >= 2", "pred"),
    "prediction for another frame": ([GT_REC], [_with(PRED_REC, raw_file="b.jpg")],
                                     "do not match the ground-truth frames", "pred"),
    "prediction line not an object": ([GT_REC], "[1, 2, 3]\n", "expected a JSON object", "pred"),
    "prediction not JSON": ([GT_REC], "{not json\n", "not valid JSON", "pred"),
    "prediction binary": ([GT_REC], b"\xff\xfe\x00\x81" * 64, "not a text file", "pred"),
    "non-finite pitch": ([GT_REC], [_with(PRED_REC, cam_pitch=math.nan)], "cam_pitch must be a finite number", "pred"),
}


def _write_records(path: Path, content) -> None:
    if isinstance(content, bytes):
        path.write_bytes(content)
    elif isinstance(content, str):
        path.write_text(content)
    else:
        path.write_text("".join(json.dumps(r) + "\n" for r in content))


@pytest.mark.parametrize("case", sorted(EVAL_CASES))
def test_malformed_evaluation_files(case, tmp_path, capsys):
    gt, pred, message, culprit = EVAL_CASES[case]
    gp, pp, out = tmp_path / "gt.json", tmp_path / "pred.json", tmp_path / "out.json"
    _write_records(gp, gt)
    _write_records(pp, pred)
    line = run_cli(evaluate.main, [str(gp), str(pp), "--json", str(out)], capsys)
    assert message in line
    assert str(gp if culprit == "gt" else pp) in line
    assert not out.exists()


def test_an_evaluation_file_too_large_to_be_one_is_refused_unread(tmp_path, capsys):
    """A file of JSON lines is read whole: one beyond the size limit is refused before it is read
    (a sparse file: it takes no disk), naming the file and the limit; a FIFO or device is no file."""
    from clgo_env.dataset.apollo import MAX_RECORDS_BYTES

    big = tmp_path / "huge.json"
    with open(big, "wb") as f:
        f.truncate(MAX_RECORDS_BYTES + 1)
    line = run_cli(evaluate.main, [str(big), str(big)], capsys)
    assert str(big) in line and f"more than the {MAX_RECORDS_BYTES} bytes" in line
    assert "/dev/zero: not a regular file" in run_cli(evaluate.main, ["/dev/zero", str(big)], capsys)


def test_missing_ground_truth_file(tmp_path, capsys):
    line = run_cli(evaluate.main, [str(tmp_path / "none.json"), str(tmp_path / "p.json")], capsys)
    assert "none.json" in line


# ---------------------------------------------------------------------------------------------
# Command-line arguments and plug-ins
# ---------------------------------------------------------------------------------------------
RUN_EVAL_CASES = {
    "detector arg without =": (["--detector", "oracle", "--detector-arg", "noise"], "--detector-arg must be key=value"),
    "unknown detector arg": (["--detector", "oracle", "--detector-arg", "colour=3"], "takes no argument 'colour'"),
    "unknown clgo arg": (["--detector-arg", "colour=3"], "'colour'"),
    "unknown detector": (["--detector", "nope"], "unknown detector 'nope'"),
    "unknown agent": (["--detector", "oracle", "--agent", "nope"], "unknown agent 'nope'"),
    "unknown agent arg": (["--detector", "oracle", "--agent-arg", "colour=3"], "unexpected keyword argument 'colour'"),
    "pose-dependent detector, predicted pose": (["--detector", "ipm-classic", "--pose", "gt", "predicted"],
                                                "does not estimate the camera pose"),
    "pose-dependent detector, tracked pose": (["--detector", "ipm-classic", "--pose", "tracked"],
                                              "pose source 'tracked' cannot run"),
    "detector arg of the wrong type": (["--detector-arg", "threads=abc"], "argument threads='abc': expected int or None"),
    "unknown clgo runtime": (["--detector-arg", "runtime=tensorrt"], "runtime must be one of auto, torch, onnx"),
    "negative IPM dither": (["--detector-arg", "ipm_dither_pitch_deg=-0.5"], "ipm_dither_height_m must be >= 0"),
    "sweep that changes nothing": (["--detector", "oracle", "--sweep", "bump-height"],
                                   "--sweep bump-height changes nothing in scenario 'flat_straight'"),
    "unknown sweep": (["--detector", "oracle", "--sweep", "gravity"], "--sweep must be one of"),
    "plug-in that does not import": (["--detector", "no_such_module_xyz:Det"], "could not be imported"),
    "plug-in attribute missing": (["--detector", "math:NoSuchDetector"], "could not be imported"),
    "plug-in without detect()": (["--detector", "collections:OrderedDict"], "lacks a detect() method"),
    "unreachable Ray cluster": (["--detector", "oracle", "--backend", "ray", "--ray-address", "127.0.0.1:1"],
                                "cannot reach the Ray cluster"),
}


def test_out_naming_a_file_is_refused_in_one_line(tmp_path, capsys):
    out = tmp_path / "results.json"
    out.write_text("{}")
    line = run_cli(run_eval.main, ["--scenarios", "flat_straight", "--detector", "oracle", "--out", str(out)], capsys)
    assert "is a file; give a directory" in line and str(out) in line
    assert out.read_text() == "{}"


@pytest.mark.parametrize("case", sorted(RUN_EVAL_CASES))
def test_bad_run_eval_arguments(case, tmp_path, capsys):
    argv, message = RUN_EVAL_CASES[case]
    out = tmp_path / "out"
    line = run_cli(run_eval.main, ["--scenarios", "flat_straight", "--out", str(out), *argv], capsys)
    assert message in line
    assert_no_output(out)


@pytest.mark.parametrize("argv, message", [
    (["--split", "sunny"], "split must be one of"),
    (["--pose", "gt,sideways"], "unknown pose source 'sideways'"),
    (["--detector", "ipm-classic", "--pose", "gt,predicted"], "does not estimate the camera pose"),
    (["--detector", "oracle", "--detector-arg", "colour=3"], "takes no argument 'colour'"),
])
def test_bad_benchmark_arguments(argv, message, tmp_path, capsys):
    out, js = tmp_path / "out", tmp_path / "b.json"
    line = run_cli(benchmark.main, ["--frames", "2", "--out", str(out), "--json", str(js), *argv], capsys)
    assert message in line
    assert_no_output(out) and not js.exists()


def test_bad_checkpoint_in_the_benchmark(tmp_path, capsys):
    w = tmp_path / "w.pt"
    w.write_bytes(b"garbage")
    line = run_cli(benchmark.main, ["--detector", "clgo", "--detector-arg", f"weights={w}", "--frames", "1"], capsys)
    assert str(w) in line and "corrupt" in line


def test_a_model_of_another_config_is_named(tmp_path, capsys):
    from perception.clgo.model import CLGoConfig

    m = CLGo(CLGoConfig(head="fc"))
    opt = torch.optim.Adam(m.parameters())
    w = tmp_path / "fc.pt"
    checkpoint.save_training(w, m, opt, torch.optim.lr_scheduler.MultiStepLR(opt, [1]), 0, {})
    with pytest.raises(ValueError, match="another CLGo config.*head"):
        checkpoint.load_model(w, CLGoConfig())


def test_the_docs_table_lists_every_case():
    doc = (Path(__file__).resolve().parents[1] / "docs" / "bad_input.md").read_text()
    for case in [*SCENARIO_CASES, *EVAL_CASES, *RUN_EVAL_CASES]:
        assert f"| {case} |" in doc, case
