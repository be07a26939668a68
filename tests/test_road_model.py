"""The road model the agents plan from, and agents that a small input error cannot throw."""
import math

import numpy as np
import pytest

import agents
from perception.centreline import clean_line
from perception.road_model import RoadModel
from perception.types import Detection, Lane3D


def bend(y, start=30.0, radius=150.0, x0=0.0, heading=0.0):
    """A centre line: straight to ``start``, then a circle bending right of ``radius``."""
    y = np.asarray(y, float)
    return x0 + heading * y + np.where(y > start, radius - np.sqrt(np.maximum(radius ** 2 - (y - start) ** 2, 0)), 0)


def test_the_model_holds_a_bend_that_starts_inside_its_range():
    m = RoadModel()
    y = np.arange(3.0, 100.0, 1.0)
    for _ in range(20):  # a parked car seeing the same road: the estimate converges
        m.predict(0.0, 0.0)
        assert m.update(y, bend(y))
    assert np.max(np.abs(m.x_at(y[y < 60]) - bend(y[y < 60]))) < 0.05
    assert abs(m.curvature_at(10.0)) < 1e-3  # straight where it is straight
    assert m.curvature_at(70.0) == pytest.approx(1 / 150, rel=0.2)  # the bend where it is


def test_the_prediction_follows_the_cars_motion():
    """Drive 1.5 m per frame straight along a straight road seen with a heading error: after each
    prediction the model already knows where the road is."""
    m = RoadModel()
    y = np.arange(3.0, 100.0, 2.0)
    psi, x0 = 0.02, 0.3
    m.update(y, x0 + psi * y)
    for k in range(1, 10):
        m.predict(1.5, 0.0)
        expected = x0 + psi * (1.5 * k) + psi * y  # the road moved towards the car's right
        assert np.max(np.abs(m.x_at(y[:10]) - expected[:10])) < 0.03
        m.update(y, expected)
    # a yaw to the left turns the road to the right in the car's frame
    before = m.x_at(20.0)
    m.predict(0.0, 0.01)
    assert m.x_at(20.0) - before == pytest.approx(0.2, abs=1e-6)


def test_a_wild_point_is_gated_and_the_line_is_used_up_to_it():
    m = RoadModel()
    y = np.arange(3.0, 100.0, 2.0)
    for _ in range(5):
        m.update(y, np.zeros_like(y))
    x = np.zeros_like(y)
    x[y > 60] = 40.0  # a line that leaves the road at 60 m
    m.update(y, x)
    assert m.rejected == (y > 60).sum() and m.accepted == (y <= 60).sum()
    assert abs(m.x_at(80.0)) < 0.1


def test_clean_line_cuts_a_line_at_its_first_implausible_point():
    y = np.arange(3.0, 60.0, 1.0)
    line = np.column_stack([np.full_like(y, -1.75), y, np.zeros_like(y)])
    wild = np.vstack([line, [[28000.0, 420000.0, 0.0]]])  # one point lifted near the horizon
    assert len(clean_line(wild)) == len(line)
    backwards = line.copy()
    backwards[30:, 1] -= 40.0  # out of order in Y
    assert len(clean_line(backwards)) == 30
    assert len(clean_line(line[::-1])) == len(line)  # listed far to near: reversed, kept


def _lanes(extra=None):
    y = np.arange(5.0, 90.0, 1.0)
    left = np.column_stack([np.full_like(y, -1.75) + 0.002 * y, y, np.zeros_like(y)])
    right = np.column_stack([np.full_like(y, 1.75) + 0.002 * y, y, np.zeros_like(y)])
    if extra is not None:
        left = np.vstack([left, extra])
    return [Lane3D(left, 1.0), Lane3D(right, 1.0)]


@pytest.mark.parametrize("name", ["pure-pursuit", "stanley", "curve-speed"])
def test_one_wild_far_point_does_not_steer_the_agent(name):
    obs = {"speed": np.array([25.0], np.float32)}
    info = {"t": 0.0}
    steer = {}
    for label, extra in (("clean", None), ("wild", [[28000.0, 420000.0, 0.0]]), ("near-wild", [[9.0, 95.0, 0.0]])):
        ag = agents.create(name, dt=0.05)
        ag.reset()
        for _ in range(10):
            a = ag.act(Detection(_lanes(extra), None), obs, info)
        steer[label] = float(a[0])
    assert abs(steer["wild"]) <= abs(steer["clean"]) + 1e-4
    assert abs(steer["near-wild"]) <= abs(steer["clean"]) + 1e-3


def test_the_commanded_steering_is_limited_by_speed():
    ag = agents.create("pure-pursuit", dt=0.05, filtered=False)
    y = np.arange(3.0, 60.0, 1.0)
    hard_left = [Lane3D(np.column_stack([-1.75 - 0.01 * y ** 2, y, 0 * y]), 1.0),
                 Lane3D(np.column_stack([1.75 - 0.01 * y ** 2, y, 0 * y]), 1.0)]
    for v in (28.0, 20.0):
        ag.reset()
        a = ag.act(Detection(hard_left, None), {"speed": np.array([v], np.float32)}, {})
        steer = a[0] * ag.vehicle.max_steer_rad
        limit = ag.steer_limit(v)
        assert steer == pytest.approx(limit, rel=1e-5)
        # the steady turn at that angle is at the agent's lateral-acceleration limit
        ay = v * v * math.tan(limit - ag.understeer_rad_per_mps2 * ag.max_lat_accel) / ag.wheelbase_m
        assert ay == pytest.approx(ag.max_lat_accel, rel=0.01)
    assert ag.steer_limit(2.0) == ag.vehicle.max_steer_rad  # parking speeds: the mechanical range
