"""Mirror test-time augmentation (``--detector-arg mirror_tta=true``): a lean cancels, a line one
view alone sees keeps half its probability, and the detector becomes mirror-symmetric."""
import numpy as np
import pytest

from perception.clgo.lanes import X_SCALE, lanes_from_arrays
from perception.clgo.tta import merge_mirrored, mirror_image


def _outputs(lines):
    """Lane outputs ``[1, M, ...]`` for straight lines given as (X [m], probability, (t1, t2) [m])."""
    m = len(lines)
    x = np.zeros((1, m, 4), np.float32)
    z = np.zeros((1, m, 4), np.float32)
    logits = np.zeros((1, m, 2), np.float32)
    bounds = np.zeros((1, m, 2), np.float32)
    for i, (X, p, (t1, t2)) in enumerate(lines):
        x[0, i, 0] = X / X_SCALE
        logits[0, i, 1] = np.log(p / (1 - p))
        bounds[0, i] = (t1 / 100, t2 / 100)
    return {"logits": logits, "x_coef": x, "z_coef": z, "bounds": bounds}


def _merged_lines(arrays, min_prob=0.2):
    lanes = lanes_from_arrays(arrays["logits"], arrays["x_coef"], arrays["z_coef"], arrays["bounds"], 0, min_prob)
    return sorted((round(float(lane.points[0, 0]), 4), round(lane.prob, 3)) for lane in lanes)


def test_a_lean_to_one_side_cancels_and_a_line_one_view_alone_sees_keeps_half_its_probability():
    lean = 0.03
    # the frame: its ego lines 3 cm to the right of the truth, and a ghost at +0.8 m
    frame = _outputs([(-1.75 + lean, 0.9, (3, 60)), (1.75 + lean, 0.8, (3, 60)), (0.8, 0.9, (3, 20)),
                      (0.0, 0.01, (3, 60))])
    # its mirror image: the same scene from the other side, the same lean to the right
    mirrored = _outputs([(0.0, 0.01, (3, 60)), (1.75 + lean, 0.9, (3, 60)), (-1.75 + lean, 0.7, (3, 40))])
    merged = merge_mirrored(frame, mirrored)
    assert merged["logits"].shape == (1, 7, 2)
    assert _merged_lines(merged) == [(-1.75, 0.9), (0.8, 0.45), (1.75, 0.75)]
    # a line is matched only where the two views cover the same Y: no overlap, no match
    far = _outputs([(1.75, 0.9, (50, 90))])
    near = _outputs([(-1.75, 0.9, (3, 20))])
    assert _merged_lines(merge_mirrored(far, near)) == [(1.75, 0.45), (1.75, 0.45)]
    # two readings that agree near and part far out are two lines, not one averaged into neither
    straight = _outputs([(1.75, 0.9, (3, 80))])
    bent = _outputs([(-1.75, 0.9, (3, 80))])
    bent["x_coef"][0, 0, 2] = -3.0 / X_SCALE  # X = 1.75 + 3 (Y / 100)^2 once reflected: 1.1 m apart at 60 m, 1.9 at 80
    merged = merge_mirrored(straight, bent)
    assert [round(p, 3) for _, p in _merged_lines(merged)] == [0.45, 0.45]
    bent["x_coef"][0, 0, 2] = -1.0 / X_SCALE  # 0.6 m apart at 80 m: one line, the mean of the two
    lanes = lanes_from_arrays(*(merge_mirrored(straight, bent)[k] for k in ("logits", "x_coef", "z_coef", "bounds")), 0, 0.2)
    assert len(lanes) == 1 and lanes[0].prob == pytest.approx(0.9, abs=1e-3)
    assert np.interp(80.0, lanes[0].points[:, 1], lanes[0].points[:, 0]) == pytest.approx(1.75 + 0.5 * 0.64, abs=1e-3)


def test_a_line_one_view_split_in_two_is_taken_from_the_other_view_whole():
    # the frame reads the right line (truth +1.25 m) as two, 0.6 m inside and outside it, as CLGo
    # does at times in tight bends; its mirror image sees it once. Averaged with either half, the
    # line would sit 0.3 m off; the split view's pair is dropped and the whole line kept
    frame = _outputs([(-1.75, 0.9, (3, 60)), (0.65, 0.85, (5, 45)), (1.85, 0.9, (5, 50))])
    mirrored = _outputs([(-1.25, 0.95, (5, 48)), (1.75, 0.9, (3, 60))])  # reflected: +1.25, -1.75
    assert _merged_lines(merge_mirrored(frame, mirrored)) == [(-1.75, 0.9), (1.25, 0.95)]
    # the same from the mirror's side
    assert _merged_lines(merge_mirrored(mirrored, frame)) == [(-1.25, 0.95), (1.75, 0.9)]
    # two lines 2.4 m apart are two lanes' lines, not a split: each matches or keeps half
    wide = _outputs([(-1.75, 0.9, (3, 60)), (0.05, 0.9, (5, 45)), (2.45, 0.9, (5, 50))])
    assert (1.25, 0.95) not in _merged_lines(merge_mirrored(wide, mirrored))
    # when the other view is as unsure (it too has two lines there), nothing is split
    unsure = _outputs([(-1.25, 0.95, (5, 48)), (-2.2, 0.9, (5, 48)), (1.75, 0.9, (3, 60))])
    assert (1.25, 0.95) not in _merged_lines(merge_mirrored(frame, unsure))


def test_the_mirror_image_is_taken_about_the_principal_point():
    from clgo_env import geometry

    img = np.zeros((36, 48, 3), np.uint8)
    cx = geometry.Intrinsics.apollo(36, 48).cx
    img[:, int(cx) + 5] = 255
    m = mirror_image(img)
    assert np.flatnonzero(m[10, :, 0]).tolist() == [int(cx) - 5]
    np.testing.assert_array_equal(mirror_image(m)[:, 1:], img[:, 1:])


def test_with_mirror_tta_the_detector_sees_a_mirrored_frame_as_the_mirrored_scene():
    """The shipped weights with ``mirror_tta`` (their default), on the true pose: the lanes of a frame's mirror
    image are the frame's lanes with X negated (the mirror of the mirror is the frame itself but for
    its first column); the pose estimate is stage 1's on the frame alone, as without it."""
    from clgo_env.dataset import render_sample
    from perception.detector import FrameInput, Pose, create, run_detector

    det = create("clgo", mirror_tta=True, runtime="torch")
    f = render_sample("curves", "test", 0, 2)
    given = Pose(f.cam_height, f.cam_pitch)
    a = run_detector(det, FrameInput(f.image), given)
    b = run_detector(det, FrameInput(mirror_image(f.image)), given)
    assert a.error is None and b.error is None

    def near(d):
        return sorted(float(np.interp(10.0, lane.points[:, 1], lane.points[:, 0]))
                      for lane in d.lanes if lane.prob >= 0.5 and lane.points[0, 1] <= 10 <= lane.points[-1, 1])

    xa, xb = near(a), near(b)
    assert len(xa) >= 2 and len(xa) == len(xb)
    np.testing.assert_allclose(xa, sorted(-x for x in xb), atol=0.02)
    plain = create("clgo", runtime="torch", mirror_tta=False)
    assert len(run_detector(plain, FrameInput(f.image), given).lanes) * 2 == len(a.lanes)
    assert det.estimate_pose(FrameInput(f.image)) == plain.estimate_pose(FrameInput(f.image))
    onnx = pytest.importorskip("onnxruntime") and create("clgo", mirror_tta=True, runtime="onnx")
    c = run_detector(onnx, FrameInput(f.image), given)
    assert sorted(x for x in near(c)) == pytest.approx(xa, abs=1e-3)


def test_a_mirror_tta_that_is_not_true_or_false_is_refused_by_name():
    from perception.detector import create

    with pytest.raises(ValueError, match="mirror_tta='yes': expected bool or None, got str"):
        create("clgo", mirror_tta="yes")
