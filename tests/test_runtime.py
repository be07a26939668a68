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
    got1, _ = fast.stages.stage1(batch)
    got2 = fast.stages.stage2(batch, None, h, phi)
    with torch.inference_mode():
        want = ref.model(ref.model.normalise(torch.from_numpy(batch).permute(0, 3, 1, 2)),
                         pose=(torch.tensor(h), torch.tensor(phi)))
    pairs = [(got1["height"], want.height), (got1["pitch"], want.pitch)]
    pairs += [(got[k], getattr(exp, k)) for got, exp in ((got1, want.stage1), (got2, want.stage2))
              for k in rt.LANE_OUTPUTS]
    for a, b in pairs:
        np.testing.assert_allclose(a, b.numpy(), rtol=1e-4, atol=1e-4)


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
    assert all(str(p).startswith(str(tmp_path)) for p in a.stages.graphs)
    mtimes = [p.stat().st_mtime_ns for p in a.stages.graphs]
    b = CLGoDetector(runtime="onnx")
    assert b.stages.graphs == a.stages.graphs and [p.stat().st_mtime_ns for p in b.stages.graphs] == mtimes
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


def test_runtime_choice_and_errors(tmp_path, monkeypatch):
    with pytest.raises(ValueError, match="runtime must be one of auto, torch, onnx"):
        CLGoDetector(runtime="tensorrt")
    monkeypatch.setattr("perception.clgo.detector.onnx_available", lambda: False)
    monkeypatch.setattr(rt, "onnx_available", lambda: False)
    assert CLGoDetector(runtime="auto").runtime == "torch"
    with pytest.raises(ValueError, match=r"pip install 'clgo-env\[fast\]'"):
        CLGoDetector(runtime="onnx")
    with pytest.raises(FileNotFoundError, match="CLGo checkpoint not found"):
        rt.prepare(tmp_path / "missing.pt")


@needs_onnx
def test_a_model_without_graphs_runs_on_torch(tmp_path, monkeypatch):
    """The features-IPM variant has no exported graphs: auto falls back to torch, onnx says why."""
    import torch

    from perception.clgo import checkpoint
    from perception.clgo.model import CLGo, CLGoConfig

    monkeypatch.setenv("CLGO_ENV_CACHE", str(tmp_path / "cache"))
    model = CLGo(CLGoConfig(ipm_on="features"))
    path = tmp_path / "features.pt"
    torch.save({"format": checkpoint.FORMAT, "config": model.cfg.to_dict(), "model": model.state_dict(), "step": 0},
               path)
    assert CLGoDetector(weights=str(path)).runtime == "torch"
    with pytest.raises(ValueError, match="image-IPM variant only"):
        CLGoDetector(weights=str(path), runtime="onnx")


@needs_onnx
def test_an_exported_detector_starts_without_torch():
    """Once the graphs are cached, the onnx runtime's detector (and an episode worker) never
    imports torch."""
    import subprocess
    import sys

    CLGoDetector(runtime="onnx")  # the graphs exist after this
    code = ("import sys; from evaluation.runner import _worker_init; from evaluation.detectors import make_detector; "
            "_worker_init(1); d = make_detector('clgo', ()); from perception.types import FrameInput; "
            "import numpy as np; f = FrameInput(np.zeros((360, 480, 3), np.uint8)); d.detect(f, d.estimate_pose(f)); "
            "print(d.runtime, 'torch' in sys.modules)")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert r.stdout.split() == ["onnx", "False"]
