"""The clgo detector's ONNX Runtime path: the same lanes and pose as PyTorch, the export cache, the
runtime choice and its errors, and results made with each runtime kept apart."""
import numpy as np
import pytest

from perception.benchmark import load_frames
from perception.clgo import runtime as rt
from perception.clgo.detector import CLGoDetector, CLGoStage1Detector
from perception.types import FrameInput, Pose

needs_onnx = pytest.mark.skipif(not rt.onnx_available(), reason="ONNX Runtime not installed (pip install '.[fast]')")


@pytest.fixture(scope="module")
def images():
    return [f.image for f in load_frames("balanced", 3, 0)] + [f.image for f in load_frames("hills", 2, 0)]


def _close_lanes(a, b, tol=5e-4):
    """Metric lanes: the cubics' 1e-5 coefficient differences reach 0.2 mm at 150 m (the torch
    runtime's own fused-cl layout differs from fp32 by as much), hence 0.5 mm on the points."""
    assert len(a) == len(b)
    for x, y in zip(a, b):
        assert abs(x.prob - y.prob) <= 1e-4
        assert x.points.shape == y.points.shape
        np.testing.assert_allclose(x.points, y.points, rtol=0, atol=tol)


@needs_onnx
def test_onnx_computes_the_torch_model_to_1e4(images):
    """Both stages' outputs (pose, lane logits, polynomial coefficients, bounds), batched, IPM
    made inside the graph with a given pose: PyTorch fp32's to 1e-4."""
    import torch

    fast, ref = CLGoDetector(runtime="onnx"), CLGoDetector(runtime="torch", layout="fp32")
    batch = np.stack(images)
    h, phi = [1.45, 1.6, 1.7, 1.5, 1.65], [0.03, 0.09, 0.0, -0.02, 0.1]
    lanes1, hf, pf = fast.fast.stage1(batch)
    lanes2 = fast.fast.stage2(batch, h, phi)
    with torch.inference_mode():
        want = ref.model(ref._tensor(list(images)), pose=(torch.tensor(h), torch.tensor(phi)))
    pairs = [(hf, want.height), (pf, want.pitch)]
    pairs += [(getattr(got, k), getattr(exp, k)) for got, exp in ((lanes1, want.stage1), (lanes2, want.stage2))
              for k in ("logits", "x_coef", "z_coef", "bounds")]
    for a, b in pairs:
        torch.testing.assert_close(a, b, rtol=1e-4, atol=1e-4)


@needs_onnx
def test_onnx_gives_the_torch_lanes_and_pose(images):
    """What the closed loop reads: pose to 1e-4 and metric lanes to 0.5 mm of PyTorch fp32's, with
    the estimated pose and with a given one, frame by frame and batched, and stage 1's lanes."""
    fast, ref = CLGoDetector(runtime="onnx"), CLGoDetector(runtime="torch", layout="fp32")
    assert (fast.runtime, ref.runtime) == ("onnx", "torch")
    for img in images:
        frame = FrameInput(img)
        pf, pr = fast.estimate_pose(frame), ref.estimate_pose(frame)
        assert abs(pf.height_m - pr.height_m) <= 1e-4 and abs(pf.pitch_rad - pr.pitch_rad) <= 1e-4
        for pose in (pr, Pose(1.45, 0.03)):
            _close_lanes(fast.detect(frame, pose), ref.detect(frame, pose))
    lanes_f, est_f = fast.detect_batch(images[:3])
    lanes_r, est_r = ref.detect_batch(images[:3])
    for a, b, pa, pb in zip(lanes_f, lanes_r, est_f, est_r):
        _close_lanes(a, b)
        assert abs(pa.pitch_rad - pb.pitch_rad) <= 1e-4
    s1f, s1r = CLGoStage1Detector(runtime="onnx"), CLGoStage1Detector(runtime="torch", layout="fp32")
    frame = FrameInput(images[0])
    _close_lanes(s1f.detect(frame, Pose(1.6, 0.0)), s1r.detect(frame, Pose(1.6, 0.0)))


@needs_onnx
def test_export_is_cached_per_weights_file(tmp_path, monkeypatch):
    """The graphs are exported once per weights file (a second detector reuses them), and other
    weights get graphs of their own."""
    from perception.clgo.checkpoint import DEFAULT_WEIGHTS

    monkeypatch.setenv("CLGO_ENV_CACHE", str(tmp_path / "cache"))
    a = CLGoDetector(runtime="onnx")
    assert all(str(p).startswith(str(tmp_path)) for p in a.fast.graphs)
    mtimes = [p.stat().st_mtime_ns for p in a.fast.graphs]
    b = CLGoDetector(runtime="onnx")
    assert b.fast.graphs == a.fast.graphs and [p.stat().st_mtime_ns for p in b.fast.graphs] == mtimes
    other = tmp_path / "other.pt"
    other.write_bytes(DEFAULT_WEIGHTS.read_bytes() + b"\0")  # same weights, different file contents
    assert rt.export_key(other) != rt.export_key(DEFAULT_WEIGHTS)
    assert not list(tmp_path.glob("cache/**/.*tmp*")), "no temporary files left behind"


@needs_onnx
def test_the_runtime_is_part_of_the_results_identity():
    """Episodes made with ONNX Runtime and with PyTorch differ at float rounding, so their job
    fingerprints differ (run_eval never reuses one for the other)."""
    from evaluation.jobs import detector_files

    onnx_files = detector_files("clgo", (("runtime", "onnx"),))
    torch_files = detector_files("clgo", (("runtime", "torch"),))
    assert any(f.endswith("stage1.onnx") for f in onnx_files)
    assert not any(f.endswith(".onnx") for f in torch_files)


def test_runtime_choice_and_errors(monkeypatch):
    model = CLGoDetector(runtime="torch").model
    with pytest.raises(ValueError, match="runtime must be one of auto, torch, onnx"):
        rt.resolve_runtime("tensorrt", model)
    monkeypatch.setattr(rt, "onnx_available", lambda: False)
    assert rt.resolve_runtime("auto", model) == "torch"
    with pytest.raises(ValueError, match=r"pip install 'clgo-env\[fast\]'"):
        rt.resolve_runtime("onnx", model)
    monkeypatch.setattr(rt, "onnx_available", lambda: True)
    assert rt.resolve_runtime("auto", model) == "onnx"
    import dataclasses

    model.cfg = dataclasses.replace(model.cfg, ipm_on="features")
    assert rt.resolve_runtime("auto", model) == "torch"
    with pytest.raises(ValueError, match="image-IPM variant only"):
        rt.resolve_runtime("onnx", model)
