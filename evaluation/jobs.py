"""Evaluation jobs: one episode's full configuration, its fingerprint, and the job list of a run.

A job's key (its episode file name) ends in a fingerprint of everything that can change its result,
with the contents of every file it reads, the project's whole package tree, the numerical
libraries' versions and a plug-in's source (:mod:`evaluation.provenance`), so that results are
never reused across configurations or code.
"""
from __future__ import annotations

import dataclasses
import functools
import hashlib
import json
import os
from dataclasses import dataclass
from pathlib import Path

from perception.plugins import parse_kwargs

from .provenance import file_sha256  # noqa: F401 (re-exported: run_eval and plug-ins use it here)

POSES = ("gt", "fixed", "predicted", "tracked", "tracked-imu", "tracked-rh")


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
    lanes: str = "raw"  # raw | tracked (perception.lane_tracker)
    imu: str = "bmi088"  # bmi088 (an automotive MEMS unit's errors) | exact (an error-free IMU: the bound)
    fingerprint: str = ""  # of every input that can change the result (see job_config)

    @property
    def key(self) -> str:
        name = Path(self.scenario).stem
        sw = f"__{self.sweep[0]}={self.sweep[1]:g}" if self.sweep else ""
        fp = f"__{self.fingerprint}" if self.fingerprint else ""
        return f"{name}{sw}__{self.label.replace(':', '.')}__{self.pose}__{self.agent}__ep{self.episode}{fp}"

    @property
    def label(self) -> str:
        """The detector as the results name it: ``clgo``, ``clgo+lanes`` with tracked lanes,
        ``+exact-imu`` with an error-free IMU (so that a table or a page holding both keeps them
        apart)."""
        label = self.detector if self.lanes == "raw" else f"{self.detector}+lanes"
        return label if self.imu == "bmi088" else f"{label}+exact-imu"


def job_config(job: Job) -> dict:
    """Everything that can change an episode's result, with the contents of the files it reads."""
    from perception.detector import distribution_version
    from scenarios import resolve_path

    from .provenance import library_versions, project_sha256

    files = [str(v) for _, v in job.detector_args if isinstance(v, str) and os.path.isfile(v)]
    files += detector_files(job.detector, job.detector_args)
    return {"scenario": job.scenario, "scenario_sha256": file_sha256(str(resolve_path(job.scenario))),
            "sweep": list(job.sweep) or None, "detector": job.detector,
            "detector_args": {k: v for k, v in job.detector_args},
            "detector_files_sha256": {f: file_sha256(f) if os.path.isfile(f) else "missing" for f in sorted(set(files))},
            "detector_version": distribution_version(job.detector),
            "detector_plugin": detector_plugin_sources(job.detector, job.detector_args),
            "agent": job.agent, "agent_args": {k: v for k, v in job.agent_args},
            "agent_plugin": agent_plugin_sources(job.agent), "pose": job.pose, "lanes": job.lanes,
            "imu": job.imu,
            "episode": job.episode, "seed": job.seed, "max_steps": job.max_steps,
            "project_sha256": project_sha256(), "libraries": library_versions()}


def detector_plugin_sources(name: str, args: tuple) -> dict | None:
    """A plug-in detector's package and its bases' packages (``None`` for a built-in: the
    project's tree covers it)."""
    from perception.detector import BUILTIN, resolve

    from .detectors import make_detector
    from .provenance import plugin_sources

    if name in BUILTIN:
        return None
    return plugin_sources(resolve(name), type(make_detector(name, args)))


def agent_plugin_sources(name: str) -> dict | None:
    """A plug-in agent's package and its bases' packages (``None`` for a built-in)."""
    import agents

    from .provenance import plugin_sources

    if name in agents.BUILTIN:
        return None
    return plugin_sources(agents.resolve(name))


def detector_files(name: str, args: tuple) -> tuple[str, ...]:
    """The files whose contents change the results of detector ``name`` made with ``args``: its
    ``files()`` (weights, its own source, those of the detectors it wraps), and the source of the
    factory it was made by. Paths relative to the working directory where they lie below it.
    Asked once per process and detector (making one to ask it loads its weights); the files'
    contents are hashed separately, so an edit between two runs is still seen."""
    from perception.detector import resolve

    return _detector_files(name, args, os.getcwd(), resolve(name))


@functools.lru_cache(maxsize=64)
def _detector_files(name: str, args: tuple, cwd: str, factory) -> tuple[str, ...]:
    from perception.detector import detector_files as files_of

    from .detectors import make_detector

    out = []
    for f in files_of(make_detector(name, args), factory):
        path = Path(f).resolve()
        try:
            path = path.relative_to(cwd)
        except ValueError:
            pass
        out.append(str(path))
    return tuple(out)


def fingerprint(config: dict) -> str:
    return hashlib.sha256(json.dumps(config, sort_keys=True).encode()).hexdigest()[:12]


def check_sweep_poses(family: str, poses, detector: str, det_args: tuple) -> None:
    """A sweep that changes nothing for the pose sources or the detector given (``pose-latency``
    with ``fixed``, ``calibration-pitch`` with the pose-blind ``oracle``, ``pose-noise`` with a
    detector that has no such argument) would score one episode five times: refuse it."""
    from perception.detector import traits

    from scenarios.sweeps import AFFECTS, DETECTOR_SWEEPS, POSE_GIVEN, detector_args

    affected = AFFECTS.get(family)
    if affected is not None and not affected & set(poses):
        raise ValueError(f"--sweep {family} changes nothing for pose source(s) {', '.join(poses)}; it acts on "
                         f"{', '.join(sorted(affected))}")
    if family in POSE_GIVEN:
        from .detectors import make_detector

        if family in DETECTOR_SWEEPS:
            kwargs = {**dict(det_args), **detector_args(family, 1.0)}
            det = make_detector(detector, tuple(sorted(kwargs.items())))  # a detector without the arguments fails here
        else:
            det = make_detector(detector, det_args)
        if not traits(det).uses_pose:
            raise ValueError(f"--sweep {family} changes nothing for detector {detector!r}: its lanes do not "
                             f"depend on the pose it is given (use oracle-2d as the pose-sensitive reference)")


def check_sweep_changes(scenario: str, family: str, values) -> None:
    """A sweep whose severities all give the same scenario (bump-height on a road without bumps)
    would score one episode five times as a flat curve: refuse it, naming the scenario. Every
    sweep point must also fit the scenario's road (the road-length check of a scenario file)."""
    from clgo_env.road import ROAD_END_MARGIN_M
    from scenarios import load
    from scenarios.sweeps import DETECTOR_SWEEPS, apply_sweep

    sc = load(scenario)
    length = sum(p.length_m for p in sc.road.pieces)
    for v in values:
        pt = apply_sweep(sc, family, v)
        need = pt.start_s_m + pt.route_length_m + ROAD_END_MARGIN_M
        if length < need:
            raise ValueError(f"--sweep {family}={v:g} on scenario {scenario!r}: the road is {length:.0f} m long, the "
                             f"sweep point's speed profile needs {need:.0f} m (episodes would end at the road's end "
                             f"and be scored as finished); run it on a longer road")
    if family in DETECTOR_SWEEPS:
        return
    if len({apply_sweep(sc, family, v) for v in values}) == 1:
        raise ValueError(f"--sweep {family} changes nothing in scenario {scenario!r} (every severity gives the "
                         f"same scenario); run it on its base scenario or on one that has what it varies")


def _check_names(agent: str, scenarios: list[str]) -> None:
    """Unknown or malformed scenarios and unknown agents fail here, before the fingerprints make
    the detector (which imports torch and loads the weights): a typo answers at once."""
    import agents
    from scenarios import load, resolve_path

    names: dict[str, str] = {}
    for sc in dict.fromkeys(scenarios):
        name, path = load(sc).name, str(resolve_path(sc).resolve())
        if names.setdefault(name, path) != path:
            raise ValueError(f"two scenario files are both named {name!r} ({names[name]} and {path}); results are "
                             f"kept per name, so give each file its own `name`")
    if agent not in agents.BUILTIN:
        agents.resolve(agent)


def build_jobs(a) -> list[Job]:
    """The jobs of a run: scenarios (or a sweep) x pose sources x seeds, each fingerprinted."""
    from scenarios import SUITES, suite_scenarios

    suite = SUITES[getattr(a, "suite", "default")]
    names = a.scenarios or suite_scenarios(getattr(a, "suite", "default"))
    agent = a.agent or suite.agent
    seeds = getattr(a, "seeds", 0) or getattr(a, "episodes", 0) or suite.seeds
    det_args = tuple(sorted(parse_kwargs(a.detector_arg, "--detector-arg").items()))
    agent_args = tuple(sorted(parse_kwargs(a.agent_arg, "--agent-arg").items()))
    jobs = []
    if a.sweep:
        from scenarios.sweeps import SWEEPS

        if a.sweep not in SWEEPS:
            raise ValueError(f"--sweep must be one of {', '.join(SWEEPS)}, got {a.sweep!r}")
        base, values = SWEEPS[a.sweep]
        check_sweep_poses(a.sweep, a.pose, a.detector, det_args)
        specs = []
        for scenario in dict.fromkeys(a.scenarios or [base]):
            check_sweep_changes(scenario, a.sweep, values)
            specs += [(scenario, (a.sweep, v)) for v in values]
    else:
        specs = [(n, ()) for n in names]
    _check_names(agent, [sc for sc, _ in specs])
    for sc, sw in specs:
        args = det_args
        if sw:
            from scenarios.sweeps import detector_args

            extra = detector_args(*sw)
            args = tuple(sorted({**dict(det_args), **extra}.items())) if extra else det_args
        for pose in a.pose:
            for ep in range(seeds):
                job = Job(sc, a.detector, pose, ep, a.seed + ep, agent, args, a.max_steps, a.video, sw,
                          agent_args, getattr(a, "lanes", "raw"), getattr(a, "imu", "bmi088"))
                jobs.append(dataclasses.replace(job, fingerprint=fingerprint(job_config(job))))
    return jobs
