import math

import numpy as np
import pytest
import torch

from clgo_env import geometry as g


def random_points(rng, n=500):
    return np.stack([rng.uniform(-15, 15, n), rng.uniform(3, 120, n), rng.uniform(-3, 3, n)], -1)


@pytest.mark.parametrize("seed", range(5))
def test_homography_after_flat_ground_equals_full_projection(seed):
    rng = np.random.default_rng(seed)
    K = g.Intrinsics.apollo(1080, 1920)
    for _ in range(20):
        h = rng.uniform(1.3, 1.9)
        phi = math.radians(rng.uniform(-2, 12))
        P = random_points(rng)
        uv, depth = g.project(P, h, phi, K)
        ok = depth > 0.5
        uv2 = g.ground_to_image_via_flat(P, h, phi, K)
        assert np.abs(uv - uv2)[ok].max() < 1e-6


def test_eq1_small_pitch_form_is_measurably_wrong():
    """The paper's h/(h-Z) misses the exact G by many pixels at 10 deg pitch: G is the exact ray."""
    K = g.Intrinsics.apollo(1080, 1920)
    h, phi = 1.6, math.radians(10)
    Y, Z = np.meshgrid(np.linspace(5, 100, 40), np.linspace(-2, 1.2, 17))
    P = np.stack([np.full(Y.size, 2.0), Y.ravel(), Z.ravel()], -1)
    t = h / (h - P[:, 2])
    approx = np.stack([P[:, 0] * t, P[:, 1] * t], -1)
    H = g.homography_ground_to_image(h, phi, K)
    uv_approx = g.apply_homography(H, approx)
    uv, _ = g.project(P, h, phi, K)
    assert np.abs(uv_approx - uv).max() > 50


def test_numpy_and_torch_agree_batched():
    rng = np.random.default_rng(1)
    K = g.Intrinsics.apollo()
    P = random_points(rng, 64).reshape(4, 16, 3)
    h = rng.uniform(1.3, 1.9, 4)
    phi = np.radians(rng.uniform(-2, 12, 4))
    a = g.ground_to_image_via_flat(P, h, phi, K)
    b = g.ground_to_image_via_flat(torch.tensor(P), torch.tensor(h), torch.tensor(phi), K)
    np.testing.assert_allclose(a, b.numpy(), atol=1e-9)
    np.testing.assert_allclose(g.homography_ground_to_image(h, phi, K),
                               g.homography_ground_to_image(torch.tensor(h), torch.tensor(phi), K).numpy(), atol=1e-9)
    # batch of one equals the same sample inside the batch
    one = g.ground_to_image_via_flat(P[1:2], h[1:2], phi[1:2], K)
    np.testing.assert_allclose(one[0], a[1], atol=1e-12)


def test_gradcheck_through_torch_forms():
    K = g.Intrinsics.apollo()
    P = torch.tensor([[[1.0, 20.0, 0.5], [-2.0, 50.0, -1.0]]], dtype=torch.float64)

    def f(h, phi):
        return torch.cat([g.ground_to_image_via_flat(P, h, phi, K).flatten(),
                          g.flat_ground(P, h[:, None], phi[:, None]).flatten()])

    h = torch.tensor([1.6], dtype=torch.float64, requires_grad=True)
    phi = torch.tensor([0.05], dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(f, (h, phi))
    top = g.TopView(height=8, width=6)
    img = torch.rand(1, 1, 36, 48, dtype=torch.float64)
    K_small = g.Intrinsics.apollo(36, 48)
    assert torch.autograd.gradcheck(lambda hh, pp: g.ipm_warp(img, hh, pp, K_small, top), (h, phi))


def test_camera_centre_and_ipm_round_trip():
    K = g.Intrinsics.apollo()
    top = g.TopView()
    h, phi = 1.55, math.radians(4)
    assert np.allclose(g.camera_centre(h, phi), (h * math.sin(phi), h * math.cos(phi)))
    M = g.ipm_homography(h, phi, K, top)
    # top-view pixel -> image -> back through the inverse homography
    pix = np.array([[10.0, 20.0], [54.0, 200.0]])
    img = g.apply_homography(M, pix)
    back = g.apply_homography(np.linalg.inv(M), img)
    np.testing.assert_allclose(back, pix, atol=1e-9)
    # the top-view pixel centre of a ground point maps to its image projection
    ground = g.apply_homography(top.pixel_to_ground(), pix)
    uv, _ = g.project(np.column_stack([ground, np.zeros(2)]), h, phi, K)
    np.testing.assert_allclose(uv, img, atol=1e-9)


def test_intrinsics_scale_and_bad_input():
    K = g.Intrinsics.apollo(360, 480)
    assert (K.fx, K.cx, K.cy) == (503.75, 240.0, 180.0)
    assert K.fy == pytest.approx(671.6667, abs=1e-3)
    with pytest.raises(ValueError, match="height"):
        g.Intrinsics.apollo(0, 480)
    with pytest.raises(ValueError, match="cam_height"):
        g.validate_pose(5.0, 0.0)
    with pytest.raises(ValueError, match="cam_pitch"):
        g.validate_pose(1.5, 1.0)


def test_ipm_lateral_shift_moves_the_top_view_by_whole_columns():
    """A shift of k columns' width shows in column u what column u + k showed; the gradient reaches it."""
    K, top = g.Intrinsics.apollo(36, 48), g.TopView(height=16, width=12)
    h, phi = torch.tensor([1.5, 1.6], dtype=torch.float64), torch.tensor([0.02, -0.03], dtype=torch.float64)
    metres_per_column = top.pixel_to_ground()[0, 0]
    plain = g.ipm_grid(h, phi, K, top)
    shifted = g.ipm_grid(h, phi, K, top, x_shift=torch.tensor([2.0, -3.0], dtype=torch.float64) * metres_per_column)
    torch.testing.assert_close(shifted[0, :, :-2], plain[0, :, 2:])
    torch.testing.assert_close(shifted[1, :, 3:], plain[1, :, :-3])
    assert not torch.allclose(shifted, plain)
    shift = torch.tensor([0.3, -0.2], dtype=torch.float64, requires_grad=True)
    img = torch.rand(2, 1, 36, 48, dtype=torch.float64)
    assert torch.autograd.gradcheck(lambda s: g.ipm_warp(img, h, phi, K, top, s), (shift,))
