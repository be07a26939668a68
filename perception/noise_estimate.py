"""A detector's measurement noise, estimated online from its own measurements.

A pose filter needs the variance ``r`` of the detector's white error, and that differs by an order
of magnitude between detectors (CLGo's pitch error is about 0.34 deg, a good oracle's 0.1). The
innovations of a filter cannot give it alone where the model is wrong (a bump the model does not
predict shows up as noise), so the estimate here uses the measurements only. For ``z_t = s_t + n_t``
with ``n`` white, the structure function ``D(k) = E[(z_{t+k} - z_t)^2] = 2 r + D_s(k)`` grows with
the lag ``k`` only through the signal; with the signal modelled as AR(1) plus a smooth part,
``D_s(k) = 2 s (1 - rho^k) + c k^2`` (a slow sinusoid or a ramp grows as ``k^2``), a fit of
``D(1..5)`` over ``rho`` (a grid) and non-negative ``(r, s, c)`` (NNLS) separates the two. Each ``D(k)`` is taken robustly, ``(median |z_{t+k} - z_t| / 0.6745)^2``, so the bumps
and steps that occupy a minority of the window are read as signal, not as noise.

``rho`` is kept at 0.5 and above: a signal that decorrelates within a frame or two is, for any
filter, indistinguishable from noise, and letting the fit call noise "signal" would make the
filter trust every measurement; with the bound, a rough road's fast pitch (``rho`` ~0.66 at 20 Hz)
is still read as signal. Noise that is itself correlated over seconds (a detector that reads the
road's slope as pitch) is mostly read as signal too: no filter can remove it, and the estimate
then asks for less smoothing rather than more.
"""
from __future__ import annotations

from collections import deque

import numpy as np
from scipy.optimize import nnls

LAGS = np.arange(1, 6)
RHOS = np.array([0.5, 0.6, 0.7, 0.8, 0.9, 0.95, 0.98, 0.995])
_MAD = 0.6745  # median |x| / sigma of a normal variable


def structure_model(z: np.ndarray, lags: np.ndarray = LAGS) -> tuple[float, float, float]:
    """``(r, s, rho)`` of the series ``z`` (1-D, at least ``max(lags) + 5`` values): the white
    noise's variance, and the AR(1) part's variance and coefficient, of the best fit of the robust
    structure function at ``lags`` (the smooth ``k^2`` part is fitted and left out)."""
    lags = np.asarray([k for k in lags if k + 5 <= len(z)], float)  # each lag over 5 differences at least
    d = np.array([(np.median(np.abs(z[int(k):] - z[:-int(k)])) / _MAD) ** 2 for k in lags])
    best, out = np.inf, (0.0, 0.0, float(RHOS[0]))
    for rho in RHOS:
        A = np.column_stack([np.full(len(lags), 2.0), 2.0 * (1.0 - rho ** lags), lags ** 2.0])
        x, res = nnls(A, d)
        if res < best:
            best, out = res, (float(x[0]), float(x[1]), float(rho))
    return out


def structure_fit(z: np.ndarray) -> float:
    """The white-noise variance ``r`` of the series ``z`` (1-D, at least ``max(LAGS) + 5`` values)."""
    return structure_model(z)[0]


class _Refitted:
    """A model of a vector series refitted every ``every`` frames over the last ``window`` (from
    ``min_frames`` on) and blended with its ``prior`` (a tuple of arrays) as if the prior were
    ``prior_frames`` frames; :meth:`_fit` gives the fit of the window, shaped like the prior."""

    def __init__(self, prior: tuple, floor, window: int, every: int, prior_frames: float, min_frames: int):
        self.prior = tuple(np.asarray(p, float) for p in prior)
        self.floor = np.asarray(floor, float)
        self.window, self.every, self.prior_frames, self.min_frames = window, every, prior_frames, min_frames
        self.reset()

    def reset(self) -> None:
        self.z: deque = deque(maxlen=self.window)
        self.since = 0
        self.model = tuple(p.copy() for p in self.prior)

    def _fit(self, zs: np.ndarray) -> tuple:
        raise NotImplementedError

    def _add(self, z) -> tuple:
        self.z.append(np.asarray(z, float).reshape(-1))
        self.since += 1
        n = len(self.z)
        if n >= self.min_frames and self.since >= self.every:
            self.since = 0
            w = n / (n + self.prior_frames)
            self.model = tuple((1 - w) * p + w * f for p, f in zip(self.prior, self._fit(np.array(self.z))))
        return self.model


class MeasurementNoise(_Refitted):
    """The diagonal measurement covariance of a vector measurement, learnt as frames come.

    ``prior`` is the variance vector used until frames arrive (e.g. a fitted ``R``), weighted as
    ``prior_frames`` frames; the estimate is refitted every ``every`` frames over the last
    ``window`` (one window's fit of white noise scatters by about 10 %: averaged over a drive it is
    within a few per cent), and never falls below ``floor`` (variances)."""

    def __init__(self, prior, floor, window: int = 200, every: int = 10, prior_frames: float = 5.0, min_frames: int = 20):
        super().__init__((prior,), floor, window, every, prior_frames, min_frames)

    def _fit(self, zs: np.ndarray) -> tuple:
        return (np.maximum([structure_fit(zs[:, i]) for i in range(zs.shape[1])], self.floor),)

    @property
    def r(self) -> np.ndarray:
        return self.model[0]

    def add(self, z) -> np.ndarray:
        """Record one measurement vector; returns the current variance estimate."""
        return self._add(z)[0]


#: lags long enough to tell a detector's error correlated over a second (CLGo's on hills: 0.96 from
#: frame to frame at 20 Hz) from a random walk, where the series holds no road signal
LONG_LAGS = np.array([1, 2, 3, 5, 8, 13, 20, 30, 40])


class CorrelatedNoise(_Refitted):
    """A detector's error as white noise plus an AR(1) part, learnt per component from a series in
    which nothing else moves but slowly (the ``tracked-rh`` filter's ``z``: the detector's pose
    minus the ride-height levelling's). :meth:`add` returns the variance arrays ``(r, s)`` and the
    coefficients ``rho``; ``prior`` is ``(r, s, rho)`` until frames arrive, weighted as
    ``prior_frames`` frames, refitted every ``every`` frames over the last ``window``."""

    def __init__(self, prior, floor, window: int = 200, every: int = 10, prior_frames: float = 20.0,
                 min_frames: int = 50, lags: np.ndarray = LONG_LAGS):
        self.lags = lags
        super().__init__(prior, floor, window, every, prior_frames, max(min_frames, int(max(lags)) + 5))

    def _fit(self, zs: np.ndarray) -> tuple:
        fits = np.array([structure_model(zs[:, i], self.lags) for i in range(zs.shape[1])])
        return np.maximum(fits[:, 0], self.floor), fits[:, 1], fits[:, 2]

    def add(self, z) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        return self._add(z)
