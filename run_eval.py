"""Closed-loop evaluation: scenarios x detectors x pose sources, lane keeping scored on ground truth.

    python run_eval.py [--suite default|hard] [--scenarios NAME|PATH ...] [--detector NAME]
                       [--pose gt fixed predicted tracked] [--agent NAME] [--seeds N] [--seed S]
                       [--out DIR] [--workers N] [--video] [--sweep FAMILY]

Prints the scorecard (mean score with a 95 % interval over seeds, departures, resilience against
the true pose, paired by seed) and writes it as ``scorecard.json``; writes ``results.json`` and
``results.csv`` (atomically),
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
import dataclasses
import os
import sys
from dataclasses import dataclass, field
from pathlib import Path

from evaluation.jobs import POSES, Job, build_jobs, file_sha256, fingerprint, job_config  # noqa: F401
from perception.cli import InputError, input_errors

# highway-env, torch and matplotlib load only once a run starts, so that --help and argument errors
# answer at once; the episode API stays importable from here (run_eval.run_episode)
_LAZY = {"run_episode": "evaluation.episode"}


def __getattr__(name):
    if name in _LAZY:
        import importlib

        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'run_eval' has no attribute {name!r}")

DEFAULT_DETECTOR = "clgo"


@dataclass
class Args:
    """The command line (field order is the order ``results.json`` records it in)."""

    suite: str = "default"
    scenarios: list[str] | None = None
    detector: str = DEFAULT_DETECTOR
    detector_arg: list[str] | None = None
    pose: list[str] = field(default_factory=lambda: list(POSES))
    agent: str | None = None
    agent_arg: list[str] | None = None
    seeds: int = 0
    episodes: int = 0
    seed: int = 0
    out: Path = Path("results/eval")
    workers: int = 1
    backend: str = "local"
    ray_address: str | None = None
    ray_cpus_per_task: int = 1
    video: bool = False
    sweep: str | None = None
    max_steps: int = 0
    lanes: str = "raw"
    imu: str = "bmi088"
    check_headroom: bool = False
    debug: bool = False


HELP = {
    "suite": "default (7 scenarios, pure pursuit, 1 seed) | hard (scenarios/hard, curve-speed, 3 seeds)",
    "scenarios": "names or TOML paths (default: the suite's)",
    "agent": "the agent (default: the suite's)",
    "seeds": "drives per scenario, each with another start offset, roughness, textures and traffic (default: the suite's)",
    "episodes": "the same as --seeds (its older name)",
    "seed": "the first seed",
    "detector_arg": "key=value passed to the detector",
    "agent_arg": "key=value passed to the agent",
    "video": "write an MP4 per episode with detected and true lanes",
    "sweep": "bump-height | roughness | brake-decel | calibration-pitch | calibration-height | load | "
             "mount-shift | drift | pose-latency",
    "max_steps": "cap steps per episode (smoke tests)",
    "lanes": "raw: the agent gets the detector's lanes | tracked: lines tracked over frames on one filtered "
             "road model, confirmed before use (perception.lane_tracker); its rows are named DETECTOR+lanes",
    "imu": "bmi088: the IMU with an automotive MEMS unit's errors (clgo_env.imu) | exact: error-free, the bound "
           "a gyro allows (rows named DETECTOR+exact-imu)",
    "debug": "show tracebacks instead of one-line errors",
    "check_headroom": "after the run: does each scenario separate gt from fixed (evaluation.headroom)? "
                      "Writes headroom.json; exit status 1 if not",
    "workers": "local backend: episodes in this many processes",
    "backend": "local (this machine, --workers processes) | ray (one Ray task per episode)",
    "ray_address": "the Ray cluster to join (default: start a local one)",
    "ray_cpus_per_task": "CPUs (and torch threads) each episode task declares",
}


def _out_path(text: str) -> Path:
    if not text.strip():
        raise argparse.ArgumentTypeError("is empty; give a directory for the results (e.g. --out results/run)")
    return Path(text)


def parse_args(argv=None) -> Args:
    p = argparse.ArgumentParser(prog="run_eval.py", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    for f in dataclasses.fields(Args):
        flag, default = f"--{f.name.replace('_', '-')}", Args().__getattribute__(f.name)
        kw = {"help": HELP.get(f.name)}
        if f.name == "scenarios":
            p.add_argument(flag, nargs="*", **kw)
        elif f.name == "pose":
            p.add_argument(flag, nargs="+", default=default, choices=POSES)
        elif f.name == "suite":
            from scenarios import SUITES

            p.add_argument(flag, default=default, choices=sorted(SUITES), help=HELP[f.name])
        elif f.name == "backend":
            p.add_argument(flag, default=default, choices=("local", "ray"), help=HELP[f.name])
        elif f.name == "imu":
            p.add_argument(flag, default=default, choices=("bmi088", "exact"), help=HELP[f.name])
        elif f.name == "lanes":
            from perception.types import LANE_MODES

            p.add_argument(flag, default=default, choices=LANE_MODES, help=HELP[f.name])
        elif f.name in ("detector_arg", "agent_arg"):
            p.add_argument(flag, action="append", **kw)
        elif isinstance(default, bool):
            p.add_argument(flag, action="store_true", **kw)
        else:
            p.add_argument(flag, type=_out_path if f.name == "out" else type(default) if default is not None else str,
                           default=default, **kw)
    a = Args(**vars(p.parse_args(argv)))
    for name, v, lo in (("--seeds", a.seeds, 0), ("--episodes", a.episodes, 0), ("--workers", a.workers, 1),
                        ("--max-steps", a.max_steps, 0), ("--seed", a.seed, 0),
                        ("--ray-cpus-per-task", a.ray_cpus_per_task, 1)):
        if v < lo:
            p.error(f"{name} must be >= {lo}, got {v}")
    from scenarios import SUITES

    hint = suite_hint(a)
    if hint:
        print(hint, file=sys.stderr)
    suite = SUITES[a.suite]
    a.agent = a.agent or suite.agent
    a.seeds = a.seeds or a.episodes or suite.seeds
    return a


def suite_hint(a: Args) -> str | None:
    """A line for a run that gives another suite's scenarios without its settings: ``--scenarios
    hard/tight_curves`` alone is driven by the default suite's agent (pure pursuit, at the
    scenario's speed, into bends written for curve-speed), which leaves the lane where the suite's
    agent does not; say so, and how to get the suite's agent and seeds."""
    from scenarios import DIR, SUITES, suite_scenarios

    if a.agent or not a.scenarios or a.sweep:
        return None
    for name, suite in SUITES.items():
        if name == a.suite or not suite.directory:
            continue
        own = set(suite_scenarios(name))
        folder = (DIR / suite.directory).resolve()
        if all(s in own or Path(s).resolve().parent == folder for s in a.scenarios):
            here = SUITES[a.suite]
            return (f"note: {', '.join(a.scenarios)} {'is' if len(a.scenarios) == 1 else 'are'} of the {name} suite, "
                    f"written for its agent {suite.agent} ({suite.seeds} seeds); driven here by {here.agent}, the "
                    f"{a.suite} suite's: add --suite {name} (or --agent {suite.agent}) to drive it as the suite does")
    return None


def main(argv=None) -> int:
    a = parse_args(argv)
    from evaluation.check import check_setup

    try:
        with input_errors(a.debug):
            if a.check_headroom and not {"gt", "fixed"} <= set(a.pose):
                raise ValueError("--check-headroom compares --pose gt and fixed; give both")
            if a.check_headroom and a.sweep:
                raise ValueError("--check-headroom checks each scenario at its own fault; it cannot run with --sweep")
            jobs = build_jobs(a)
            check_setup(a, jobs)
            check_out(a.out)
            lock = lock_out(a.out)
    except InputError as e:
        return e.status
    try:
        return _run(a, jobs)
    finally:
        lock.close()


def check_out(out: Path) -> None:
    """``--out`` must be a directory this process can write (created if missing), checked before
    any episode runs: a typo or a read-only place answers at once, not after the work."""
    from perception.cli import check_output_dir

    if out.exists() and not out.is_dir():
        raise ValueError(f"--out {out} is a file; give a directory (it is created if missing)")
    check_output_dir(out, "--out")


def lock_out(out: Path):
    """An exclusive lock on ``out/.lock`` for the run (``fcntl.flock``: released by the kernel if
    the process dies, so a crash leaves no stale lock); a second run on the same ``--out`` is
    refused instead of both writing results.json."""
    import fcntl

    fh = open(out / ".lock", "a+")
    try:
        fcntl.flock(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        fh.seek(0)
        holder = fh.read().strip() or "another process"
        fh.close()
        raise ValueError(f"--out {out} is in use by another run_eval.py ({holder}); wait for it to finish "
                         f"or give another --out") from None
    fh.seek(0)
    fh.truncate()
    fh.write(f"pid {os.getpid()}")
    fh.flush()
    return fh


def _run(a: Args, jobs: list) -> int:
    # imported once the input is known to be good: a bad-input error answers without them
    from evaluation.report import table, write_outputs
    from evaluation.runner import run_jobs, run_jobs_ray
    from evaluation.scorecard import table as scorecard_table

    try:
        if a.backend == "ray":
            results = run_jobs_ray(jobs, a.out, a.ray_address, a.ray_cpus_per_task)
        else:
            results = run_jobs(jobs, a.out, a.workers)
    except RuntimeError as e:  # e.g. Ray is not installed
        print(f"error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        if a.debug:
            raise
        done = sum((a.out / "episodes" / f"{j.key}.json").exists() for j in jobs)
        print(f"\ninterrupted: {done} of {len(jobs)} episodes are saved under {a.out / 'episodes'}; "
              f"run the same command again to resume", file=sys.stderr)
        return 130
    rows, card = write_outputs(a.out, results, a)
    print(table(rows))
    print()
    print(scorecard_table(card))
    failed = [r for r in results if r.get("failed")]
    if failed:
        print(f"{len(failed)} of {len(results)} episodes failed (after a retry); see 'failed' in results.json, "
              f"e.g. {failed[0]['key']}: {failed[0]['error']}", file=sys.stderr)
        if len(failed) == len(results):
            print("error: every episode failed; nothing was measured", file=sys.stderr)
            return 1
    print(f"results: {a.out / 'results.json'}  {a.out / 'results.csv'}  {a.out / 'scorecard.json'}  "
          f"plots: {a.out / 'plots'}  page: {a.out / 'index.html'}")
    if a.check_headroom:
        from evaluation import headroom

        res = headroom.write(a.out, card, results)
        print()
        print(headroom.table(res))
        return 0 if res and all(r["headroom"] for r in res) else 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
