"""Closed-loop evaluation: scenarios x detectors x pose sources, lane keeping scored on ground truth.

    python run_eval.py [--scenarios NAME|PATH ...] [--detector NAME] [--pose gt fixed predicted tracked]
                       [--agent pure-pursuit] [--episodes N] [--seed S] [--out DIR] [--workers N]
                       [--video] [--sweep bump-height|roughness|brake-decel]

Prints one row per scenario x pipeline, writes ``results.json`` and ``results.csv`` (atomically),
one PNG per scenario (lateral offset and camera pitch over time, per pipeline) under ``plots/``,
and each episode under ``episodes/`` as soon as it ends: running the same command again with the
same ``--out`` resumes, skipping the episodes already there. An episode's file name carries a
fingerprint of everything that can change its result (scenario file contents, sweep point,
detector and its arguments, the contents of any weights file it reads, agent and its arguments,
pose source, seed, step cap), so a rerun with another configuration runs its own episodes beside
the old ones and never reuses them; ``results.json`` records each episode's configuration.
``--workers N`` runs episodes in N processes; the results are identical to a serial run (every
episode is seeded on its own). Bad input exits with status 2 and one line naming what was wrong
(``--debug`` shows the traceback); Ctrl-C exits with status 130 and keeps finished episodes.
"""
from __future__ import annotations

import argparse
import csv
import functools
import hashlib
import io
import json
import math
import os
import signal
import sys
import dataclasses
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from tqdm import tqdm

from perception.plugins import parse_kwargs

DEFAULT_DETECTOR = "clgo"
POSES = ("gt", "fixed", "predicted", "tracked")


@dataclass(frozen=True)
class Job:
    scenario: str  # name or path
    detector: str
    pose: str
    episode: int
    seed: int
    agent: str = "pure-pursuit"
    detector_args: tuple = ()
    max_steps: int = 0  # 0 = the scenario's duration
    video: bool = False
    sweep: tuple = ()  # (family, value) when part of a sweep
    agent_args: tuple = ()
    fingerprint: str = ""  # of every input that can change the result (see job_config)

    @property
    def key(self) -> str:
        name = Path(self.scenario).stem
        sw = f"__{self.sweep[0]}={self.sweep[1]:g}" if self.sweep else ""
        fp = f"__{self.fingerprint}" if self.fingerprint else ""
        return f"{name}{sw}__{self.detector.replace(':', '.')}__{self.pose}__{self.agent}__ep{self.episode}{fp}"


@functools.lru_cache(maxsize=64)
def file_sha256(path: str) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def job_config(job: Job) -> dict:
    """Everything that can change an episode's result, with the contents of the files it reads."""
    from perception.detector import resolve
    from scenarios import resolve_path

    files = [str(v) for _, v in job.detector_args if isinstance(v, str) and os.path.isfile(v)]
    extra = getattr(resolve(job.detector), "fingerprint_files", None)
    if extra is not None:
        files += [str(f) for f in extra(dict(job.detector_args))]
    return {"scenario": job.scenario, "scenario_sha256": file_sha256(str(resolve_path(job.scenario))),
            "sweep": list(job.sweep) or None, "detector": job.detector,
            "detector_args": {k: v for k, v in job.detector_args},
            "detector_files_sha256": {f: file_sha256(f) if os.path.isfile(f) else "missing" for f in sorted(set(files))},
            "agent": job.agent, "agent_args": {k: v for k, v in job.agent_args}, "pose": job.pose,
            "episode": job.episode, "seed": job.seed, "max_steps": job.max_steps}


def fingerprint(config: dict) -> str:
    return hashlib.sha256(json.dumps(config, sort_keys=True).encode()).hexdigest()[:12]


_DETECTORS: dict = {}


def make_detector(name: str, args: tuple):
    from perception.detector import create

    key = (name, args)
    if key not in _DETECTORS:
        _DETECTORS[key] = create(name, **dict(args))
    return _DETECTORS[key]


def load_scenario(job: Job):
    from scenarios import load

    sc = load(job.scenario)
    if job.sweep:
        from scenarios.sweeps import apply_sweep

        sc = apply_sweep(sc, *job.sweep)
    return sc


def run_episode(job: Job, out_dir: Path | None = None, scenario=None) -> dict:
    """One episode; returns its summary and per-step traces (JSON-ready). ``scenario`` replaces
    the job's scenario file (tests build scenarios in code)."""
    import agents
    from clgo_env.env import LaneKeepingEnv
    from clgo_env.scoring import score_episode
    from perception.metrics import Accumulator
    from perception.pipeline import PerceptionPipeline

    sc = scenario or load_scenario(job)
    env = LaneKeepingEnv(sc)
    det = make_detector(job.detector, job.detector_args)
    pipe = PerceptionPipeline(det, job.pose)
    agent = agents.create(job.agent, scenario=sc, dt=1.0 / sc.policy_hz, **dict(job.agent_args))
    obs, info = env.reset(seed=job.seed)
    pipe.reset()
    agent.reset()
    acc = Accumulator()
    tr = {k: [] for k in ("t", "offset", "pitch_true", "pitch_used", "pitch_est", "height_true", "height_used",
                          "lat_accel", "speed")}
    errors, frames = [], []
    terminated = truncated = False
    s0, steps = info["s"], 0
    while not (terminated or truncated):
        d = pipe(obs, info)
        if d.error:
            errors.append({"t": info["t"], "error": d.error})
        lanes = [l.points for l in d.lanes]
        acc.add(lanes, [l.prob for l in d.lanes], info["lane_lines"], info["lane_visibility"])
        pose = d.pose
        tr["pitch_used"].append(pose.pitch_rad if pose else math.nan)
        tr["height_used"].append(pose.height_m if pose else math.nan)
        tr["pitch_est"].append(d.estimated_pose.pitch_rad if d.estimated_pose else math.nan)
        if job.video:
            frames.append(_overlay(obs["image"], info, lanes, pose, env.K))
        action = agent.act(d, obs, info)
        obs, _, terminated, truncated, info = env.step(action)
        for k, v in (("t", info["t"]), ("offset", info["lateral_offset"]), ("pitch_true", info["cam_pitch"]),
                     ("height_true", info["cam_height"]), ("lat_accel", info["lat_accel"]), ("speed", info["speed"])):
            tr[k].append(float(v))
        steps += 1
        if job.max_steps and steps >= job.max_steps:
            truncated = True
    expected = sc.route_length_m if not job.max_steps else sc.route_length_m * min(1.0, steps / (sc.duration_s * sc.policy_hz))
    score = score_episode(tr["t"], tr["offset"], env.road.lane_width, tr["lat_accel"], info["s"] - s0, expected,
                          terminated, env.dt, info.get("termination", ""))
    pu, pt = np.array(tr["pitch_used"]), np.array(tr["pitch_true"])
    hu, ht = np.array(tr["height_used"]), np.array(tr["height_true"])
    # the pose used at step k was estimated from the frame before the k-th physics step
    pt_prev = np.concatenate([[pt[0]], pt[:-1]]) if len(pt) else pt
    ht_prev = np.concatenate([[ht[0]], ht[:-1]]) if len(ht) else ht
    lane_metric = acc.summary()
    result = {
        "key": job.key, "scenario": sc.name, "detector": job.detector, "pose": job.pose, "agent": job.agent,
        "episode": job.episode, "seed": job.seed, "sweep": list(job.sweep) or None,
        "config": job_config(job), **score.to_dict(),
        "pitch_rms_error_deg": float(np.degrees(np.sqrt(np.nanmean((pu - pt_prev) ** 2)))) if len(pu) else math.nan,
        "height_rms_error_m": float(np.sqrt(np.nanmean((hu - ht_prev) ** 2))) if len(hu) else math.nan,
        "lane_f_score": lane_metric["f_score"] * 100, "lane_x_error_near": lane_metric["x_error_near"],
        "lane_x_error_far": lane_metric["x_error_far"], "lane_z_error_near": lane_metric["z_error_near"],
        "lane_z_error_far": lane_metric["z_error_far"],
        "detector_errors": len(errors), "detector_error_examples": errors[:5], "trace": tr,
    }
    if job.video and out_dir is not None and frames:
        _write_video(out_dir / "videos" / f"{job.key}.mp4", frames, int(sc.policy_hz))
    return result


def _overlay(image, info, lanes, pose, K):
    """True lanes (green) and detected lanes (red), both drawn with the true pose: where they lie."""
    from clgo_env.draw import DETECTED_COLOUR, draw_lanes

    img = draw_lanes(image.copy(), info["lane_lines"], info["cam_height"], info["cam_pitch"], K,
                     visibility=info["lane_visibility"])
    return draw_lanes(img, lanes, info["cam_height"], info["cam_pitch"], K, DETECTED_COLOUR)


def _write_video(path: Path, frames, fps: int) -> None:
    import cv2

    from clgo_env.atomic import atomic_path

    h, w = frames[0].shape[:2]
    with atomic_path(path) as tmp:
        vw = cv2.VideoWriter(str(tmp), cv2.VideoWriter_fourcc(*"mp4v"), fps, (w, h))
        for f in frames:
            vw.write(f)
        vw.release()


# ---------------------------------------------------------------------------------------------
SUMMARY_FIELDS = ("scenario", "sweep", "detector", "pose", "agent", "episodes", "composite", "rms_offset_m",
                  "max_abs_offset_m", "departures", "time_out_of_lane_s", "route_completion", "pitch_rms_error_deg",
                  "height_rms_error_m", "lane_f_score", "lane_x_error_near", "lane_x_error_far", "lane_z_error_near",
                  "lane_z_error_far", "detector_errors")


def aggregate(results: list[dict]) -> list[dict]:
    groups: dict = {}
    for r in results:
        sweep = f"{r['sweep'][0]}={r['sweep'][1]:g}" if r.get("sweep") else ""
        groups.setdefault((r["scenario"], sweep, r["detector"], r["pose"], r["agent"]), []).append(r)
    rows = []
    for (sc, sweep, det, pose, agent), rs in groups.items():
        row = {"scenario": sc, "sweep": sweep, "detector": det, "pose": pose, "agent": agent, "episodes": len(rs)}
        for k in SUMMARY_FIELDS[6:]:
            vals = [r[k] for r in rs]
            row[k] = float(np.sum(vals)) if k in ("departures", "detector_errors") else float(np.nanmean(vals))
        rows.append(row)
    return rows


def table(rows: list[dict]) -> str:
    cols = [("scenario", 17, "s"), ("sweep", 18, "s"), ("detector", 10, "s"), ("pose", 10, "s"),
            ("composite", 9, ".1f"), ("rms_offset_m", 8, ".3f"), ("max_abs_offset_m", 8, ".3f"), ("departures", 5, ".0f"),
            ("pitch_rms_error_deg", 8, ".3f"), ("height_rms_error_m", 8, ".3f"), ("lane_f_score", 7, ".1f"),
            ("lane_x_error_near", 7, ".3f"), ("detector_errors", 6, ".0f")]
    heads = ["scenario", "sweep", "detector", "pose", "score", "rms[m]", "max[m]", "dep", "pitch°", "h[m]", "F", "Xnear", "err"]
    if not any(r["sweep"] for r in rows):
        cols, heads = [c for c in cols if c[0] != "sweep"], [h for h in heads if h != "sweep"]
    lines = ["".join(f"{h:>{w}} " if i > 3 else f"{h:<{w}} " for i, (h, (_, w, _)) in enumerate(zip(heads, cols)))]
    for r in rows:
        lines.append("".join((f"{r[k]:<{w}} " if f == "s" else f"{r[k]:>{w}{f}} ") for k, w, f in cols))
    return "\n".join(lines)


def write_outputs(out: Path, results: list[dict], args=None) -> list[dict]:
    from perception.io import atomic_write_text

    rows = aggregate(results)
    slim = [{k: v for k, v in r.items() if k != "trace"} for r in results]
    doc = {"summary": rows, "episodes": slim}
    if args is not None:
        doc = {"command": {k: (str(v) if isinstance(v, Path) else v) for k, v in vars(args).items()
                           if k not in ("workers", "debug")}, **doc}
    atomic_write_text(out / "results.json", json.dumps(doc, indent=2))
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=list(SUMMARY_FIELDS))
    w.writeheader()
    w.writerows(rows)
    atomic_write_text(out / "results.csv", buf.getvalue())
    from clgo_env.plots import plot_scenarios, plot_sweeps

    plot_scenarios(out / "plots", results)
    from scenarios.sweeps import UNITS

    plot_sweeps(out / "plots", rows, UNITS)
    return rows


def _run_and_store(args):
    job, out = args
    from perception.io import atomic_write_text

    path = out / "episodes" / f"{job.key}.json"
    if path.exists():
        return json.loads(path.read_text())
    r = run_episode(job, out)
    atomic_write_text(path, json.dumps(r))
    return r


def _set_threads(n: int) -> None:
    """One torch thread pool per process, sized so workers x threads <= cores (oversubscribed
    OpenMP pools run tens of times slower)."""
    import torch

    torch.set_num_threads(n)


def _worker_init(n: int) -> None:
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the parent's to handle
    _set_threads(n)


def build_jobs(a) -> list[Job]:
    from scenarios import list_scenarios

    det_args = tuple(sorted(parse_kwargs(a.detector_arg, "--detector-arg").items()))
    agent_args = tuple(sorted(parse_kwargs(a.agent_arg, "--agent-arg").items()))
    names = a.scenarios or list_scenarios()
    jobs = []
    if a.sweep:
        from scenarios.sweeps import SWEEPS

        if a.sweep not in SWEEPS:
            raise ValueError(f"--sweep must be one of {', '.join(SWEEPS)}, got {a.sweep!r}")
        base, values = SWEEPS[a.sweep]
        specs = [(a.scenarios[0] if a.scenarios else base, (a.sweep, v)) for v in values]
    else:
        specs = [(n, ()) for n in names]
    for sc, sw in specs:
        for pose in a.pose:
            for ep in range(a.episodes):
                job = Job(sc, a.detector, pose, ep, a.seed + ep, a.agent, det_args, a.max_steps, a.video, sw,
                          agent_args)
                jobs.append(dataclasses.replace(job, fingerprint=fingerprint(job_config(job))))
    return jobs


def check_setup(a, jobs: list[Job]) -> None:
    """Fail before any episode runs: unknown names, bad arguments, unreadable weights, scenario
    errors, and pose sources the detector cannot serve."""
    import agents
    from perception.detector import create
    from scenarios import load

    for sc in {j.scenario for j in jobs}:
        load(sc)
    det = create(a.detector, **parse_kwargs(a.detector_arg, "--detector-arg"))
    _DETECTORS[(a.detector, jobs[0].detector_args if jobs else ())] = det
    needs = sorted({j.pose for j in jobs} & {"predicted", "tracked"})
    if needs and not getattr(det, "estimates_pose", False):
        raise ValueError(f"detector {a.detector!r} does not estimate the camera pose (estimates_pose = False), "
                         f"so --pose {' '.join(needs)} cannot run; use --pose gt fixed, or give it a pose "
                         f"estimator (ipm-classic: --detector-arg pose_estimator=clgo)")
    first = load(jobs[0].scenario) if jobs else None
    agents.create(a.agent, scenario=first, dt=1.0 / first.policy_hz if first else 0.05,
                  **parse_kwargs(a.agent_arg, "--agent-arg"))


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="run_eval.py", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--scenarios", nargs="*", help="names or TOML paths (default: every built-in)")
    p.add_argument("--detector", default=DEFAULT_DETECTOR)
    p.add_argument("--detector-arg", action="append", help="key=value passed to the detector")
    p.add_argument("--pose", nargs="+", default=list(POSES), choices=POSES)
    p.add_argument("--agent", default="pure-pursuit")
    p.add_argument("--agent-arg", action="append", help="key=value passed to the agent")
    p.add_argument("--episodes", type=int, default=1)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", type=Path, default=Path("results/eval"))
    p.add_argument("--workers", type=int, default=1)
    p.add_argument("--video", action="store_true", help="write an MP4 per episode with detected and true lanes")
    p.add_argument("--sweep", help="bump-height | roughness | brake-decel")
    p.add_argument("--max-steps", type=int, default=0, help="cap steps per episode (smoke tests)")
    p.add_argument("--debug", action="store_true", help="show tracebacks instead of one-line errors")
    a = p.parse_args(argv)
    for name, v, lo in (("--episodes", a.episodes, 1), ("--workers", a.workers, 1), ("--max-steps", a.max_steps, 0)):
        if v < lo:
            p.error(f"{name} must be >= {lo}, got {v}")
    try:
        jobs = build_jobs(a)
        check_setup(a, jobs)
    except (ValueError, KeyError, RuntimeError, TypeError, OSError) as e:
        if a.debug:
            raise
        msg = e.args[0] if isinstance(e, KeyError) and e.args else e
        print(f"error: {msg}", file=sys.stderr)
        return 2
    a.out.mkdir(parents=True, exist_ok=True)
    work = [(j, a.out) for j in jobs]
    results = []
    try:
        if a.workers > 1:
            import multiprocessing as mp

            threads = max(1, (os.cpu_count() or 1) // a.workers)
            with mp.get_context("spawn").Pool(a.workers, initializer=_worker_init, initargs=(threads,)) as pool:
                for r in tqdm(pool.imap(_run_and_store, work), total=len(work), desc="episodes"):
                    results.append(r)
        else:
            _set_threads(os.cpu_count() or 1)
            for w in tqdm(work, desc="episodes"):
                results.append(_run_and_store(w))
    except KeyboardInterrupt:
        if a.debug:
            raise
        done = sum((a.out / "episodes" / f"{j.key}.json").exists() for j in jobs)
        print(f"\ninterrupted: {done} of {len(jobs)} episodes are saved under {a.out / 'episodes'}; "
              f"run the same command again to resume", file=sys.stderr)
        return 130
    rows = write_outputs(a.out, results, a)
    print(table(rows))
    print(f"results: {a.out / 'results.json'}  {a.out / 'results.csv'}  plots: {a.out / 'plots'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
