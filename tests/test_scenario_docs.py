"""docs/scenarios.md against the loader: every documented key loads at its default and is refused,
with an error naming it, just past each documented bound."""
import math
import re
from pathlib import Path

import pytest

from scenarios import ScenarioError, load

DOC = Path(__file__).resolve().parents[1] / "docs" / "scenarios.md"

LIST_ENTRY = {  # a valid entry of each list, for rows that set one field of it
    "road.pieces": {"length_m": 20000.0},
    "road.markings": {},
    "elevation.hills": {"grade": 0.01, "wavelength_m": 300.0},
    "elevation.features": {"s_m": 200.0, "length_m": 100.0, "height_m": 0.5},
    "elevation.bumps": {"s_m": 200.0},
    "traffic": {"lane": 0, "s_m": 60.0, "speed_mps": 20.0},
}


def doc_rows() -> list[dict]:
    rows = []
    for line in DOC.read_text().splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if len(cells) == 6 and cells[0].startswith("`"):
            rows.append(dict(zip(("key", "type", "unit", "default", "bounds", "meaning"), cells)))
            rows[-1]["key"] = rows[-1]["key"].strip("`")
    return rows


def base() -> dict:
    return {"name": "t", "seed": 1, "duration_s": 10.0, "road": {"n_lanes": 3, "pieces": [{"length_m": 20000.0}]},
            "ego": {"lane": 1, "speed_profile": [[0.0, 20.0]]}}


def _toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, float)):
        return "nan" if isinstance(v, float) and math.isnan(v) else repr(v)
    if isinstance(v, str):
        return '"' + v + '"'
    if isinstance(v, dict):
        return "{ " + ", ".join(f"{k} = {_toml_value(x)}" for k, x in v.items()) + " }"
    return "[" + ", ".join(_toml_value(x) for x in v) + "]"


def to_toml(d: dict) -> str:
    top = [f"{k} = {_toml_value(v)}" for k, v in d.items() if not isinstance(v, dict)]
    tables = [f"[{k}]\n" + "\n".join(f"{kk} = {_toml_value(vv)}" for kk, vv in v.items())
              for k, v in d.items() if isinstance(v, dict)]
    return "\n".join(top) + "\n" + "\n".join(tables) + "\n"


def with_key(key: str, value) -> tuple[dict, str]:
    """The base scenario with ``key`` set; returns it and the key as the loader names it."""
    d = base()
    m = re.fullmatch(r"(?:(\w+)\.)?(\w+)(\[\])?(?:\.(\w+))?", key)
    section, name, is_list, field = m.groups()
    if section is None and not is_list:
        d[name] = value
        return d, f"scenario.{name}" if name not in ("name",) else name
    if is_list:
        lst = f"{section}.{name}" if section else name
        entry = dict(LIST_ENTRY[lst])
        entry[field] = value
        entries = [entry] if lst != "road.markings" else [entry] + [{}] * 3
        if section:
            d.setdefault(section, {})[name] = entries
        else:
            d[name] = entries
        return d, f"{lst}[0].{field}" if lst != "road.markings" else f"{lst}[0]"
    d.setdefault(section, {})[name] = value
    return d, f"{section}.{name}"


def _load(d: dict, tmp_path: Path):
    p = tmp_path / "s.toml"
    p.write_text(to_toml(d))
    return load(p)


ROWS = doc_rows()
NUMERIC = [r for r in ROWS if r["type"] in ("number", "integer") and re.fullmatch(r"\[[-\d.]+, [-\d.]+\]", r["bounds"])]


def test_the_table_is_there():
    assert len(ROWS) >= 40 and len(NUMERIC) >= 25


@pytest.mark.parametrize("row", [r for r in ROWS if r["default"] not in ("required", "preset", "standard", "mount", "none", "")],
                         ids=lambda r: r["key"])
def test_documented_default_loads(row, tmp_path):
    v = row["default"]
    value = int(v) if row["type"] == "integer" else float(v) if row["type"] == "number" else v
    _load(with_key(row["key"], value)[0], tmp_path)


@pytest.mark.parametrize("row", NUMERIC, ids=lambda r: r["key"])
def test_value_past_each_documented_bound_is_refused(row, tmp_path):
    lo, hi = (float(x) for x in row["bounds"].strip("[]").split(","))
    integer = row["type"] == "integer"
    for v in ((lo - 1, hi + 1) if integer else (lo - max(1e-4, 1e-3 * abs(lo)), hi + max(1e-4, 1e-3 * abs(hi)))):
        d, named = with_key(row["key"], int(v) if integer else v)
        with pytest.raises(ScenarioError) as e:
            _load(d, tmp_path)
        assert named in str(e.value), (row["key"], v, str(e.value))


#: bounds that another documented rule makes unreachable on the base scenario (the road length rule,
#: the crest/dip grade and curvature rule)
OTHER_RULES = {("road.pieces[].length_m", "lo"), ("ego.start_s_m", "hi"), ("elevation.features[].length_m", "lo"),
               ("elevation.features[].height_m", "lo"), ("elevation.features[].height_m", "hi")}


@pytest.mark.parametrize("row", NUMERIC, ids=lambda r: r["key"])
def test_value_at_each_documented_bound_loads(row, tmp_path):
    lo, hi = (float(x) for x in row["bounds"].strip("[]").split(","))
    for name, v in (("lo", lo), ("hi", hi)):
        if (row["key"], name) in OTHER_RULES:
            continue
        if row["key"] == "road.pieces[].curvature":  # 0.0333 is 1/30 rounded in the table
            v = math.copysign(1 / 30, v)
        _load(with_key(row["key"], int(v) if row["type"] == "integer" else v)[0], tmp_path)
