"""Training checkpoints (exact resume) and the shipped weights file, with clear errors; starting a
model from other weights (:func:`load_init`) and merging two runs' stages (:func:`export_merged`)."""
from __future__ import annotations

from pathlib import Path

import torch

from clgo_env.atomic import atomic_path

from .model import CLGo, CLGoConfig, legendre_to_monomial

FORMAT = "clgo-weights-v1"
from .lanes import DEFAULT_WEIGHTS  # noqa: E402,F401  (one definition, torch-free)


def _atomic_save(obj, path: Path) -> None:
    with atomic_path(path) as tmp:
        torch.save(obj, tmp)


def save_training(path: Path, model, opt, sched, step: int, args: dict) -> None:
    _atomic_save({"format": "clgo-train-v1", "step": step, "model": model.state_dict(), "opt": opt.state_dict(),
                  "sched": sched.state_dict(), "config": model.cfg.to_dict(), "args": args,
                  "torch_rng": torch.get_rng_state()}, path)


def load_training(path: Path, model, opt, sched) -> dict:
    state = _read(path)
    _check_config(state, model.cfg, path)
    model.load_state_dict(state["model"])
    opt.load_state_dict(state["opt"])
    sched.load_state_dict(state["sched"])
    torch.set_rng_state(state["torch_rng"])
    return state


def export_weights(ckpt: Path, dest: Path) -> Path:
    """fp16 weights + config: what ships under ``perception/clgo/weights/``."""
    state = _read(ckpt)
    dest.parent.mkdir(parents=True, exist_ok=True)
    weights = {k: (v.half() if v.is_floating_point() else v) for k, v in state["model"].items()}
    _atomic_save({"format": FORMAT, "config": state["config"], "model": weights, "step": state["step"]}, dest)
    return dest


def load_model(path: Path | str | None = None, config: CLGoConfig | None = None) -> CLGo:
    """A CLGo in eval mode from a weights file (default: the shipped one)."""
    path = Path(path) if path else DEFAULT_WEIGHTS
    state = _read(path)
    if state.get("format") not in (FORMAT, "clgo-train-v1"):
        raise ValueError(f"{path}: not a CLGo weights file (format {state.get('format')!r}, expected {FORMAT!r})")
    cfg = config or CLGoConfig.from_dict(state["config"])
    _check_config(state, cfg, path)
    model = CLGo(cfg)
    try:
        model.load_state_dict({k: v.float() if v.is_floating_point() else v for k, v in state["model"].items()})
    except RuntimeError as e:
        raise ValueError(f"{path}: weights do not fit the CLGo config: {str(e).splitlines()[0]}") from None
    return model.eval()


def _read(path: Path) -> dict:
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"CLGo checkpoint not found: {path} (train one with `python -m perception.clgo.train`)")
    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as e:  # torch raises several types for truncated/garbled files
        raise ValueError(f"{path}: corrupt or unreadable CLGo checkpoint ({_reason(e)})") from None
    if not isinstance(state, dict) or "model" not in state or "config" not in state:
        raise ValueError(f"{path}: not a CLGo checkpoint (expected a dict with 'model' and 'config')")
    return state


def _reason(e: Exception) -> str:
    """The first line of torch's complaint, without its advice to unpickle untrusted files."""
    if isinstance(e, (EOFError, RuntimeError)) and not str(e).strip():
        return f"{type(e).__name__}: empty or truncated file"
    line = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
    if "weights_only" in str(e) or "pickle" in str(e).lower():
        line = "not a PyTorch archive of tensors (truncated, garbled or another kind of file)"
    elif isinstance(e, (OSError, RuntimeError)):
        line = "truncated or corrupt archive"
    return f"{type(e).__name__}: {line[:160]}"


#: config fields that say how the detector runs the weights, not what the network is: weights
#: that differ in them load into each other and average together
INFERENCE_FIELDS = ("mirror_tta",)


def _check_config(state: dict, cfg: CLGoConfig, path: Path) -> None:
    # a field missing from an older checkpoint had its (paper) default then
    saved = CLGoConfig.from_dict(state["config"]).to_dict()
    mine = cfg.to_dict()
    diff = {k: (saved.get(k), v) for k, v in mine.items() if saved.get(k) != v and k not in INFERENCE_FIELDS}
    if diff:
        detail = ", ".join(f"{k}: checkpoint {a!r} vs expected {b!r}" for k, (a, b) in diff.items())
        raise ValueError(f"{path}: checkpoint is from another CLGo config ({detail})")


# ---------------------------------------------------------------------------------------------
# Starting from other weights, and merging the stages of two runs
# ---------------------------------------------------------------------------------------------
#: the lane head's last regression layer (``LaneHead.reg``'s output Linear): its outputs are the
#: polynomial coefficients, which another basis maps linearly
LANE_REGRESSION_OUT = "lanes.reg.4"
#: each query's learned lateral offset (``LaneHead.x_anchor``), absent from configs without anchors
QUERY_ANCHORS = "lanes.x_anchor"
#: config fields that only stage 1 reads: two runs that differ only there can be merged
STAGE1_ONLY_CONFIG = ("pose_rows",)


def load_init(model: CLGo, path: str) -> None:
    """Weights from ``path`` into ``model``, keeping what the model computes where configs differ:
    lane heads of another polynomial basis are converted exactly, and query anchors that the source
    lacks start at 0. Parameters the source lacks or that changed shape keep their initialisation."""
    state = torch.load(path, map_location="cpu", weights_only=True)
    src_cfg = CLGoConfig.from_dict(state["config"])
    weights = {k: v.float() if v.is_floating_point() else v for k, v in state["model"].items()}
    dst_cfg = model.cfg
    n = dst_cfg.degree + 1
    if src_cfg.poly_basis != dst_cfg.poly_basis:
        M = legendre_to_monomial(dst_cfg.degree).double()
        # outputs o (source basis) -> o' with o' @ M = o (legendre dst) or o' = o @ M (monomial dst)
        T = torch.linalg.inv(M) if dst_cfg.poly_basis == "legendre" else M
        for stage in ("stage1", "stage2"):
            for part in ("weight", "bias"):
                k = f"{stage}.{LANE_REGRESSION_OUT}.{part}"
                if k in weights:
                    w = weights[k].double()
                    for sl in (slice(0, n), slice(n, 2 * n)):
                        w[sl] = (T.T @ w[sl].reshape(n, -1)).reshape(w[sl].shape)
                    weights[k] = w.float()
    own = model.state_dict()
    for stage in ("stage1", "stage2"):
        k = f"{stage}.{QUERY_ANCHORS}"
        if k in own and k not in weights:
            weights[k] = torch.zeros_like(own[k])
    fit = {k: v for k, v in weights.items() if k in own and own[k].shape == v.shape}
    model.load_state_dict(fit, strict=False)


def export_merged(stage1_ckpt: Path, stage2_ckpt: Path, dest: Path) -> Path:
    """fp16 weights with stage 1 from one training checkpoint and stage 2 from another. Their
    configs are compared as the model reads them (a field an older checkpoint lacks had its
    default) and only where stage 2 is concerned; the merged file carries stage 1's config."""
    state = torch.load(stage1_ckpt, map_location="cpu", weights_only=True)
    s2 = torch.load(stage2_ckpt, map_location="cpu", weights_only=True)
    c1, c2 = (CLGoConfig.from_dict(c["config"]).to_dict() for c in (state, s2))
    diff = sorted(k for k in c1 if k not in STAGE1_ONLY_CONFIG and c1[k] != c2[k])
    if diff:
        raise ValueError(f"{Path(stage2_ckpt).parent}: another CLGo config than {Path(stage1_ckpt).parent} "
                         f"({', '.join(diff)}); cannot merge stage 2")
    state["config"] = c1
    state["model"] = {k: (s2["model"][k] if k.startswith("stage2.") else v) for k, v in state["model"].items()}
    tmp = Path(dest).with_suffix(".merge.tmp")
    torch.save(state, tmp)
    try:
        return export_weights(tmp, Path(dest))
    finally:
        tmp.unlink(missing_ok=True)
