"""Ego-lane centre error at 8 m along the built-in scenarios, with the true pose (or another).

    python -m evaluation.centre_error [--detector clgo] [--scenarios NAME ...] [--every 2] [--y 8] [--pose gt]
                                      [--lanes raw|tracked] [--agent oracle|oracle-curve-speed]
                                      [--pose-offset DH_M DPITCH_DEG]

The car is driven by an oracle agent (its suite's agent steering on ground truth: ``oracle-curve-speed``
on the hard suite's scenarios, ``oracle``, pure pursuit, elsewhere; ``--agent`` to choose), so that
every detector sees the same frames: the scenario's curves, hills, bumps and braking. A drive the
oracle did not finish (it left the road) is flagged in its row. On every ``--every``-th camera frame
the detector runs with the true camera pose (``--pose``: another source; the frames stay the same,
so two sources' rows differ by the pose alone), and the ego-lane centreline that the agents steer by
(:func:`perception.centreline.ego_centreline`, from the lanes of probability >= 0.5, as the agents take
them) is compared with the true centre of the ego lane (``info["ego_centre"]``). The error is their
lateral difference at ``Y = 8 m`` (``--y``: another distance, or ``lookahead``: pure pursuit's
lookahead at each frame's speed, where the default suite's agent aims;
``--pose-offset DH_M DPITCH_DEG`` adds a constant error to the pose given, to see how the lanes
move with it); a frame where the detector gives no centreline counts as missing. Prints one row per scenario (mean and 95th percentile of
``|error|`` [m], missing frames, the mean signed error, the jitter: the standard deviation of
the error's change from one evaluated frame to the next (a missing frame breaks the sequence), the
noise a controller steers by, split into its jumps (the share of changes over 0.25 m: a frame whose
lines all moved, or a ghost taken as the left or right line) and the jitter of the other changes;
over
the bend frames (curvature above 1/300 1/m 10 m ahead) the mean signed error towards the bend's
outside: negative, the detected centre lies towards the inside and the car cuts the bend by about
that much), the identity flips over the compared frames (the true line nearest at 8 m to the detected
line the agent takes as its left or right changes from one compared frame to the next while the car
stays in its lane; :func:`evaluation.perception_measures.count_flips`), the width error (the ego
lane's width as the agents read it at 8 m, on the frames with both its lines, minus the road's: a
detector that outputs the width it was trained on rather than the one it sees reads a narrow lane
too wide, and how it splits the excess between the lines moves the centre), each of those two
lines' signed error at 8 m (X right: a left line at -0.1 and a right one at +0.2 m read the lane
0.3 m wide and move the centre 0.05 m right) and the mean over all frames.
"""
from __future__ import annotations

import argparse
import json
import math
import sys

import numpy as np
from tqdm import tqdm

from perception.pipeline import POSE_SOURCES
from perception.types import LANE_MODES

Y_EVAL = 8.0  # [m]
MIN_PROB = 0.5  # the agents steer by the lanes of at least this probability (agents.base.LaneAgent)


def parse_y(text: str) -> float | None:
    """``--y``: a distance [m], or ``lookahead`` (None: pure pursuit's lookahead at each frame's speed)."""
    if text == "lookahead":
        return None
    y = float(text)
    if not (math.isfinite(y) and y > 0):
        raise argparse.ArgumentTypeError(f"--y must be a positive distance [m] or 'lookahead', got {text!r}")
    return y


def true_centre_x(info: dict, y: float = Y_EVAL) -> float:
    c = np.asarray(info["ego_centre"], float)
    c = c[np.all(np.isfinite(c), axis=1)]
    c = c[np.argsort(c[:, 1], kind="mergesort")]
    return float(np.interp(y, c[:, 1], c[:, 0], left=np.nan, right=np.nan))


def oracle_for(name: str) -> str:
    """The oracle that drives scenario ``name``: the truth fed to its suite's agent, i.e.
    ``oracle-curve-speed`` for the hard suite's scenarios (pure pursuit at their set speeds leaves
    the road in their bends) and ``oracle`` (pure pursuit) for the others."""
    from scenarios import suite_scenarios

    return "oracle-curve-speed" if name in suite_scenarios("hard") else "oracle"


class PoseOffset:
    """``detector`` handed the pose its source gives plus constant offsets (``dh`` [m], ``dpitch``
    [rad]): how the lanes move with a pose error of known size. Everything else is the detector's."""

    def __init__(self, detector, dh: float, dpitch: float):
        if not (math.isfinite(dh) and math.isfinite(dpitch)):
            raise ValueError(f"--pose-offset must be finite, got {dh} m, {math.degrees(dpitch)} deg")
        self._detector, self.dh, self.dpitch = detector, dh, dpitch

    def __getattr__(self, key):
        return getattr(self._detector, key)

    def detect(self, frame, pose):
        from perception.types import Pose

        if pose is not None:
            pose = Pose(pose.height_m + self.dh, pose.pitch_rad + self.dpitch)
        return self._detector.detect(frame, pose)


def scenario_errors(name: str, detector, every: int, seed: int, y_eval: float | None = Y_EVAL, pose: str = "gt",
                    agent: str | None = None, lanes: str = "raw") -> dict:
    import agents
    from perception.centreline import ego_centreline
    from clgo_env.env import LaneKeepingEnv
    from perception.pipeline import PerceptionPipeline
    from scenarios import load

    from .loop import drive

    sc = load(name)
    env = LaneKeepingEnv(sc)
    pipe = PerceptionPipeline(detector, pose, lanes=lanes)
    agent = agents.create(agent or oracle_for(name), scenario=sc, dt=1.0 / sc.policy_hz)
    pipe.reset()
    agent.reset()
    from .perception_measures import ClosedLoopMeasures, bend_sign, count_flips, jitter_split, lookahead_m

    errors, seq, outward, sides, widths, line_errs, missing, k = [], [], [], [], [], [], 0, 0
    tracked = lanes == "tracked"

    def act(obs, info):
        nonlocal missing, k
        compare = k % every == 0
        y = lookahead_m(float(info["speed"])) if y_eval is None else y_eval
        truth = true_centre_x(info, y) if compare else math.nan
        if np.isfinite(truth) or tracked:
            det = pipe(obs, info)  # a lane tracker must see every frame
            if np.isfinite(truth):
                lines = [lane.points for lane in det.lanes if lane.prob >= MIN_PROB]
                c = ego_centreline(lines) if not det.error else None
                if c is not None and c.both:  # the ego lane's width as read at 8 m, both lines seen
                    widths.append(c.width - env.road.lane_width)
                    # each of its lines against the true one: the centre's error at 8 m less / plus
                    # half the width's (the true lines lie half the road's lane width either side)
                    e8 = c.x_at(Y_EVAL) - true_centre_x(info, Y_EVAL)
                    if np.isfinite(e8):
                        line_errs.append((e8 - widths[-1] / 2, e8 + widths[-1] / 2))
                if c is None:
                    missing += 1
                    seq.append(math.nan)
                else:
                    errors.append(c.x_at(y) - truth)
                    seq.append(errors[-1])
                    outward_sign = bend_sign(env.road, float(info["s"]))
                    if outward_sign:
                        outward.append(errors[-1] * outward_sign)
                true_lines = [np.asarray(t, float) for t in info["lane_lines"] if len(t) >= 2]
                ids = ClosedLoopMeasures.identities([np.asarray(p, float) for p in lines if len(p) >= 2], true_lines)
                sides.append((ids, int(info.get("lane_index", -1))))
        k += 1
        return agent.act(None, obs, info)

    ended = drive(env, seed, act).terminated
    e = np.abs(np.array(errors))
    jit = jitter_split(seq)
    return {"scenario": sc.name, "frames": len(errors) + missing, "missing": missing, "oracle_left_road": bool(ended),
            "mean_abs_m": float(e.mean()) if e.size else float("nan"),
            "p95_abs_m": float(np.percentile(e, 95)) if e.size else float("nan"),
            "mean_signed_m": float(np.mean(errors)) if errors else float("nan"),
            "jitter_m": _or_nan(jit["jitter"]), "jump_rate": _or_nan(jit["jump_rate"]),
            "jitter_smooth_m": _or_nan(jit["jitter_smooth"]),
            "width_err_m": float(np.mean(widths)) if widths else float("nan"),
            "left_err_m": float(np.mean([l for l, _ in line_errs])) if line_errs else float("nan"),
            "right_err_m": float(np.mean([r for _, r in line_errs])) if line_errs else float("nan"),
            "bend_frames": len(outward), "bend_outward_m": float(np.mean(outward)) if outward else float("nan"),
            "identity_flips": count_flips(sides), "abs_errors": e.tolist(), "signed_errors": [float(v) for v in seq]}


def _or_nan(v) -> float:
    return float("nan") if v is None else float(v)


def main(argv=None) -> int:
    from perception.detector import create
    from perception.plugins import parse_kwargs
    from scenarios import list_scenarios

    from .perception_measures import JUMP_M

    p = argparse.ArgumentParser(prog="python -m evaluation.centre_error", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--detector", default="clgo")
    p.add_argument("--detector-arg", action="append", default=[], metavar="KEY=VALUE")
    p.add_argument("--scenarios", nargs="+", default=list_scenarios())
    p.add_argument("--every", type=int, default=2, help="evaluate every N-th camera frame")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--y", type=parse_y, default=Y_EVAL,
                   help="the distance ahead [m] at which the centre is compared, or 'lookahead': pure pursuit's "
                        "lookahead at each frame's speed (0.6 s of travel, 8-25 m), where the default suite's agent aims")
    p.add_argument("--pose", default="gt", choices=POSE_SOURCES,
                   help="the pose the detector is given (the car is driven by the oracle whatever it is)")
    p.add_argument("--agent", choices=("oracle", "oracle-curve-speed"),
                   help="the oracle that drives (default: oracle-curve-speed on the hard suite's scenarios, else oracle)")
    p.add_argument("--lanes", choices=LANE_MODES, default="raw",
                   help="the detector's lanes as they are, or tracked over frames (perception.lane_tracker); "
                        "with tracked lanes the detector runs on every frame and --every only thins the comparison")
    p.add_argument("--pose-offset", nargs=2, type=float, default=(0.0, 0.0), metavar=("DH_M", "DPITCH_DEG"),
                   help="add this height [m] and pitch [deg] to the pose the source gives (how the lanes move "
                        "with a pose error of known size; default 0 0)")
    p.add_argument("--json", help="write the per-scenario figures here")
    a = p.parse_args(argv)
    try:
        det = create(a.detector, **parse_kwargs(a.detector_arg))
        if tuple(a.pose_offset) != (0.0, 0.0):  # a NaN differs too, and is refused by PoseOffset
            det = PoseOffset(det, a.pose_offset[0], math.radians(a.pose_offset[1]))
    except (ValueError, KeyError, TypeError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    rows = [scenario_errors(s, det, a.every, a.seed, a.y, a.pose, a.agent, a.lanes)
            for s in tqdm(a.scenarios, desc="scenarios")]
    shift = f" {a.pose_offset[0]:+g} m {a.pose_offset[1]:+g} deg" if isinstance(det, PoseOffset) else ""
    where = "pure pursuit's lookahead" if a.y is None else f"Y = {a.y:g} m"
    print(f"ego-lane centre error at {where}, detector {a.detector}, pose {a.pose}{shift}, lanes {a.lanes}\n")
    print("| scenario | frames | missing | mean abs [m] | p95 abs [m] | mean signed [m] | jitter [m] | "
          f"jumps > {JUMP_M:g} m | jitter of the rest [m] | bend frames | outward in bends [m] | identity flips | "
          "width error [m] | left / right line at 8 m [m] |\n|---|---|---|---|---|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        left = " (the oracle left the road: a shorter drive)" if r["oracle_left_road"] else ""
        print(f"| {r['scenario']}{left} | {r['frames']} | {r['missing']} | {r['mean_abs_m']:.3f} | {r['p95_abs_m']:.3f} | "
              f"{r['mean_signed_m']:+.3f} | {r['jitter_m']:.4f} | {100 * r['jump_rate']:.2f} % | {r['jitter_smooth_m']:.4f} | "
              f"{r['bend_frames']} | {r['bend_outward_m']:+.3f} | "
              f"{r['identity_flips']} | {r['width_err_m']:+.3f} | {r['left_err_m']:+.3f} / {r['right_err_m']:+.3f} |")
    allerr = np.concatenate([r["abs_errors"] for r in rows]) if rows else np.zeros(0)
    print(f"\nall frames: mean |error| {allerr.mean():.3f} m over {allerr.size} frames "
          f"({sum(r['missing'] for r in rows)} missing)")
    if a.json:
        from pathlib import Path

        Path(a.json).write_text(json.dumps([{k: v for k, v in r.items() if k not in ("abs_errors", "signed_errors")} for r in rows], indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
