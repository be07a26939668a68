"""Training checkpoints (exact resume) and the shipped weights file, with clear errors."""
from __future__ import annotations

from pathlib import Path

import torch

from clgo_env.atomic import atomic_path

from .model import CLGo, CLGoConfig

FORMAT = "clgo-weights-v1"
DEFAULT_WEIGHTS = Path(__file__).parent / "weights" / "clgo.pt"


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


def _check_config(state: dict, cfg: CLGoConfig, path: Path) -> None:
    # a field missing from an older checkpoint had its (paper) default then
    saved = CLGoConfig.from_dict(state["config"]).to_dict()
    mine = cfg.to_dict()
    diff = {k: (saved.get(k), v) for k, v in mine.items() if saved.get(k) != v}
    if diff:
        detail = ", ".join(f"{k}: checkpoint {a!r} vs expected {b!r}" for k, (a, b) in diff.items())
        raise ValueError(f"{path}: checkpoint is from another CLGo config ({detail})")
