"""evaluation.lateral_gain: the detected centre's gain across the lane."""
import numpy as np
import pytest

from evaluation.lateral_gain import fit, main, placements
from perception.oracle import OracleDetector
from perception.types import Lane3D


class _Shrunk(OracleDetector):
    """The oracle's lanes with X scaled: a detector whose centre follows the car at that gain."""

    def __init__(self, scale: float):
        super().__init__()
        self.scale = scale

    def detect(self, frame, pose):
        return [Lane3D(lane.points * np.array([self.scale, 1.0, 1.0]), lane.prob) for lane in super().detect(frame, pose)]


@pytest.mark.parametrize("scale", [1.0, 0.7])
def test_gain_is_the_factor_by_which_the_detected_centre_follows_the_car(scale):
    rows = placements("flat_straight", _Shrunk(scale), np.array([-0.4, 0.0, 0.4]), frames=2)
    assert [r["offset_m"] for r in rows] == [-0.4, 0.0, 0.4]
    g = fit(rows)
    assert g["gain"] == pytest.approx(scale, abs=1e-3) and g["residual_std_m"] < 1e-3
    assert g["gain_ci95"][0] <= g["gain"] <= g["gain_ci95"][1]


def test_cli_output_and_bad_input(capsys):
    assert main(["--detector", "oracle", "--offsets", "-0.2", "0.2", "0.2", "--frames", "1"]) == 0
    out = capsys.readouterr().out
    assert "gain 1.000" in out and "| +0.20 |" in out
    assert main(["--detector", "oracle", "--offsets", "0.2", "-0.2", "0.1"]) == 2
    assert "START <= STOP" in capsys.readouterr().err
    assert main(["--detector", "oracle", "--offsets", "0", "0", "0.1", "--frames", "1"]) == 2
    assert "too few frames" in capsys.readouterr().err
    assert main(["--scenario", "no_such_scenario"]) == 2
