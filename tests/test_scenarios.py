"""Scenario files: every built-in loads; malformed files give errors naming file, key, expectation."""
import pytest

import scenarios
from scenarios import ScenarioError, load

GOOD = '''
name = "t"
seed = 1
duration_s = 10.0
[road]
n_lanes = 3
pieces = [{ length_m = 600.0 }]
[ego]
lane = 1
speed_profile = [[0.0, 20.0]]
'''


def test_builtins_load():
    names = scenarios.list_scenarios()
    for required in ("flat_straight", "highway_curves", "rolling_hills", "speed_bumps", "rough_road",
                     "hard_accel_brake", "mixed"):
        assert required in names
    for n in names:
        sc = load(n)
        assert sc.name == n and sc.duration_s > 0


@pytest.mark.parametrize("change, message", [
    (("seed = 1", "seed = 1\ncolour = 3"), "unknown key 'colour'"),
    (("n_lanes = 3", "n_lanes = 9"), "road.n_lanes: expected an integer in [2, 5]"),
    (("n_lanes = 3", "n_lanes = \"three\""), "road.n_lanes: expected an integer"),
    (("[[0.0, 20.0]]", "[[0.0, 90.0]]"), "ego.speed_profile[0]"),
    (("[[0.0, 20.0]]", "[]"), "ego.speed_profile: expected a non-empty list"),
    (("[[0.0, 20.0]]", "[[5.0, 20.0], [1.0, 10.0]]"), "times strictly increasing"),
    (("lane = 1", "lane = 4"), "ego.lane: expected an integer in [0, 2]"),
    (("{ length_m = 600.0 }", "{ length_m = 600.0, radius_m = 5.0 }"), "radius_m"),
    (("{ length_m = 600.0 }", "{ length_m = 600.0, bend = 1 }"), "unknown key road.pieces[0].'bend'"),
    (("{ length_m = 600.0 }", "{ length_m = 100.0 }"), "road.pieces: expected a road at least"),
    (("duration_s = 10.0", "duration_s = -1.0"), "scenario.duration_s"),
    (("[ego]", "[elevation]\nbumps = [{ s_m = 50.0, height_m = 0.9 }]\n[ego]"), "elevation.bumps[0].height_m"),
    (("[ego]", "[appearance]\nlighting = \"disco\"\n[ego]"), "appearance.lighting: expected one of"),
    (("name = \"t\"", "name = \"\""), "name: expected a non-empty string"),
    (("[road]", "[roads]"), "unknown key 'roads'"),
    (("seed = 1", "seed = 1\n[road"), "not valid TOML"),
])
def test_malformed_scenarios_name_file_key_and_expectation(tmp_path, change, message):
    f = tmp_path / "bad.toml"
    f.write_text(GOOD.replace(*change, 1))
    with pytest.raises(ScenarioError) as e:
        load(f)
    assert str(f) in str(e.value)
    assert message in str(e.value)


def test_missing_required_and_unknown_name(tmp_path):
    f = tmp_path / "bad.toml"
    f.write_text(GOOD.replace("[ego]\nlane = 1\nspeed_profile = [[0.0, 20.0]]\n", ""))
    with pytest.raises(ScenarioError, match="missing required key 'ego'"):
        load(f)
    with pytest.raises(ScenarioError, match="unknown scenario 'atlantis'"):
        load("atlantis")
