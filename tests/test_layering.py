"""Dependencies flow one way (docs/architecture.md):

* ``clgo_env`` imports nothing from ``perception``, ``agents``, ``scenarios`` or ``run_eval``;
* the detectors, the CLGo model and its losses import only ``clgo_env.geometry`` (the camera
  model) and ``clgo_env.atomic`` (atomic file writes) from the env;
  perception's offline CLIs (``benchmark``, CLGo's ``train`` and its ``data`` stream) may also
  use ``clgo_env.dataset`` / ``clgo_env.env``;
* ``agents`` use ``perception``'s types only; nothing below ``evaluation`` imports it, and no
  package imports ``run_eval``;
* and there is no import cycle between modules.
Imports inside functions count too."""
import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("clgo_env", "perception", "agents", "scenarios", "evaluation")


def module_name(path: Path) -> str:
    rel = path.relative_to(ROOT).with_suffix("")
    parts = list(rel.parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def imports_of(path: Path) -> set[str]:
    """Absolute names of every module ``path`` imports (relative imports resolved)."""
    tree = ast.parse(path.read_text())
    me = module_name(path)
    package = me if path.name == "__init__.py" else me.rpartition(".")[0]
    out = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")
                base = base[: len(base) - node.level + 1]
                mod = ".".join(base + ([node.module] if node.module else []))
            else:
                mod = node.module or ""
            out.add(mod)
            for a in node.names:  # "from . import x" may import a submodule
                out.add(f"{mod}.{a.name}")
    return out


def project_modules() -> dict[str, set[str]]:
    mods = {}
    for pkg in PACKAGES:
        for path in (ROOT / pkg).rglob("*.py"):
            mods[module_name(path)] = imports_of(path)
    mods["run_eval"] = imports_of(ROOT / "run_eval.py")
    known = set(mods)
    return {m: {i for i in imps if i in known} for m, imps in mods.items()}


GRAPH = project_modules()
DETECTOR_SIDE = [m for m in GRAPH if m in ("perception.oracle", "perception.ipm_classic", "perception.detector")
                 or (m.startswith("perception.clgo.") and m.rpartition(".")[2] in
                     ("model", "losses", "matcher", "backbone", "transformer", "detector", "checkpoint"))]


@pytest.mark.parametrize("module", sorted(m for m in GRAPH if m.startswith("clgo_env")))
def test_the_env_imports_nothing_above_it(module):
    bad = {i for i in GRAPH[module] if i.split(".")[0] in ("perception", "agents", "scenarios", "evaluation", "run_eval")}
    assert not bad, f"{module} imports {sorted(bad)}"


@pytest.mark.parametrize("module", sorted(DETECTOR_SIDE))
def test_detectors_and_model_use_only_the_camera_model_of_the_env(module):
    bad = {i for i in GRAPH[module] if i.startswith("clgo_env") and i not in ("clgo_env", "clgo_env.geometry", "clgo_env.atomic")}
    assert not bad, f"{module} imports {sorted(bad)}"


def test_nobody_imports_run_eval_and_only_run_eval_imports_evaluation():
    assert not [m for m, imps in GRAPH.items() if "run_eval" in imps]
    users = {m for m, imps in GRAPH.items() if any(i.startswith("evaluation") for i in imps)}
    assert {m for m in users if not m.startswith("evaluation")} <= {"run_eval"}


@pytest.mark.parametrize("module", sorted(m for m in GRAPH if m.startswith(("perception", "scenarios"))))
def test_perception_and_scenarios_import_nothing_above_them(module):
    """The middle layer: perception and the scenario files import neither agents nor evaluation
    (the tools that drive the env with an agent live in evaluation/)."""
    bad = {i for i in GRAPH[module] if i.split(".")[0] in ("agents", "evaluation", "run_eval")}
    assert not bad, f"{module} imports {sorted(bad)}"


def test_agents_use_only_perception_types():
    for m, imps in GRAPH.items():
        if m.startswith("agents"):
            # the road-model filter and the lane geometry are perception's (one filter for the agents and the
            # lane tracker)
            bad = {i for i in imps if i.startswith("perception")
                   and i not in ("perception.detector", "perception.plugins", "perception.road_model",
                                "perception.centreline")}
            assert not bad, f"{m} imports {sorted(bad)}"


def test_no_import_cycle():
    def parents(m):  # importing a.b.c runs a and a.b
        parts = m.split(".")
        return {".".join(parts[:k]) for k in range(1, len(parts))}

    graph = {m: {i for i in imps if i != m} | {p for i in imps for p in parents(i) if p in GRAPH and p != m}
             for m, imps in GRAPH.items()}
    # a package's __init__ importing its own submodules is not a cycle through the package
    for m in graph:
        graph[m] = {i for i in graph[m] if not (m.startswith(i + "."))}
    state, stack = {}, []

    def visit(m):
        state[m] = "open"
        stack.append(m)
        for n in sorted(graph[m]):
            if state.get(n) == "open":
                cycle = stack[stack.index(n):] + [n]
                raise AssertionError(f"import cycle: {' -> '.join(cycle)}")
            if n not in state:
                visit(n)
        stack.pop()
        state[m] = "done"

    for m in sorted(graph):
        if m not in state:
            visit(m)
