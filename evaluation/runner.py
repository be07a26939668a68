"""Running jobs: serially or in a process pool, each episode stored as soon as it ends (resume)."""
from __future__ import annotations

import json
import signal
from pathlib import Path

from .episode import run_episode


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


def run_jobs(jobs: list, out: Path, workers: int = 1) -> list[dict]:
    """Every job's result, in job order; episodes already under ``out/episodes`` are read, not rerun.
    ``workers > 1``: a pool of spawned processes, each with ``cores // workers`` torch threads."""
    import multiprocessing as mp
    import os

    from tqdm import tqdm

    work = [(j, out) for j in jobs]
    if workers <= 1:
        _set_threads(os.cpu_count() or 1)
        return [_run_and_store(w) for w in tqdm(work, desc="episodes")]
    threads = max(1, (os.cpu_count() or 1) // workers)
    with mp.get_context("spawn").Pool(workers, initializer=_worker_init, initargs=(threads,)) as pool:
        return list(tqdm(pool.imap(_run_and_store, work), total=len(work), desc="episodes"))
