"""CLGo in ONNX Runtime: the optional fast path of the ``clgo`` detector (``pip install
'clgo-env[fast]'``; ``--detector-arg runtime=onnx``, or ``runtime=auto`` where it is installed).

Each stage is exported as one graph from the uint8 camera frame on: stage 1 normalises the frame
and gives stage 1's lanes and the pose; stage 2 normalises it, makes the IPM with the pose it is
given (the grid and ``GridSample`` are in the graph) and gives stage 2's lanes. The graphs are
exported once per weights file, torch version and :data:`EXPORT_FORMAT` into a cache directory
(``$CLGO_ENV_CACHE``, default ``~/.cache/clgo-env``), written atomically so that workers starting
together cannot read half a file.

Thread pool: ``threads`` intra-op threads (default: torch's count in the calling process, which
run_eval sizes per worker), one inter-op thread, and no spin-waiting, so that an idle pool does
not burn the cores the env and torch need between frames.
"""
from __future__ import annotations

import hashlib
import importlib.util
import os
import warnings
from pathlib import Path

import numpy as np
import torch
from torch import nn

from .model import CLGo, LaneOutput

#: bump when the exported graphs change (their inputs, outputs or what they compute)
EXPORT_FORMAT = 1
RUNTIMES = ("auto", "torch", "onnx")
OPSET = 18
_LANE_OUTPUTS = ("logits", "x_coef", "z_coef", "bounds")


def onnx_available() -> bool:
    """Whether ONNX Runtime and the ONNX exporter's dependency are installed."""
    return all(importlib.util.find_spec(m) is not None for m in ("onnxruntime", "onnx"))


def resolve_runtime(runtime: str, model: CLGo) -> str:
    """``auto`` -> ``onnx`` where ONNX Runtime is installed and the model's IPM is on the image
    (the paper's variant; the features variant has no exported graph), else ``torch``."""
    if runtime not in RUNTIMES:
        raise ValueError(f"runtime must be one of {', '.join(RUNTIMES)}, got {runtime!r}")
    exportable = model.cfg.ipm_on == "image"
    if runtime == "auto":
        return "onnx" if exportable and onnx_available() else "torch"
    if runtime == "onnx":
        if not onnx_available():
            raise ValueError("runtime='onnx' needs ONNX Runtime: pip install 'clgo-env[fast]' "
                             "(or onnxruntime and onnx), or use runtime=torch")
        if not exportable:
            raise ValueError("runtime='onnx' runs the image-IPM variant only (this model has ipm_on='features'); "
                             "use runtime=torch")
    return runtime


class _Stage1Graph(nn.Module):
    def __init__(self, model: CLGo):
        super().__init__()
        self.model = model

    def forward(self, image_u8: torch.Tensor):  # [B, H, W, 3] uint8
        lanes, (h, phi), _ = self.model.stage1(self.model.normalise(image_u8.permute(0, 3, 1, 2)))
        return lanes.logits, lanes.x_coef, lanes.z_coef, lanes.bounds, h, phi


class _Stage2Graph(nn.Module):
    def __init__(self, model: CLGo):
        super().__init__()
        self.model = model

    def forward(self, image_u8: torch.Tensor, h: torch.Tensor, phi: torch.Tensor):
        lanes, _ = self.model.stage2_from(self.model.normalise(image_u8.permute(0, 3, 1, 2)), None, h, phi)
        return lanes.logits, lanes.x_coef, lanes.z_coef, lanes.bounds


def cache_dir() -> Path:
    return Path(os.environ.get("CLGO_ENV_CACHE") or Path.home() / ".cache" / "clgo-env")


def export_key(weights: str | Path) -> str:
    h = hashlib.sha256(Path(weights).read_bytes())
    h.update(f"torch {torch.__version__} format {EXPORT_FORMAT} opset {OPSET}".encode())
    return h.hexdigest()[:16]


def export(model: CLGo, directory: Path) -> tuple[Path, Path]:
    """Both stages of ``model`` as ONNX graphs in ``directory`` (``stage1.onnx``, ``stage2.onnx``),
    each written to a temporary name and renamed into place."""
    from clgo_env.atomic import atomic_path

    directory.mkdir(parents=True, exist_ok=True)
    h, w = model.cfg.image_size
    image = torch.zeros(1, h, w, 3, dtype=torch.uint8)
    pose = (torch.tensor([1.6]), torch.tensor([0.05]))
    batch = {"image": {0: "batch"}, "h": {0: "batch"}, "phi": {0: "batch"}}
    graphs = ((_Stage1Graph(model), (image,), ["image"], [*_LANE_OUTPUTS, "height", "pitch"]),
              (_Stage2Graph(model), (image, *pose), ["image", "h", "phi"], list(_LANE_OUTPUTS)))
    paths = []
    for i, (graph, args, inputs, outputs) in enumerate(graphs, start=1):
        graph.eval()  # a new wrapper is in training mode, and export restores the mode it found
        path = directory / f"stage{i}.onnx"
        with atomic_path(path) as tmp, warnings.catch_warnings():
            warnings.simplefilter("ignore")
            torch.onnx.export(graph, args, str(tmp), input_names=inputs, output_names=outputs,
                              dynamic_axes={k: v for k, v in batch.items() if k in inputs}
                              | {o: {0: "batch"} for o in outputs},
                              opset_version=OPSET, dynamo=False)
        paths.append(path)
    model.eval()
    return paths[0], paths[1]


def cached_export(model: CLGo, weights: str | Path) -> tuple[Path, Path]:
    """The graphs of ``model`` (loaded from ``weights``), exported on first use."""
    directory = cache_dir() / "onnx" / export_key(weights)
    paths = (directory / "stage1.onnx", directory / "stage2.onnx")
    if not all(p.exists() for p in paths):
        export(model, directory)
    return paths


class OnnxCLGo:
    """Both stages in ONNX Runtime sessions, with the torch model's outputs as torch tensors."""

    def __init__(self, model: CLGo, weights: str | Path, threads: int | None = None,
                 graphs: tuple[Path, Path] | None = None):
        import onnxruntime as ort

        self.cfg = model.cfg
        self.graphs = graphs or cached_export(model, weights)
        opts = ort.SessionOptions()
        opts.intra_op_num_threads = int(threads or torch.get_num_threads())
        opts.inter_op_num_threads = 1
        opts.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
        opts.add_session_config_entry("session.intra_op.allow_spinning", "0")
        opts.add_session_config_entry("session.inter_op.allow_spinning", "0")
        self.threads = opts.intra_op_num_threads
        self.sessions = [ort.InferenceSession(str(p), opts, providers=["CPUExecutionProvider"]) for p in self.graphs]

    @staticmethod
    def _lanes(arrays) -> LaneOutput:
        return LaneOutput(*(torch.from_numpy(a) for a in arrays))

    def stage1(self, images_u8: np.ndarray) -> tuple[LaneOutput, torch.Tensor, torch.Tensor]:
        """``[B, H, W, 3]`` uint8 -> (stage 1's lanes, height [B] m, pitch [B] rad)."""
        out = self.sessions[0].run(None, {"image": images_u8})
        return self._lanes(out[:4]), torch.from_numpy(out[4]), torch.from_numpy(out[5])

    def stage2(self, images_u8: np.ndarray, h: np.ndarray, phi: np.ndarray) -> LaneOutput:
        """Stage 2's lanes on the IPM of pose ``(h [B] m, phi [B] rad)``."""
        out = self.sessions[1].run(None, {"image": images_u8, "h": np.asarray(h, np.float32).reshape(-1),
                                          "phi": np.asarray(phi, np.float32).reshape(-1)})
        return self._lanes(out)
