"""CLGo in ONNX Runtime: the optional fast path of the ``clgo`` detector (``pip install
'clgo-env[fast]'``; ``--detector-arg runtime=onnx``, or ``runtime=auto`` where it is installed).

Each stage is exported as one graph from the uint8 camera frame on: stage 1 normalises the frame
and gives stage 1's lanes and the pose; stage 2 normalises it, makes the IPM with the pose it is
given (the grid and ``GridSample`` are in the graph) and gives stage 2's lanes. The graphs are
exported once per weights file, torch version and :data:`EXPORT_FORMAT` into a cache directory
(``$CLGO_ENV_CACHE``, default ``~/.cache/clgo-env``), written atomically so that workers starting
together cannot read half a file. The model's config is cached beside them, so that a detector
whose graphs exist starts without importing torch at all (about half of an episode worker's
start-up); this module imports torch only to export.

Thread pool: ``threads`` intra-op threads (default: torch's count where torch is loaded, which
run_eval sizes per worker, else the cores), one inter-op thread, and no spin-waiting, so that an
idle pool does not burn the cores the env needs between frames.
"""
from __future__ import annotations

import hashlib
import importlib.util
import json
import os
import sys
import warnings
from pathlib import Path

import numpy as np

#: bump when the exported graphs change (their inputs, outputs or what they compute)
EXPORT_FORMAT = 1
RUNTIMES = ("auto", "torch", "onnx")
OPSET = 18
LANE_OUTPUTS = ("logits", "x_coef", "z_coef", "bounds")


def onnx_available() -> bool:
    """Whether ONNX Runtime and the ONNX package (the exporter's) are installed."""
    return all(importlib.util.find_spec(m) is not None for m in ("onnxruntime", "onnx"))


def check_runtime(runtime: str) -> None:
    """A clear error for an unknown runtime, or for ``onnx`` where ONNX Runtime is missing."""
    if runtime not in RUNTIMES:
        raise ValueError(f"runtime must be one of {', '.join(RUNTIMES)}, got {runtime!r}")
    if runtime == "onnx" and not onnx_available():
        raise ValueError("runtime='onnx' needs ONNX Runtime: pip install 'clgo-env[fast]' "
                         "(or onnxruntime and onnx), or use runtime=torch")


def cache_dir() -> Path:
    return Path(os.environ.get("CLGO_ENV_CACHE") or Path.home() / ".cache" / "clgo-env")


def _torch_version() -> str:
    """torch's version from its distribution metadata (without importing it)."""
    from importlib import metadata

    try:
        return metadata.version("torch")
    except metadata.PackageNotFoundError:
        return "none"


def export_key(weights: str | Path) -> str:
    """The cache key of a weights file's graphs: its contents, the exporter's version, the format."""
    h = hashlib.sha256(Path(weights).read_bytes())
    h.update(f"torch {_torch_version()} format {EXPORT_FORMAT} opset {OPSET}".encode())
    return h.hexdigest()[:16]


def _graph_modules():
    """The two stages as export wrappers (torch is imported here, when a model is exported)."""
    from torch import nn

    class Stage1Graph(nn.Module):
        def __init__(self, model):
            super().__init__()
            self.model = model

        def forward(self, image_u8):  # [B, H, W, 3] uint8
            lanes, (h, phi), _ = self.model.stage1(self.model.normalise(image_u8.permute(0, 3, 1, 2)))
            return lanes.logits, lanes.x_coef, lanes.z_coef, lanes.bounds, h, phi

    class Stage2Graph(nn.Module):
        def __init__(self, model):
            super().__init__()
            self.model = model

        def forward(self, image_u8, h, phi):
            lanes, _ = self.model.stage2_from(self.model.normalise(image_u8.permute(0, 3, 1, 2)), None, h, phi)
            return lanes.logits, lanes.x_coef, lanes.z_coef, lanes.bounds

    return Stage1Graph, Stage2Graph


def export(model, directory: Path) -> tuple[Path, Path]:
    """Both stages of ``model`` (a :class:`~perception.clgo.model.CLGo`, image-IPM variant) as ONNX
    graphs in ``directory`` (``stage1.onnx``, ``stage2.onnx``), each written to a temporary name
    and renamed into place."""
    import torch

    from clgo_env.atomic import atomic_path

    directory.mkdir(parents=True, exist_ok=True)
    h, w = model.cfg.image_size
    image = torch.zeros(1, h, w, 3, dtype=torch.uint8)
    pose = (torch.tensor([1.6]), torch.tensor([0.05]))
    batch = {"image": {0: "batch"}, "h": {0: "batch"}, "phi": {0: "batch"}}
    stage1, stage2 = _graph_modules()
    graphs = ((stage1(model), (image,), ["image"], [*LANE_OUTPUTS, "height", "pitch"]),
              (stage2(model), (image, *pose), ["image", "h", "phi"], list(LANE_OUTPUTS)))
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


def prepare(weights: str | Path) -> tuple[tuple[Path, Path], dict] | None:
    """The graphs and the model config of ``weights``, exported on first use (the config is
    written last: its presence says the graphs are complete); ``None`` for a model that has no
    graphs (``ipm_on='features'``). Bad weights files raise the loader's clear errors."""
    from clgo_env.atomic import atomic_write_text

    weights = Path(weights)
    if not weights.is_file():
        from .checkpoint import load_model

        load_model(weights)  # raises the loader's "not found" error
    directory = cache_dir() / "onnx" / export_key(weights)
    graphs = (directory / "stage1.onnx", directory / "stage2.onnx")
    config = directory / "config.json"
    if config.exists() and all(p.exists() for p in graphs):
        return graphs, json.loads(config.read_text())
    from .checkpoint import load_model

    model = load_model(weights)
    if model.cfg.ipm_on != "image":
        return None
    export(model, directory)
    atomic_write_text(config, json.dumps(model.cfg.to_dict()))
    return graphs, model.cfg.to_dict()


def default_threads() -> int:
    """torch's thread count where torch is loaded, else ``OMP_NUM_THREADS`` (what run_eval's
    workers set), else the cores."""
    torch = sys.modules.get("torch")
    if torch is not None:
        return torch.get_num_threads()
    return int(os.environ.get("OMP_NUM_THREADS") or 0) or (os.cpu_count() or 1)


class OnnxCLGo:
    """Both stages in ONNX Runtime sessions; outputs as NumPy arrays: the ``[B, M, ...]`` lane
    arrays under the names of :data:`LANE_OUTPUTS`, stage 1 also ``height`` [m] and ``pitch``
    [rad] ``[B]``.

    The graphs' batch axis is symbolic. A batch of one frame (the closed loop's every call) runs on
    sessions with that axis fixed to 1 (``add_free_dimension_override_by_name``): ONNX Runtime
    then folds the graphs' shape arithmetic (about 300 small Shape/Gather/Concat/Reshape nodes a
    frame, mostly the transformer's) into constants, the same outputs for about 1 ms less a stage
    (``benchmarks/clgo_speed.py``). Other batch sizes run on sessions of the symbolic graphs,
    made on first use."""

    def __init__(self, graphs: tuple[Path, Path], threads: int | None = None):
        self.graphs = tuple(graphs)
        self.threads = int(threads or default_threads())
        self.sessions = self._sessions(batch=1)
        self._any_batch = None

    def _sessions(self, batch: int | None) -> list:
        import onnxruntime as ort

        opts = ort.SessionOptions()
        opts.intra_op_num_threads = self.threads
        opts.inter_op_num_threads = 1
        opts.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
        opts.add_session_config_entry("session.intra_op.allow_spinning", "0")
        opts.add_session_config_entry("session.inter_op.allow_spinning", "0")
        if batch is not None:
            opts.add_free_dimension_override_by_name("batch", batch)
        return [ort.InferenceSession(str(p), opts, providers=["CPUExecutionProvider"]) for p in self.graphs]

    def _for(self, n: int) -> list:
        if n == 1:
            return self.sessions
        if self._any_batch is None:
            self._any_batch = self._sessions(batch=None)
        return self._any_batch

    def stage1(self, images_u8: np.ndarray) -> dict:
        """``[B, H, W, 3]`` uint8 frames -> stage 1's lanes and pose."""
        out = self._for(len(images_u8))[0].run(None, {"image": images_u8})
        return dict(zip((*LANE_OUTPUTS, "height", "pitch"), out))

    def stage2(self, images_u8: np.ndarray, h, phi) -> dict:
        """Stage 2's lanes on the IPM of pose ``(h [B] m, phi [B] rad)``."""
        out = self._for(len(images_u8))[1].run(None, {"image": images_u8, "h": np.asarray(h, np.float32).reshape(-1),
                                                      "phi": np.asarray(phi, np.float32).reshape(-1)})
        return dict(zip(LANE_OUTPUTS, out))
