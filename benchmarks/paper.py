"""The paper's study, end to end: five configurations x three motions x seeds, 10,000 steps each.

Every job (:class:`sb3_tempo.experiment.TrainingJob`: configuration, motion, seed, the paper's
PPO settings, 2x1024 discriminators) runs in its own worker process on this machine
(``--workers``, default: the number of cores), or as a Ray task (``--backend ray``; the cluster
address comes from ``RAY_ADDRESS`` as usual, Ray is an optional extra). Output under ``--out``
(default ``benchmarks/results/paper/``):

* ``runs/<config>-<motion>-seed<seed>/``: ``metrics.json`` and ``metrics.csv`` (one row per
  100 steps: step, reward, reward_neg_log, pose_error, disc_loss, d_ref, d_policy, accuracy,
  d_local, d_global, d_amp), then ``done.json`` written last (atomically); a failed run leaves ``error.json`` with
  the error and its traceback instead, and the other runs go on;
* ``summary.json``: mean ± std over seeds per configuration x motion of the final reward,
  pose error and discriminator loss, wall time and steps/s, and the changes relative to Run 0;
* ``table.md``: the paper's results layout, the paper's numbers beside ours;
* ``figure1.png``: the paper's three panels (discriminator loss curves; final pose errors;
  mean discriminator rewards with the baseline dashed), a legend in each, the seeds in the
  title, error bars only with more than one seed; a ``--quick`` figure says so;
* ``PROVENANCE.md``: command, commit, backend, seeds, settings, machine, time, package versions.

Every JSON file is strict JSON: a missing value is ``null``, never a bare ``NaN``.

The study is resumable: a run whose ``done.json`` matches the requested job is skipped when
the command is run again; failed or missing runs are (re)run. ``--force`` reruns everything;
``--replot`` trains nothing and redraws ``table.md`` and ``figure1.png`` from ``summary.json``.
A driver claims each job before it runs it (an ``flock`` on ``runs/<job>/claim.lock``, which
the kernel drops when the driver ends however it ends): a second command on the same
``--out`` leaves the jobs a live driver holds to it and takes over those of a dead one, so no
job ever runs twice at once. Worker processes end with their driver, a ``kill -9`` included.

**Metric definitions** (ours may differ from the paper's, which does not define them):

* *discriminator reward*: the mean per-step style reward the policy received, which with the
  paper's reward transform is the combined ``D = w_L·D_L + w_G·D_G`` (a probability in
  [0, 1]); the paper reports rewards above 1 (1.37 for Run 1 jog), so its quantity must be a
  sum or a rescaled value. Absolute values are therefore not comparable; the *relative change
  versus Run 0* (same motion) is. ``reward_neg_log`` is the mean of ``-log(1 - D)`` over the
  same steps, AMP's usual reward, which also exceeds 1 (a guess at the paper's scale, shown
  in its own table).
* *final* values: the mean of the rows of the last 1,000 steps (10 rows).
* *pose error*: ``0.1·root position (m) + 0.2·root rotation (rad) + 0.7·mean |hinge error|
  (rad)`` against the reference at the same time, averaged per 100 steps.
* *discriminator loss*: the BCE loss of the last discriminator update (it trains after each
  2,048-step rollout, so the curve is a step function with five steps).

Usage::

    python benchmarks/paper.py                    # the full study (45 jobs), all cores
    python benchmarks/paper.py --workers 2 --seeds 0 1 2
    python benchmarks/paper.py --quick --out /tmp/paper   # a few minutes: 384 steps, one seed
    python benchmarks/paper.py --replot                   # redraw the committed table and figure
    RAY_ADDRESS=head:6379 python benchmarks/paper.py --backend ray   # on a Ray cluster

Exit status: 0 done, 1 some runs failed or are held by another driver, 2 bad usage.
"""

from __future__ import annotations

import argparse
import contextlib
import csv
import fcntl
import io
import json
import math
import multiprocessing
import multiprocessing.connection
import os
import platform
import re
import shlex
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any, Callable, Iterable, Iterator, Protocol, Sequence

import numpy as np

from sb3_tempo.configs import ALL_CONFIGS, CONFIGS
from sb3_tempo.discriminators import SCORE_DTYPES
from sb3_tempo.envs import ENV_IDS
from sb3_tempo.experiment import METRIC_COLUMNS, TrainingJob, run_training_job, send_training_job_result

DEFAULT_OUT = Path(__file__).resolve().parent / "results" / "paper"
MOTIONS: tuple[str, ...] = ("walk", "jog", "run")
DONE_FILE = "done.json"
ERROR_FILE = "error.json"
SUMMARY_METRICS: tuple[str, ...] = ("reward", "reward_neg_log", "pose_error", "disc_loss", "wall_time_s", "steps_per_s")
CONFIG_LABELS = {
    "run0": "Run 0: baseline AMP",
    "run1": "Run 1: fixed 30",
    "run2": "Run 2: 30, weights 0.7/0.3",
    "run3": "Run 3: fixed 60",
    "run4": "Run 4: adaptive 60/45/30",
}
QUICK = dict(steps=384, n_steps=128, n_epochs=2, warm_start=100, seeds=[0])

#: The paper's mean discriminator rewards (absolute values it states).
PAPER_REWARDS: dict[str, dict[str, float]] = {
    "run0": {"walk": 1.02, "jog": 1.01, "run": 0.54},
    "run1": {"walk": 0.85, "jog": 1.37, "run": 0.87},
    "run2": {"run": 0.75},
    "run4": {"walk": 1.01, "jog": 0.43, "run": 1.12},
}
#: Changes of the reward relative to Run 0 that the paper states as percentages.
PAPER_REWARD_CHANGES: dict[str, dict[str, float]] = {
    "run3": {"walk": 9.4, "jog": -71.1, "run": 79.6},
    "run4": {"run": 110.0},
}
#: Changes of the pose error relative to Run 0 that the paper states (percent).
PAPER_POSE_CHANGES: dict[str, dict[str, float]] = {"run4": {"run": -47.0}}


# ---------------------------------------------------------------------- backends
class Backend(Protocol):
    """Runs job dicts somewhere and hands each result dict to ``on_result`` as it arrives."""

    def run(self, jobs: Sequence[dict[str, Any]], on_result: Callable[[dict[str, Any]], None]) -> None: ...


def failed_result(job: dict[str, Any], error: str, trace: str | None = None) -> dict[str, Any]:
    """The result of a job that produced none (its worker died, or the backend raised)."""
    return {
        "job": dict(job), "status": "error", "rows": [], "final": {}, "wall_time_s": math.nan, "steps": 0,
        "steps_per_s": math.nan, "error": error, "traceback": trace, "host": None, "pid": None,
    }  # fmt: skip


class ByValue:
    """A callable that travels to a worker process by value (cloudpickle), so functions of scripts
    that the worker cannot import (``benchmarks/*.py``, a test's helpers) can be its target.

    :param function: the callable.
    """

    def __init__(self, function: Callable[..., Any]) -> None:
        self.function = function

    def __call__(self, *args: Any) -> Any:
        return self.function(*args)

    def __reduce__(self) -> tuple[Any, ...]:
        import cloudpickle

        return (cloudpickle.loads, (cloudpickle.dumps(self.function),))


#: How often a worker checks that the process that started it still runs (seconds).
PARENT_CHECK_S = 0.5


def die_with_parent(driver_pid: int | None = None) -> None:
    """Make this process end as soon as its parent (or the study's driver ``driver_pid``) does.

    On Linux the kernel sends SIGKILL when the parent exits (``prctl(PR_SET_PDEATHSIG)``);
    everywhere a daemon thread also checks every :data:`PARENT_CHECK_S` seconds that the
    parent and the driver still run, and ends the process otherwise.

    :param driver_pid: the driver's process id when it is not the parent (a fork server's child).
    """
    parent = os.getppid()
    if sys.platform.startswith("linux"):
        import ctypes

        try:
            ctypes.CDLL(None, use_errno=True).prctl(1, int(signal.SIGKILL), 0, 0, 0)  # PR_SET_PDEATHSIG = 1
        except (OSError, AttributeError):
            pass

    def alive(pid: int) -> bool:
        try:
            os.kill(pid, 0)
        except ProcessLookupError:
            return False
        except PermissionError:
            return True
        return True

    def watch() -> None:
        while os.getppid() == parent and (driver_pid is None or alive(driver_pid)):
            time.sleep(PARENT_CHECK_S)
        os._exit(1)

    if os.getppid() != parent or (driver_pid is not None and not alive(driver_pid)):
        os._exit(1)  # the parent died before the guard was in place
    threading.Thread(target=watch, name="die-with-parent", daemon=True).start()


def _worker_main(target: Callable[[dict[str, Any], Any], None], job: dict[str, Any], connection: Any, driver_pid: int) -> None:
    die_with_parent(driver_pid)
    target(job, connection)


#: Thread counts a worker process starts with unless the environment sets them: one job per
#: core, as Ray does (``OMP_NUM_THREADS=1`` for a 1-CPU task); without them each worker's
#: BLAS starts a thread per core and two workers on two cores run about twice as slow.
WORKER_THREADS_ENV: dict[str, str] = {"OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}


@contextlib.contextmanager
def _worker_environment() -> Iterator[None]:
    """:data:`WORKER_THREADS_ENV` in ``os.environ`` (where unset) while a worker (or the fork server) starts."""
    added = {key: value for key, value in WORKER_THREADS_ENV.items() if key not in os.environ}
    os.environ.update(added)
    try:
        yield
    finally:
        for key in added:
            os.environ.pop(key, None)


class LocalBackend:
    """One fresh process per job, at most ``workers`` at a time; a worker that dies fails only its job.

    Processes start from a fork server that has imported sb3-tempo once (spawn where there is
    no fork server), so each job gets a clean process without paying the imports again; they
    start with one BLAS/OpenMP thread (:data:`WORKER_THREADS_ENV`) unless the environment says
    otherwise (a fork server already running keeps the settings it started with). Workers
    end with the driver: killed (even with SIGKILL) or interrupted, it takes its workers with it
    (:func:`die_with_parent`; the rest are killed when :meth:`run` leaves on an exception).

    :param workers: concurrent jobs.
    :param target: what each process runs, ``target(job, connection)``; it must send one result
        dict through the connection (default :func:`sb3_tempo.experiment.send_training_job_result`).
        It travels by value (:class:`ByValue`), so it may live in a script.
    :param failed: the result of a job whose worker died without sending one, ``failed(job, error)``.
    """

    def __init__(
        self,
        workers: int,
        target: Callable[[dict[str, Any], Any], None] = send_training_job_result,
        failed: Callable[[dict[str, Any], str], dict[str, Any]] = failed_result,
    ) -> None:
        if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
            raise ValueError(f"workers: expected a positive number of processes, got {workers!r}")
        self.workers = workers
        self.target = target
        self.failed = failed
        methods = multiprocessing.get_all_start_methods()
        self.context = multiprocessing.get_context("forkserver" if "forkserver" in methods else "spawn")
        if "forkserver" in methods:
            # torch's optimizers import torch._dynamo when the first is built (~2 s a job otherwise)
            self.context.set_forkserver_preload(["sb3_tempo.experiment", "torch._dynamo"])

    def run(self, jobs: Sequence[dict[str, Any]], on_result: Callable[[dict[str, Any]], None]) -> None:
        queue = list(jobs)
        running: dict[Any, tuple[Any, dict[str, Any]]] = {}  # reader -> (process, job)
        entry, target = ByValue(_worker_main), ByValue(self.target)
        try:
            while queue or running:
                while queue and len(running) < self.workers:
                    job = queue.pop(0)
                    reader, writer = self.context.Pipe(duplex=False)
                    process = self.context.Process(target=entry, args=(target, job, writer, os.getpid()))
                    with _worker_environment():
                        process.start()
                    writer.close()  # the reader sees EOF if the child dies without sending
                    running[reader] = (process, job)
                for reader in multiprocessing.connection.wait(list(running)):
                    process, job = running.pop(reader)
                    try:
                        result = reader.recv()
                    except (EOFError, OSError):
                        process.join()
                        result = self.failed(job, f"worker process exited with code {process.exitcode} before sending a result")
                    reader.close()
                    process.join()
                    on_result(result)
        finally:
            for reader, (process, _) in running.items():  # interrupted: no worker outlives the driver
                process.kill()
                process.join()
                reader.close()


def _call(function: Callable[[dict[str, Any]], dict[str, Any]], job: dict[str, Any]) -> dict[str, Any]:
    """A Ray task's body: ``function(job)`` (the function travels as an argument, so any callable will do)."""
    return function(job)


def _ray_error(exc: BaseException) -> str:
    """One line for a task's failure: the task's own exception where it raised one, else Ray's."""
    cause = getattr(exc, "cause", None)
    if isinstance(cause, BaseException):
        return f"Ray task raised {type(cause).__name__}: {cause}"
    lines = re.sub(r"\x1b\[[0-9;]*m", "", str(exc)).strip().splitlines()
    return f"Ray task failed: {type(exc).__name__}: {lines[0] if lines else ''}"


class RayBackend:
    """Each job a Ray task on the cluster at ``address`` (default: ``RAY_ADDRESS``, as ``ray.init`` reads it).

    The tasks run ``function`` (default :func:`sb3_tempo.experiment.run_training_job`, so every
    Ray worker needs sb3-tempo installed; a function of a script travels by value). Results
    travel back as plain dicts; nothing is written on the workers. Ray ends a driver's tasks
    when the driver dies, a moment later (a rerun started at once may share the CPUs with them
    for that moment; their results go nowhere); :meth:`run` cancels its own when it leaves on
    an exception.

    :param address: Ray cluster address; ``None`` lets ``ray.init()`` use ``RAY_ADDRESS`` or start a local Ray.
    :param function: what each task runs, ``function(job) -> result dict`` (any picklable callable).
    :param num_cpus: CPUs Ray reserves per task.
    :param retries: times Ray reruns a task whose worker died (a job that fails is not rerun:
        the next call of the study reruns it).
    :param failed: the result of a job whose task was lost, ``failed(job, error)``.
    :param ray_module: the ``ray`` module; imported lazily by default.
    """

    def __init__(
        self,
        address: str | None = None,
        function: Callable[[dict[str, Any]], dict[str, Any]] = run_training_job,
        num_cpus: float = 1,
        retries: int = 0,
        failed: Callable[[dict[str, Any], str], dict[str, Any]] = failed_result,
        ray_module: Any = None,
    ) -> None:
        if ray_module is None:
            try:
                import ray as ray_module  # type: ignore[no-redef]
            except ImportError as exc:
                raise ImportError("--backend ray needs Ray, which is not installed: pip install 'sb3-tempo[ray]'") from exc
        self.ray = ray_module
        self.address = address if address is not None else os.environ.get("RAY_ADDRESS")
        self.function, self.num_cpus, self.retries, self.failed = function, num_cpus, retries, failed

    def run(self, jobs: Sequence[dict[str, Any]], on_result: Callable[[dict[str, Any]], None]) -> None:
        ray = self.ray
        if not ray.is_initialized():
            try:
                ray.init(address=self.address)
            except ConnectionError as exc:
                raise ConnectionError(f"no Ray cluster at {self.address or 'RAY_ADDRESS/this machine'}: {exc}") from exc
        task = ray.remote(num_cpus=self.num_cpus, max_retries=self.retries)(_call)
        function = ray.put(self.function)
        pending = {task.remote(function, job): job for job in jobs}
        try:
            while pending:
                done, _ = ray.wait(list(pending), num_returns=1)
                for ref in done:
                    job = pending.pop(ref)
                    try:
                        result = ray.get(ref)
                    except Exception as exc:  # the task raised, its worker died or Ray lost it
                        result = self.failed(job, _ray_error(exc))
                    on_result(result)
        finally:
            for ref in pending:  # interrupted: cancel what is still queued or running
                try:
                    ray.cancel(ref, force=True)
                except Exception:  # already finished or gone
                    pass


# ---------------------------------------------------------------------- claims
CLAIM_FILE = "claim.lock"


class RunClaim:
    """This process's exclusive claim on one run folder: an ``flock`` on ``claim.lock`` in it.

    The kernel drops the lock when its owner ends, however it ends, so a claim left by a killed
    driver is free for the next call (which takes it over; the file then still names the old
    owner, see :attr:`previous`). Two drivers of one output folder never run a job at once.

    :param path: the claim file.
    :param fd: its locked file descriptor.
    :param previous: the owner the file named when this claim took it over (``None``: a fresh claim).
    """

    def __init__(self, path: Path, fd: int, previous: dict[str, Any] | None) -> None:
        self.path, self.fd, self.previous = path, fd, previous

    def release(self) -> None:
        """Remove the claim file and drop the lock (idempotent)."""
        if self.fd < 0:
            return
        try:
            self.path.unlink(missing_ok=True)
        finally:
            os.close(self.fd)
            self.fd = -1


def claim_owner(path: Path) -> dict[str, Any] | None:
    """Who a claim file names (``{"pid", "host", "since", "command"}``), or ``None``."""
    try:
        return json.loads(path.read_text() or "null")
    except (OSError, ValueError):
        return None


def claim_run(out: Path, job: TrainingJob) -> RunClaim | None:
    """Claim ``job``'s run folder for this process, or return ``None`` while a live process holds it."""
    folder = run_dir(out, job)
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / CLAIM_FILE
    while True:
        fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            os.close(fd)
            return None
        try:
            same = os.fstat(fd).st_ino == os.stat(path).st_ino
        except FileNotFoundError:
            same = False
        if same:
            break
        os.close(fd)  # the owner released (and removed) it between our open and our lock: try again
    previous = claim_owner(path)
    owner = {"pid": os.getpid(), "host": socket.gethostname(), "since": _utc_now(), "command": " ".join(sys.argv)}
    os.ftruncate(fd, 0)
    os.pwrite(fd, json.dumps(owner).encode(), 0)
    return RunClaim(path, fd, previous)


# ---------------------------------------------------------------------- run folders
def run_dir(out: Path, job: TrainingJob) -> Path:
    return out / "runs" / job.name


def _utc_now() -> str:
    return time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())


def strict(value: Any) -> Any:
    """``value`` with every NaN or infinite float as ``None``, so ``json.dumps(allow_nan=False)`` takes it."""
    from sb3_tempo.runs import strict_json

    return strict_json(value)


def dumps(value: Any) -> str:
    """Strict JSON (no bare ``NaN``: missing values are ``null``), indented."""
    return json.dumps(strict(value), indent=1, allow_nan=False)


def _write_atomic(path: Path, text: str) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(text)
    os.replace(tmp, path)


def is_done(out: Path, job: TrainingJob) -> bool:
    """Whether ``job`` finished before with exactly these settings (its ``done.json`` names the same job)."""
    marker = run_dir(out, job) / DONE_FILE
    if not marker.is_file():
        return False
    try:
        return json.loads(marker.read_text()).get("job") == job.to_dict()
    except (OSError, ValueError):
        return False


def metrics_csv(rows: Sequence[dict[str, Any]]) -> str:
    buffer = io.StringIO()
    writer = csv.DictWriter(buffer, fieldnames=list(METRIC_COLUMNS), lineterminator="\n")
    writer.writeheader()
    writer.writerows({key: row.get(key, math.nan) for key in METRIC_COLUMNS} for row in rows)
    return buffer.getvalue()


def store_result(out: Path, result: dict[str, Any]) -> Path:
    """Write one job's result into its run folder; ``done.json`` last, only for a finished run."""
    job = TrainingJob.from_dict(result["job"])
    folder = run_dir(out, job)
    folder.mkdir(parents=True, exist_ok=True)
    (folder / DONE_FILE).unlink(missing_ok=True)
    if result["status"] != "ok":
        error = {key: result.get(key) for key in ("job", "error", "traceback", "host", "pid", "wall_time_s")}
        _write_atomic(folder / ERROR_FILE, dumps(error))
        if result.get("traceback"):
            _write_atomic(folder / "traceback.txt", result["traceback"])
        return folder
    (folder / ERROR_FILE).unlink(missing_ok=True)
    metrics = {key: result[key] for key in ("job", "final", "wall_time_s", "steps", "steps_per_s", "host", "rows")}
    _write_atomic(folder / "metrics.json", dumps(metrics))
    _write_atomic(folder / "metrics.csv", metrics_csv(result["rows"]))
    done = {key: result[key] for key in ("job", "final", "wall_time_s", "steps", "steps_per_s")}
    done["finished_at"] = _utc_now()
    _write_atomic(folder / DONE_FILE, dumps(done))
    return folder


def load_run(out: Path, job: TrainingJob) -> dict[str, Any] | None:
    """The stored ``metrics.json`` of a finished job (missing values ``None``), or ``None``."""
    if not is_done(out, job):
        return None
    return json.loads((run_dir(out, job) / "metrics.json").read_text())


# ---------------------------------------------------------------------- study
def plan_jobs(
    configs: Iterable[str], motions: Iterable[str], seeds: Iterable[int], **job_kwargs: Any
) -> list[TrainingJob]:
    """Every configuration x motion x seed, in that order."""
    return [TrainingJob(config, motion, int(seed), **job_kwargs) for config in configs for motion in motions for seed in seeds]


def run_study(
    jobs: Sequence[TrainingJob], out: Path, backend: Backend, force: bool = False, log: Callable[[str], None] = print
) -> dict[str, Any]:
    """Run the jobs not done yet on ``backend``, storing each result as it arrives.

    Each job is claimed first (:func:`claim_run`) and released once its result is stored: a
    job that another live process holds is left to it (``busy``), one whose owner died is
    taken over.

    :return: ``{"ran": [...], "skipped": [...], "failed": {name: error}, "busy": {name: owner}}``.
    """
    todo = [job for job in jobs if force or not is_done(out, job)]
    skipped = [job.name for job in jobs if job not in todo]
    if skipped:
        log(f"skipping {len(skipped)} finished run(s)")
    claims: dict[str, RunClaim] = {}
    busy: dict[str, str] = {}
    try:
        for job in todo:
            claim = claim_run(out, job)
            if claim is None:
                owner = claim_owner(run_dir(out, job) / CLAIM_FILE) or {}
                busy[job.name] = f"pid {owner.get('pid', '?')} on {owner.get('host', '?')} since {owner.get('since', '?')}"
                log(f"{job.name}: running in another process ({busy[job.name]}), left to it")
                continue
            if not force and is_done(out, job):  # finished by another process since we looked
                claim.release()
                skipped.append(job.name)
                continue
            if claim.previous:
                log(f"{job.name}: taking over the claim of pid {claim.previous.get('pid')} (no longer running)")
            claims[job.name] = claim
        claimed = [job for job in todo if job.name in claims]
        failed: dict[str, str] = {}
        count = [0]

        def on_result(result: dict[str, Any]) -> None:
            store_result(out, result)
            count[0] += 1
            name = TrainingJob.from_dict(result["job"]).name
            if name in claims:
                claims.pop(name).release()
            if result["status"] == "ok":
                final = result["final"]
                log(
                    f"[{count[0]}/{len(claimed)}] {name}: reward {final.get('reward', math.nan):.3f}, pose error "
                    f"{final.get('pose_error', math.nan):.3f}, {result['wall_time_s']:.1f} s"
                )
            else:
                failed[name] = str(result["error"])
                log(f"[{count[0]}/{len(claimed)}] {name}: FAILED: {result['error']}")

        if claimed:
            backend.run([job.to_dict() for job in claimed], on_result)
    finally:
        for claim in claims.values():
            claim.release()
    return {"ran": [job.name for job in claimed], "skipped": skipped, "failed": failed, "busy": busy}


def _mean_curve(runs: Sequence[dict[str, Any]], metric: str) -> dict[str, list[float]]:
    """``{"step": [...], "mean": [...]}``: ``metric`` per row, mean over the runs (their common rows)."""
    runs = [run for run in runs if run.get("rows")]
    if not runs:
        return {"step": [], "mean": []}
    length = min(len(run["rows"]) for run in runs)
    table = np.array([[_number(row.get(metric)) for row in run["rows"][:length]] for run in runs], dtype=np.float64)
    finite = np.isfinite(table)
    counts = finite.sum(axis=0)
    mean = np.where(counts > 0, np.where(finite, table, 0.0).sum(axis=0) / np.maximum(counts, 1), np.nan)
    return {"step": [int(row["step"]) for row in runs[0]["rows"][:length]], "mean": [float(v) for v in mean]}


def _number(value: Any) -> float:
    """A stored value as a float (``None``, the strict-JSON NaN, as NaN)."""
    return math.nan if value is None else float(value)


def _mean_std(values: Sequence[float]) -> dict[str, float]:
    data = np.array([v for v in values if v is not None and math.isfinite(v)], dtype=np.float64)
    if len(data) == 0:
        return {"mean": math.nan, "std": math.nan, "n": 0}
    return {"mean": float(data.mean()), "std": float(data.std(ddof=1)) if len(data) > 1 else 0.0, "n": int(len(data))}


#: Below this, Run 0's value is treated as zero and no relative change is given (a saturated
#: baseline discriminator pays ~1e-5 per step: any ratio to it would be meaningless).
MIN_BASELINE = 1e-3


def _change(value: float, base: float) -> float:
    if not (math.isfinite(value) and math.isfinite(base)) or abs(base) < MIN_BASELINE:
        return math.nan
    return 100.0 * (value / base - 1.0)


def summarize(jobs: Sequence[TrainingJob], out: Path) -> dict[str, Any]:
    """Mean ± std over seeds per configuration x motion, and the changes relative to Run 0."""
    groups: dict[tuple[str, str], list[dict[str, Any]]] = {}
    missing = []
    for job in jobs:
        run = load_run(out, job)
        if run is None:
            missing.append(job.name)
            continue
        groups.setdefault((job.config, job.motion), []).append(run)
    cells: dict[str, dict[str, Any]] = {}
    for (config, motion), runs in groups.items():
        cell: dict[str, Any] = {
            "seeds": sorted(run["job"]["seed"] for run in runs),
            "steps_done": sorted({int(run["steps"]) for run in runs}),  # SB3 finishes the last rollout
        }
        for metric in SUMMARY_METRICS:
            values = [run[metric] if metric in ("wall_time_s", "steps_per_s") else run["final"].get(metric) for run in runs]
            cell[metric] = _mean_std(values)
        cells.setdefault(config, {})[motion] = cell
    for config, by_motion in cells.items():
        for motion, cell in by_motion.items():
            base = cells.get("run0", {}).get(motion)
            for metric in ("reward", "reward_neg_log", "pose_error"):
                ours = _change(cell[metric]["mean"], base[metric]["mean"]) if base else math.nan
                cell[f"{metric}_change_vs_run0_pct"] = ours
            cell["paper"] = paper_values(config, motion)
    for (config, motion), runs in groups.items():
        cells[config][motion]["disc_loss_curve"] = _mean_curve(runs, "disc_loss")
    steps = sorted({job.total_timesteps for job in jobs})
    return {
        "cells": cells,
        "missing": missing,
        "total_timesteps": steps,
        "final_window_steps": 1000,
        "metric_notes": METRIC_NOTES,
    }


def paper_values(config: str, motion: str) -> dict[str, float | None]:
    """The paper's reward (stated or implied by its percentage) and its stated changes vs Run 0."""
    reward = PAPER_REWARDS.get(config, {}).get(motion)
    change = PAPER_REWARD_CHANGES.get(config, {}).get(motion)
    base = PAPER_REWARDS["run0"][motion]
    implied = False
    if reward is None and change is not None:
        reward, implied = base * (1.0 + change / 100.0), True
    if change is None and reward is not None:
        change = _change(reward, base) if config != "run0" else None
    return {
        "reward": reward,
        "reward_implied_by_change": implied,
        "reward_change_vs_run0_pct": change,
        "pose_error_change_vs_run0_pct": PAPER_POSE_CHANGES.get(config, {}).get(motion),
    }


METRIC_NOTES = (
    "reward: mean per-step style reward = combined discriminator output D in [0, 1] (the paper's values exceed 1, "
    "so the paper's 'discriminator reward' is a sum or rescaled quantity: compare relative changes vs Run 0, not "
    "absolute values); reward_neg_log: mean per-step -log(1 - D), AMP's usual reward, which can exceed 1 (a guess "
    "at the paper's scale: D = 0.75 gives 1.39), computed from the same per-step D; final = mean over the last "
    "1,000 steps; pose_error = 0.1 root position (m) + 0.2 root "
    "rotation (rad) + 0.7 mean |hinge error| (rad); disc_loss = BCE of the last discriminator update (trained "
    "after each rollout, 2,048 steps by default, so its curve is a step function)"
)


# ---------------------------------------------------------------------- table and figure
def _fmt(stat: dict[str, float] | None, digits: int = 3) -> str:
    if not stat or not math.isfinite(_number(stat["mean"])):
        return "–"
    if stat["n"] > 1:
        return f"{stat['mean']:.{digits}f} ± {stat['std']:.{digits}f}"
    return f"{stat['mean']:.{digits}f}"


def _pct(value: float | None) -> str:
    return "–" if value is None or not math.isfinite(value) else f"{value:+.1f}%"


def write_table(summary: dict[str, Any], configs: Sequence[str], motions: Sequence[str]) -> str:
    """Markdown in the layout of the paper's results, with the paper's numbers beside ours."""
    cells = summary["cells"]
    seeds = sorted({s for c in cells.values() for cell in c.values() for s in cell["seeds"]})
    done = sorted({n for c in cells.values() for cell in c.values() for n in cell["steps_done"]})
    lines = [
        "# Tempo-Match: the paper's study reproduced",
        "",
        f"{len(seeds)} seed(s) ({', '.join(map(str, seeds))}), {', '.join(map(str, summary['total_timesteps']))} steps per run "
        f"({', '.join(map(str, done))} done: PPO finishes its last rollout); "
        "ours = mean ± std over seeds of the final 1,000 steps (all steps if fewer).",
        "",
        "## Mean discriminator reward",
        "",
        "| Configuration | " + " | ".join(f"{m} (ours) | {m} (paper)" for m in motions) + " |",
        "|---|" + "---:|---:|" * len(motions),
    ]
    for config in configs:
        row = [CONFIG_LABELS.get(config, config)]
        for motion in motions:
            cell = cells.get(config, {}).get(motion)
            paper = paper_values(config, motion)
            reward = paper["reward"]
            paper_text = "–" if reward is None else (f"≈{reward:.2f}" if paper["reward_implied_by_change"] else f"{reward:.2f}")
            row += [_fmt(cell["reward"]) if cell else "–", paper_text]
        lines.append("| " + " | ".join(row) + " |")
    lines += [
        "",
        "## Change of the reward relative to Run 0 (same motion)",
        "",
        "| Configuration | " + " | ".join(f"{m} (ours) | {m} (paper)" for m in motions) + " |",
        "|---|" + "---:|---:|" * len(motions),
    ]
    for config in configs:
        if config == "run0":
            continue
        row = [CONFIG_LABELS.get(config, config)]
        for motion in motions:
            cell = cells.get(config, {}).get(motion)
            row += [_pct(cell["reward_change_vs_run0_pct"]) if cell else "–", _pct(paper_values(config, motion)["reward_change_vs_run0_pct"])]
        lines.append("| " + " | ".join(row) + " |")
    lines += [
        "",
        "## The reward on AMP's scale, mean of −log(1 − D) per step (unbounded, like the paper's values)",
        "",
        "| Configuration | " + " | ".join(f"{m} (ours) | {m} vs Run 0" for m in motions) + " |",
        "|---|" + "---:|---:|" * len(motions),
    ]
    for config in configs:
        row = [CONFIG_LABELS.get(config, config)]
        for motion in motions:
            cell = cells.get(config, {}).get(motion)
            change = "" if config == "run0" else _pct(cell["reward_neg_log_change_vs_run0_pct"]) if cell else "–"
            row += [_fmt(cell["reward_neg_log"]) if cell else "–", change]
        lines.append("| " + " | ".join(row) + " |")
    lines += [
        "",
        "## Final pose error (change vs Run 0; the paper states only Run 4 run: −47%)",
        "",
        "| Configuration | " + " | ".join(motions) + " |",
        "|---|" + "---:|" * len(motions),
    ]
    for config in configs:
        row = [CONFIG_LABELS.get(config, config)]
        for motion in motions:
            cell = cells.get(config, {}).get(motion)
            if not cell:
                row.append("–")
                continue
            text = _fmt(cell["pose_error"])
            if config != "run0":
                text += f" ({_pct(cell['pose_error_change_vs_run0_pct'])}"
                paper = paper_values(config, motion)["pose_error_change_vs_run0_pct"]
                text += f"; paper {_pct(paper)})" if paper is not None else ")"
            row.append(text)
        lines.append("| " + " | ".join(row) + " |")
    lines += [
        "",
        "## Final discriminator loss, wall time and speed",
        "",
        "| Configuration | " + " | ".join(f"{m}: loss | {m}: s/run | {m}: steps/s" for m in motions) + " |",
        "|---|" + "---:|---:|---:|" * len(motions),
    ]
    for config in configs:
        row = [CONFIG_LABELS.get(config, config)]
        for motion in motions:
            cell = cells.get(config, {}).get(motion)
            row += [_fmt(cell["disc_loss"]), _fmt(cell["wall_time_s"], 1), _fmt(cell["steps_per_s"], 0)] if cell else ["–"] * 3
        lines.append("| " + " | ".join(row) + " |")
    lines += ["", "## How the metrics are defined", ""]
    lines += [f"* {note.strip()}" for note in METRIC_NOTES.split("; ")]
    lines += [
        f"* a relative change is '–' where Run 0's value is below {MIN_BASELINE:g} (its discriminator saturated: "
        "the ratio to a near-zero reward means nothing)",
    ]
    lines += [
        "* the paper's Run 3 values (≈) are implied by its stated percentages and Run 0's rewards; its Run 4 run change "
        "(+110%) is stated, 1.12 / 0.54 would be +107%.",
    ]
    if summary["missing"]:
        lines += ["", f"Missing or failed runs ({len(summary['missing'])}): {', '.join(summary['missing'])}"]
    return "\n".join(lines) + "\n"


def figure_title(summary: dict[str, Any], configs: Sequence[str], motions: Sequence[str]) -> str:
    """The figure's title: what was run, which seeds, what the error bars are; a ``--quick`` study says so first."""
    seeds = study_seeds(summary)
    steps = ", ".join(f"{n:,}" for n in summary.get("total_timesteps", []))
    seed_text = f"seed{'s' if len(seeds) != 1 else ''} {', '.join(map(str, seeds)) or '–'}"
    bars = f"mean ± std over {len(seeds)} seeds" if len(seeds) > 1 else "one seed: no error bars"
    title = f"Tempo-Match study: {len(configs)} configurations × {len(motions)} motions, {steps} steps per run, {seed_text} ({bars})"
    if summary.get("quick"):
        title = f"QUICK RUN (--quick): a smoke test, not the study's results\n{title}"
    return title


def study_seeds(summary: dict[str, Any]) -> list[int]:
    """Every seed of the summary's cells."""
    return sorted({int(s) for by_motion in summary["cells"].values() for cell in by_motion.values() for s in cell["seeds"]})


def write_figure(
    summary: dict[str, Any], out_path: Path, configs: Sequence[str] | None = None, motions: Sequence[str] | None = None
) -> Path:
    """The paper's Figure 1 from ``summary``: discriminator loss curves (top left), final pose
    errors (top right), mean discriminator rewards with Run 0 dashed (bottom).

    Every panel has its own legend; error bars (± std over seeds) appear only for cells with
    more than one seed; the pose-error axis spans the values, not 0. A summary without loss
    curves (one written before they were kept) shows the final loss per cell instead.

    :param summary: :func:`summarize`'s result (or a ``summary.json``).
    :param out_path: the PNG to write.
    :param configs: configurations in order (default: the summary's).
    :param motions: motions in order (default: the summary's).
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.lines import Line2D

    cells = summary["cells"]
    configs = list(configs or [c for c in ALL_CONFIGS if c in cells] + [c for c in cells if c not in ALL_CONFIGS])
    motions = list(motions or [m for m in MOTIONS if any(m in by_motion for by_motion in cells.values())])
    colors = {config: plt.cm.tab10(i % 10) for i, config in enumerate(ALL_CONFIGS)}
    styles = {"walk": ":", "jog": "--", "run": "-"}
    label = lambda config: CONFIG_LABELS.get(config, config)  # noqa: E731
    figure = plt.figure(figsize=(13, 10), layout="constrained")
    grid = figure.add_gridspec(2, 2)
    loss_axis, pose_axis, reward_axis = figure.add_subplot(grid[0, 0]), figure.add_subplot(grid[0, 1]), figure.add_subplot(grid[1, :])
    legend_below = dict(loc="upper center", bbox_to_anchor=(0.5, -0.12), fontsize=8, frameon=False)
    width = 0.8 / max(1, len(configs))
    positions = np.arange(len(motions))
    offsets = {config: (index - (len(configs) - 1) / 2) * width for index, config in enumerate(configs)}

    def stat(config: str, motion: str, metric: str) -> tuple[float, float, int]:
        value = cells.get(config, {}).get(motion, {}).get(metric) or {}
        return _number(value.get("mean")), _number(value.get("std")), int(value.get("n") or 0)

    def dots(axis: Any, metric: str) -> None:
        """One marker per cell, ± std bars only where a cell has more than one seed."""
        for config in configs:
            x = positions + offsets[config]
            values = [stat(config, motion, metric) for motion in motions]
            axis.plot(x, [v[0] for v in values], "o", color=colors.get(config, "k"), label=label(config))
            spread = [(xi, v) for xi, v in zip(x, values) if v[2] > 1 and math.isfinite(v[1])]
            if spread:
                axis.errorbar([s[0] for s in spread], [s[1][0] for s in spread], yerr=[s[1][1] for s in spread],
                              fmt="none", ecolor=colors.get(config, "k"), capsize=3)  # fmt: skip
        axis.set_xticks(positions, motions)
        axis.margins(y=0.15)

    has_curves = any(cells.get(c, {}).get(m, {}).get("disc_loss_curve", {}).get("step") for c in configs for m in motions)
    if has_curves:
        for config in configs:
            for motion in motions:
                curve = cells.get(config, {}).get(motion, {}).get("disc_loss_curve") or {}
                if curve.get("step"):
                    loss_axis.plot(curve["step"], [_number(v) for v in curve["mean"]], styles.get(motion, "-"), color=colors.get(config, "k"))
        handles = [Line2D([], [], color=colors.get(c, "k"), label=label(c)) for c in configs]
        handles += [Line2D([], [], color="k", linestyle=styles.get(m, "-"), label=m) for m in motions]
        loss_axis.legend(handles=handles, ncol=3, **legend_below)
        loss_axis.set(title="Discriminator loss (mean over seeds)", xlabel="environment steps", ylabel="BCE loss")
    else:
        dots(loss_axis, "disc_loss")
        loss_axis.legend(ncol=3, **legend_below)
        loss_axis.set(title="Final discriminator loss (the curves are not in this summary.json)", ylabel="BCE loss")

    dots(pose_axis, "pose_error")
    pose_axis.legend(ncol=3, **legend_below)
    pose_axis.set(title="Final pose error (axis spans the values, not 0)", ylabel="pose error")

    for config in configs:
        values = [stat(config, motion, "reward") for motion in motions]
        x = positions + offsets[config]
        reward_axis.bar(x, [v[0] for v in values], width, color=colors.get(config, "k"), label=label(config))
        spread = [(xi, v) for xi, v in zip(x, values) if v[2] > 1 and math.isfinite(v[1])]
        if spread:
            reward_axis.errorbar([s[0] for s in spread], [s[1][0] for s in spread], yerr=[s[1][1] for s in spread],
                                 fmt="none", ecolor="k", capsize=2, elinewidth=0.8)  # fmt: skip
    for index, motion in enumerate(motions):
        base = stat("run0", motion, "reward")[0]
        if math.isfinite(base):
            reward_axis.hlines(base, index - 0.45, index + 0.45, colors="k", linestyles="dashed",
                               label="Run 0 (baseline)" if index == 0 else None)  # fmt: skip
    reward_axis.set_xticks(positions, motions)
    reward_axis.set(title="Mean discriminator reward (D per step; from 0)", ylabel="mean D per step")
    reward_axis.legend(ncol=5, **{**legend_below, "bbox_to_anchor": (0.5, -0.08)})
    figure.suptitle(figure_title(summary, configs, motions), fontsize=11, color="firebrick" if summary.get("quick") else "k")
    figure.savefig(out_path, dpi=110)
    plt.close(figure)
    return out_path


# ---------------------------------------------------------------------- provenance
PROVENANCE_FILE = "PROVENANCE.md"
REPO_ROOT = Path(__file__).resolve().parent.parent
PACKAGES: tuple[str, ...] = ("sb3-tempo", "torch", "stable-baselines3", "gymnasium", "mujoco", "dm-control", "numpy", "ray")


def _git(*args: str) -> str | None:
    try:
        done = subprocess.run(["git", "-C", str(REPO_ROOT), *args], capture_output=True, text=True, timeout=10)
    except (OSError, subprocess.SubprocessError):
        return None
    return done.stdout.strip() if done.returncode == 0 else None


def collect_provenance(argv: Sequence[str], started: float, backend: str, workers: int) -> dict[str, Any]:
    """What made a study: command, commit, machine, time and package versions (plain values).

    :param argv: the command's arguments (without the program).
    :param started: ``time.time()`` when the study began.
    :param backend: ``"local"`` or ``"ray"``.
    :param workers: local worker processes.
    """
    from importlib import metadata

    versions = {"python": platform.python_version()}
    for name in PACKAGES:
        try:
            versions[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            pass
    cpu = next((line.split(":", 1)[1].strip() for line in _read_lines("/proc/cpuinfo") if line.startswith("model name")), platform.processor())
    memory = next((int(line.split()[1]) / 2**20 for line in _read_lines("/proc/meminfo") if line.startswith("MemTotal")), None)
    dirty = _git("status", "--porcelain", "--untracked-files=no")
    return {
        "command": shlex.join(["python", "benchmarks/paper.py", *argv]),
        "commit": _git("rev-parse", "HEAD"),
        "uncommitted_changes": bool(dirty) if dirty is not None else None,
        "backend": backend if backend == "local" else f"ray ({os.environ.get('RAY_ADDRESS') or 'a Ray started on this machine'})",
        "workers": workers if backend == "local" else None,
        "machine": {"host": socket.gethostname(), "platform": platform.platform(), "cpu": cpu, "cores": os.cpu_count(),
                    "memory_gib": None if memory is None else round(memory, 1)},  # fmt: skip
        "started_utc": time.strftime("%Y-%m-%d %H:%M:%S", time.gmtime(started)),
        "finished_utc": time.strftime("%Y-%m-%d %H:%M:%S", time.gmtime()),
        "packages": versions,
    }


def _read_lines(path: str) -> list[str]:
    try:
        return Path(path).read_text().splitlines()
    except OSError:
        return []


def write_provenance(summary: dict[str, Any], jobs: Sequence[TrainingJob]) -> str:
    """``PROVENANCE.md`` from ``summary["provenance"]`` (:func:`collect_provenance`) and the jobs."""
    info = summary["provenance"]
    job = jobs[0] if jobs else None
    commit = info["commit"] or "unknown (not a git checkout)"
    changes = " with uncommitted changes" if info["uncommitted_changes"] else ""
    machine = info["machine"]
    lines = [
        "# How these results were made",
        "",
        "Written by `benchmarks/paper.py` at the end of the study (`--replot` keeps this record).",
        "",
        f"- Command (from the repository root): `{info['command']}`",
        f"- Code: commit `{commit}`{changes}",
        f"- Backend: {info['backend']}" + (f", {info['workers']} worker process(es)" if info.get("workers") else ""),
        f"- Jobs: {len(jobs)} ({len(summary.get('ran', []))} ran, {len(summary.get('skipped', []))} finished before and "
        f"skipped, {len(summary.get('failed', {}))} failed, {len(summary.get('busy', {}))} left to another process)",
        f"- Seeds: {', '.join(map(str, study_seeds(summary))) or '–'}"
        + ("; **--quick**: a smoke test, not the study's results" if summary.get("quick") else ""),
    ]
    if job is not None:
        lines.append(
            f"- Per run: {job.total_timesteps:,} steps, PPO n_steps {job.n_steps}, {job.n_epochs} epochs, batch {job.batch_size}; "
            f"discriminator hidden {list(job.disc_hidden) if job.disc_hidden else 'the configuration’s (1024, 1024)'}, "
            f"warm start {job.warm_start if job.warm_start is not None else 'the configuration’s'}, "
            f"scoring {job.score_dtype or 'the configuration’s (auto)'}; {job.torch_threads} torch thread(s) per job"
        )
    lines += [
        f"- Machine: {machine['host']}, {machine['platform']}, {machine['cpu']}, {machine['cores']} cores, "
        f"{machine['memory_gib']} GiB",
        f"- Time: {info['started_utc']} – {info['finished_utc']} UTC ({summary.get('study_wall_time_s', math.nan):.0f} s)",
        "- Packages: " + ", ".join(f"{name} {version}" for name, version in info["packages"].items()),
        "",
    ]
    return "\n".join(lines)


REPLOT_HEADING = "## Re-plotted"


def replot_note(provenance: str, argv: Sequence[str]) -> str:
    """``provenance`` with its re-plot section (what ``--replot`` redrew, when, at which commit) replaced."""
    kept = provenance.split(REPLOT_HEADING)[0].rstrip() + "\n\n" if provenance.strip() else ""
    commit = (_git("rev-parse", "--short", "HEAD") or "unknown")
    return kept + "\n".join([
        REPLOT_HEADING,
        "",
        f"`figure1.png` and `table.md` were redrawn from this folder's `summary.json` (rewritten as strict JSON, "
        f"same values), without training, by "
        f"`python benchmarks/paper.py {' '.join(argv)}` at commit `{commit}`, {time.strftime('%Y-%m-%d %H:%M', time.gmtime())} UTC.",
        "",
    ])  # fmt: skip


# ---------------------------------------------------------------------- command line
class UsageError(Exception):
    """A bad flag or setting, reported as one line."""


class OneLineParser(argparse.ArgumentParser):
    """An argument parser whose errors are one line (``paper.py: error: ...``), exit status 2."""

    def error(self, message: str) -> None:  # type: ignore[override]
        self.exit(2, f"{self.prog}: error: {message} (see --help)\n")


def positive_int(text: str) -> int:
    """``argparse`` type: an integer of at least 1."""
    return _int_at_least(text, 1, "a positive integer")


def non_negative_int(text: str) -> int:
    """``argparse`` type: an integer of at least 0."""
    return _int_at_least(text, 0, "an integer of at least 0")


def _int_at_least(text: str, low: int, what: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected {what}, got {text!r}") from None
    if value < low:
        raise argparse.ArgumentTypeError(f"expected {what}, got {text!r}")
    return value


def make_backend(name: str, workers: int) -> Backend:
    if name == "local":
        return LocalBackend(workers)
    if name == "ray":
        return RayBackend()
    raise UsageError(f"--backend: expected 'local' or 'ray', got {name!r}")


def parse_args(argv: Sequence[str] | None = None) -> argparse.Namespace:
    parser = OneLineParser(prog="paper.py", description=__doc__.splitlines()[0])
    parser.add_argument("--configs", nargs="+", choices=list(ALL_CONFIGS), default=None,
                        help=f"default {' '.join(CONFIGS)} (--replot: the summary's)")  # fmt: skip
    parser.add_argument("--motions", nargs="+", choices=list(MOTIONS), default=None, help="default walk jog run (--replot: the summary's)")
    parser.add_argument("--seeds", nargs="+", type=non_negative_int, default=None, help="default 0 1 2 (--quick: 0)")
    parser.add_argument("--steps", type=positive_int, default=None, help="steps per run (default 10,000; --quick: 384)")
    parser.add_argument("--n-steps", type=positive_int, default=None, help="PPO rollout length (default 2048; --quick: 128)")
    parser.add_argument("--n-epochs", type=positive_int, default=None, help="PPO epochs (default 10; --quick: 2)")
    parser.add_argument("--warm-start", type=non_negative_int, default=None,
                        help="discriminator warm start (default: the config's 300; --quick: 100)")  # fmt: skip
    parser.add_argument("--disc-hidden", type=positive_int, nargs="+", default=None, help="discriminator hidden sizes (default 1024 1024)")
    parser.add_argument(
        "--score-dtype", choices=SCORE_DTYPES, default=None,
        help="rollout scoring precision (default: the configuration's 'auto'; the committed results used float32)",
    )  # fmt: skip
    parser.add_argument("--workers", type=positive_int, default=os.cpu_count() or 1,
                        help="parallel worker processes (local backend; default: the number of cores)")  # fmt: skip
    parser.add_argument("--backend", choices=("local", "ray"), default="local", help="where jobs run (default local; ray: RAY_ADDRESS)")
    parser.add_argument("--out", type=Path, default=DEFAULT_OUT, help="results folder (default benchmarks/results/paper)")
    parser.add_argument("--quick", action="store_true", help="384 steps, one seed, 128-step rollouts: a few minutes")
    parser.add_argument("--force", action="store_true", help="rerun finished runs too")
    parser.add_argument("--replot", action="store_true",
                        help="train nothing: redraw table.md and figure1.png from --out's summary.json")  # fmt: skip
    parser.add_argument("--no-figure", action="store_true")
    parser.add_argument("--json", action="store_true", help="print summary.json to stdout")
    return parser.parse_args(argv)


def replot(args: argparse.Namespace, argv: Sequence[str]) -> dict[str, Any]:
    """``--replot``: redraw ``table.md`` and ``figure1.png`` from ``summary.json`` (rewritten as
    strict JSON, same values); note it in ``PROVENANCE.md``."""
    out = Path(args.out)
    try:
        summary = json.loads((out / "summary.json").read_text())
    except FileNotFoundError:
        raise UsageError(f"--replot: no summary.json in {out} (run the study first)") from None
    except ValueError as exc:
        raise UsageError(f"--replot: {out / 'summary.json'} is not JSON: {exc}") from None
    configs = args.configs or [c for c in ALL_CONFIGS if c in summary["cells"]]
    motions = args.motions or [m for m in MOTIONS if any(m in by_motion for by_motion in summary["cells"].values())]
    _write_atomic(out / "summary.json", dumps(summary))  # the same values, as strict JSON
    _write_atomic(out / "table.md", write_table(summary, configs, motions))
    if not args.no_figure:
        write_figure(summary, out / "figure1.png", configs, motions)
    provenance = out / PROVENANCE_FILE
    _write_atomic(provenance, replot_note(provenance.read_text() if provenance.is_file() else "", argv))
    return summary


def main(argv: Sequence[str] | None = None, backend: Backend | None = None) -> dict[str, Any]:
    """Run (or resume) the study and write its outputs; return the summary (NaN where a value is missing).

    :param argv: command-line arguments (default ``sys.argv[1:]``).
    :param backend: where jobs run (default: from ``--backend``/``--workers``).
    """
    argv = list(sys.argv[1:] if argv is None else argv)
    args = parse_args(argv)
    out = Path(args.out)
    if out.exists() and not out.is_dir():
        raise UsageError(f"--out: {out} is a file, not a folder")
    if args.replot:
        return replot(args, argv)
    defaults = QUICK if args.quick else dict(steps=10_000, n_steps=2048, n_epochs=10, warm_start=None, seeds=[0, 1, 2])
    pick = lambda value, key: defaults[key] if value is None else value  # noqa: E731
    job_kwargs: dict[str, Any] = dict(
        total_timesteps=pick(args.steps, "steps"),
        n_steps=pick(args.n_steps, "n_steps"),
        n_epochs=pick(args.n_epochs, "n_epochs"),
        warm_start=pick(args.warm_start, "warm_start"),
        disc_hidden=tuple(args.disc_hidden) if args.disc_hidden else None,
        score_dtype=args.score_dtype,
    )
    configs, motions = args.configs or list(CONFIGS), args.motions or list(MOTIONS)
    jobs = plan_jobs(configs, motions, pick(args.seeds, "seeds"), **job_kwargs)
    out.mkdir(parents=True, exist_ok=True)
    log = (lambda message: print(message, file=sys.stderr)) if args.json else print
    backend = backend if backend is not None else make_backend(args.backend, args.workers)
    log(f"{len(jobs)} job(s) -> {out}")
    started, started_at = time.perf_counter(), time.time()
    status = run_study(jobs, out, backend, force=args.force, log=log)
    summary = summarize(jobs, out)
    summary.update(status)
    summary["quick"] = bool(args.quick)
    summary["study_wall_time_s"] = time.perf_counter() - started
    summary["provenance"] = collect_provenance(argv, started_at, args.backend, args.workers)
    _write_atomic(out / "summary.json", dumps(summary))
    table = write_table(summary, configs, motions)
    _write_atomic(out / "table.md", table)
    _write_atomic(out / PROVENANCE_FILE, write_provenance(summary, jobs))
    if not args.no_figure:
        write_figure(summary, out / "figure1.png", configs, motions)
    if args.json:
        print(dumps(summary))
    else:
        print(table)
    return summary


def _exit_on_signal(signum: int, frame: Any) -> None:
    raise SystemExit(128 + signum)  # unwinds through the backends, which stop their workers


def cli(argv: Sequence[str] | None = None) -> int:
    """The command: :func:`main` with one-line errors and exit statuses (0 done, 1 runs failed
    or left to another process, 2 bad usage, 130 interrupted); SIGTERM/SIGHUP stop the workers."""
    for signum in (signal.SIGTERM, signal.SIGHUP):
        signal.signal(signum, _exit_on_signal)
    try:
        summary = main(argv)
    except KeyboardInterrupt:
        print("paper.py: interrupted; finished runs are kept, rerun to go on", file=sys.stderr)
        return 130
    except (UsageError, ImportError, ConnectionError, ValueError, OSError) as exc:
        print(f"paper.py: error: {exc}", file=sys.stderr)
        return 2
    return 1 if summary.get("failed") or summary.get("busy") else 0


if __name__ == "__main__":
    sys.exit(cli())
