"""benchmarks/paper.py: job plan, run folders and resuming, claims, failures, flags, summary/table/figure/provenance, --replot, --quick.

Real Ray: tests/benchmarks/test_ray_backend.py; kills: tests/benchmarks/test_paper_faults.py.
"""

from __future__ import annotations

import csv
import json
import math
import os
import sys
from typing import Any

import numpy as np
import pytest
from PIL import Image

from helpers import load_benchmark
from sb3_tempo.experiment import METRIC_COLUMNS, TrainingJob, final_values, run_training_job

paper = load_benchmark("paper")


def synthetic_result(job: dict[str, Any], reward: float = 0.5, pose_error: float = 0.3, status: str = "ok") -> dict[str, Any]:
    """The result run_training_job would return, with constant metrics (no training)."""
    steps = np.arange(100, job["total_timesteps"] + 1, 100)
    rows = [
        {**{c: math.nan for c in METRIC_COLUMNS}, "step": int(s), "reward": reward, "pose_error": pose_error, "disc_loss": 1.0 - reward}
        for s in steps
    ]
    result = paper.failed_result(job, "boom", "Traceback: boom") if status != "ok" else {
        "job": job, "status": "ok", "rows": rows, "final": final_values(rows), "wall_time_s": 2.0,
        "steps": job["total_timesteps"], "steps_per_s": job["total_timesteps"] / 2.0, "error": None, "traceback": None,
        "host": "test", "pid": 0,
    }  # fmt: skip
    return result


class FakeBackend:
    """Records the jobs it is given; answers each with a synthetic result (or a failure for names in ``fail``)."""

    def __init__(self, rewards: dict[str, float] | None = None, fail: tuple[str, ...] = ()) -> None:
        self.rewards = rewards or {}
        self.fail = fail
        self.received: list[str] = []

    def run(self, jobs, on_result) -> None:
        for job in jobs:
            name = TrainingJob.from_dict(job).name
            self.received.append(name)
            status = "error" if name in self.fail else "ok"
            on_result(synthetic_result(job, reward=self.rewards.get(job["config"], 0.5), status=status))


def test_plan_covers_every_configuration_motion_and_seed():
    jobs = paper.plan_jobs(["run0", "run4"], ["walk", "run"], [0, 1, 2], total_timesteps=500)
    assert len(jobs) == 12 and len({job.name for job in jobs}) == 12
    assert jobs[0].name == "run0-walk-seed0" and jobs[-1].name == "run4-run-seed2"
    assert all(job.total_timesteps == 500 and job.n_steps == 2048 and job.batch_size == 32 for job in jobs)
    with pytest.raises(ValueError, match="config: expected one of"):
        TrainingJob("run9", "walk")
    with pytest.raises(ValueError, match="motion: expected one of"):
        TrainingJob("run0", "skip")
    job = jobs[5]
    assert TrainingJob.from_dict(json.loads(json.dumps(job.to_dict()))) == job
    exact = TrainingJob("run4", "run", score_dtype="float32")
    assert TrainingJob.from_dict(json.loads(json.dumps(exact.to_dict()))) == exact
    with pytest.raises(ValueError, match="score_dtype: expected one of auto, float32, bfloat16"):
        TrainingJob("run4", "run", score_dtype="half")


def test_score_dtype_reaches_the_callback():
    from sb3_tempo.experiment import build_job

    _, callback = build_job(TrainingJob("run4", "run", score_dtype="float32", disc_hidden=(8,)))
    assert callback.config.score_dtype == "float32"
    _, callback = build_job(TrainingJob("run4", "run", disc_hidden=(8,)))
    assert callback.config.score_dtype == "auto"


def test_runs_finished_before_score_dtype_existed_still_count_as_finished(tmp_path):
    # The job of a done.json written by the study of 2026-12-14 (before the field existed), verbatim.
    old_job = {
        "config": "run4", "motion": "run", "seed": 0, "total_timesteps": 10000, "n_steps": 2048, "n_epochs": 10,
        "batch_size": 32, "disc_hidden": None, "warm_start": None, "log_interval": 100, "torch_threads": 1,
    }
    job = TrainingJob("run4", "run", seed=0)
    paper.run_dir(tmp_path, job).mkdir(parents=True)
    (paper.run_dir(tmp_path, job) / paper.DONE_FILE).write_text(json.dumps({"job": old_job}))
    assert paper.is_done(tmp_path, job)
    assert not paper.is_done(tmp_path, TrainingJob("run4", "run", seed=0, score_dtype="float32"))  # another job


def test_paper_claims_stated_and_implied():
    assert paper.paper_values("run0", "run")["reward"] == 0.54
    run1 = paper.paper_values("run1", "walk")
    assert run1["reward"] == 0.85 and run1["reward_change_vs_run0_pct"] == pytest.approx(100 * (0.85 / 1.02 - 1))
    run3 = paper.paper_values("run3", "jog")  # only a percentage is stated
    assert run3["reward_implied_by_change"] and run3["reward"] == pytest.approx(1.01 * (1 - 0.711))
    run4 = paper.paper_values("run4", "run")
    assert run4["reward"] == 1.12 and run4["reward_change_vs_run0_pct"] == 110.0 and run4["pose_error_change_vs_run0_pct"] == -47.0
    assert paper.paper_values("run2", "walk")["reward"] is None


def test_study_stores_runs_resumes_and_reports_failures(tmp_path):
    jobs = paper.plan_jobs(["run0", "run1"], ["run"], [0, 1], total_timesteps=300)
    backend = FakeBackend(rewards={"run0": 0.4, "run1": 0.6}, fail=("run1-run-seed1",))
    logs: list[str] = []
    status = paper.run_study(jobs, tmp_path, backend, log=logs.append)
    assert backend.received == [job.name for job in jobs]
    assert status["failed"] == {"run1-run-seed1": "boom"} and any("FAILED" in line for line in logs)
    ok = tmp_path / "runs" / "run0-run-seed0"
    assert {p.name for p in ok.iterdir()} == {"metrics.json", "metrics.csv", "done.json"}
    with open(ok / "metrics.csv") as f:
        rows = list(csv.DictReader(f))
    assert [int(r["step"]) for r in rows] == [100, 200, 300] and list(rows[0]) == list(METRIC_COLUMNS)
    failed = tmp_path / "runs" / "run1-run-seed1"
    assert not (failed / "done.json").exists()
    assert json.loads((failed / "error.json").read_text())["error"] == "boom"
    assert "Traceback" in (failed / "traceback.txt").read_text()

    # Run again: only the failed run goes out, and it now succeeds.
    again = FakeBackend(rewards={"run0": 0.4, "run1": 0.6})
    status = paper.run_study(jobs, tmp_path, again, log=logs.append)
    assert again.received == ["run1-run-seed1"] and len(status["skipped"]) == 3 and status["failed"] == {}
    assert (failed / "done.json").exists() and not (failed / "error.json").exists()
    # Other settings are another job: a finished 300-step run does not count for 400 steps.
    longer = paper.plan_jobs(["run0"], ["run"], [0], total_timesteps=400)
    assert not paper.is_done(tmp_path, longer[0])

    summary = paper.summarize(jobs, tmp_path)
    run1 = summary["cells"]["run1"]["run"]
    assert run1["reward"]["mean"] == pytest.approx(0.6) and run1["reward"]["n"] == 2 and run1["seeds"] == [0, 1]
    assert run1["reward_change_vs_run0_pct"] == pytest.approx(50.0)
    assert run1["disc_loss"]["mean"] == pytest.approx(0.4) and run1["steps_per_s"]["mean"] == pytest.approx(150.0)
    table = paper.write_table(summary, ["run0", "run1"], ["run"])
    assert "| Run 1: fixed 30 | 0.600 ± 0.000 | 0.87 |" in table
    assert "| Run 1: fixed 30 | +50.0% | +61.1% |" in table
    assert "sum or rescaled" in table  # the metric definition that differs from the paper's
    figure = paper.write_figure(summary, tmp_path / "figure1.png")
    assert Image.open(figure).size[0] > 800


def test_ray_backend_without_ray_says_how_to_install(monkeypatch):
    monkeypatch.setitem(sys.modules, "ray", None)
    with pytest.raises(ImportError, match=r"pip install 'sb3-tempo\[ray\]'"):
        paper.make_backend("ray", 1)


def test_a_failing_job_returns_its_error_instead_of_raising():
    result = run_training_job({"config": "run0", "motion": "run", "seed": 0, "n_steps": 0})
    assert result["status"] == "error" and "n_steps" in result["error"] and "Traceback" in result["traceback"]
    assert result["rows"] == [] and math.isnan(result["steps_per_s"])


@pytest.mark.slow
def test_quick_study_in_worker_processes_writes_every_output_and_resumes(tmp_path, capsys):
    argv = ["--quick", "--configs", "run0", "run4", "--motions", "run", "--steps", "200", "--workers", "2", "--out", str(tmp_path), "--json"]
    summary = paper.main(argv)
    assert summary["failed"] == {} and sorted(summary["ran"]) == ["run0-run-seed0", "run4-run-seed0"]
    printed = json.loads(capsys.readouterr().out)
    assert printed["cells"].keys() == {"run0", "run4"}
    for name in ("summary.json", "table.md", "figure1.png"):
        assert (tmp_path / name).is_file()
    metrics = json.loads((tmp_path / "runs" / "run4-run-seed0" / "metrics.json").read_text())
    assert [row["step"] for row in metrics["rows"]] == [100, 200] and metrics["steps"] == 256  # two 128-step rollouts
    assert metrics["job"]["n_steps"] == 128 and metrics["job"]["disc_hidden"] is None  # the paper's 1024x1024 nets
    last = metrics["rows"][-1]
    assert all(math.isfinite(last[key]) for key in ("reward", "pose_error", "disc_loss", "d_local", "d_global"))
    assert 0.0 <= last["reward"] <= 1.0 and last["d_amp"] is None  # strict JSON: a missing value is null
    assert last["reward_neg_log"] >= last["reward"]  # -log(1 - D) >= D step by step
    cell = summary["cells"]["run4"]["run"]
    assert cell["steps_per_s"]["mean"] > 0 and math.isfinite(cell["reward_change_vs_run0_pct"])
    # Run again: nothing to do; a worker's failure is one failed run.
    again = paper.main(argv)
    assert again["ran"] == [] and len(again["skipped"]) == 2
    results: list[dict[str, Any]] = []
    paper.LocalBackend(1).run([{"config": "run9", "motion": "run"}], results.append)
    assert results[0]["status"] == "error" and "run9" in results[0]["error"]


def die_without_result(job, connection) -> None:
    os._exit(7)


def test_a_worker_that_dies_fails_only_its_own_job():
    jobs = [TrainingJob("run0", "run", seed).to_dict() for seed in range(3)]
    results: list[dict[str, Any]] = []
    paper.LocalBackend(2, target=die_without_result).run(jobs, results.append)
    assert sorted(r["job"]["seed"] for r in results) == [0, 1, 2]
    assert all(r["status"] == "error" and "exited with code 7" in r["error"] for r in results)


def strict_json(text: str) -> Any:
    """Parse ``text`` as strict JSON: a bare NaN/Infinity fails."""

    def refuse(name: str) -> None:
        raise ValueError(f"not strict JSON: {name}")

    return json.loads(text, parse_constant=refuse)


@pytest.mark.parametrize(
    "flags, message",
    [
        (["--workers", "0"], "argument --workers: expected a positive integer, got '0'"),
        (["--steps", "0"], "argument --steps: expected a positive integer, got '0'"),
        (["--n-steps", "-5"], "argument --n-steps: expected a positive integer, got '-5'"),
        (["--seeds", "0", "x"], "argument --seeds: expected an integer of at least 0, got 'x'"),
        (["--disc-hidden", "0"], "argument --disc-hidden: expected a positive integer, got '0'"),
        (["--warm-start", "-1"], "argument --warm-start: expected an integer of at least 0, got '-1'"),
    ],
)
def test_bad_flags_are_one_line_errors(flags, message, capsys):
    with pytest.raises(SystemExit) as exit_info:
        paper.parse_args(flags)
    err = capsys.readouterr().err
    assert exit_info.value.code == 2 and err.count("\n") == 1 and message in err and "Traceback" not in err


def test_the_command_reports_bad_settings_in_one_line(tmp_path, capsys):
    (tmp_path / "file").write_text("")
    handlers = {signum: paper.signal.getsignal(signum) for signum in (paper.signal.SIGTERM, paper.signal.SIGHUP)}
    try:
        assert paper.cli(["--out", str(tmp_path / "file")]) == 2
        assert capsys.readouterr().err == f"paper.py: error: --out: {tmp_path / 'file'} is a file, not a folder\n"
        assert paper.cli(["--replot", "--out", str(tmp_path)]) == 2
        assert "--replot: no summary.json in" in capsys.readouterr().err
    finally:
        for signum, handler in handlers.items():
            paper.signal.signal(signum, handler)


def test_a_job_claimed_by_a_live_process_is_left_to_it_and_a_dead_owners_claim_is_taken_over(tmp_path):
    jobs = paper.plan_jobs(["run0"], ["run"], [0, 1], total_timesteps=200)
    held = paper.claim_run(tmp_path, jobs[0])  # another live owner (a second lock in this process conflicts too)
    assert held is not None and paper.claim_run(tmp_path, jobs[0]) is None
    logs: list[str] = []
    backend = FakeBackend()
    status = paper.run_study(jobs, tmp_path, backend, log=logs.append)
    assert backend.received == ["run0-run-seed1"] and list(status["busy"]) == ["run0-run-seed0"]
    assert f"pid {os.getpid()}" in status["busy"]["run0-run-seed0"] and any("left to it" in line for line in logs)
    assert not (paper.run_dir(tmp_path, jobs[1]) / paper.CLAIM_FILE).exists()  # released once stored
    # The owner dies: its lock goes with it, the file still names it; the next call takes the job over.
    os.close(held.fd)
    claim_file = paper.run_dir(tmp_path, jobs[0]) / paper.CLAIM_FILE
    assert paper.claim_owner(claim_file)["pid"] == os.getpid()
    again = FakeBackend()
    status = paper.run_study(jobs, tmp_path, again, log=logs.append)
    assert again.received == ["run0-run-seed0"] and status["busy"] == {} and status["skipped"] == ["run0-run-seed1"]
    assert any("taking over the claim of pid" in line for line in logs) and not claim_file.exists()


def test_outputs_are_strict_json_with_provenance_and_replot_redraws_them(tmp_path, capsys):
    argv = ["--configs", "run0", "run1", "--motions", "run", "--seeds", "0", "1", "--steps", "300", "--out", str(tmp_path)]
    summary = paper.main(argv, backend=FakeBackend(rewards={"run0": 0.4, "run1": 0.6}))
    assert math.isnan(summary["cells"]["run0"]["run"]["reward_neg_log"]["mean"])  # in memory: NaN (not recorded)
    stored = strict_json((tmp_path / "summary.json").read_text())
    assert stored["cells"]["run0"]["run"]["reward_neg_log"]["mean"] is None and stored["quick"] is False
    assert stored["cells"]["run1"]["run"]["disc_loss_curve"]["step"] == [100, 200, 300]
    metrics = strict_json((tmp_path / "runs" / "run1-run-seed0" / "metrics.json").read_text())
    assert metrics["rows"][0]["d_amp"] is None and metrics["final"]["d_amp"] is None
    strict_json((tmp_path / "runs" / "run1-run-seed0" / "done.json").read_text())
    provenance = (tmp_path / "PROVENANCE.md").read_text()
    for needle in ("python benchmarks/paper.py --configs run0 run1", "commit `", "Seeds: 0, 1", "300 steps", "Machine:", "UTC", "torch "):
        assert needle in provenance, needle
    assert summary["provenance"]["packages"]["sb3-tempo"]
    # --replot: the same table from summary.json alone (no runs/), the figure redrawn, the record kept.
    import shutil

    shutil.rmtree(tmp_path / "runs")
    table = (tmp_path / "table.md").read_text()
    (tmp_path / "table.md").unlink()
    (tmp_path / "figure1.png").unlink()
    capsys.readouterr()
    paper.main(["--replot", "--out", str(tmp_path)])
    assert (tmp_path / "table.md").read_text() == table and (tmp_path / "figure1.png").is_file()
    replotted = (tmp_path / "PROVENANCE.md").read_text()
    assert replotted.startswith(provenance.rstrip()) and replotted.count(paper.REPLOT_HEADING) == 1
    paper.main(["--replot", "--out", str(tmp_path)])  # a second re-plot replaces the note
    assert (tmp_path / "PROVENANCE.md").read_text().count(paper.REPLOT_HEADING) == 1


def test_figure_title_states_seeds_error_bars_and_quick():
    summary = {"cells": {"run0": {"run": {"seeds": [0, 1, 2]}}}, "total_timesteps": [10000]}
    title = paper.figure_title(summary, ["run0"], ["run"])
    assert "seeds 0, 1, 2 (mean ± std over 3 seeds)" in title and "10,000 steps" in title and "QUICK" not in title
    one = paper.figure_title({**summary, "cells": {"run0": {"run": {"seeds": [0]}}}, "quick": True}, ["run0"], ["run"])
    assert one.startswith("QUICK RUN (--quick)") and "seed 0 (one seed: no error bars)" in one


def test_error_bars_only_for_cells_with_more_than_one_seed(tmp_path, monkeypatch):
    import matplotlib.axes

    calls: list[int] = []
    original = matplotlib.axes.Axes.errorbar
    monkeypatch.setattr(matplotlib.axes.Axes, "errorbar", lambda self, x, *a, **k: calls.append(len(x)) or original(self, x, *a, **k))
    jobs = paper.plan_jobs(["run0", "run1"], ["run"], [0], total_timesteps=300)
    paper.run_study(jobs, tmp_path, FakeBackend(), log=lambda _: None)
    paper.write_figure(paper.summarize(jobs, tmp_path), tmp_path / "one.png")
    assert calls == []
    jobs = paper.plan_jobs(["run0", "run1"], ["run"], [0, 1], total_timesteps=300)
    paper.run_study(jobs, tmp_path, FakeBackend(), log=lambda _: None)
    paper.write_figure(paper.summarize(jobs, tmp_path), tmp_path / "two.png")
    assert calls and all(n == 1 for n in calls)
