"""benchmarks/paper.py under faults: a killed driver takes its worker with it (SIGKILL or SIGTERM),
and the rerun takes the dead driver's claims over and finishes, no job ever running twice at once."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from helpers import REPO_ROOT, load_benchmark
from study_drill import make_backend, overlaps, running, starts, tiny_jobs, wait_for

paper = load_benchmark("paper")
HERE = Path(__file__).resolve().parent

#: Seconds the driver gets to import, start its worker and have the first job begin.
START_TIMEOUT_S = 120
#: Seconds within which the worker must be gone after its driver was killed.
WORKER_GONE_S = 5


def start_driver(out: Path, log_dir: Path, backend: str, env: dict[str, str] | None = None) -> subprocess.Popen:
    """The tiny study in a subprocess (:func:`study_drill.drive`), bounded by the caller."""
    code = (
        f"import sys; sys.path[:0] = [{str(HERE)!r}, {str(REPO_ROOT / 'tests')!r}]; import study_drill; "
        f"study_drill.drive({str(out)!r}, {str(log_dir)!r}, {backend!r})"
    )
    return subprocess.Popen([sys.executable, "-c", code], cwd=REPO_ROOT, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)


def kill_mid_job_and_rerun(tmp_path: Path, backend: str, signum: int, env: dict[str, str] | None = None) -> dict[str, float]:
    """Kill the driver while its first job trains; check its worker goes; rerun in this process.

    :return: ``{"worker_gone_s": ...}``, how long the worker outlived its driver.
    """
    out, log_dir = tmp_path / "study", tmp_path / "log"
    log_dir.mkdir()
    driver = start_driver(out, log_dir, backend, env)
    try:
        assert wait_for(lambda: starts(log_dir) or driver.poll() is not None, START_TIMEOUT_S), "no job started in time"
        assert driver.poll() is None, f"the driver ended early: {driver.stderr.read().decode()[-2000:]}"
        name, worker = starts(log_dir)[0]
        assert running(worker) and not (out / "runs" / name / paper.DONE_FILE).exists()  # mid-job
        os.kill(driver.pid, signum)
        driver.wait(timeout=30)
        killed = time.monotonic()
        gone = wait_for(lambda: not running(worker), WORKER_GONE_S)
        worker_gone_s = time.monotonic() - killed
        assert gone, f"worker {worker} still training {WORKER_GONE_S} s after its driver was killed"
    finally:
        if driver.poll() is None:
            driver.kill()
            driver.wait()
    logs: list[str] = []
    jobs = tiny_jobs(seeds=(0, 1))
    status = paper.run_study(jobs, out, make_backend(paper, backend, str(log_dir)), log=logs.append)
    assert status["failed"] == {} and status["busy"] == {}
    assert all(paper.is_done(out, job) for job in jobs), logs
    assert overlaps(log_dir) == "", "a job ran twice at once"
    assert name in status["ran"]  # the interrupted job ran again, after the kill
    if signum == signal.SIGKILL:  # a killed driver's claim is left behind, and taken over
        assert any(f"{name}: taking over the claim of pid {driver.pid}" in line for line in logs), logs
    assert not list(out.glob(f"runs/*/{paper.CLAIM_FILE}"))  # every claim released
    return {"worker_gone_s": worker_gone_s}


@pytest.mark.slow
@pytest.mark.parametrize("signum", [signal.SIGKILL, signal.SIGTERM], ids=["SIGKILL", "SIGTERM"])
def test_a_killed_driver_takes_its_worker_along_and_the_rerun_finishes(tmp_path, signum):
    figures = kill_mid_job_and_rerun(tmp_path, "local", signum)
    print(f"local backend, {signal.Signals(signum).name}: worker gone {figures['worker_gone_s']:.3f} s after the driver")


def test_a_worker_ends_when_its_parent_dies(tmp_path):
    """die_with_parent: a grandchild whose parent is SIGKILLed goes at once (PR_SET_PDEATHSIG / the watchdog)."""
    pid_file = tmp_path / "pid"
    code = (
        "import os, sys, time\n"
        f"sys.path.insert(0, {str(REPO_ROOT / 'tests')!r})\n"
        "from helpers import load_benchmark\n"
        "paper = load_benchmark('paper')\n"
        "if os.fork() == 0:\n"
        "    paper.die_with_parent()\n"
        f"    open({str(pid_file)!r}, 'w').write(str(os.getpid()))\n"
        "    time.sleep(60)\n"
        "    os._exit(0)\n"
        "time.sleep(60)\n"
    )
    parent = subprocess.Popen([sys.executable, "-c", code])
    try:
        assert wait_for(lambda: pid_file.exists() and pid_file.read_text(), 60)
        child = int(pid_file.read_text())
        parent.kill()
        parent.wait()
        assert wait_for(lambda: not running(child), WORKER_GONE_S)
    finally:
        parent.kill()
        parent.wait()
