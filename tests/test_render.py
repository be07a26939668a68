import numpy as np
import pytest

from clgo_env import geometry
from clgo_env.dataset import frame_rng, sample_appearance, sample_road
from clgo_env.render import Obstacle, RenderConfig, Renderer
from clgo_env.road import Road, RoadConfig


def scene(i):
    rng = frame_rng("balanced" if i % 2 else "rare", "test", 7, i)
    road = Road(sample_road(rng, "balanced" if i % 2 else "rare"))
    r = Renderer(road, sample_appearance(rng, "balanced"), seed=i)
    s0 = float(rng.uniform(5, 80))
    d0 = float(road.lane_offsets()[rng.integers(road.n_lanes)])
    frame = road.frame_at(s0, d0, float(np.radians(rng.normal(0, 1.5))))
    h, phi = float(rng.uniform(1.4, 1.8)), float(np.radians(rng.uniform(0, 10)))
    obs = [Obstacle(s0 + float(rng.uniform(15, 80)), float(road.lane_offsets()[rng.integers(road.n_lanes)]))]
    return road, r, frame, s0, h, phi, obs


def test_ground_truth_lands_on_marking_pixels():
    """>= 95 % of visible, unoccluded, painted GT lane points are within 1 px of a marking pixel."""
    hit = total = 0
    for i in range(50):
        road, r, frame, s0, h, phi, obs = scene(i)
        out = r.render(frame, s0, h, phi, obs, masks=True)
        near = np.zeros_like(out.marking_mask)
        import cv2
        near = cv2.dilate(out.marking_mask, np.ones((3, 3), np.uint8))
        for ln in road.lane_lines(frame, s0, geometry.camera_centre(h, phi), step_m=1.0):
            uv, depth = geometry.project(ln.points, h, phi, r.K)
            iu, iv = np.round(uv[:, 0]).astype(int), np.round(uv[:, 1]).astype(int)
            inside = (depth > 1) & (iu >= 0) & (iu < r.K.width) & (iv >= 0) & (iv < r.K.height)
            sel = ln.visible & ln.painted & inside
            sel[sel] &= out.occluder_mask[iv[sel], iu[sel]] == 0
            hit += int((near[iv[sel], iu[sel]] > 0).sum())
            total += int(sel.sum())
    assert total > 5000
    assert hit / total >= 0.95, f"only {hit}/{total} GT points on marking pixels"


def test_same_seed_same_bytes_and_any_size():
    road, r, frame, s0, h, phi, obs = scene(3)
    a = r.render(frame, s0, h, phi, obs, rng=np.random.default_rng(5)).image
    b = r.render(frame, s0, h, phi, obs, rng=np.random.default_rng(5)).image
    assert a.shape == (360, 480, 3) and a.dtype == np.uint8
    assert a.tobytes() == b.tobytes()
    c = r.render(frame, s0, h, phi, obs, rng=np.random.default_rng(6)).image
    assert a.tobytes() != c.tobytes()
    big = Renderer(road, config=RenderConfig(540, 960)).render(frame, s0, h, phi).image
    assert big.shape == (540, 960, 3)


def test_horizon_moves_up_when_pitching_down():
    road = Road(RoadConfig())
    r = Renderer(road, seed=0)
    frame = road.frame_at(50.0, 0.0)
    def sky_rows(phi):
        img = r.render(frame, 50.0, 1.6, phi).image.astype(int)
        sky = np.abs(img[:, 5] - img[0, 5]).sum(-1) < 60  # left column, similar to the top pixel
        return int(np.argmin(sky))
    assert sky_rows(np.radians(8)) < sky_rows(np.radians(0))


def test_bad_render_input():
    with pytest.raises(ValueError, match="render size"):
        RenderConfig(0, 480)
    road = Road(RoadConfig())
    r = Renderer(road)
    with pytest.raises(ValueError, match="cam_height"):
        r.render(road.frame_at(10, 0), 10, 9.0, 0.0)
