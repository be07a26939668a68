"""The online measurement-noise estimate the pose tracker uses."""
import math

import numpy as np
import pytest

from perception.noise_estimate import MeasurementNoise, structure_fit


def test_white_noise_is_told_from_a_moving_signal():
    rng = np.random.default_rng(0)
    t = np.arange(400) * 0.05
    smooth = 0.5 * np.sin(2 * np.pi * 0.3 * t)  # a signal much larger than the noise, but slow
    z = smooth + rng.normal(0, 0.1, len(t))
    assert math.sqrt(structure_fit(z)) == pytest.approx(0.1, rel=0.1)
    steps = np.where(t > 10, 1.0, 0.0)  # a step: one jump, read as signal by the medians
    assert math.sqrt(structure_fit(steps + rng.normal(0, 0.1, len(t)))) == pytest.approx(0.1, rel=0.1)


def test_the_estimate_starts_at_its_prior_and_keeps_its_floor():
    est = MeasurementNoise(prior=[0.04, 1e-4], floor=[1e-6, 1e-8])
    assert np.allclose(est.add([0.0, 0.0]), [0.04, 1e-4])  # too few frames: the prior
    for _ in range(60):
        r = est.add([0.0, 0.0])  # a constant measurement: no noise at all, so the floor (nearly)
    assert r[0] < 0.04 * 0.1 and r[1] >= 1e-8
    est.reset()
    assert np.allclose(est.r, [0.04, 1e-4])
