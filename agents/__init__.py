"""Controllers from perception output to actions, and their registry.

Built-ins: ``pure-pursuit``, ``stanley`` (on the detected ego-lane centreline), ``curve-speed``
(pure pursuit plus a target speed planned from the curvature of the detected road 20-80 m ahead)
and ``oracle`` (pure pursuit on the true centre line). Third-party agents register in the entry-point group
``clgo_env.agents``; a ``package.module:Class`` path also works. Every agent takes
``(scenario, dt, **kwargs)`` and implements ``reset()`` and ``act(detection, obs, info) -> action``.
"""
from __future__ import annotations

from perception.plugins import entry_point_names, resolve_plugin

from .curve_speed import CurveSpeedAgent
from .oracle import OracleAgent
from .pure_pursuit import PurePursuitAgent
from .stanley import StanleyAgent

ENTRY_POINT_GROUP = "clgo_env.agents"
BUILTIN = {"pure-pursuit": PurePursuitAgent, "stanley": StanleyAgent, "oracle": OracleAgent,
           "curve-speed": CurveSpeedAgent}


def available() -> list[str]:
    return sorted(set(BUILTIN) | entry_point_names(ENTRY_POINT_GROUP))


def resolve(name: str):
    return resolve_plugin("agent", ENTRY_POINT_GROUP, name, BUILTIN)


def create(name: str, scenario=None, dt: float = 0.05, **kwargs):
    from perception.plugins import call_factory

    return call_factory("agent", name, resolve(name), scenario=scenario, dt=dt, **kwargs)
