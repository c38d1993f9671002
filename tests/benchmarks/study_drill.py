"""Helpers of the study's fault tests (test_paper_faults.py, test_ray_backend.py).

:func:`guarded` runs a real training job while it holds an exclusive lock named after the job,
so two copies of one job running at the same moment leave a line in ``overlaps``; every start
is noted in ``starts`` (job name and pid). :func:`drive` is the driver the tests start in a
subprocess and kill.
"""

from __future__ import annotations

import fcntl
import functools
import os
import signal
import sys
import time
from pathlib import Path
from typing import Any

from sb3_tempo.experiment import TrainingJob, run_training_job

#: A job small enough to train in seconds: 256 steps (two 128-step rollouts), a 16-unit discriminator.
TINY: dict[str, Any] = dict(total_timesteps=200, n_steps=128, n_epochs=1, disc_hidden=(16,), warm_start=50, score_dtype="float32")


def tiny_jobs(configs: tuple[str, ...] = ("run0", "run4"), seeds: tuple[int, ...] = (0,)) -> list[TrainingJob]:
    """Tiny jobs on the run clip: every configuration x seed."""
    return [TrainingJob(config, "run", seed, **TINY) for config in configs for seed in seeds]


def _note(path: Path, line: str) -> None:
    with open(path, "a") as f:
        f.write(line + "\n")


def guarded(job: dict[str, Any], log_dir: str) -> dict[str, Any]:
    """:func:`run_training_job` under an exclusive per-job lock in ``log_dir``; notes its start and any overlap.

    :param job: a :meth:`TrainingJob.to_dict`.
    :param log_dir: where the locks, ``starts`` and ``overlaps`` live.
    """
    folder = Path(log_dir)
    name = TrainingJob.from_dict(job).name
    fd = os.open(folder / f"{name}.lock", os.O_RDWR | os.O_CREAT, 0o644)
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            _note(folder / "overlaps", f"{name} {os.getpid()}")
            fcntl.flock(fd, fcntl.LOCK_EX)
        _note(folder / "starts", f"{name} {os.getpid()}")
        return run_training_job(job)
    finally:
        os.close(fd)


def guarded_send(job: dict[str, Any], connection: Any, log_dir: str) -> None:
    """:func:`guarded` as a local worker's target: the result goes through ``connection``."""
    connection.send(guarded(job, log_dir))
    connection.close()


def starts(log_dir: Path) -> list[tuple[str, int]]:
    """``(job name, pid)`` of every start :func:`guarded` noted, in order."""
    path = Path(log_dir) / "starts"
    lines = path.read_text().split() if path.exists() else []
    return [(lines[i], int(lines[i + 1])) for i in range(0, len(lines), 2)]


def overlaps(log_dir: Path) -> str:
    """The overlaps :func:`guarded` noted (empty when no job ever ran twice at once)."""
    path = Path(log_dir) / "overlaps"
    return path.read_text() if path.exists() else ""


def running(pid: int) -> bool:
    """Whether ``pid`` runs (a zombie does not)."""
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] != "Z"
    except (OSError, IndexError):
        return False


def wait_for(condition: Any, timeout: float, step: float = 0.02) -> bool:
    """Poll ``condition()`` until it is true or ``timeout`` seconds pass; return its last value."""
    deadline = time.monotonic() + timeout
    while not condition():
        if time.monotonic() > deadline:
            return bool(condition())
        time.sleep(step)
    return True


def make_backend(paper: Any, backend: str, log_dir: str) -> Any:
    """The study's ``backend`` ("local": one worker; "ray": the cluster at ``RAY_ADDRESS``) running :func:`guarded`."""
    if backend == "ray":
        import ray

        ray.cloudpickle.register_pickle_by_value(sys.modules[__name__])  # Ray workers cannot import the tests
        return paper.RayBackend(function=functools.partial(guarded, log_dir=log_dir))
    return paper.LocalBackend(1, target=functools.partial(guarded_send, log_dir=log_dir))


def drive(out: str, log_dir: str, backend: str) -> None:
    """The driver a test kills: the tiny study of :func:`tiny_jobs` (two configurations, seeds 0 and 1) into ``out``."""
    from helpers import load_benchmark

    paper = load_benchmark("paper")
    for signum in (signal.SIGTERM, signal.SIGHUP):
        signal.signal(signum, paper._exit_on_signal)
    paper.run_study(tiny_jobs(seeds=(0, 1)), Path(out), make_backend(paper, backend, log_dir))
