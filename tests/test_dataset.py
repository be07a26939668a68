import json

import numpy as np
import pytest

from clgo_env import dataset
from clgo_env.road import Piece, Road, RoadConfig


def test_export_format_reader_and_resume(tmp_path):
    path = dataset.export(tmp_path, "balanced", 3, seed=1, progress=False)
    recs = [json.loads(l) for l in path.read_text().splitlines()]
    assert len(recs) == 3
    for r in recs:
        for k in ("raw_file", "cam_height", "cam_pitch", "laneLines", "laneLines_visibility",
                  "centerLines", "centerLines_visibility"):
            assert k in r
        assert 1.4 <= r["cam_height"] <= 1.8 and 0 <= r["cam_pitch"] <= np.radians(10) + 1e-9
        for l, v in zip(r["laneLines"], r["laneLines_visibility"]):
            assert len(l) == len(v) and len(l[0]) == 3
            y = np.array(l)[:, 1]
            assert y.max() >= 105
    ds = dataset.ApolloDataset(tmp_path, "balanced", "test")
    f = ds[0]
    assert f.image.shape == (360, 480, 3)
    # interrupted export: a torn last line is dropped and the export resumes to the same content
    full = path.read_text()
    lines = full.splitlines(keepends=True)
    path.unlink()
    partial = path.with_suffix(".json.partial")
    partial.write_text(lines[0] + lines[1][:50])
    dataset.export(tmp_path, "balanced", 3, seed=1, progress=False)
    assert path.read_text() == full
    assert not partial.exists()


def test_frames_are_deterministic_and_splits_differ():
    a = dataset.render_sample("rare", "test", 0, 5)
    b = dataset.render_sample("rare", "test", 0, 5)
    assert a.image.tobytes() == b.image.tobytes() and a.record() == b.record()
    c = dataset.render_sample("rare", "train", 0, 5)
    assert a.image.tobytes() != c.image.tobytes()


def test_real_apollo_layout_is_read_and_resized(tmp_path):
    import cv2
    (tmp_path / "images" / "05").mkdir(parents=True)
    cv2.imwrite(str(tmp_path / "images/05/0000001.jpg"), np.full((1080, 1920, 3), 128, np.uint8))
    (tmp_path / "data_splits/standard").mkdir(parents=True)
    rec = {"raw_file": "images/05/0000001.jpg", "cam_height": 1.7, "cam_pitch": 0.03,
           "laneLines": [[[0, 5, 0], [0, 50, 0]]], "laneLines_visibility": [[1, 1]]}
    (tmp_path / "data_splits/standard/test.json").write_text(json.dumps(rec) + "\n")
    f = dataset.ApolloDataset(tmp_path, "standard", "test")[0]
    assert f.image.shape == (360, 480, 3) and f.cam_height == 1.7


def test_bad_input_is_named():
    with pytest.raises(ValueError, match="split must be one of"):
        dataset.check_split("sunny")
    with pytest.raises(ValueError, match="--size"):
        dataset.parse_size("1080by1920")
    with pytest.raises(ValueError, match="n_lanes"):
        RoadConfig(n_lanes=7)
    with pytest.raises(ValueError, match="pieces must not be empty"):
        RoadConfig(pieces=())
    with pytest.raises(ValueError, match="curvature"):
        RoadConfig(pieces=(Piece(100, 0.5),))
    assert dataset.main(["export", "--out", "/tmp/x", "--split", "nope"]) == 2


def test_lane_lines_sampled_densely_and_hidden_behind_crest():
    from clgo_env.elevation import ElevationConfig, Feature
    road = Road(RoadConfig(elevation=ElevationConfig(features=(Feature(40.0, 60.0, 3.0),))))
    frame = road.frame_at(20.0, 0.0)
    lines = road.lane_lines(frame, 20.0, (0.05, 1.6), step_m=1.0)
    pts = lines[1].points
    assert np.all(np.diff(pts[:, 1]) <= 1.0 + 1e-6) and pts[:, 1].max() >= 105
    vis = lines[1].visible
    far = pts[:, 1] > 75  # behind the 3 m crest at 50 m: hidden
    assert not vis[far & (pts[:, 1] < 95)].any()
    assert vis[(pts[:, 1] > 5) & (pts[:, 1] < 40)].all()


def test_the_hills_split_draws_the_scenarios_terrain_on_common_roads():
    """hills: common roads (standard widths) with steep long hills and mostly a crest or dip."""
    roads = [dataset.sample_road(dataset.frame_rng("hills", "test", 0, i), "hills") for i in range(40)]
    for r in roads:
        assert 0.04 <= r.elevation.hills[0].grade <= 0.07 and 250 <= r.elevation.hills[0].wavelength_m <= 500
        assert 3.0 <= r.lane_width_m <= 4.0 and 2 <= r.n_lanes <= 4
        assert all(1.0 <= abs(f.height_m) <= 2.5 for f in r.elevation.features)
    assert sum(bool(r.elevation.features) for r in roads) >= 24  # p = 0.8
    balanced = [dataset.sample_road(dataset.frame_rng("balanced", "test", 0, i), "balanced") for i in range(40)]
    assert max(r.elevation.hills[0].grade for r in balanced) <= 0.04
    f = dataset.render_sample("hills", "test", 0, 0)
    assert f.image.shape == (360, 480, 3) and len(f.lane_lines) >= 3


def test_the_curves_split_draws_tight_curves_on_two_or_three_lanes():
    """curves: 2-3 lanes, radius 50-300 m, a turn of at most 120 deg, the common terrain and widths."""
    roads = [dataset.sample_road(dataset.frame_rng("curves", "test", 0, i), "curves") for i in range(40)]
    for r in roads:
        curve = r.pieces[1]
        assert 50 <= 1 / abs(curve.curvature) <= 300 and curve.length_m * abs(curve.curvature) <= np.radians(120) + 1e-9
        assert r.n_lanes in (2, 3) and 3.0 <= r.lane_width_m <= 4.0 and r.elevation.hills[0].grade <= 0.04
    assert min(1 / abs(r.pieces[1].curvature) for r in roads) < 100  # the tight end is drawn
    # the training-only broad split: tight curves on any number of lanes, steep hills
    broad = [dataset.sample_road(dataset.frame_rng("broad", "train", 0, i), "broad") for i in range(60)]
    assert {r.n_lanes for r in broad} == {2, 3, 4, 5}
    assert max(r.elevation.hills[0].grade for r in broad) > 0.05
    assert min(1 / abs(r.pieces[1].curvature) for r in broad if r.pieces[1].curvature) < 100
    f = dataset.render_sample("curves", "test", 0, 0)
    assert f.image.shape == (360, 480, 3) and len(f.lane_lines) >= 3


def test_training_mix_is_checked():
    from perception.clgo.train import parse_args

    assert parse_args(["--mix", "balanced=0.5,hills=0.5"]).scene_mix() == (("balanced", 0.5), ("hills", 0.5))
    with pytest.raises(SystemExit):
        parse_args(["--mix", "balanced=0.5,hillz=0.5"])
    with pytest.raises(SystemExit):
        parse_args(["--mix", "balanced=-1"])


def test_lane_jitter_widens_the_views_without_changing_the_default_stream():
    """render_view's lateral range: the default is the test splits' (same frame as before the
    option existed); 0 puts the camera on a lane's centre line; the rest of the draw is the same."""
    from clgo_env.dataset import render_view, sample_scene
    from clgo_env.dataset.sampling import LANE_JITTER_M

    scene = sample_scene(np.random.default_rng(5), "balanced")

    def view(**kw):
        return render_view(scene, np.random.default_rng(9), centre_lines=False, **kw)

    plain, same, centred = view(), view(lane_jitter_m=LANE_JITTER_M), view(lane_jitter_m=0.0)
    np.testing.assert_array_equal(plain.image, same.image)
    def x_at_camera(frame):  # each line's X extrapolated to Y = 0 from its points at 3-15 m
        out = []
        for p in frame.lane_lines:
            p = np.asarray(p, float)
            q = p[(p[:, 1] > 3) & (p[:, 1] < 15)]
            if len(q) >= 2:
                out.append(np.polyval(np.polyfit(q[:, 1], q[:, 0], 1), 0.0))
        return sorted(x for x in out if abs(x) < 3.0)

    xs = x_at_camera(centred)
    assert len(xs) == 2 and abs(xs[0] + xs[1]) < 0.02  # the ego lane's markings symmetric about the camera
    assert abs(sum(x_at_camera(view(lane_jitter_m=1.0)))) > 0.02
    assert (plain.cam_height, plain.cam_pitch) == (centred.cam_height, centred.cam_pitch)
