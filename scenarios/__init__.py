"""The built-in scenario files (``scenarios/*.toml``) and the sweep families; the loader itself
lives in :mod:`clgo_env.scenario` and is re-exported here.

    from scenarios import list_scenarios, load
    load("speed_bumps")            # a built-in, by name
    load("path/to/my_scenario.toml")
"""
from clgo_env.scenario import (  # noqa: F401  (re-exported)
    DIR,
    MAX_FEATURE_CURVATURE,
    MAX_FEATURE_GRADE,
    Scenario,
    ScenarioError,
    list_scenarios,
    load,
    resolve_path,
)
