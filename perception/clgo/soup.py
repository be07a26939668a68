"""A weight average ("model soup") of CLGo runs fine-tuned from the same weights.

    python -m perception.clgo.soup runs/a/checkpoint.pt runs/b/checkpoint.pt --out runs/cand_soup.pt [--shares 1,1]
    python -m perception.clgo.soup runs/a/checkpoint.pt --out runs/a.pt --mirror-tta on   # one file: a copy

``--mirror-tta on|off`` writes into the soup's config how the ``clgo`` detector runs it by default
(``mirror_tta``, :mod:`perception.clgo.tta`: for weights trained on mirrored views); without it
the first input's setting is kept.

Fine-tunes that start from one set of weights and differ in their seed (and, mildly, their
objective) stay in one basin of the loss, and their parameter-wise average is usually at least as
accurate as each of them, with the noise of any one run's last steps averaged out (Wortsman et
al., 2022, "Model soups"). The average is taken in float64 over the training checkpoints' float32
parameters (or shipped fp16 files) and written as shipped weights (fp16 + config). Every input
must have the same CLGo config; integer buffers (batch-norm step counters) are taken from the first
input. Parameters that are equal in every input (a stage the runs froze) come out unchanged.
"""
from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

import torch

from perception.cli import input_errors, main_status

from .checkpoint import FORMAT, _atomic_save, _check_config, _read
from .model import CLGoConfig


def parse_shares(text: str, n: int) -> list[float]:
    """``'1,1,2'`` -> normalised shares for ``n`` inputs; ``''`` -> equal shares."""
    if not text:
        return [1.0 / n] * n
    try:
        shares = [float(s) for s in text.split(",")]
    except ValueError:
        raise ValueError(f"--shares {text!r}: expected comma-separated numbers, e.g. 1,1,2") from None
    if len(shares) != n:
        raise ValueError(f"--shares {text!r}: {len(shares)} shares for {n} weights files (one each)")
    if not all(math.isfinite(s) and s >= 0 for s in shares) or sum(shares) <= 0:
        raise ValueError(f"--shares {text!r}: expected finite shares >= 0 with a positive sum")
    total = sum(shares)
    return [s / total for s in shares]


def average(paths: list[str | Path], shares: list[float] | None = None, mirror_tta: bool | None = None) -> dict:
    """The share-weighted average of the weights files or training checkpoints ``paths`` (one:
    a copy): a shipped-weights dict (fp16 floats, the first input's config, with ``mirror_tta``
    set where it is given)."""
    if not paths:
        raise ValueError("a soup needs at least one weights file")
    shares = shares or parse_shares("", len(paths))
    states = [_read(Path(p)) for p in paths]
    ref_cfg = CLGoConfig.from_dict(states[0]["config"])
    for p, s in zip(paths[1:], states[1:]):
        _check_config(s, ref_cfg, Path(p))  # the same refusal as loading a checkpoint into another config
        if set(s["model"]) != set(states[0]["model"]):
            raise ValueError(f"{p}: other parameters than {paths[0]}; cannot average")
    out = {}
    for k, v0 in states[0]["model"].items():
        if not v0.is_floating_point():
            out[k] = v0.clone()
            continue
        acc = torch.zeros(v0.shape, dtype=torch.float64)
        for w, s in zip(shares, states):
            if s["model"][k].shape != v0.shape:
                raise ValueError(f"{k}: shape {tuple(s['model'][k].shape)} vs {tuple(v0.shape)}; cannot average")
            acc += w * s["model"][k].double()
        out[k] = acc.half()
    config = ref_cfg.to_dict()
    if mirror_tta is not None:
        config["mirror_tta"] = bool(mirror_tta)
    return {"format": FORMAT, "config": config, "model": out, "step": int(states[0].get("step", 0)),
            "soup": {"inputs": [str(p) for p in paths], "shares": shares}}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m perception.clgo.soup", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("weights", nargs="+", help="weights files or training checkpoints (one: a copy)")
    p.add_argument("--out", required=True, help="the averaged weights file to write")
    p.add_argument("--shares", default="", help="comma-separated shares, one per input (default: equal)")
    p.add_argument("--mirror-tta", choices=("on", "off"), default=None,
                   help="how the clgo detector runs the soup by default (its config's mirror_tta); "
                        "default: the first input's")
    p.add_argument("--debug", action="store_true", help="tracebacks instead of one-line errors")
    a = p.parse_args(argv)

    def run() -> int:
        with input_errors(a.debug):
            tta = None if a.mirror_tta is None else a.mirror_tta == "on"
            state = average(a.weights, parse_shares(a.shares, len(a.weights)), tta)
            Path(a.out).parent.mkdir(parents=True, exist_ok=True)
            _atomic_save(state, Path(a.out))
        print(f"wrote {a.out}: {len(a.weights)} weights files, shares "
              + ", ".join(f"{s:.3f}" for s in state["soup"]["shares"])
              + f"; mirror_tta {'on' if state['config'].get('mirror_tta') else 'off'}")
        return 0

    return main_status(run)


if __name__ == "__main__":
    sys.exit(main())
