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
import subprocess
import sys
import time
from pathlib import Path
from typing import Any, Callable

from helpers import REPO_ROOT, load_benchmark
from sb3_tempo.experiment import TrainingJob, run_training_job

HERE = Path(__file__).resolve().parent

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


def live_workers(log_dir: Path) -> list[int]:
    """The pids among :func:`starts` that still run."""
    return [pid for _, pid in starts(log_dir) if running(pid)]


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


#: The study :func:`drive` runs and the tests rerun: two tiny jobs, one after the other on one local
#: worker, at once on the tests' 2-CPU Ray cluster.
DRILL_JOBS: dict[str, Any] = dict(configs=("run0",), seeds=(0, 1))


def drive(out: str, log_dir: str, backend: str) -> None:
    """The driver a test kills: the tiny study of :data:`DRILL_JOBS` into ``out``."""
    paper = load_benchmark("paper")
    for signum in (signal.SIGTERM, signal.SIGHUP):
        signal.signal(signum, paper._exit_on_signal)
    paper.run_study(tiny_jobs(**DRILL_JOBS), Path(out), make_backend(paper, backend, log_dir))


#: Seconds the driver gets to import, start its worker and have the first job begin.
START_TIMEOUT_S = 120
#: Seconds within which the workers must be gone after their driver was killed.
WORKER_GONE_S = 5
#: Seconds within which a cluster must be idle again after the driver was killed.
CLUSTER_IDLE_S = 30
#: Seconds to wait, once the workers are gone, for a late start of a task of the dead driver.
SETTLE_S = 2.0


def start_driver(out: Path, log_dir: Path, backend: str, env: dict[str, str] | None = None) -> subprocess.Popen:
    """The tiny study in a subprocess (:func:`study_drill.drive`), bounded by the caller."""
    code = (
        f"import sys; sys.path[:0] = [{str(HERE)!r}, {str(REPO_ROOT / 'tests')!r}]; import study_drill; "
        f"study_drill.drive({str(out)!r}, {str(log_dir)!r}, {backend!r})"
    )
    with open(Path(log_dir) / "driver.log", "w") as log:  # a file, not a pipe: a chatty driver never blocks
        return subprocess.Popen([sys.executable, "-c", code], cwd=REPO_ROOT, env=env, stdout=log, stderr=subprocess.STDOUT)


def kill_mid_job_and_rerun(
    tmp_path: Path,
    backend: str,
    signum: int,
    env: dict[str, str] | None = None,
    rerun: bool = True,
    cluster_idle: Callable[[], bool] | None = None,
) -> dict[str, float]:
    """Kill the driver while its first job trains (``signum``); check its workers go; rerun the
    study in this process (``rerun``) and check it finishes, taking the dead driver's claims
    over, with no job running twice at once.

    :param cluster_idle: whether the cluster runs nothing (Ray: every CPU free), checked before the
        rerun: a task of the dead driver whose worker was still starting holds its CPU until Ray ends it.

    :return: ``{"worker_gone_s": ..., "workers": ...}``: how long the workers outlived their
        driver, and how many had started when it was killed.
    """
    paper = load_benchmark("paper")
    out, log_dir = tmp_path / "study", tmp_path / "log"
    log_dir.mkdir()
    driver = start_driver(out, log_dir, backend, env)
    try:
        assert wait_for(lambda: starts(log_dir) or driver.poll() is not None, START_TIMEOUT_S), "no job started in time"
        assert driver.poll() is None, f"the driver ended early: {(log_dir / 'driver.log').read_text()[-2000:]}"
        name, worker = starts(log_dir)[0]
        assert running(worker) and not (out / "runs" / name / paper.DONE_FILE).exists()  # mid-job
        os.kill(driver.pid, signum)
        driver.wait(timeout=30)
        killed = time.monotonic()
        started = len(starts(log_dir))
        # Every worker the driver started must go, not only the first: on Ray both jobs train at
        # once, and a second worker outliving the driver would overlap the rerun's copy of its job.
        gone = wait_for(lambda: not live_workers(log_dir), WORKER_GONE_S)
        worker_gone_s = time.monotonic() - killed
        if cluster_idle is not None:
            assert wait_for(cluster_idle, CLUSTER_IDLE_S), f"the cluster still busy {CLUSTER_IDLE_S} s after the driver was killed"
        time.sleep(SETTLE_S)  # a task that was starting as its driver died notes its start late
        gone = gone and wait_for(lambda: not live_workers(log_dir), WORKER_GONE_S)
        assert gone, f"workers {live_workers(log_dir)} still training {WORKER_GONE_S} s after their driver was killed"
    finally:
        if driver.poll() is None:
            driver.kill()
            driver.wait()
    if not rerun:  # a driver stopped by a signal it handles releases its claims on the way out
        assert not list(out.glob(f"runs/*/{paper.CLAIM_FILE}"))
        return {"worker_gone_s": worker_gone_s, "workers": started}
    logs: list[str] = []
    jobs = tiny_jobs(**DRILL_JOBS)
    status = paper.run_study(jobs, out, make_backend(paper, backend, str(log_dir)), log=logs.append)  # the rerun
    assert status["failed"] == {} and status["busy"] == {}
    assert all(paper.is_done(out, job) for job in jobs), logs
    assert overlaps(log_dir) == "", f"a job ran twice at once: overlaps {overlaps(log_dir)!r}, starts {starts(log_dir)}"
    assert name in status["ran"]  # the interrupted job ran again, after the kill
    if signum == signal.SIGKILL:  # a killed driver's claim is left behind, and taken over
        assert any(f"{name}: taking over the claim of pid {driver.pid}" in line for line in logs), logs
    assert not list(out.glob(f"runs/*/{paper.CLAIM_FILE}"))  # every claim released
    return {"worker_gone_s": worker_gone_s, "workers": started}
