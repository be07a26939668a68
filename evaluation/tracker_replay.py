"""Replay the pose trackers on recorded episodes: a tracker's design tried in seconds, not runs.

    python -m evaluation.tracker_replay RUN [RUN ...] [--pose predicted] [--json out.json]
    python -m evaluation.tracker_replay RUN --imu-param q_road_rate=0.03 --imu-param bump_gain=30
    python -m evaluation.tracker_replay RUN --mode smooth_dev=0.03
    python -m evaluation.tracker_replay RUN --suspension-fit [--scenario NAME ...]   # the car's pitch model

Every episode's trace holds what the pose trackers are given each frame: the detector's raw pose
estimate (``pitch_est``, ``height_est``), the acceleration the tyres achieved (``accel``) and the
IMU's pitch rate (``gyro_pitch_rate``) and the levelling's pose from the ride-height sensors
(``rh_pitch``, ``rh_height``), beside the true pose of the frame. This feeds them, frame by frame,
to today's ``tracked``, ``tracked-imu`` and ``tracked-rh`` filters (the last where the trace has the
ride heights: runs from before the sensors give NaN there) and reports per scenario the pitch RMS
error of the raw estimate and of each filter (the seeds' mean) and their ratios, beside the ratio
of an oracle-model filter (:func:`oracle_model_rms`: what a filter that knew the pitch's own
statistics would reach; near 1 where no tracker can help). The car's path is
the recorded one (in closed loop a tracker's pose would move it slightly, and the run's own
``tracked`` rows measure that); the truth is each frame's, as in the episode's
``pitch_rms_error_deg``. The trackers get the measurement noise the pipeline would give them: the
detector's fitted one where a tracker fit to it exists, else learnt online (the detector is made
from the episode's configuration to tell). Episodes recorded before the trace carried these keys
are skipped.
"""
from __future__ import annotations

import argparse
import json
import math
from collections import defaultdict
from pathlib import Path

import numpy as np

from perception.cli import check_output_file, input_errors, main_status
from perception.types import Pose

from .ab import load_episodes
from .episode import lagged
from .tracker_report import per_run

NEEDS = ("pitch_est", "height_est", "accel", "gyro_pitch_rate", "pitch_true", "t")


def calibration(episode: dict) -> tuple[float, float]:
    """The (height, pitch) the car believed in the episode (what the trackers relax to): the
    scenario file the run loaded (``config.scenario``) at the episode's sweep point, as the env
    reports it in ``info["calibration_*"]``."""
    from scenarios import load
    from scenarios.sweeps import apply_sweep

    sc = load((episode.get("config") or {}).get("scenario", episode["scenario"]))
    if episode.get("sweep"):
        sc = apply_sweep(sc, *episode["sweep"])
    return sc.faults.calibration(sc.mount_height_m, sc.mount_pitch_rad)


def noise_models(episode: dict):
    """What the pipeline gives the trackers for the episode's detector: the vision tracker's
    parameters (``perception.tracker.params_for``) and the IMU tracker's fitted noise (None: learnt)."""
    import warnings

    from perception.imu_tracker import fitted_error
    from perception.tracker import params_for

    from .detectors import make_detector

    cfg = episode.get("config") or {}
    det = make_detector(cfg.get("detector", episode["detector"]), tuple(sorted((cfg.get("detector_args") or {}).items())))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the run warned already; a replay only mirrors it
        params = params_for(det)  # the detector's own fit where there is one (noise "fitted"), as fitted_noise finds it
    return params, fitted_error(params if params.noise == "fitted" else None)[0]


def suspension_fit(episodes, scenarios=None) -> dict:
    """The pitch's second-order suspension model fitted by plain least squares to recorded
    episodes (``dev_{k+1} = a1 dev_k + a2 dev_{k-1} + b0 u_{k+1} + b1 u_k``, the form and rows of
    :func:`evaluation.tracker_fit.regression_rows`, ``dev`` the true pitch of the frame the pose
    was used on, ``u`` the achieved acceleration the trackers were given, and an intercept per
    episode for the level its pitch rests at),
    beside the shipped fit's (``TrackerParams.order2``): does the car of these runs move as the
    trackers' model says? ``scenarios``: only these (None: all). Keys ``a``, ``b``, ``gain_deg``
    (the static gain ``(b0 + b1) / (1 - a1 - a2)`` in deg per m/s^2; None where ``a1 + a2`` is
    within 1e-3 of 1, a model with no relaxation), ``frames``, ``episodes``, and ``shipped`` with
    the shipped fit's ``a``, ``b``, ``gain_deg`` and ``step_deg`` (its pitch one frame after a step
    of 1 m/s^2). A ValueError where no episode has the traces or they do not determine the model."""
    from perception.tracker import TrackerParams

    from .tracker_fit import regression_rows

    traces = []
    for e in episodes:
        if scenarios and e["scenario"] not in scenarios:
            continue
        tr = e["trace"]
        first = (e.get("reset_pose") or {}).get("pitch", tr["pitch_true"][0])
        pitch = lagged(np.asarray(tr["pitch_true"], float), first)
        accel = np.asarray(tr["accel"], float)
        if len(pitch) > 3 and np.all(np.isfinite(pitch)) and np.all(np.isfinite(accel)):
            traces.append((np.column_stack([np.zeros(len(pitch)), pitch, accel]), 0.05))
    if not traces:
        raise ValueError("no episode with a finite trace of pitch_true and accel" + (f" in {', '.join(scenarios)}" if scenarios else ""))
    blocks = [regression_rows([tr], axis=1, order=2) for tr in traces]
    X, Y = np.vstack([x for x, _ in blocks]), np.concatenate([y for _, y in blocks])
    # an intercept per episode: the level the pitch rests at (a load, the mount) is each episode's
    levels = np.repeat(np.eye(len(blocks)), [len(y) for _, y in blocks], axis=0)
    A = np.hstack([X, levels])
    c, _, rank, _ = np.linalg.lstsq(A, Y, rcond=None)
    if rank < A.shape[1]:
        raise ValueError(f"the traces do not determine the model ({len(Y)} frames of {len(blocks)} episodes, rank "
                         f"{rank} of {A.shape[1]}): too few frames, or an acceleration that never changes")
    o = TrackerParams.load().order2 or {}

    def gain(a, b):  # None where the model does not relax (1 - a1 - a2 about 0: no static gain)
        den = 1.0 - a[0] - a[1]
        return math.degrees((b[0] + b[1]) / den) if abs(den) > 1e-3 else None

    out = {"a": [float(c[0]), float(c[1])], "b": [float(c[2]), float(c[3])], "frames": len(Y), "episodes": len(traces)}
    out["gain_deg"] = gain(out["a"], out["b"])
    if o:
        out["shipped"] = {"a": o["a"][1], "b": o["b"][1], "gain_deg": gain(o["a"][1], o["b"][1]),
                          "step_deg": math.degrees(o["b"][1][0])}
    return out


def suspension_text(fit: dict) -> str:
    """:func:`suspension_fit`'s result as lines."""
    def line(name, f):
        a1, a2 = f["a"]
        b0, b1 = f["b"]
        r = math.sqrt(max(-a2, 0.0))
        osc = (f", a swing of {math.degrees(math.acos(max(-1.0, min(1.0, a1 / (2 * r))))) / 360 / 0.05:.2f} Hz "
               f"keeping {r:.2f} of itself a frame" if a2 < 0 and abs(a1) < 2 * r else "")
        gain = ("no static gain (it does not relax)" if f["gain_deg"] is None
                else f"static gain {f['gain_deg']:+.3f} deg per m/s^2")
        return f"{name:<34} a1 {a1:+.4f}  a2 {a2:+.4f}  b0 {b0:+.5f}  b1 {b1:+.5f}  {gain}{osc}"
    lines = [f"pitch suspension, {fit['frames']} frames of {fit['episodes']} episodes:",
             line("  least squares on these traces", fit)]
    if "shipped" in fit:
        lines.append(line("  the shipped fit (TrackerParams)", fit["shipped"])
                     + f"; a step of acceleration gives {fit['shipped']['step_deg']:+.3f} deg within a frame")
    return "\n".join(lines)


def oracle_model_rms(truth: np.ndarray, raw: np.ndarray, order: int = 2) -> float:
    """The pitch RMS error [deg] of a causal Kalman filter that knows the pitch's own statistics:
    an AR(``order``) model fitted to this episode's true pitch, and the raw estimate's error
    variance as white noise. Not a strict bound (the pitch is neither AR nor stationary), but what
    any causal filter given only these estimates can hope for: where it is near the raw error (a
    rough road, whose pitch decorrelates within a few frames), no tracker can smooth much."""
    ok = np.isfinite(raw) & np.isfinite(truth)
    x, z = truth[ok] - truth[ok].mean(), raw[ok] - truth[ok].mean()
    if len(x) < 10 * order:
        return math.nan
    X = np.column_stack([x[order - 1 - i:len(x) - 1 - i] for i in range(order)])
    a, *_ = np.linalg.lstsq(X, x[order:], rcond=None)
    q = max(float(np.var(x[order:] - X @ a)), 1e-16)
    r = max(float(np.var(z - x)), 1e-16)
    F = np.vstack([a, np.eye(order)[:-1]])
    H = np.eye(order)[:1]
    s, P = np.zeros(order), np.eye(order) * max(float(np.var(x)), 1e-12)
    out = np.empty(len(x))
    for k in range(len(x)):
        s, P = F @ s, F @ P @ F.T
        P[0, 0] += q
        K = P @ H.T / ((H @ P @ H.T).item() + r)
        s = s + (K * (z[k] - s[0])).ravel()
        P = P - K @ H @ P
        out[k] = s[0]
    return math.degrees(float(np.sqrt(np.mean((out - x) ** 2))))


def replay(episode: dict, mount: tuple[float, float], models=None, imu_params=None, modes=None) -> dict | None:
    """Pitch RMS errors [deg] of the raw estimate and both trackers on one episode (None: no inputs).
    ``mount``: the calibration the trackers relax to (:func:`calibration`); ``models``: :func:`noise_models`'s answer for the episode's detector (made here when None);
    ``imu_params``: the ``tracked-imu`` filter's :class:`perception.imu_tracker.ImuTrackerParams` (None: its defaults);
    ``modes``: the ``tracked`` filter's :class:`perception.tracker.Modes` (None: its defaults)."""
    from perception.imu_tracker import ImuPoseTracker, ImuTrackerParams
    from perception.ride_height_tracker import RideHeightPoseTracker
    from perception.tracker import PoseTracker

    tr = episode.get("trace") or {}
    if any(k not in tr for k in NEEDS):
        return None
    t = np.asarray(tr["t"], float)
    first = (episode.get("reset_pose") or {}).get("pitch", tr["pitch_true"][0])  # older runs: the frame after
    truth = lagged(np.asarray(tr["pitch_true"], float), first)
    raw = np.asarray(tr["pitch_est"], float)
    params, imu_noise = models or noise_models(episode)
    vision = PoseTracker(params) if modes is None else PoseTracker(params, modes=modes)
    imu = ImuPoseTracker(imu_params or ImuTrackerParams(), fitted_noise=imu_noise,
                         slow_error=params.error_ar1 if imu_noise is not None else None)  # as fitted_error gives it
    rh = RideHeightPoseTracker(fitted_noise=imu_noise) if "rh_pitch" in tr and "rh_height" in tr else None
    for f in (vision, imu, rh):
        if f is not None:
            f.set_mount(*mount)
    out_v, out_i, out_r = [], [], []
    # the accelerometer and the wheel speed of each frame (runs from before the trace had them: NaN,
    # and tracked-imu goes without its accelerometer row); speed is recorded after each step
    nan = [math.nan] * len(t)
    f_x, f_z = tr.get("imu_accel_x", nan), tr.get("imu_accel_z", nan)
    speed = lagged(np.asarray(tr.get("speed", nan), float), math.nan)
    for k in range(len(t)):
        est = Pose(tr["height_est"][k], tr["pitch_est"][k])
        est = est if est.is_finite() else None
        out_v.append(vision.update(est, tr["accel"][k]).pitch_rad)
        w = tr["gyro_pitch_rate"][k]
        dt = t[k] - t[k - 1] if k else 0.05
        reading = {"pitch_rate": w if math.isfinite(w) else None, "accel_x": f_x[k], "accel_z": f_z[k]}
        out_i.append(imu.update(est, reading, dt, tr["accel"][k], speed[k]).pitch_rad)
        if rh is not None:
            level = {"pitch": tr["rh_pitch"][k], "height": tr["rh_height"][k]}
            out_r.append(rh.update(est, level, dt).pitch_rad)

    def rms(x):
        return math.degrees(float(np.sqrt(np.nanmean((np.asarray(x) - truth) ** 2))))

    return {"raw": rms(raw), "tracked": rms(out_v), "tracked-imu": rms(out_i),
            "tracked-rh": rms(out_r) if rh is not None else math.nan, "oracle_model": oracle_model_rms(truth, raw),
            "nis_tracked": float(np.mean(vision.nis)) if vision.nis else math.nan,
            "nis_tracked-imu": float(np.mean(imu.nis)) if imu.nis else math.nan,
            "nis_tracked-rh": float(np.mean(rh.nis)) if rh is not None and rh.nis else math.nan}


def traced_episodes(run: str, pose: str):
    """The run's episodes of ``pose`` with their traces (``RUN/episodes/<key>.json``; results.json
    holds the summaries only)."""
    root = Path(run)
    for e in load_episodes(run):
        if e.get("failed") or e.get("pose") != pose:
            continue
        path = root / "episodes" / f"{e['key']}.json"
        try:
            yield json.loads(path.read_text())
        except (OSError, ValueError):
            continue  # set aside or unreadable: the run's resume deals with it, not a replay


def report(episodes, pose: str = "predicted", imu_params=None, modes=None) -> list[dict]:
    per = defaultdict(list)
    cal, models = {}, {}
    for e in episodes:
        if e.get("failed") or e.get("pose") != pose:
            continue
        sc = e["scenario"]
        where = json.dumps([(e.get("config") or {}).get("scenario", sc), e.get("sweep")])
        if where not in cal:
            cal[where] = calibration(e)
        det = json.dumps([e["detector"], (e.get("config") or {}).get("detector_args")], sort_keys=True)
        if det not in models:
            models[det] = noise_models(e)
        r = replay(e, cal[where], models[det], imu_params, modes)
        if r is not None:
            per[sc].append(r)
    rows = []
    for sc in sorted(per):
        m = {k: float(np.mean([r[k] for r in per[sc]])) for k in per[sc][0]}
        rows.append({"scenario": sc, "episodes": len(per[sc]), **m,
                     "tracked_ratio": m["tracked"] / m["raw"], "tracked-imu_ratio": m["tracked-imu"] / m["raw"],
                     "tracked-rh_ratio": m["tracked-rh"] / m["raw"],
                     "oracle_model_ratio": m["oracle_model"] / m["raw"]})
    return rows


def text(name: str, rows: list[dict]) -> str:
    lines = [name, f"{'scenario':<20}{'n':>3}{'pitch RMS [deg]: raw':>22}{'tracked':>9}{'imu':>8}{'rh':>8}{'ratio t':>9}"
                   f"{'ratio i':>9}{'ratio r':>9}{'NIS t':>7}{'NIS i':>7}{'NIS r':>7}{'oracle-model':>14}"]
    for r in rows:
        lines.append(f"{r['scenario']:<20}{r['episodes']:>3}{r['raw']:>22.3f}{r['tracked']:>9.3f}{r['tracked-imu']:>8.3f}"
                     f"{r['tracked-rh']:>8.3f}{r['tracked_ratio']:>9.2f}{r['tracked-imu_ratio']:>9.2f}"
                     f"{r['tracked-rh_ratio']:>9.2f}{r['nis_tracked']:>7.2f}{r['nis_tracked-imu']:>7.2f}"
                     f"{r['nis_tracked-rh']:>7.2f}{r['oracle_model_ratio']:>14.2f}")
    if rows:
        t = np.array([r["tracked_ratio"] for r in rows])
        i = np.array([r["tracked-imu_ratio"] for r in rows])
        line = (f"{'':<20}tracked: max ratio {t.max():.2f}, {int(np.sum(t <= 0.7))}/{len(t)} at <= 0.7;  "
                f"tracked-imu: max {i.max():.2f}, {int(np.sum(i <= 0.5))}/{len(i)} at <= 0.5")
        rr = np.array([r["tracked-rh_ratio"] for r in rows])
        if np.isfinite(rr).any():
            line += f";  tracked-rh: max {np.nanmax(rr):.2f}, {int(np.sum(rr <= 0.5))}/{len(rr)} at <= 0.5"
        lines.append(line)
    return "\n".join(lines)


def imu_params_from(items: list[str]):
    """``["q_road_rate=0.03", "stay=0.98,0.8,0.8"]`` -> the default ImuTrackerParams with those fields
    (None for no items); an unknown field or a value that is not a number is a ValueError naming it."""
    from perception.imu_tracker import ImuTrackerParams

    return fields_from(ImuTrackerParams, items, "--imu-param")


def modes_from(items: list[str]):
    """``["smooth_dev=0.03"]`` -> ``tracked``'s default :class:`perception.tracker.Modes` with those
    fields (None for no items), refused as :func:`imu_params_from` refuses."""
    from perception.tracker import Modes

    return fields_from(Modes, items, "--mode")


def fields_from(cls, items: list[str], flag: str):
    """The dataclass ``cls``'s defaults with the ``NAME=VALUE`` ``items`` changed (None for none);
    a ValueError naming ``flag`` and the item for an unknown field, a value that is not a finite
    number, or a tuple of the wrong length."""
    import dataclasses

    if not items:
        return None
    defaults = cls()
    fields = {f.name for f in dataclasses.fields(cls)}
    changes = {}
    for item in items:
        name, sep, value = item.partition("=")
        if not sep or name not in fields:
            raise ValueError(f"{flag} {item!r}: expected NAME=VALUE with NAME one of {', '.join(sorted(fields))}")
        try:
            parts = [float(v) for v in value.split(",")]
        except ValueError:
            raise ValueError(f"{flag} {item!r}: the value must be a number (a tuple as comma-separated numbers)") from None
        old = getattr(defaults, name)
        if isinstance(old, tuple) != (len(parts) > 1) or (isinstance(old, tuple) and len(parts) != len(old)):
            raise ValueError(f"{flag} {item!r}: {name} is {'a tuple of ' + str(len(old)) if isinstance(old, tuple) else 'one number'}")
        if not all(math.isfinite(v) for v in parts):
            raise ValueError(f"{flag} {item!r}: the value must be finite")
        changes[name] = tuple(parts) if isinstance(old, tuple) else (int(parts[0]) if isinstance(old, int) else parts[0])
    return dataclasses.replace(defaults, **changes)


def main(argv=None) -> int:
    return main_status(_main, argv)


def _main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m evaluation.tracker_replay", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("runs", nargs="+", help="run_eval.py --out directories")
    p.add_argument("--pose", default="predicted", help="replay the episodes of this pose source (default: predicted)")
    p.add_argument("--json", default=None, help="also write the rows here")
    p.add_argument("--imu-param", action="append", default=[], metavar="NAME=VALUE",
                   help="replay tracked-imu with this ImuTrackerParams field changed (repeatable; a tuple "
                        "as comma-separated numbers)")
    p.add_argument("--mode", action="append", default=[], metavar="NAME=VALUE",
                   help="replay tracked with this field of its motion modes (perception.tracker.Modes) changed "
                        "(repeatable), e.g. smooth_dev=0.03")
    p.add_argument("--suspension-fit", action="store_true",
                   help="instead of replaying, fit the pitch's second-order suspension model to the runs' traces by "
                        "least squares and print it beside the shipped fit's")
    p.add_argument("--scenario", action="append", default=[], metavar="NAME",
                   help="with --suspension-fit: only this scenario's episodes (repeatable)")
    a = p.parse_args(argv)
    if a.scenario and not a.suspension_fit:
        p.error("--scenario goes with --suspension-fit (a replay replays every scenario of the runs)")
    if a.suspension_fit and (a.imu_param or a.mode):
        p.error("--suspension-fit fits the runs' traces and replays no filter: --imu-param and --mode do not apply")
    if a.suspension_fit:
        with input_errors():
            if a.json:
                check_output_file(a.json)
            fit = suspension_fit([e for run in a.runs for e in traced_episodes(run, a.pose)], a.scenario or None)
        print(suspension_text(fit))
        if a.json:
            from clgo_env.atomic import atomic_write_text

            atomic_write_text(Path(a.json), json.dumps(fit, indent=1))
        return 0
    try:
        imu_params = imu_params_from(a.imu_param)
        modes = modes_from(a.mode)
    except ValueError as e:
        p.error(str(e))
    return per_run(a.runs, lambda run: report(traced_episodes(run, a.pose), a.pose, imu_params, modes), text, a.json,
                   f"no {a.pose} episodes with the trackers' inputs in their traces in the runs given (runs "
                   f"recorded before the trace carried {', '.join(NEEDS[:4])} cannot be replayed)")


if __name__ == "__main__":
    raise SystemExit(main())
