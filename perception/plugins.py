"""Finding plug-ins by name: built-ins, entry points, or a ``package.module:Class`` path."""
from __future__ import annotations

import importlib
import json
from importlib import metadata


def entry_point_names(group: str) -> set[str]:
    return {ep.name for ep in metadata.entry_points(group=group)}


def resolve_plugin(kind: str, group: str, name: str, builtins: dict):
    """The factory called ``name``; clear errors for a plug-in that fails to load or an unknown name."""
    if name in builtins:
        return builtins[name]
    for ep in metadata.entry_points(group=group):
        if ep.name == name:
            try:
                return ep.load()
            except Exception as e:
                raise RuntimeError(f"{kind} plug-in {name!r} ({ep.value}) failed to load: {type(e).__name__}: {e}") from e
    if ":" in name:
        module, _, attr = name.partition(":")
        try:
            return getattr(importlib.import_module(module), attr)
        except Exception as e:
            raise RuntimeError(f"{kind} {name!r} could not be imported: {type(e).__name__}: {e}") from e
    known = sorted(set(builtins.keys()) | entry_point_names(group))
    raise KeyError(f"unknown {kind} {name!r}; available: {', '.join(known)} (or give a package.module:Class path)")


def check_kwargs(kind: str, name: str, factory, kwargs: dict) -> None:
    """A clear error naming the arguments that ``factory``'s signature does not take (factories
    with ``**kwargs`` are checked when called)."""
    import inspect

    try:
        params = inspect.signature(factory).parameters
    except (TypeError, ValueError):
        return
    if any(p.kind is p.VAR_KEYWORD for p in params.values()):
        return
    unknown = [k for k in kwargs if k not in params]
    if unknown:
        takes = [p for p in params if p not in ("self", "scenario", "dt")]
        raise ValueError(f"{kind} {name!r} takes no argument {', '.join(map(repr, unknown))}; "
                         f"it takes: {', '.join(takes) or 'none'}")


def call_factory(kind: str, name: str, factory, **kwargs):
    """``factory(**kwargs)``, with a clear error naming the argument when the factory rejects it."""
    check_kwargs(kind, name, factory, kwargs)
    try:
        return factory(**kwargs)
    except TypeError as e:
        if "argument" in str(e):
            raise ValueError(f"{kind} {name!r}: {e}") from None
        raise


def parse_kwargs(items, option: str = "--detector-arg") -> dict:
    """``["k=v", ...]`` -> dict, values parsed as JSON where they can be (``--detector-arg``)."""
    out = {}
    for it in items or []:
        k, sep, v = it.partition("=")
        if not sep or not k:
            raise ValueError(f"{option} must be key=value, got {it!r}")
        try:
            out[k] = json.loads(v)
        except json.JSONDecodeError:
            out[k] = v
    return out
