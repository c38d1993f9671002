"""The study and the efficacy benchmark on real Ray: a local cluster that this module starts
(2 CPUs, 127.0.0.1 only, no dashboard) and shuts down at the end.

Same per-run results as the local-process backend for the same seeds (float32 scoring); a job
that raises or whose worker dies is reported and rerun by the next call; a second call skips
finished runs; a killed driver's tasks end with it and the rerun finishes with no job running
twice at once; the efficacy benchmark's files come back to the driver's ``--out``.
"""

from __future__ import annotations

import json
import os
import signal
import sys
from typing import Any

import pytest

os.environ["RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER"] = "0"  # Ray's loopback-only mode: every address is 127.0.0.1
ray = pytest.importorskip("ray", reason="Ray is not installed (pip install 'sb3-tempo[ray]'; .ci/run installs it)")

import study_drill  # noqa: E402
from helpers import load_benchmark  # noqa: E402
from sb3_tempo.experiment import run_training_job  # noqa: E402
from study_drill import kill_mid_job_and_rerun, tiny_jobs  # noqa: E402

paper = load_benchmark("paper")
pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def cluster() -> Any:
    """A local Ray cluster for this module: 2 CPUs on 127.0.0.1; its GCS address."""
    from ray._private import ray_constants

    ray_constants.ENABLE_RAY_CLUSTER = False  # also when ray was imported before the variable was set
    if ray.is_initialized():
        ray.shutdown()
    context = ray.init(num_cpus=2, include_dashboard=False, address="local", log_to_driver=False)
    ray.cloudpickle.register_pickle_by_value(study_drill)  # Ray workers cannot import the tests
    ray.cloudpickle.register_pickle_by_value(sys.modules[__name__])
    try:
        assert {node["NodeManagerAddress"] for node in ray.nodes()} == {"127.0.0.1"}
        yield context.address_info["gcs_address"]
    finally:
        ray.shutdown()


def runs_of(out, jobs) -> dict[str, dict[str, Any]]:
    """Each job's stored run without what differs between processes (wall time, host)."""
    stored = {}
    for job in jobs:
        run = paper.load_run(out, job)
        assert run is not None, job.name
        stored[job.name] = {key: run[key] for key in ("job", "rows", "final", "steps")}
    return stored


def test_ray_and_local_processes_give_the_same_runs(cluster, tmp_path):
    jobs = tiny_jobs(("run0", "run4"), (0,))
    local = paper.run_study(jobs, tmp_path / "local", paper.LocalBackend(2), log=lambda _: None)
    on_ray = paper.run_study(jobs, tmp_path / "ray", paper.RayBackend(), log=lambda _: None)
    assert local["failed"] == on_ray["failed"] == {} and len(on_ray["ran"]) == 2
    assert runs_of(tmp_path / "ray", jobs) == runs_of(tmp_path / "local", jobs)  # bit for bit
    hosts = {json.loads((tmp_path / "ray" / "runs" / job.name / "metrics.json").read_text())["host"] for job in jobs}
    assert hosts and None not in hosts
    assert paper.run_study(jobs, tmp_path / "ray", paper.RayBackend(), log=lambda _: None)["ran"] == []  # all finished


def flaky(job: dict[str, Any]) -> dict[str, Any]:
    """Seed 1 raises in the task, seed 2's worker dies; others train."""
    if job["seed"] == 1:
        raise RuntimeError("flaky task")
    if job["seed"] == 2:
        os._exit(3)
    return run_training_job(job)


def test_a_job_that_raises_or_dies_is_reported_and_rerun_by_the_next_call(cluster, tmp_path):
    jobs = tiny_jobs(("run0",), (0, 1, 2))
    logs: list[str] = []
    status = paper.run_study(jobs, tmp_path, paper.RayBackend(function=flaky), log=logs.append)
    assert status["ran"] == [job.name for job in jobs] and set(status["failed"]) == {"run0-run-seed1", "run0-run-seed2"}
    assert "flaky task" in status["failed"]["run0-run-seed1"] and "Ray task failed" in status["failed"]["run0-run-seed2"]
    error = json.loads((tmp_path / "runs" / "run0-run-seed1" / paper.ERROR_FILE).read_text())
    assert "RuntimeError" in error["error"] and not (tmp_path / "runs" / "run0-run-seed1" / paper.DONE_FILE).exists()
    assert sum("FAILED" in line for line in logs) == 2
    again = paper.run_study(jobs, tmp_path, paper.RayBackend(), log=logs.append)
    assert sorted(again["ran"]) == ["run0-run-seed1", "run0-run-seed2"] and again["failed"] == {}
    assert again["skipped"] == ["run0-run-seed0"] and all(paper.is_done(tmp_path, job) for job in jobs)
    assert not (tmp_path / "runs" / "run0-run-seed1" / paper.ERROR_FILE).exists()
    third = paper.run_study(jobs, tmp_path, paper.RayBackend(function=flaky), log=logs.append)
    assert third["ran"] == [] and len(third["skipped"]) == 3


def test_killing_the_driver_mid_study_ends_its_tasks_and_the_rerun_finishes(cluster, tmp_path):
    env = {**os.environ, "RAY_ADDRESS": cluster}  # the driver joins this cluster through RAY_ADDRESS
    cpus = ray.cluster_resources()["CPU"]

    def every_cpu_free() -> bool:
        return ray.available_resources().get("CPU", 0.0) >= cpus

    figures = kill_mid_job_and_rerun(tmp_path, "ray", signal.SIGKILL, env, cluster_idle=every_cpu_free)
    print(f"Ray backend, SIGKILL: {figures['workers']} task workers gone {figures['worker_gone_s']:.3f} s after the driver")


def test_the_efficacy_benchmark_on_ray_brings_results_and_models_back(cluster, tmp_path):
    efficacy = load_benchmark("efficacy")
    out = tmp_path / "out"
    assert efficacy.main(["--quick", "--configs", "run4", "--backend", "ray", "--gif-seconds", "0", "--out", str(out)]) == 0
    run = json.loads((out / "runs" / "run4-seed0.json").read_text())
    assert [row["step"] for row in run["curve"]] == [0, 512, 1024] and run["steps"] == 1024
    for name in ("model.zip", "tempo.pt"):
        assert (out / "models" / "run4-seed0" / name).stat().st_size > 0 and (out / "best" / name).is_file()
    assert set(json.loads((out / "summary.json").read_text())["configs"]) == {"run4"}
