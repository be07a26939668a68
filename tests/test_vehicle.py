"""Pitch behaviours of the pymunk suspension model (loose physical bounds)."""
import math

import numpy as np

from clgo_env.elevation import Bump, ElevationConfig
from clgo_env.road import Piece, Road, RoadConfig
from clgo_env.vehicle import Vehicle


def drive(road, s0, v0, accel, seconds, dt=0.01):
    veh = Vehicle(road)
    st = veh.reset(s0, 0.0, v0)
    trace = []
    for _ in range(int(seconds / dt)):
        st = veh.step(dt, 0.0, accel)
        trace.append((st.s, math.degrees(st.cam_pitch), st.cam_height))
    return veh, np.array(trace)


FLAT = Road(RoadConfig(pieces=(Piece(2000.0),)))
MOUNT = math.degrees(Vehicle(FLAT).p.mount_pitch_rad)


def test_braking_dips_the_nose_and_accelerating_lifts_it():
    _, brake = drive(FLAT, 10, 20.0, -6.0, 2.0)
    assert brake[-50:, 1].mean() - MOUNT >= 1.0
    _, acc = drive(FLAT, 10, 5.0, 3.0, 2.0)
    assert acc[-50:, 1].mean() < MOUNT - 0.3


def test_smooth_flat_road_keeps_the_mount_pitch():
    _, tr = drive(FLAT, 10, 20.0, 0.0, 5.0)
    assert np.abs(tr[:, 1] - MOUNT).max() <= 0.1


def test_speed_bump_rings_then_decays_within_two_seconds():
    road = Road(RoadConfig(pieces=(Piece(2000.0),), elevation=ElevationConfig(bumps=(Bump(100.0, 0.07, 0.9),))))
    _, tr = drive(road, 80.0, 10.0, 0.0, 6.0)
    dev = np.abs(tr[:, 1] - MOUNT)
    hit = int(np.argmax(tr[:, 0] > 100.0 - 1.2))  # the front wheel reaches the bump
    assert dev[hit:hit + 100].max() > 0.5  # the bump excites the pitch
    after = hit + int((2.0 + 0.4) / 0.01)  # both axles over it, plus 2 s
    assert dev[after:].max() < 0.1
