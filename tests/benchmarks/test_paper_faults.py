"""benchmarks/paper.py under faults: a killed driver takes its worker with it (SIGKILL or SIGTERM,
which also releases its claims), and the rerun after a SIGKILL takes the dead driver's claims over
and finishes, no job ever running twice at once."""

from __future__ import annotations

import signal
import subprocess
import sys

import pytest

from helpers import REPO_ROOT
from study_drill import WORKER_GONE_S, kill_mid_job_and_rerun, running, wait_for


@pytest.mark.slow
@pytest.mark.parametrize("signum", [signal.SIGKILL, signal.SIGTERM], ids=["SIGKILL", "SIGTERM"])
def test_a_killed_driver_takes_its_worker_along_and_the_rerun_finishes(tmp_path, signum):
    figures = kill_mid_job_and_rerun(tmp_path, "local", signum, rerun=signum == signal.SIGKILL)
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
