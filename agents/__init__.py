"""Controllers from perception output to actions, and their registry.

Built-ins: ``pure-pursuit``, ``stanley`` (on the detected ego-lane centreline) and ``oracle``
(pure pursuit on the true centre line). Third-party agents register in the entry-point group
``clgo_env.agents``; a ``package.module:Class`` path also works. Every agent takes
``(scenario, dt, **kwargs)`` and implements ``reset()`` and ``act(detection, obs, info) -> action``.
"""
from __future__ import annotations

import importlib
from importlib import metadata

from .oracle import OracleAgent
from .pure_pursuit import PurePursuitAgent
from .stanley import StanleyAgent

ENTRY_POINT_GROUP = "clgo_env.agents"
BUILTIN = {"pure-pursuit": PurePursuitAgent, "stanley": StanleyAgent, "oracle": OracleAgent}


def available() -> list[str]:
    return sorted(set(BUILTIN) | {ep.name for ep in metadata.entry_points(group=ENTRY_POINT_GROUP)})


def resolve(name: str):
    if name in BUILTIN:
        return BUILTIN[name]
    for ep in metadata.entry_points(group=ENTRY_POINT_GROUP):
        if ep.name == name:
            try:
                return ep.load()
            except Exception as e:
                raise RuntimeError(f"agent plug-in {name!r} ({ep.value}) failed to load: {type(e).__name__}: {e}") from e
    if ":" in name:
        module, _, attr = name.partition(":")
        try:
            return getattr(importlib.import_module(module), attr)
        except Exception as e:
            raise RuntimeError(f"agent {name!r} could not be imported: {type(e).__name__}: {e}") from e
    raise KeyError(f"unknown agent {name!r}; available: {', '.join(available())} (or a package.module:Class path)")


def create(name: str, scenario=None, dt: float = 0.05, **kwargs):
    return resolve(name)(scenario=scenario, dt=dt, **kwargs)
