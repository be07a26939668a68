"""CLGo as a registered detector: ``clgo`` (stage 2 lanes on the IPM of the given pose, stage 1's
pose estimate) and ``clgo-stage1`` (stage 1's own lanes: pose-free end to end).

Two runtimes behind one interface (``stage1(frames)``, ``stage2(frames, state, h, phi)``, NumPy
out): PyTorch, and ONNX Runtime (:mod:`perception.clgo.runtime`), which runs without importing
torch once its graphs are exported. The post-processing into metric lanes is one function for
both (:func:`perception.clgo.lanes.lanes_from_arrays`).
"""
from __future__ import annotations

import contextlib
import math

import numpy as np

from ..types import DetectorBase, FrameInput, Lane3D, Pose
from .lanes import lanes_from_arrays, weights_path
from .runtime import LANE_OUTPUTS, OnnxCLGo, check_runtime, onnx_available, prepare
from .tta import merge_mirrored, mirror_image

DITHER_SEED = 20221  # the IPM dither's offsets: a function of this and the frame index


class TorchStages:
    """The torch runtime: the model in an inference ``layout`` (``CLGo.for_inference``; the
    default folds the batch norms and runs channels-last), ``threads`` torch threads while it runs
    (restored after each call; by default the caller's, which run_eval sizes per worker)."""

    def __init__(self, weights: str, threads: int | None, layout: str):
        from .checkpoint import load_model

        self.model = load_model(weights).for_inference(layout)
        self.cfg = self.model.cfg.to_dict()
        self.threads = threads

    @contextlib.contextmanager
    def _running(self):
        import torch

        before = torch.get_num_threads()
        if self.threads and self.threads != before:
            torch.set_num_threads(self.threads)
        try:
            with torch.inference_mode():
                yield torch
        finally:
            if torch.get_num_threads() != before:
                torch.set_num_threads(before)

    def _normalised(self, torch, images_u8: np.ndarray):
        """The uint8 ``[B, H, W, 3]`` frames as the model's normalised ``[B, 3, H, W]`` input."""
        return self.model.normalise(torch.from_numpy(images_u8).permute(0, 3, 1, 2))

    def stage1(self, images_u8: np.ndarray) -> tuple[dict, tuple]:
        with self._running() as torch:
            x = self._normalised(torch, images_u8)
            out = self.model(x, run_stage2=False)
            arrays = {k: getattr(out.stage1, k).numpy() for k in LANE_OUTPUTS}
            arrays.update(height=out.height.numpy(), pitch=out.pitch.numpy())
        return arrays, (x, out.features)

    def stage2(self, images_u8: np.ndarray, state: tuple | None, h, phi) -> dict:
        """``state``: stage 1's (normalised images, features) of these frames; None makes them."""
        with self._running() as torch:
            if state is None:
                x = self._normalised(torch, images_u8)
                features = None if self.model.cfg.ipm_on == "image" else self.model(x, run_stage2=False).features
            else:
                x, features = state
            lanes, _ = self.model.stage2_from(x, features, torch.tensor(np.asarray(h, np.float64), dtype=x.dtype),
                                              torch.tensor(np.asarray(phi, np.float64), dtype=x.dtype))
            return {k: getattr(lanes, k).numpy() for k in LANE_OUTPUTS}


class OnnxStages:
    """The ONNX Runtime: both stages from the uint8 frames (stage 2 makes its own IPM)."""

    def __init__(self, graphs, cfg: dict, threads: int | None):
        self.sessions = OnnxCLGo(graphs, threads)
        self.graphs = self.sessions.graphs
        self.cfg = cfg

    def stage1(self, images_u8: np.ndarray) -> tuple[dict, None]:
        return self.sessions.stage1(images_u8), None

    def stage2(self, images_u8: np.ndarray, state, h, phi) -> dict:
        return self.sessions.stage2(images_u8, h, phi)


class CLGoDetector(DetectorBase):
    """Stage 1 estimates (h, phi) and runs once per frame (cached); stage 2 detects lanes on the
    IPM of whichever pose it is given. Frames must be uint8 HxWx3 at the model's input size.

    ``runtime``: ``torch`` (the model in ``layout``), ``onnx`` (both stages in ONNX Runtime; the
    same lanes and pose to 1e-4) or ``auto`` (``onnx`` where ONNX Runtime is installed and the
    model has graphs, i.e. the image-IPM variant). The runtime in use is :attr:`runtime`.

    ``ipm_dither_pitch_deg`` / ``ipm_dither_height_m``: the standard deviations of a zero-mean
    Gaussian offset added to the pose of stage 2's IPM, drawn per frame from the frame's index
    (the same frame gets the same offset whatever the pose source; the same episode repeats).
    Stage 2 is not shift-equivariant: with a steady exact pose its lanes move in small steps as
    the car moves across the lane, and pure pursuit weaves on them (docs/training.md, round 5);
    the dither spreads those steps out. Off by default.

    ``mirror_tta``: also run stage 2 on the frame mirrored left-right, on the IPM of the same pose,
    and merge the two views' lines (:mod:`perception.clgo.tta`). Cancels a checkpoint's lean to
    one side; twice stage 2's compute. Default: the weights' config's ``mirror_tta`` (set with
    ``perception.clgo.soup --mirror-tta on``), off for weights that lack it. The pose is stage 1's
    on the frame alone: a mirrored frame's pose estimate is worse (round 33: height error 6.3 cm
    averaged against 5.1 cm alone)."""

    name = "clgo"
    estimates_pose = True

    def __init__(self, weights: str | None = None, threads: int | None = None, min_prob: float = 0.0,
                 stage1_lanes: bool = False, layout: str = "fused-cl", runtime: str = "auto",
                 ipm_dither_pitch_deg: float = 0.0, ipm_dither_height_m: float = 0.0,
                 mirror_tta: bool | None = None):
        check_runtime(runtime)
        if not (ipm_dither_pitch_deg >= 0 and ipm_dither_height_m >= 0):
            raise ValueError(f"ipm_dither_pitch_deg and ipm_dither_height_m must be >= 0, got "
                             f"{ipm_dither_pitch_deg}, {ipm_dither_height_m}")
        self.dither = (math.radians(ipm_dither_pitch_deg), float(ipm_dither_height_m))
        self.weights = str(weights_path(weights))
        self.stages = None
        if runtime != "torch" and onnx_available():
            prepared = prepare(self.weights)
            if prepared is not None:
                self.stages = OnnxStages(*prepared, threads)
            elif runtime == "onnx":
                raise ValueError("runtime='onnx' runs the image-IPM variant only (this model has "
                                 "ipm_on='features'); use runtime=torch")
        if self.stages is None:
            self.stages = TorchStages(self.weights, threads, layout)
        self.runtime = "onnx" if isinstance(self.stages, OnnxStages) else "torch"
        self.min_prob = min_prob
        self.stage1_lanes = stage1_lanes
        self.mirror_tta = bool(self.stages.cfg.get("mirror_tta", False) if mirror_tta is None else mirror_tta)
        self.size = tuple(self.stages.cfg["image_size"])
        self._cache = None

    @property
    def model(self):
        """The torch model (torch runtime only)."""
        return getattr(self.stages, "model", None)

    def reset(self) -> None:
        self._cache = None

    def files(self) -> list[str]:
        """Source and weights; with ONNX Runtime also the exported graphs and the runtime's version
        file, so that results made with each runtime are told apart."""
        files = [*super().files(), self.weights]
        if self.runtime == "onnx":
            import onnxruntime

            files += [str(p) for p in self.stages.graphs] + [onnxruntime.__file__]
        return files

    def _batch(self, images: list[np.ndarray]) -> np.ndarray:
        for img in images:
            if not isinstance(img, np.ndarray) or img.dtype != np.uint8 or img.shape != (*self.size, 3):
                got = f"{getattr(img, 'dtype', type(img).__name__)} {getattr(img, 'shape', '')}"
                raise ValueError(f"CLGo expects uint8 frames of shape {(*self.size, 3)} (H, W, 3), got {got}")
        return np.ascontiguousarray(np.stack(images))

    def _stage1(self, frame: FrameInput):
        # keyed on the image object itself, which the cache holds: an id() could be reused by the
        # next frame once this one is freed
        if self._cache is None or self._cache[0] is not frame.image:
            batch = self._batch([frame.image])
            out, state = self.stages.stage1(batch)
            self._cache = (frame.image, batch, out, state)
        return self._cache[1:]

    def _lanes(self, arrays: dict, b: int) -> list[Lane3D]:
        return lanes_from_arrays(*(arrays[k] for k in LANE_OUTPUTS), b, self.min_prob)

    def _stage2(self, batch: np.ndarray, state, h: list, phi: list) -> dict:
        out = self.stages.stage2(batch, state, h, phi)
        if self.mirror_tta:  # the mirror images, on the IPM of the pose their frames were given
            mirrored = np.ascontiguousarray(np.stack([mirror_image(img) for img in batch]))
            out = merge_mirrored(out, self.stages.stage2(mirrored, None, h, phi))
        return out

    def estimate_pose(self, frame: FrameInput) -> Pose:
        _, out, _ = self._stage1(frame)
        return Pose(float(out["height"][0]), float(out["pitch"][0]))

    def detect(self, frame: FrameInput, pose: Pose) -> list[Lane3D]:
        batch, out, state = self._stage1(frame)
        if self.stage1_lanes:
            return self._lanes(out, 0)
        h, phi = pose.height_m, pose.pitch_rad
        if any(self.dither):
            dphi, dh = np.random.default_rng([DITHER_SEED, frame.index]).standard_normal(2)
            h, phi = h + dh * self.dither[1], phi + dphi * self.dither[0]
        return self._lanes(self._stage2(batch, state, [h], [phi]), 0)

    def detect_batch(self, images: list[np.ndarray], poses: list[Pose] | None = None):
        """Batched: returns (lanes per frame, estimated poses). ``poses=None`` uses the estimates.
        No IPM dither here: the dither is drawn from a frame's index, which bare images lack."""
        batch = self._batch(images)
        out, state = self.stages.stage1(batch)
        est = [Pose(float(h), float(p)) for h, p in zip(out["height"], out["pitch"])]
        if not self.stage1_lanes:
            use = poses if poses is not None else est
            out = self._stage2(batch, state, [p.height_m for p in use], [p.pitch_rad for p in use])
        return [self._lanes(out, b) for b in range(len(images))], est


class CLGoStage1Detector(CLGoDetector):
    """``clgo-stage1``: stage 1's auxiliary lanes, pose-free end to end (no IPM)."""

    name = "clgo-stage1"

    def __init__(self, weights: str | None = None, threads: int | None = None, min_prob: float = 0.0,
                 layout: str = "fused-cl", runtime: str = "auto"):
        super().__init__(weights, threads, min_prob, stage1_lanes=True, layout=layout, runtime=runtime)


def clgo(**kwargs) -> CLGoDetector:
    """The ``clgo`` factory (kept for code that imports it; the registry names the class)."""
    return CLGoDetector(**kwargs)
