"""How a detector's ego-lane centre follows the car across its lane: the lateral gain.

    python -m evaluation.lateral_gain [--detector clgo] [--detector-arg weights=W] [--scenario flat_straight]
                                      [--offsets -0.6 0.6 0.1] [--frames 5] [--y 8] [--pose gt]

A lane keeper steers by the detected centre's position relative to the car; if that position moves
by more or less than the car does (a gain away from 1) or in steps, the loop weaves even when every
single frame's error is small. ``evaluation.centre_error`` cannot see this: the oracle it drives
with keeps the car on the centre line. Here the car starts at each lateral offset of a grid
(``--offsets START STOP STEP`` [m] from the lane centre, added to the scenario's
``ego.start_offset_m``), drives ``--frames`` frames steered by the oracle, and on each frame the
true and the detected centre at ``Y = --y`` m are compared. Prints the detected against the true
centre per offset and a least-squares fit ``detected = gain x true + bias`` over all frames, with
the 95 % interval of the gain (``scipy.stats.linregress``) and the residual's standard deviation
(the steps and the noise the fit does not explain). Exit status 2 with one line on bad input.
"""
from __future__ import annotations

import argparse
import json
import sys
from dataclasses import replace

import numpy as np

from perception.pipeline import POSE_SOURCES

from .centre_error import MIN_PROB, Y_EVAL, true_centre_x


def placements(scenario: str, detector, offsets: np.ndarray, frames: int, seed: int = 0,
               y_eval: float = Y_EVAL, pose: str = "gt") -> list[dict]:
    """Per start offset, the true and detected centre ``x`` at ``y_eval`` on each of ``frames`` frames."""
    import agents
    from perception.centreline import ego_centreline
    from clgo_env.env import LaneKeepingEnv
    from perception.pipeline import PerceptionPipeline
    from scenarios import load

    base = load(scenario)
    pipe = PerceptionPipeline(detector, pose)
    out = []
    for off in offsets:
        sc = replace(base, start_offset_m=float(np.clip(base.start_offset_m + off, -1.5, 1.5)))
        env = LaneKeepingEnv(sc)
        agent = agents.create("oracle", scenario=sc, dt=1.0 / sc.policy_hz)
        pipe.reset()
        agent.reset()
        obs, info = env.reset(seed=seed)
        truth, found = [], []
        for _ in range(frames):
            t = true_centre_x(info, y_eval)
            det = pipe(obs, info)
            lanes = [lane.points for lane in det.lanes if lane.prob >= MIN_PROB]
            c = ego_centreline(lanes) if not det.error else None
            if np.isfinite(t):
                truth.append(t)
                found.append(c.x_at(y_eval) if c is not None else np.nan)
            obs, _, terminated, truncated, info = env.step(agent.act(None, obs, info))
            if terminated or truncated:
                break
        env.close()
        out.append({"offset_m": float(off), "true_m": truth, "detected_m": found})
    return out


def fit(rows: list[dict]) -> dict:
    """``detected = gain * true + bias`` over every frame with a detection."""
    from scipy import stats

    t = np.concatenate([r["true_m"] for r in rows])
    d = np.concatenate([r["detected_m"] for r in rows])
    ok = np.isfinite(t) & np.isfinite(d)
    if ok.sum() < 3 or np.ptp(t[ok]) == 0:
        raise ValueError("too few frames with a detected centre to fit a gain (widen --offsets or add --frames)")
    res = stats.linregress(t[ok], d[ok])
    half = float(stats.t.ppf(0.975, ok.sum() - 2) * res.stderr)
    resid = d[ok] - (res.slope * t[ok] + res.intercept)
    return {"gain": float(res.slope), "gain_ci95": [float(res.slope - half), float(res.slope + half)],
            "bias_m": float(res.intercept), "residual_std_m": float(np.std(resid, ddof=2)),
            "frames": int(ok.sum()), "missing": int((~ok).sum())}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m evaluation.lateral_gain", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--detector", default="clgo")
    p.add_argument("--detector-arg", action="append", default=[], metavar="KEY=VALUE")
    p.add_argument("--scenario", default="flat_straight")
    p.add_argument("--offsets", nargs=3, type=float, default=[-0.6, 0.6, 0.1], metavar=("START", "STOP", "STEP"))
    p.add_argument("--frames", type=int, default=5)
    p.add_argument("--y", type=float, default=Y_EVAL)
    p.add_argument("--pose", default="gt", choices=POSE_SOURCES)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--json", default=None)
    a = p.parse_args(argv)
    start, stop, step = a.offsets
    if not (step > 0 and stop >= start and a.frames >= 1):
        print(f"error: --offsets needs START <= STOP and STEP > 0, --frames >= 1 (got {a.offsets}, {a.frames})",
              file=sys.stderr)
        return 2
    offsets = np.round(np.arange(start, stop + step / 2, step), 6)
    try:
        from perception.detector import create
        from perception.plugins import parse_kwargs
        from scenarios import load

        load(a.scenario)
        det = create(a.detector, **parse_kwargs(a.detector_arg))
        rows = placements(a.scenario, det, offsets, a.frames, a.seed, a.y, a.pose)
        g = fit(rows)
    except (ValueError, KeyError, TypeError, FileNotFoundError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    print(f"lateral gain at Y = {a.y:g} m, {a.scenario}, detector {a.detector}, pose {a.pose}\n")
    print("| start offset [m] | true centre [m] | detected [m] | detected - true [m] |\n|---|---|---|---|")
    for r in rows:
        t, d = np.array(r["true_m"]), np.array(r["detected_m"])
        print(f"| {r['offset_m']:+.2f} | {np.nanmean(t):+.3f} | {np.nanmean(d):+.3f} | {np.nanmean(d - t):+.3f} |")
    print(f"\ngain {g['gain']:.3f} [{g['gain_ci95'][0]:.3f}, {g['gain_ci95'][1]:.3f}], bias {g['bias_m']:+.3f} m, "
          f"residual {g['residual_std_m']:.3f} m over {g['frames']} frames ({g['missing']} without a centre)")
    if a.json:
        from clgo_env.atomic import atomic_write_text

        atomic_write_text(a.json, json.dumps({"fit": g, "placements": rows}, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
