"""CLGo as a registered detector: ``clgo`` (stage 2 lanes on the IPM of the given pose, stage 1's
pose estimate) and ``clgo-stage1`` (stage 1's own lanes: pose-free end to end)."""
from __future__ import annotations

import contextlib

import numpy as np
import torch

from ..types import DetectorBase, FrameInput, Lane3D, Pose
from .checkpoint import DEFAULT_WEIGHTS, load_model
from .model import lanes_from_output
from .runtime import OnnxCLGo, resolve_runtime


class CLGoDetector(DetectorBase):
    """Stage 1 estimates (h, phi) and runs once per frame (cached); stage 2 detects lanes on the
    IPM of whichever pose it is given. Frames must be uint8 HxWx3 at the model's input size.

    ``runtime``: ``torch`` (the model in ``layout``), ``onnx`` (both stages in ONNX Runtime, see
    :mod:`perception.clgo.runtime`; the same lanes and pose to 1e-4) or ``auto`` (``onnx`` where
    ONNX Runtime is installed). The runtime in use is :attr:`runtime`."""

    name = "clgo"
    estimates_pose = True

    def __init__(self, weights: str | None = None, threads: int | None = None, min_prob: float = 0.0,
                 stage1_lanes: bool = False, layout: str = "fused-cl", runtime: str = "auto"):
        # threads: torch's thread count while this detector runs (restored after each call); by
        # default the caller's (run_eval sizes it per worker). layout: CLGo.for_inference's; the
        # default folds the batch norms and runs channels-last (x1.6 the fp32 rate, same lanes to
        # float rounding)
        self.threads = threads
        self.weights = str(weights or DEFAULT_WEIGHTS)
        model = load_model(weights)
        self.runtime = resolve_runtime(runtime, model)
        self.fast = OnnxCLGo(model, self.weights, threads) if self.runtime == "onnx" else None
        self.model = model.for_inference(layout)
        self.min_prob = min_prob
        self.stage1_lanes = stage1_lanes
        self.size = tuple(self.model.cfg.image_size)
        self._cache = None

    def reset(self) -> None:
        self._cache = None

    def files(self) -> list[str]:
        """Source and weights; with ONNX Runtime also the exported graphs and the runtime's version
        file, so that results made with each runtime are told apart."""
        files = [*super().files(), self.weights]
        if self.fast is not None:
            import onnxruntime

            files += [str(p) for p in self.fast.graphs] + [onnxruntime.__file__]
        return files

    def _check(self, images: list[np.ndarray]) -> None:
        for img in images:
            if not isinstance(img, np.ndarray) or img.dtype != np.uint8 or img.shape != (*self.size, 3):
                got = f"{getattr(img, 'dtype', type(img).__name__)} {getattr(img, 'shape', '')}"
                raise ValueError(f"CLGo expects uint8 frames of shape {(*self.size, 3)} (H, W, 3), got {got}")

    def _tensor(self, images: list[np.ndarray]) -> torch.Tensor:
        self._check(images)
        x = torch.from_numpy(np.stack(images)).permute(0, 3, 1, 2)
        return self.model.normalise(x)

    @contextlib.contextmanager
    def _thread_count(self):
        before = torch.get_num_threads()
        if self.threads and self.threads != before:
            torch.set_num_threads(self.threads)
        try:
            yield
        finally:
            if torch.get_num_threads() != before:
                torch.set_num_threads(before)

    @torch.inference_mode()
    def _stage1(self, frame: FrameInput):
        # keyed on the image object itself, which the cache holds: an id() could be reused by the
        # next frame once this one is freed
        if self._cache is None or self._cache[0] is not frame.image:
            if self.fast is not None:
                self._check([frame.image])
                lanes1, h, phi = self.fast.stage1(frame.image[None])
                self._cache = (frame.image, None, (lanes1, h, phi, None))
            else:
                x = self._tensor([frame.image])
                with self._thread_count():
                    out = self.model(x, run_stage2=False)
                self._cache = (frame.image, x, (out.stage1, out.height, out.pitch, out.features))
        return self._cache[1], self._cache[2]

    def estimate_pose(self, frame: FrameInput) -> Pose:
        _, (_, h, phi, _) = self._stage1(frame)
        return Pose(float(h[0]), float(phi[0]))

    @torch.inference_mode()
    def detect(self, frame: FrameInput, pose: Pose) -> list[Lane3D]:
        x, (lanes1, _, _, features) = self._stage1(frame)
        if self.stage1_lanes:
            return lanes_from_output(lanes1, 0, self.min_prob)
        if self.fast is not None:
            lanes2 = self.fast.stage2(frame.image[None], [pose.height_m], [pose.pitch_rad])
            return lanes_from_output(lanes2, 0, self.min_prob)
        h = torch.tensor([pose.height_m], dtype=x.dtype)
        phi = torch.tensor([pose.pitch_rad], dtype=x.dtype)
        with self._thread_count():
            lanes2, _ = self.model.stage2_from(x, features, h, phi)
        return lanes_from_output(lanes2, 0, self.min_prob)

    @torch.inference_mode()
    def detect_batch(self, images: list[np.ndarray], poses: list[Pose] | None = None):
        """Batched: returns (lanes per frame, estimated poses). ``poses=None`` uses the estimates."""
        if self.fast is not None:
            return self._detect_batch_onnx(images, poses)
        x = self._tensor(images)
        pose = None
        if poses is not None:
            pose = (torch.tensor([p.height_m for p in poses], dtype=x.dtype),
                    torch.tensor([p.pitch_rad for p in poses], dtype=x.dtype))
        with self._thread_count():
            out = self.model(x, pose=pose)
        lanes_out = out.stage1 if self.stage1_lanes else out.stage2
        est = [Pose(float(h), float(p)) for h, p in zip(out.height, out.pitch)]
        return [lanes_from_output(lanes_out, b, self.min_prob) for b in range(len(images))], est


    def _detect_batch_onnx(self, images, poses):
        self._check(images)
        batch = np.stack(images)
        lanes1, h, phi = self.fast.stage1(batch)
        est = [Pose(float(a), float(b)) for a, b in zip(h, phi)]
        if self.stage1_lanes:
            lanes_out = lanes1
        else:
            use = poses if poses is not None else est
            lanes_out = self.fast.stage2(batch, [p.height_m for p in use], [p.pitch_rad for p in use])
        return [lanes_from_output(lanes_out, b, self.min_prob) for b in range(len(images))], est


class CLGoStage1Detector(CLGoDetector):
    """``clgo-stage1``: stage 1's auxiliary lanes, pose-free end to end (no IPM)."""

    name = "clgo-stage1"

    def __init__(self, weights: str | None = None, threads: int | None = None, min_prob: float = 0.0,
                 layout: str = "fused-cl", runtime: str = "auto"):
        super().__init__(weights, threads, min_prob, stage1_lanes=True, layout=layout, runtime=runtime)


def clgo(**kwargs) -> CLGoDetector:
    """The ``clgo`` factory (kept for code that imports it; the registry names the class)."""
    return CLGoDetector(**kwargs)
