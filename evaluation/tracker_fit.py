"""Fit the pose tracker's model and noise from simulated runs; writes ``tracker_params.json``.

    python -m evaluation.tracker_fit [--detector clgo] [--detector-arg weights=W] [--scenarios ...] [--every 2] [--out PATH]

1. Drives every given scenario (by default the built-in and the hard suite's: their braking and
   terrain; a ground-truth lateral controller and the scenario's speed profile, so the car pitches
   as it would under any agent) and records the true camera height and pitch and the acceleration
   the tyres achieved (``info["accel"]``, what the tracker is given at run time) at the policy rate.
2. Fits, per axis, ``dev_{k+1} = a dev_k + b u_{k+1}`` (``dev`` = pose minus mount, ``u_{k+1}`` the
   acceleration achieved over the step from k to k+1, which the frame k+1 reports) by least squares;
   the process noise of ``dev`` = variance of the residuals (see :func:`fit` for the level state).
3. Runs the detector's pose estimate on every ``--every``-th frame and checks whether its errors
   (after removing their mean, which a filter cannot fix) are white (:func:`fit_error`): if so,
   ``R`` = their covariance; if not (CLGo reads the road's slope as pitch for seconds), the slow
   part is written as an AR(1) state of the tracker (``error_ar1``) and ``R`` is the white rest.
"""
from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

import numpy as np
from tqdm import tqdm

from perception.tracker import PARAMS_FILE, R_FLOOR, detector_key, params_path

from .loop import drive


def simulate(names, detector, every: int):
    from clgo_env.env import LaneKeepingEnv, hold_lane
    from perception.detector import FrameInput, start_episode, traits
    from perception.pipeline import truth_from_info

    # the truth only for a detector that declares it reads it (the oracles), as the pipeline does
    reads_truth = detector is not None and traits(detector).reads_truth
    traces, errors = [], []
    for i, name in enumerate(tqdm(names, desc="simulate")):
        env = LaneKeepingEnv(name)
        rows, k, errs = [], 0, []
        errors.append(errs)
        if detector is not None:
            # each drive an episode of its own, as the pipeline makes one: a correlated noise starts
            # afresh, and a seeded detector's noise is drawn anew, not the same draw again
            start_episode(detector, i)

        def act(obs, info):
            nonlocal k
            if detector is not None and k % every == 0:
                truth = truth_from_info(info) if reads_truth else None
                est = detector.estimate_pose(FrameInput(obs["image"], truth, k))
                errs.append((est.height_m - info["cam_height"], est.pitch_rad - info["cam_pitch"]))
            rows.append((info["cam_height"] - info["mount_height"], info["cam_pitch"] - info["mount_pitch"],
                         info["accel"]))
            k += 1
            return hold_lane(env, info)

        drive(env, 0, act)
        traces.append((np.array(rows), env.dt))
    return traces, [np.array(e, float).reshape(-1, 2) for e in errors]


def regression_rows(traces, axis: int, order: int) -> tuple[np.ndarray, np.ndarray]:
    """The deviation model's regression over every trace, for ``axis`` (0 height, 1 pitch):
    ``Y = dev_{k+1}`` against ``X`` = ``[dev_k, u_{k+1}]`` (``order`` 1) or ``[dev_k, dev_{k-1},
    u_{k+1}, u_k]`` (``order`` 2); rows never span two traces."""
    X, Y = [], []
    for rows, _ in traces:
        e, u = rows[:, axis], rows[:, 2]
        n = len(e)
        lag = [e[order - 1 - j: n - 1 - j] for j in range(order)] + [u[order - j: n - j] for j in range(order)]
        X.append(np.column_stack(lag))
        Y.append(e[order:])
    return np.vstack(X), np.concatenate(Y)


def fit(traces, level_std=(0.002, math.radians(0.05))):
    """Per axis ``dev_{k+1} = a dev_k + b u_k + w`` by least squares; ``Q`` from the residuals.

    The state adds a random-walk level per axis (load, calibration drift, detector bias) with the
    given per-step standard deviation, a design choice: simulated runs carry no such drift."""
    dt = traces[0][1]
    F, B, q = np.eye(4), np.zeros((4, 1)), np.zeros(4)
    for axis in (0, 1):
        X, Y = regression_rows(traces, axis, order=1)
        (a, b), *_ = np.linalg.lstsq(X, Y, rcond=None)
        F[2 * axis + 1, 2 * axis + 1] = a
        B[2 * axis + 1, 0] = b
        q[2 * axis + 1] = np.var(Y - X @ np.array([a, b]))
        q[2 * axis] = level_std[axis] ** 2
    return dt, F, B, np.diag(q)


def fit_order2(traces) -> dict:
    """Per axis the second-order deviation model ``dev_{k+1} = a1 dev_k + a2 dev_{k-1} + b0 u_{k+1}
    + b1 u_k + w`` (:attr:`perception.tracker.TrackerParams.order2`): the suspension is a damped
    spring and the brakes build their force over a few frames, so the pitch follows a change of
    acceleration within a few frames, which the first-order fit (:func:`fit`) averages into a
    lag of seconds.

    The coefficients are a robust fit (Huber's loss, SciPy's ``least_squares``, the scale from the
    residuals' median absolute deviation): a bump or a rough road moves the pitch with no
    acceleration to explain it, and in plain least squares those frames decide the model of the
    smooth road (the tracker's rough mode is there for them). ``q`` is the residuals' variance
    over every frame, bumps included, the scale the tracker's modes multiply as for the first order."""
    from scipy.optimize import least_squares

    a, b, q = [], [], []
    for axis in (0, 1):
        X, Y = regression_rows(traces, axis, order=2)
        c, *_ = np.linalg.lstsq(X, Y, rcond=None)
        scale = max(1.4826 * float(np.median(np.abs(Y - X @ c))), 1e-12)
        c = least_squares(lambda c: (Y - X @ c) / scale, c, loss="huber", f_scale=1.345).x
        a.append([float(c[0]), float(c[1])])
        b.append([float(c[2]), float(c[3])])
        q.append(float(np.var(Y - X @ c)))
    return {"a": a, "b": b, "q": q}


#: lag-1 autocorrelation (one ``--every`` step) above which a detector's error is not white
WHITE_MAX_AUTOCORR = 0.3


def fit_error(errors, every: int, floor=R_FLOOR) -> tuple[np.ndarray, dict | None, dict]:
    """The detector's measurement noise from its errors, one ``(n, 2)`` array (height m, pitch
    rad) per drive, sampled every ``every`` frames: ``(R, error_ar1, whiteness)``.

    Whiteness first: the lag-1 autocorrelation of the errors (their mean removed, pooled over the
    drives, never across two) per axis. Where it is at most :data:`WHITE_MAX_AUTOCORR` the error is
    white: ``R`` is its variance and that axis has no slow part. Where it is above, the error is
    modelled as a slow AR(1) plus white noise, ``e = s + w``: for ``k >= 1`` samples the
    autocovariance is ``var_s rho^(every k)``, so ``rho`` per frame = ``(c2 / c1)^(1 / every)``
    (lags of one and two samples), ``var_s = c1 / rho^every`` and the white part ``var - var_s``
    (at least ``floor``^2). ``error_ar1`` (:attr:`perception.tracker.TrackerParams.error_ar1`) is
    None when both axes are white. ``whiteness`` holds each axis' autocorrelation and the verdict."""
    errors = [e for e in errors if len(e) >= 3]
    allerr = np.vstack(errors)
    mean = allerr.mean(0)
    c = np.zeros((3, 2))
    n = np.zeros(3)
    for e in errors:
        d = e - mean
        for lag in range(3):
            c[lag] += (d[lag:] * d[:len(d) - lag]).sum(0)
            n[lag] += len(d) - lag
    c /= n[:, None]
    r1 = c[1] / c[0]
    white, slow, rho = c[0].copy(), np.zeros(2), np.zeros(2)
    for ax in (0, 1):
        if r1[ax] > WHITE_MAX_AUTOCORR and c[2, ax] > 0:
            rho[ax] = min((c[2, ax] / c[1, ax]) ** (1.0 / every), 0.999)
            slow[ax] = min(c[1, ax] / rho[ax] ** every, c[0, ax])
            white[ax] = c[0, ax] - slow[ax]
    white = np.maximum(white, np.asarray(floor, float) ** 2)
    ar1 = ({"slow": slow.tolist(), "rho": rho.tolist(), "white": white.tolist()} if np.any(slow > 0) else None)
    R = np.diag(white) if ar1 is not None else np.cov((allerr - mean).T)
    verdict = {"autocorr1": r1.tolist(), "white": [bool(x <= WHITE_MAX_AUTOCORR) for x in r1], "every": every}
    return R, ar1, verdict


def main(argv=None) -> int:
    import scenarios

    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--detector", default="clgo")
    p.add_argument("--detector-arg", action="append", default=[], metavar="KEY=VALUE",
                   help="passed to the detector, e.g. weights=runs/new.pt (the tracker is fitted to its pose)")
    p.add_argument("--scenarios", nargs="*", default=None)
    p.add_argument("--every", type=int, default=2)
    p.add_argument("--out", type=Path, default=None,
                   help="default: tracker_params.json for the shipped clgo, else tracker_params/<detector>-<hash>.json, "
                        "which the tracker picks for that detector")
    a = p.parse_args(argv)
    from perception.detector import create
    from perception.plugins import parse_kwargs

    det = create(a.detector, **parse_kwargs(a.detector_arg)) if a.detector else None
    key = detector_key(det) if det is not None else ("", "")
    if a.out is None:
        shipped = a.detector == "clgo" and not a.detector_arg
        a.out = PARAMS_FILE if shipped else params_path(*key)
    names = a.scenarios or [*scenarios.list_scenarios(), *scenarios.suite_scenarios("hard")]
    traces, errors = simulate(names, det, a.every)
    dt, F, B, Q = fit(traces)
    n_est = sum(len(e) for e in errors)
    if n_est:
        R, ar1, verdict = fit_error(errors, a.every)
        bias = np.vstack(errors).mean(0)
    else:
        R, ar1, verdict, bias = np.diag([0.03 ** 2, math.radians(0.5) ** 2]), None, None, np.zeros(2)
    from perception.io import atomic_write_text

    slow = ("white" if ar1 is None else
            "not white: slow part (AR(1) a frame) pitch %.3f deg rho %.3f, height %.2f cm rho %.3f" % (
                math.degrees(math.sqrt(ar1["slow"][1])), ar1["rho"][1], 100 * math.sqrt(ar1["slow"][0]), ar1["rho"][0]))
    out = {"dt": dt, "F": F.tolist(), "B": B.tolist(), "Q": Q.tolist(), "R": R.tolist(),
           "order2": fit_order2(traces), "error_ar1": ar1, "detector": key[0], "files_sha256": key[1],
           "source": f"perception.tracker_fit: {len(traces)} episodes, {sum(len(t[0]) for t in traces)} steps, "
                     f"{n_est} {a.detector} estimates; measurement bias (h m, phi rad) = "
                     f"({bias[0]:.4f}, {bias[1]:.5f}); {'white ' if ar1 else ''}pitch noise "
                     f"{math.degrees(math.sqrt(R[1, 1])):.3f} deg, height noise {math.sqrt(R[0, 0]) * 100:.2f} cm; "
                     f"errors {slow} (lag-1 autocorrelation, {a.every} frames: "
                     f"{', '.join(f'{x:.2f}' for x in verdict['autocorr1']) if verdict else '-'})"}
    atomic_write_text(a.out, json.dumps(out, indent=2))
    print(out["source"])
    print(f"wrote {a.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
