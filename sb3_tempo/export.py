"""Turn a training run or checkpoint into the small policy folder that is committed and shared.

``sb3-tempo export SOURCE -o FOLDER`` (:func:`export_policy`) writes, each file atomically:

=====================  ========================================================================
``model.zip``          the SB3 model without its optimisers' running state (Adam's moments,
                       two thirds of an off-policy model's bytes): it loads and acts as the
                       source does (:func:`~sb3_tempo.model_io.write_inference_model`)
``vecnormalize.pkl``   its ``VecNormalize`` statistics, if it trained under them
``tempo.pt``           an inference-only discriminator, weights in half precision (float16):
                       no optimiser, no replay buffer (``discriminator="none"``: left out, for a
                       folder under a size cap; evaluate and render do not need it)
``run.json``           the manifest ``sb3-tempo evaluate`` / ``render`` read (motion, env options,
                       algorithm, steps, where it came from)
``evaluation.json``    :func:`sb3_tempo.runs.evaluate_run` on fresh seeds (:data:`EXPORT_SEED_BASE`
                       on: never a training or efficacy evaluation seed), with the gait period
                       against the clip's where episodes last two cycles
``policy.gif``         the policy beside the reference ghost (``sb3-tempo render``)
=====================  ========================================================================

``SOURCE`` is a run folder (``model.zip`` with ``tempo.pt`` beside it; with
``discriminator="none"`` a ``run.json`` naming the motion will do, as in a policy folder exported
so, e.g. to evaluate it again on other seeds), a folder of
:class:`~sb3_tempo.training.TempoCheckpointCallback` checkpoints (its newest complete one), or
a run folder whose ``checkpoints/`` holds them (``sb3-tempo train --recipe sac``). A checkpoint
carries no env options: they come from the ``job.json`` beside it or from ``recipe``.
"""

from __future__ import annotations

import json
import math
import os
import shutil
from pathlib import Path
from typing import Any

from sb3_tempo.io import atomic_write
from sb3_tempo.model_io import write_inference_model
from sb3_tempo.runs import MANIFEST_FILE, MODEL_FILE, TEMPO_FILE, VECNORMALIZE_FILE, read_manifest, write_json

#: The first reset seed of an exported policy's evaluation (seeds EXPORT_SEED_BASE ... + episodes - 1):
#: far from training seeds (0, 1, ...: the envs take seed + rank), ``sb3-tempo evaluate``'s
#: default (0 ...) and the efficacy benchmark's evaluations (10,000 ...).
EXPORT_SEED_BASE = 900_000
#: Episodes of the exported policy's evaluation.
EXPORT_EPISODES = 30
EVALUATION_FILE = "evaluation.json"
GIF_FILE = "policy.gif"
#: The discriminator's weights in the exported ``tempo.pt``.
EXPORT_WEIGHTS_DTYPE = "float16"
#: ``export_policy(discriminator=...)`` choices: the exported weights' precision, or ``"none"`` (no ``tempo.pt``).
DISCRIMINATOR_CHOICES = ("float16", "bfloat16", "float32", "none")


def _source_files(source: Path, recipe: str | None, with_tempo: bool = True) -> dict[str, Any]:
    """The model, tempo, statistics files and manifest entries of ``source`` (see the module docstring).

    :param with_tempo: the export writes a discriminator; without one, a run folder needs no
        ``tempo.pt`` where its ``run.json`` names the motion (e.g. a policy folder exported so).
    """
    from sb3_tempo.training.checkpoint import latest_checkpoint
    from sb3_tempo.training.state_file import load_tempo_file

    if (source / MODEL_FILE).is_file():
        tempo = source / TEMPO_FILE
        manifest = read_manifest(source)
        if not tempo.is_file() and (with_tempo or not manifest.get("motion_type")):
            hint = "" if with_tempo else f", and its {MANIFEST_FILE} names no motion_type"
            raise ValueError(f"source: {source} has a model but no {TEMPO_FILE} (the discriminator and motion){hint}")
        stats = source / VECNORMALIZE_FILE
        return {"model": source / MODEL_FILE, "tempo": tempo if tempo.is_file() else None, "vecnormalize": stats if stats.is_file() else None,
                "manifest": manifest, "from": str(source)}  # fmt: skip
    folder = source / "checkpoints" if (source / "checkpoints").is_dir() else source
    checkpoint = latest_checkpoint(folder)
    if checkpoint is None:
        raise ValueError(f"source: {source} holds neither a run ({MODEL_FILE}, {TEMPO_FILE}) nor a complete checkpoint")
    job_file = folder / "job.json"
    job = json.loads(job_file.read_text()) if job_file.is_file() else {}
    recipe = recipe or job.get("recipe")
    if recipe is None:
        raise ValueError(f"--recipe: {folder} is a checkpoint without the env options it trained under; name its recipe (e.g. sac, practical)")
    from sb3_tempo.experiment import TrainingJob
    from sb3_tempo.recipes import get_recipe

    from_job = bool(job) and recipe == job.get("recipe")
    settings = TrainingJob.from_dict(job).resolved_recipe() if from_job else get_recipe(recipe)
    payload = load_tempo_file(checkpoint.tempo)
    algorithm = (checkpoint.algorithm or "").rpartition(":")[2] or None
    manifest = {
        "algorithm": algorithm, "num_timesteps": checkpoint.steps, "config": payload["config"]["name"],
        "motion_type": payload["motion_type"], "control_dt": float(payload["control_dt"]), "n_envs": job.get("n_envs") or 1,
        "env_kwargs": dict(settings.env_kwargs), "seed": job.get("seed"),
        # the job's recipe as it trained; a recipe named at export gives only the env options
        # (the discriminator settings it trained with are tempo.pt's)
        **({"recipe": settings.to_dict()} if from_job else {"env_kwargs_from_recipe": settings.name}),
        "trained_under_vecnormalize": checkpoint.vecnormalize is not None, "job": job or None,
    }  # fmt: skip
    return {"model": checkpoint.model, "tempo": checkpoint.tempo, "vecnormalize": checkpoint.vecnormalize,
            "manifest": manifest, "from": str(checkpoint.manifest or checkpoint.model)}  # fmt: skip


def _percent(fraction: float | None) -> float | None:
    return None if fraction is None else 100.0 * float(fraction)


def gait_against_clip(summary: dict[str, Any]) -> dict[str, Any]:
    """The gait period of the evaluated episodes against the clip's, or why it is not measurable,
    and the stride period (feet) beside it.

    :param summary: an :func:`~sb3_tempo.runs.evaluate_run` report's ``summary``.
    """
    clip = summary.get("clip_period")
    searched = int(summary.get("gait_searched_episodes") or 0)
    stride = summary.get("stride_period")
    strides = {"stride_period_s": stride, "stride_episodes": int(summary.get("stride_episodes") or 0),
               "stride_error_percent": _percent(summary.get("stride_error")),
               "strides_within_tolerance": int(summary.get("strides_within_tolerance") or 0)}  # fmt: skip
    if summary.get("gait_period") is not None:
        period = float(summary["gait_period"])
        return {"status": "measured", "period_s": period, "clip_period_s": clip, "episodes": int(summary["gait_episodes"]),
                "error_percent": _percent(summary.get("rhythm_error")), **strides}  # fmt: skip
    if searched:
        why = f"not measurable: no clear cycle in the {searched} episodes that lasted two cycles (gait score {summary.get('gait_score')})"
    else:
        why = "not measurable: no episode lasted two cycles" + (f" of the {clip:.2f} s clip" if clip else "")
    return {"status": why, "period_s": None, "clip_period_s": clip, "episodes": 0, "error_percent": None, **strides}


def export_policy(
    source: str | os.PathLike,
    target: str | os.PathLike,
    episodes: int = EXPORT_EPISODES,
    seed: int = EXPORT_SEED_BASE,
    gif_seconds: float | None = 5.0,
    recipe: str | None = None,
    force: bool = False,
    discriminator: str = EXPORT_WEIGHTS_DTYPE,
) -> dict[str, Any]:
    """Write the committed policy folder of ``source`` to ``target``; return its report (plain values).

    :param source: a run folder, a checkpoint folder, or a run folder with ``checkpoints/``.
    :param target: the folder to write (created; refused if it holds a model unless ``force``).
    :param episodes: evaluation episodes, deterministic actions, random clip starts as in training.
    :param seed: the first evaluation seed (default :data:`EXPORT_SEED_BASE`).
    :param gif_seconds: length of ``policy.gif`` (``None``: no GIF).
    :param recipe: a checkpoint's recipe, when no ``job.json`` names it (its env options).
    :param force: overwrite a policy folder already at ``target``.
    :param discriminator: precision of the exported ``tempo.pt`` weights (:data:`DISCRIMINATOR_CHOICES`),
        or ``"none"`` to leave it out (the evaluation then has no style reward).
    :return: ``{"folder", "source", "files" (name: bytes), "total_bytes", "evaluation" (summary),
        "gait", "seeds"}``.
    """
    from sb3_tempo import __version__
    from sb3_tempo.runs import evaluate_run, machine_info
    from sb3_tempo.training.state_file import export_inference_file

    if discriminator not in DISCRIMINATOR_CHOICES:
        raise ValueError(f"--discriminator: expected one of {', '.join(DISCRIMINATOR_CHOICES)}, got {discriminator!r}")
    if isinstance(episodes, bool) or int(episodes) != episodes or episodes < 1:
        raise ValueError(f"--episodes: expected a positive number of episodes, got {episodes!r}")
    source, target = Path(source), Path(target)
    if not source.is_dir():
        raise ValueError(f"source: {source}: not a folder (a run folder or a checkpoint folder)")
    if source.resolve() == target.resolve():
        raise ValueError(f"-o: {target}: the policy folder must not be its source")
    if (target / MODEL_FILE).exists() and not force:
        raise ValueError(f"-o: {target} holds a policy already; pass --force to overwrite it")
    with_tempo = discriminator != "none"
    files = _source_files(source, recipe, with_tempo)
    target.mkdir(parents=True, exist_ok=True)
    atomic_write(target / MODEL_FILE, lambda tmp: write_inference_model(files["model"], tmp))
    if files["vecnormalize"] is not None:
        atomic_write(target / VECNORMALIZE_FILE, lambda tmp: shutil.copyfile(files["vecnormalize"], tmp))
    elif (target / VECNORMALIZE_FILE).exists():
        (target / VECNORMALIZE_FILE).unlink()  # a stale one would be read as this policy's
    if with_tempo:
        export_inference_file(files["tempo"], target / TEMPO_FILE, weights_dtype=discriminator)
    elif (target / TEMPO_FILE).exists():
        (target / TEMPO_FILE).unlink()  # a stale one would be read as this policy's
    manifest = {key: value for key, value in files["manifest"].items() if key not in ("files", "saved_at", "machine", "inference_only", "weights_dtype")}
    manifest.update(
        format=manifest.get("format", "sb3_tempo.run/1"),
        files={"model": MODEL_FILE, "tempo": TEMPO_FILE if with_tempo else None, "vecnormalize": VECNORMALIZE_FILE if files["vecnormalize"] else None},
        vecnormalize=files["vecnormalize"] is not None, inference_only=True, weights_dtype=discriminator if with_tempo else None,
        exported_from=files["from"], sb3_tempo_version=__version__, machine=machine_info(),
    )  # fmt: skip
    write_json(target / MANIFEST_FILE, manifest)
    report = evaluate_run(target, episodes=int(episodes), seed=int(seed), deterministic=True, random_starts=True)
    gait = gait_against_clip(report["summary"])
    write_json(target / EVALUATION_FILE, {**report, "model": MODEL_FILE, "gait": gait, "seed_base": int(seed)})
    if gif_seconds:
        from sb3_tempo.render_policy import render_policy

        render_policy(target, target / GIF_FILE, seconds=float(gif_seconds), seed=int(seed), fast=True)
    elif (target / GIF_FILE).exists():
        (target / GIF_FILE).unlink()
    sizes = {p.name: p.stat().st_size for p in sorted(target.iterdir()) if p.is_file()}
    summary = report["summary"]
    return {
        "folder": str(target),
        "source": files["from"],
        "num_timesteps": manifest.get("num_timesteps"),
        "files": sizes,
        "total_bytes": sum(sizes.values()),
        "seeds": [report["seeds"][0], report["seeds"][-1]],
        "evaluation": {key: summary.get(key) for key in ("episodes", "episode_seconds_mean", "episode_seconds_max", "falls",
                                                          "pose_error_1s", "style_reward") if key in summary},  # fmt: skip
        "gait": gait,
    }


__all__ = ["DISCRIMINATOR_CHOICES", "EXPORT_EPISODES", "EXPORT_SEED_BASE", "export_policy", "gait_against_clip"]
