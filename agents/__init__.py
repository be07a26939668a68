"""Controllers from perception output to actions, and their registry.

Built-ins: ``pure-pursuit``, ``stanley`` (on the detected ego-lane centreline), ``curve-speed``
(pure pursuit plus a target speed planned from the curvature of the detected road 20-80 m ahead)
``oracle`` (pure pursuit on the true centre line) and ``oracle-curve-speed`` (curve-speed on it). Third-party agents register in the entry-point group
``clgo_env.agents``; a ``package.module:Class`` path also works. Every agent takes
``(scenario, dt, **kwargs)`` and implements ``reset()`` and ``act(detection, obs, info) -> action``.
"""
from __future__ import annotations

from perception.plugins import LazyRegistry, entry_point_names, resolve_plugin

ENTRY_POINT_GROUP = "clgo_env.agents"
#: the built-in agents: name -> "module:class", imported when first used (they import the vehicle
#: model, and with it highway-env: checking an agent's name needs none of that)
BUILTIN = LazyRegistry("agent", {"pure-pursuit": "agents.pure_pursuit:PurePursuitAgent",
                                 "stanley": "agents.stanley:StanleyAgent", "oracle": "agents.oracle:OracleAgent",
                                 "curve-speed": "agents.curve_speed:CurveSpeedAgent",
                                 "oracle-curve-speed": "agents.oracle:OracleCurveSpeedAgent"})


def available() -> list[str]:
    return sorted(set(BUILTIN) | entry_point_names(ENTRY_POINT_GROUP))


def resolve(name: str):
    return resolve_plugin("agent", ENTRY_POINT_GROUP, name, BUILTIN)


def create(name: str, scenario=None, dt: float = 0.05, **kwargs):
    from perception.plugins import call_factory

    return call_factory("agent", name, resolve(name), scenario=scenario, dt=dt, **kwargs)
