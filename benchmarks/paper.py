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
  mean discriminator rewards with the baseline dashed).

The study is resumable: a run whose ``done.json`` matches the requested job is skipped when
the command is run again; failed or missing runs are (re)run. ``--force`` reruns everything.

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
    RAY_ADDRESS=ray://head:10001 python benchmarks/paper.py --backend ray
"""

from __future__ import annotations

import argparse
import csv
import io
import json
import math
import multiprocessing
import multiprocessing.connection
import os
import sys
import time
from pathlib import Path
from typing import Any, Callable, Iterable, Protocol, Sequence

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


class LocalBackend:
    """One fresh process per job, at most ``workers`` at a time; a worker that dies fails only its job.

    Processes start from a fork server that has imported sb3-tempo once (spawn where there is
    no fork server), so each job gets a clean process without paying the imports again.

    :param workers: concurrent jobs.
    :param target: what each process runs, ``target(job, connection)``; it must send one result
        dict through the connection (default :func:`sb3_tempo.experiment.send_training_job_result`).
    """

    def __init__(self, workers: int, target: Callable[[dict[str, Any], Any], None] = send_training_job_result) -> None:
        if workers < 1:
            raise ValueError(f"workers: expected a positive number of processes, got {workers!r}")
        self.workers = int(workers)
        self.target = target
        methods = multiprocessing.get_all_start_methods()
        self.context = multiprocessing.get_context("forkserver" if "forkserver" in methods else "spawn")
        if "forkserver" in methods:
            self.context.set_forkserver_preload(["sb3_tempo.experiment"])

    def run(self, jobs: Sequence[dict[str, Any]], on_result: Callable[[dict[str, Any]], None]) -> None:
        queue = list(jobs)
        running: dict[Any, tuple[Any, dict[str, Any]]] = {}  # reader -> (process, job)
        while queue or running:
            while queue and len(running) < self.workers:
                job = queue.pop(0)
                reader, writer = self.context.Pipe(duplex=False)
                process = self.context.Process(target=self.target, args=(job, writer), daemon=True)
                process.start()
                writer.close()  # the reader sees EOF if the child dies without sending
                running[reader] = (process, job)
            for reader in multiprocessing.connection.wait(list(running)):
                process, job = running.pop(reader)
                try:
                    result = reader.recv()
                except (EOFError, OSError):
                    process.join()
                    result = failed_result(job, f"worker process exited with code {process.exitcode} before sending a result")
                reader.close()
                process.join()
                on_result(result)


class RayBackend:
    """Each job a Ray task (1 CPU) on the cluster at ``address`` (default: ``RAY_ADDRESS``, as ``ray.init`` reads it).

    The tasks run :func:`sb3_tempo.experiment.run_training_job`, so every Ray worker needs
    sb3-tempo installed (the results travel back as plain dicts; nothing is written on the
    workers). Each task sets torch to one thread.

    :param address: Ray cluster address; ``None`` lets ``ray.init()`` use ``RAY_ADDRESS`` or start a local Ray.
    :param ray_module: the ``ray`` module (tests pass a stand-in); imported lazily by default.
    """

    def __init__(self, address: str | None = None, ray_module: Any = None) -> None:
        if ray_module is None:
            try:
                import ray as ray_module  # type: ignore[no-redef]
            except ImportError as exc:
                raise ImportError(
                    "--backend ray needs Ray, which is not installed: pip install 'ray[default]'"
                ) from exc
        self.ray = ray_module
        self.address = address if address is not None else os.environ.get("RAY_ADDRESS")

    def run(self, jobs: Sequence[dict[str, Any]], on_result: Callable[[dict[str, Any]], None]) -> None:
        ray = self.ray
        if not ray.is_initialized():
            ray.init(address=self.address)
        task = ray.remote(num_cpus=1)(run_training_job)
        pending = {task.remote(job): job for job in jobs}
        while pending:
            done, _ = ray.wait(list(pending), num_returns=1)
            for ref in done:
                job = pending.pop(ref)
                try:
                    result = ray.get(ref)
                except Exception as exc:  # the worker died or Ray lost the task
                    result = failed_result(job, f"Ray task failed: {type(exc).__name__}: {exc}")
                on_result(result)


# ---------------------------------------------------------------------- run folders
def run_dir(out: Path, job: TrainingJob) -> Path:
    return out / "runs" / job.name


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
        _write_atomic(folder / ERROR_FILE, json.dumps(error, indent=1))
        if result.get("traceback"):
            _write_atomic(folder / "traceback.txt", result["traceback"])
        return folder
    (folder / ERROR_FILE).unlink(missing_ok=True)
    metrics = {key: result[key] for key in ("job", "final", "wall_time_s", "steps", "steps_per_s", "host", "rows")}
    _write_atomic(folder / "metrics.json", json.dumps(metrics, indent=1))
    _write_atomic(folder / "metrics.csv", metrics_csv(result["rows"]))
    done = {key: result[key] for key in ("job", "final", "wall_time_s", "steps", "steps_per_s")}
    done["finished_at"] = time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())
    _write_atomic(folder / DONE_FILE, json.dumps(done, indent=1))
    return folder


def load_run(out: Path, job: TrainingJob) -> dict[str, Any] | None:
    """The stored ``metrics.json`` of a finished job, or ``None``."""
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

    :return: ``{"ran": [...], "skipped": [...], "failed": {name: error}}``.
    """
    todo = [job for job in jobs if force or not is_done(out, job)]
    skipped = [job.name for job in jobs if job not in todo]
    if skipped:
        log(f"skipping {len(skipped)} finished run(s)")
    failed: dict[str, str] = {}
    count = [0]

    def on_result(result: dict[str, Any]) -> None:
        store_result(out, result)
        count[0] += 1
        name = TrainingJob.from_dict(result["job"]).name
        if result["status"] == "ok":
            final = result["final"]
            log(
                f"[{count[0]}/{len(todo)}] {name}: reward {final.get('reward', math.nan):.3f}, pose error "
                f"{final.get('pose_error', math.nan):.3f}, {result['wall_time_s']:.1f} s"
            )
        else:
            failed[name] = str(result["error"])
            log(f"[{count[0]}/{len(todo)}] {name}: FAILED: {result['error']}")

    if todo:
        backend.run([job.to_dict() for job in todo], on_result)
    return {"ran": [job.name for job in todo], "skipped": skipped, "failed": failed}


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
    if not stat or not math.isfinite(stat["mean"]):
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


def write_figure(jobs: Sequence[TrainingJob], summary: dict[str, Any], out_path: Path) -> Path:
    """The paper's Figure 1: loss curves (top left), final pose errors (top right), mean rewards (bottom)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    configs = list(dict.fromkeys(job.config for job in jobs))
    motions = list(dict.fromkeys(job.motion for job in jobs))
    out = out_path.parent
    colors = {config: plt.cm.tab10(i) for i, config in enumerate(ALL_CONFIGS)}
    styles = {"walk": ":", "jog": "--", "run": "-"}
    figure = plt.figure(figsize=(12, 8))
    grid = figure.add_gridspec(2, 2)
    loss_axis, pose_axis, reward_axis = figure.add_subplot(grid[0, 0]), figure.add_subplot(grid[0, 1]), figure.add_subplot(grid[1, :])

    for config in configs:
        for motion in motions:
            runs = [load_run(out, job) for job in jobs if job.config == config and job.motion == motion]
            runs = [run for run in runs if run and run["rows"]]
            if not runs:
                continue
            length = min(len(run["rows"]) for run in runs)
            steps = [row["step"] for row in runs[0]["rows"][:length]]
            loss = np.nanmean(
                np.array([[row["disc_loss"] for row in run["rows"][:length]] for run in runs], dtype=np.float64), axis=0
            )
            loss_axis.plot(steps, loss, styles.get(motion, "-"), color=colors[config], label=f"{config} {motion}")
    loss_axis.set(title="Discriminator loss", xlabel="environment steps", ylabel="BCE loss")
    loss_axis.legend(fontsize=6, ncol=len(motions))

    cells = summary["cells"]
    width = 0.8 / max(1, len(configs))
    positions = np.arange(len(motions))
    for axis, metric, title in ((pose_axis, "pose_error", "Final pose error"), (reward_axis, "reward", "Mean discriminator reward")):
        for index, config in enumerate(configs):
            stats = [cells.get(config, {}).get(motion, {}).get(metric) for motion in motions]
            means = [s["mean"] if s else np.nan for s in stats]
            stds = [s["std"] if s else 0.0 for s in stats]
            axis.bar(positions + (index - (len(configs) - 1) / 2) * width, means, width, yerr=stds, color=colors[config],
                     label=CONFIG_LABELS.get(config, config), capsize=2)  # fmt: skip
        axis.set_xticks(positions, motions)
        axis.set_title(title)
    for index, motion in enumerate(motions):
        base = cells.get("run0", {}).get(motion, {}).get("reward")
        if base and math.isfinite(base["mean"]):
            reward_axis.hlines(base["mean"], index - 0.45, index + 0.45, colors="k", linestyles="dashed",
                               label="Run 0 (baseline)" if index == 0 else None)  # fmt: skip
    pose_axis.set_ylabel("pose error")
    reward_axis.set_ylabel("mean D per step")
    top = reward_axis.get_ylim()[1]
    reward_axis.set_ylim(0.0, 1.3 * top)  # room for the legend above the bars
    reward_axis.legend(fontsize=8, ncol=3, loc="upper center")
    figure.tight_layout()
    figure.savefig(out_path, dpi=110)
    plt.close(figure)
    return out_path


# ---------------------------------------------------------------------- command line
def make_backend(name: str, workers: int) -> Backend:
    if name == "local":
        return LocalBackend(workers)
    if name == "ray":
        return RayBackend()
    raise ValueError(f"--backend: expected 'local' or 'ray', got {name!r}")


def parse_args(argv: Sequence[str] | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--configs", nargs="+", choices=list(ALL_CONFIGS), default=list(CONFIGS))
    parser.add_argument("--motions", nargs="+", choices=list(MOTIONS), default=list(MOTIONS))
    parser.add_argument("--seeds", nargs="+", type=int, default=None, help="default 0 1 2 (--quick: 0)")
    parser.add_argument("--steps", type=int, default=None, help="steps per run (default 10,000; --quick: 384)")
    parser.add_argument("--n-steps", type=int, default=None, help="PPO rollout length (default 2048; --quick: 128)")
    parser.add_argument("--n-epochs", type=int, default=None, help="PPO epochs (default 10; --quick: 2)")
    parser.add_argument("--warm-start", type=int, default=None, help="discriminator warm start (default: the config's 300; --quick: 100)")
    parser.add_argument("--disc-hidden", type=int, nargs="+", default=None, help="discriminator hidden sizes (default 1024 1024)")
    parser.add_argument(
        "--score-dtype", choices=SCORE_DTYPES, default=None,
        help="rollout scoring precision (default: the configuration's 'auto'; the committed results used float32)",
    )
    parser.add_argument("--workers", type=int, default=os.cpu_count() or 1, help="parallel worker processes (local backend)")
    parser.add_argument("--backend", choices=("local", "ray"), default="local")
    parser.add_argument("--out", type=Path, default=DEFAULT_OUT)
    parser.add_argument("--quick", action="store_true", help="384 steps, one seed, 128-step rollouts: a few minutes")
    parser.add_argument("--force", action="store_true", help="rerun finished runs too")
    parser.add_argument("--no-figure", action="store_true")
    parser.add_argument("--json", action="store_true", help="print summary.json to stdout")
    return parser.parse_args(argv)


def main(argv: Sequence[str] | None = None, backend: Backend | None = None) -> dict[str, Any]:
    args = parse_args(argv)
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
    jobs = plan_jobs(args.configs, args.motions, pick(args.seeds, "seeds"), **job_kwargs)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    log = (lambda message: print(message, file=sys.stderr)) if args.json else print
    backend = backend if backend is not None else make_backend(args.backend, args.workers)
    log(f"{len(jobs)} job(s) -> {out}")
    started = time.perf_counter()
    status = run_study(jobs, out, backend, force=args.force, log=log)
    summary = summarize(jobs, out)
    summary.update(status)
    summary["study_wall_time_s"] = time.perf_counter() - started
    _write_atomic(out / "summary.json", json.dumps(summary, indent=1, allow_nan=True))
    table = write_table(summary, args.configs, args.motions)
    _write_atomic(out / "table.md", table)
    if not args.no_figure:
        write_figure(jobs, summary, out / "figure1.png")
    if args.json:
        print(json.dumps(summary, indent=1))
    else:
        print(table)
    return summary


if __name__ == "__main__":
    summary = main()
    sys.exit(1 if summary["failed"] else 0)
