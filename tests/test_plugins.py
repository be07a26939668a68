"""Plug-ins found through real entry points, failures named, and the ipm-classic baseline."""
import math
import textwrap

import numpy as np
import pytest

import agents
from perception import detector
from perception.detector import FrameInput, Pose, run_detector


@pytest.fixture
def dist_on_path(tmp_path, monkeypatch):
    """A distribution with entry points, made visible as a .dist-info on sys.path."""
    pkg = tmp_path / "toy_plugin"
    pkg.mkdir()
    (pkg / "__init__.py").write_text(textwrap.dedent('''
        from perception.oracle import OracleDetector
        from agents.pure_pursuit import PurePursuitAgent

        class ToyDetector(OracleDetector):
            name = "toy"

        class ToyAgent(PurePursuitAgent):
            name = "toy-agent"
    '''))
    (pkg / "broken.py").write_text("raise ImportError('the toy plug-in needs libfoo')\n")
    info = tmp_path / "toy_plugin-0.1.dist-info"
    info.mkdir()
    (info / "METADATA").write_text("Metadata-Version: 2.1\nName: toy-plugin\nVersion: 0.1\n")
    (info / "entry_points.txt").write_text(textwrap.dedent('''
        [clgo_env.detectors]
        toy = toy_plugin:ToyDetector
        toy-broken = toy_plugin.broken:Nothing

        [clgo_env.agents]
        toy-agent = toy_plugin:ToyAgent
    '''))
    monkeypatch.syspath_prepend(str(tmp_path))
    return tmp_path


def test_entry_point_plugins_are_found(dist_on_path):
    assert "toy" in detector.available()
    det = detector.create("toy")
    assert det.name == "toy"
    assert "toy-agent" in agents.available()
    assert agents.create("toy-agent").name == "toy-agent"


def test_broken_plugin_error_names_it(dist_on_path):
    with pytest.raises(RuntimeError, match=r"detector plug-in 'toy-broken' \(toy_plugin.broken:Nothing\) failed to load.*libfoo"):
        detector.create("toy-broken")


def test_example_plugin_runs_through_the_benchmark(monkeypatch):
    from pathlib import Path

    from perception import benchmark

    monkeypatch.syspath_prepend(str(Path(__file__).parents[1] / "examples" / "clgo_example_plugin"))
    s = benchmark.run("clgo_example_plugin:NoisyOracle", "balanced", 3, ("gt", "predicted"))
    assert s["results"]["gt"]["f_score"] > 80


def test_ipm_classic_finds_flat_straight_lanes_with_gt_pose():
    from clgo_env.appearance import Appearance
    from clgo_env.dataset import annotate
    from clgo_env.render import Renderer
    from clgo_env.road import Piece, Road, RoadConfig
    from perception.metrics import evaluate_records

    rng = np.random.default_rng(0)
    det = detector.create("ipm-classic")
    gts, preds, preds_bad = [], [], []
    for i in range(12):
        road = Road(RoadConfig(pieces=(Piece(600),), n_lanes=int(rng.integers(2, 5)), seed=i))
        r = Renderer(road, Appearance(lighting=str(rng.choice(["morning", "noon", "evening"]))), seed=i)
        s0 = float(rng.uniform(10, 100))
        fr = road.frame_at(s0, float(road.lane_offsets()[rng.integers(road.n_lanes)]), float(np.radians(rng.normal(0, 1))))
        h, phi = float(rng.uniform(1.4, 1.8)), float(np.radians(rng.uniform(0, 10)))
        img = r.render(fr, s0, h, phi, rng=rng).image
        f = annotate(road, fr, s0, h, phi, r.K, img, None)
        f.raw_file = str(i)
        gts.append(f.record())
        for pose, out in ((Pose(h, phi), preds), (Pose(h, phi + math.radians(2)), preds_bad)):
            d = run_detector(det, FrameInput(img), pose)
            assert d.error is None
            out.append({"raw_file": str(i), "laneLines": [l.points.tolist() for l in d.lanes],
                        "laneLines_prob": [l.prob for l in d.lanes]})
    good = evaluate_records(gts, preds)["laneLines"]
    bad = evaluate_records(gts, preds_bad)["laneLines"]
    assert good["f_score"] >= 0.90
    assert bad["f_score"] < good["f_score"] - 0.2  # pose dependence: 2 deg of pitch error hurts
