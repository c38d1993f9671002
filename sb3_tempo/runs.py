"""Run folders: everything needed to resume or watch a training run, saved and loaded together.

``save_run("runs/mine", model, callback)`` writes, each file atomically (a temporary file
beside it, then a rename):

====================  ==========================================================================
``model.zip``         the SB3 model (``model.save``); it records whether it was trained under
                      ``VecNormalize`` (:func:`record_training_setup`)
``tempo.pt``          the discriminator (``callback.save``: weights, normalisers, optimiser), or
                      with ``inference_only=True`` only what scoring needs
``vecnormalize.pkl``  the ``VecNormalize`` statistics, when the model's env has them
``run.json``          the manifest: files, motion, configuration, env options, machine, versions
====================  ==========================================================================

``load_run("runs/mine")`` gives the model, the discriminator and the frozen observation
normaliser for evaluation (:func:`sb3_tempo.evaluation.evaluate_policy`, ``sb3-tempo evaluate``,
``sb3-tempo render``); ``load_run("runs/mine", env=venv)`` also rebuilds the callback with the
saved discriminator state and wraps ``venv`` in the saved ``VecNormalize`` for
``run.model.learn(..., callback=run.callback, reset_num_timesteps=False)``.

A model whose ``VecNormalize`` statistics are missing is refused (:func:`find_normalizer`),
since its policy would see unnormalised observations.
"""

from __future__ import annotations

import dataclasses
import datetime
import importlib.metadata
import json
import math
import os
import pickle
import platform
import warnings
from pathlib import Path
from typing import Any

from sb3_tempo.io import atomic_write
from sb3_tempo.model_io import (
    MANIFEST_FILE,
    MODEL_FILE,
    RUN_FORMAT,
    TEMPO_FILE,
    TRAINING_SETUP_ATTRIBUTE,
    VECNORMALIZE_FILE,
    TrainedMotion,
    load_model,
    model_path_of,
    read_manifest,
    record_training_setup,
    trained_motion,
)

def machine_info() -> dict[str, Any]:
    """The machine and library versions a run trained on, for its manifest.

    A seed repeats a run on one machine, but torch's and MuJoCo's floating-point results can
    differ between CPUs (instruction sets, BLAS kernels) and library versions, and training
    amplifies a last-digit difference into another curve. The record says which runs can be
    expected to match.

    :return: ``{"cpu", "torch_cpu_capability", "python", "platform", "versions"}``.
    """
    import torch  # lazily, like the rest of this module

    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as cpuinfo:
            cpu = next((line.split(":", 1)[1].strip() for line in cpuinfo if line.startswith("model name")), cpu)
    except OSError:
        pass
    versions = {}
    for package in ("sb3-tempo", "torch", "mujoco", "stable-baselines3", "numpy", "gymnasium"):
        try:
            versions[package] = importlib.metadata.version(package)
        except importlib.metadata.PackageNotFoundError:
            versions[package] = None
    return {
        "cpu": cpu,
        "torch_cpu_capability": torch.backends.cpu.get_cpu_capability(),
        "python": platform.python_version(),
        "platform": platform.platform(),
        "versions": versions,
    }


def strict_json(value: Any) -> Any:
    """``value`` with non-finite floats as ``None`` (strict JSON has no NaN) and paths as strings."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {str(k): strict_json(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [strict_json(v) for v in value]
    if isinstance(value, Path):
        return str(value)
    if hasattr(value, "item") and callable(value.item):  # numpy scalars
        return strict_json(value.item())
    return value


def write_json(path: str | os.PathLike, data: Any) -> Path:
    """Write ``data`` as strict, indented JSON atomically; return the path."""
    text = json.dumps(strict_json(data), indent=2, allow_nan=False) + "\n"
    return atomic_write(path, lambda tmp: Path(tmp).write_text(text))


def save_run(
    folder: str | os.PathLike,
    model: Any,
    callback: Any = None,
    venv: Any = None,
    inference_only: bool = False,
    metadata: dict[str, Any] | None = None,
    weights_dtype: str | None = None,
) -> Path:
    """Save a run: ``model.zip``, ``tempo.pt``, ``vecnormalize.pkl`` and ``run.json`` in ``folder``.

    :param folder: the run folder (created).
    :param model: the trained SB3 model.
    :param callback: its :class:`~sb3_tempo.training.TempoCallback` (``None``: no ``tempo.pt``).
    :param venv: the ``VecNormalize`` whose statistics to keep (default: the model's, if any).
    :param inference_only: a light ``tempo.pt`` (weights and normalisers; cannot resume training).
    :param metadata: extra manifest entries (plain values), e.g. ``{"env_kwargs": {...}}``.
    :param weights_dtype: with ``inference_only``, the discriminator's weights as ``"float16"``
        or ``"bfloat16"`` (a file half the size, e.g. to publish a run).
    :return: the folder.
    """
    from stable_baselines3.common.vec_env import VecNormalize, unwrap_vec_wrapper

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    normalizer = unwrap_vec_wrapper(venv, VecNormalize) if venv is not None else model.get_vec_normalize_env()
    if venv is not None and normalizer is None:
        raise ValueError(f"venv: {type(venv).__name__} holds no VecNormalize whose statistics could be saved")
    setup = getattr(model, TRAINING_SETUP_ATTRIBUTE, None)
    if setup is None:
        setup = record_training_setup(model, getattr(callback, "config", None), getattr(callback, "motion_type", None))
    atomic_write(folder / MODEL_FILE, lambda tmp: model.save(tmp))
    files: dict[str, str | None] = {"model": MODEL_FILE, "tempo": None, "vecnormalize": None}
    manifest: dict[str, Any] = {"format": RUN_FORMAT, "algorithm": type(model).__name__, "num_timesteps": int(model.num_timesteps)}
    if callback is not None:
        callback.save(folder / TEMPO_FILE, inference_only=inference_only, weights_dtype=weights_dtype)  # atomic itself
        files["tempo"] = TEMPO_FILE
        manifest.update(
            config=callback.config.name, motion_type=callback.motion_type, control_dt=float(callback.control_dt),
            n_envs=int(callback.n_envs), inference_only=bool(inference_only), weights_dtype=weights_dtype,
        )  # fmt: skip
    if normalizer is not None:
        atomic_write(folder / VECNORMALIZE_FILE, lambda tmp: normalizer.save(str(tmp)))
        files["vecnormalize"] = VECNORMALIZE_FILE
    elif (folder / VECNORMALIZE_FILE).exists():
        (folder / VECNORMALIZE_FILE).unlink()  # stale statistics of an earlier run in this folder
    from sb3_tempo import __version__

    manifest.update(
        files=files, vecnormalize=normalizer is not None, trained_under_vecnormalize=bool(setup.get("vecnormalize")),
        sb3_tempo_version=__version__, saved_at=datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
        machine=machine_info(),
    )  # fmt: skip
    manifest.update(metadata or {})
    write_json(folder / MANIFEST_FILE, manifest)
    return folder


def normalizer_candidates(model_path: str | os.PathLike) -> list[Path]:
    """Where ``VecNormalize`` statistics of a model are looked for: ``vecnormalize.pkl`` beside it
    (run folders), then ``<model stem>/vecnormalize.pkl`` (rl-zoo3's layout)."""
    model_path = Path(model_path)
    return [model_path.with_name(VECNORMALIZE_FILE), model_path.with_suffix("") / VECNORMALIZE_FILE]


def trained_under_vecnormalize(model: Any, manifest: dict[str, Any]) -> bool | None:
    """Whether the model's observations were normalised in training (``None``: nothing says)."""
    setup = getattr(model, TRAINING_SETUP_ATTRIBUTE, None)
    if isinstance(setup, dict) and "vecnormalize" in setup:
        return bool(setup["vecnormalize"])
    if "trained_under_vecnormalize" in manifest:
        return bool(manifest["trained_under_vecnormalize"])
    return None


def find_normalizer(model_path: str | os.PathLike, model: Any, vecnormalize: str | os.PathLike | None = None) -> Any:
    """The frozen ``VecNormalize`` a policy must see its observations through, or ``None``.

    :param model_path: the model's file.
    :param model: the loaded model.
    :param vecnormalize: an explicit statistics file (``--vecnormalize``); default: search
        :func:`normalizer_candidates`.
    :raises ValueError: the model was trained under ``VecNormalize`` and no statistics are found.
    """
    model_path = Path(model_path)
    if vecnormalize is not None:
        stats = Path(vecnormalize)
        if not stats.is_file():
            raise FileNotFoundError(f"--vecnormalize: {stats}: no such file")
        return load_normalizer(stats)
    for stats in normalizer_candidates(model_path):
        if stats.is_file():
            return load_normalizer(stats)
    trained = trained_under_vecnormalize(model, read_manifest(model_path.parent))
    looked = " or ".join(str(p) for p in normalizer_candidates(model_path))
    if trained:
        raise ValueError(
            f"--model: {model_path} was trained under VecNormalize but its statistics are missing (looked for {looked}); "
            "save runs with sb3_tempo.save_run(folder, model, callback), or pass --vecnormalize PATH"
        )
    if trained is None:
        warnings.warn(
            f"{model_path}: nothing records whether this policy was trained under VecNormalize and no {looked} "
            "exists; if it was, pass --vecnormalize PATH (observations are used unnormalised)",
            stacklevel=2,
        )
    return None


def load_normalizer(path: str | os.PathLike) -> Any:
    """Read ``VecNormalize`` statistics for evaluation: frozen (``training=False``), rewards untouched.

    :param path: a ``VecNormalize.save`` file.
    """
    from stable_baselines3.common.vec_env import VecNormalize

    path = Path(path)
    try:
        with open(path, "rb") as handle:
            normalizer = pickle.load(handle)
    except Exception as exc:
        raise ValueError(f"{path}: not VecNormalize statistics ({exc})") from exc
    if not isinstance(normalizer, VecNormalize):
        raise ValueError(f"{path}: not VecNormalize statistics (holds a {type(normalizer).__name__})")
    normalizer.training = False
    normalizer.norm_reward = False
    return normalizer


@dataclasses.dataclass
class Run:
    """A loaded run (see :func:`load_run`).

    :param folder: the run folder.
    :param model: the SB3 model.
    :param manifest: ``run.json`` (``{}`` when absent).
    :param discriminator: the trained discriminator, or ``None`` without ``tempo.pt``.
    :param tempo: the ``tempo.pt`` contents (config, motion, ...), or ``None``.
    :param normalizer: the frozen ``VecNormalize`` statistics for evaluation, or ``None``.
    :param env: with ``load_run(env=...)``: the env the model trains on (wrapped in the saved ``VecNormalize``).
    :param callback: with ``load_run(env=...)``: a TempoCallback holding the saved discriminator state.
    """

    folder: Path
    model: Any
    manifest: dict[str, Any]
    discriminator: Any = None
    tempo: dict[str, Any] | None = None
    normalizer: Any = None
    env: Any = None
    callback: Any = None

    @property
    def config(self) -> Any:
        """The run's :class:`~sb3_tempo.configs.TempoConfig` (from ``tempo.pt``), or ``None``."""
        from sb3_tempo.configs import TempoConfig

        return TempoConfig.from_dict(self.tempo["config"]) if self.tempo else None

    @property
    def trained(self) -> TrainedMotion:
        """What the run trained on (motion, control rate, character, env options): ``tempo.pt``, else ``run.json``."""
        return trained_motion(self.tempo, self.manifest)

    @property
    def motion_type(self) -> str | None:
        """The reference motion the run was trained on."""
        return self.trained.motion_type

    @property
    def control_freq(self) -> float:
        """The control rate the run was trained at (30 Hz when nothing says)."""
        return self.trained.control_freq

    @property
    def env_kwargs(self) -> dict[str, Any]:
        """The :class:`~sb3_tempo.envs.HumanoidEnv` options the run was trained with (``run.json``)."""
        return self.trained.env_kwargs

    @property
    def character(self) -> str:
        """The character the run was trained on: ``run.json``'s ``env_kwargs``, else its
        discriminator's, else the CMU humanoid (runs written before characters existed)."""
        return self.trained.character

    def make_env(self, motion: str | None = None, **options: Any) -> Any:
        """The env the run trained on, checked against its policy (:meth:`TrainedMotion.make_env`).

        :param motion: the clip (default: the run's).
        :param options: env options that replace the saved ones.
        """
        return self.trained.make_env(motion, policy=self.model, where=self.folder, **options)


def load_run(
    path: str | os.PathLike,
    env: Any = None,
    device: str = "auto",
    vecnormalize: str | os.PathLike | None = None,
) -> Run:
    """Load a :func:`save_run` folder (or a model ``.zip`` with its ``tempo.pt`` beside it).

    :param path: the run folder or the model file.
    :param env: ``None`` to watch or evaluate; a (Vec)Env of ``TempoRewardWrapper`` envs to
        resume training: it is wrapped in the saved ``VecNormalize``, attached to the model,
        and ``run.callback`` is a TempoCallback on it with the saved discriminator state.
    :param device: torch device of the model.
    :param vecnormalize: statistics file to use instead of the one beside the model.
    """
    model_path = model_path_of(path)
    folder = model_path.parent
    manifest = read_manifest(folder)
    tempo_path = folder / TEMPO_FILE
    tempo = discriminator = None
    if tempo_path.is_file():
        from sb3_tempo.training import load_discriminator, load_tempo_file

        tempo = load_tempo_file(tempo_path)
        discriminator = load_discriminator(tempo_path)
    if env is None:
        model = load_model(model_path, device=device)
        normalizer = find_normalizer(model_path, model, vecnormalize)
        return Run(folder, model, manifest, discriminator, tempo, normalizer)
    from stable_baselines3.common.vec_env import DummyVecEnv, VecEnv, VecNormalize

    from sb3_tempo.training import TempoCallback

    venv = env if isinstance(env, VecEnv) else DummyVecEnv([lambda: env])
    stats = Path(vecnormalize) if vecnormalize is not None else next((p for p in normalizer_candidates(model_path) if p.is_file()), None)
    if stats is not None:
        venv = VecNormalize.load(str(stats), venv)
    elif manifest.get("trained_under_vecnormalize"):
        raise ValueError(f"{model_path}: trained under VecNormalize but {folder / VECNORMALIZE_FILE} is missing")
    model = load_model(model_path, env=venv, device=device)
    callback = None
    if tempo is not None:
        callback = TempoCallback(venv, seed=manifest.get("seed"))
        callback.load(tempo_path)
    return Run(folder, model, manifest, discriminator, tempo, None, venv, callback)


def evaluate_run(
    path: str | os.PathLike,
    episodes: int = 10,
    seed: int = 0,
    deterministic: bool = True,
    random_starts: bool = True,
    motion: str | None = None,
    max_seconds: float | None = None,
    vecnormalize: str | os.PathLike | None = None,
) -> dict[str, Any]:
    """Evaluate a saved run with :func:`sb3_tempo.evaluation.evaluate_policy` (``sb3-tempo evaluate``).

    The env is the run's (motion and control rate from ``tempo.pt``, options from ``run.json``),
    with random clip starts and headings as in training unless ``random_starts=False``.

    :param path: the run folder or its model file.
    :param episodes: episodes to play, with reset seeds ``seed ... seed + episodes - 1``.
    :param seed: the first seed.
    :param deterministic: the policy's mean action (``False``: sampled actions).
    :param random_starts: episodes start at random clip times (``False``: at the clip's start).
    :param motion: the clip (default: the run's).
    :param max_seconds: stop each episode after this long (default: the env's time limit).
    :param vecnormalize: statistics file to use instead of the one beside the model.
    :return: ``{"model", "motion", "deterministic", "random_starts", "seeds", "vecnormalize",
        "style_reward_from", "summary", "episodes"}`` (plain values; NaN where nothing was measured).
    """
    from sb3_tempo.evaluation import evaluate_policy

    run = load_run(path, vecnormalize=vecnormalize)
    start = {"random_start": bool(random_starts)} if random_starts else {"random_start": False, "randomize_heading": False}
    env = run.make_env(motion, **start)
    try:
        seeds = list(range(int(seed), int(seed) + int(episodes)))
        result = evaluate_policy(
            run.model, env, seeds, deterministic=deterministic, observation_normalizer=run.normalizer,
            discriminator=run.discriminator, config=run.config, max_seconds=max_seconds,
        )  # fmt: skip
    finally:
        env.close()
    return {
        "model": str(model_path_of(path)),
        "motion": str(motion or run.motion_type),
        "character": run.character,
        "config": run.config.name if run.config is not None else None,
        "deterministic": bool(deterministic),
        "random_starts": bool(random_starts),
        "seeds": seeds,
        "vecnormalize": run.normalizer is not None,
        "style_reward_from": "tempo.pt" if run.discriminator is not None else None,
        "summary": result["summary"],
        "episodes": result["episodes"],
    }


def format_report(report: dict[str, Any]) -> str:
    """A few readable lines of an :func:`evaluate_run` report."""
    from sb3_tempo.evaluation import MIN_GAIT_SCORE

    summary = report["summary"]

    def number(value: Any, digits: int = 3) -> str:
        return f"{value:.{digits}f}" if isinstance(value, (int, float)) and math.isfinite(value) else "n/a"

    seeds = report["seeds"]
    how = "deterministic" if report["deterministic"] else "stochastic"
    starts = "random clip starts" if report["random_starts"] else "from the clip's start"
    lines = [
        f"{report['model']}: {report.get('config') or 'policy'} on {report['motion']}, {len(seeds)} episodes "
        f"(seeds {seeds[0]}-{seeds[-1]}), {how}, {starts}",
        f"  episode length   {number(summary['episode_seconds_mean'], 2)} s mean, {number(summary['episode_seconds_max'], 2)} s max; "
        f"falls {summary['falls']}/{summary['episodes']}",
        f"  pose error       {number(summary['pose_error_1s'])} over the first 1 s, {number(summary['pose_error_episode'])} per episode",
        f"  servo power      {number(summary.get('servo_power', math.nan) / 1000.0, 2)} kW mean",
    ]
    if report.get("style_reward_from"):
        lines.append(f"  style reward     {number(summary['style_reward'])} per step (the discriminator in tempo.pt)")
    else:
        lines.append("  style reward     n/a (no tempo.pt beside the model)")
    clip = summary.get("clip_period")
    if summary.get("gait_period") is not None:
        lines.append(
            f"  gait period      {number(summary['gait_period'])} s over {summary['gait_episodes']} episodes "
            f"(clip {number(clip)} s, rhythm error {number(100 * summary.get('rhythm_error', math.nan), 1)} %)"
        )
    elif summary.get("gait_searched_episodes"):
        score = summary.get("gait_score")
        lines.append(
            f"  gait period      n/a (no clear cycle in the {summary['gait_searched_episodes']} episodes that lasted two "
            f"cycles of the {clip:.2f} s clip: gait score {number(score, 2) if score is not None else 'n/a, no peak'}, "
            f"{MIN_GAIT_SCORE:g} needed)"
        )
    else:
        lines.append(f"  gait period      n/a (no episode lasted two cycles{f' of the {clip:.2f} s clip' if clip else ''})")
    if summary.get("stride_period") is not None:
        lines.append(
            f"  stride period    {number(summary['stride_period'])} s over {summary['stride_episodes']} episodes "
            f"(median touchdown to touchdown of a foot; error {number(100 * summary.get('stride_error', math.nan), 1)} %)"
        )
    return "\n".join(lines)


__all__ = [
    "MANIFEST_FILE",
    "MODEL_FILE",
    "TEMPO_FILE",
    "VECNORMALIZE_FILE",
    "Run",
    "evaluate_run",
    "find_normalizer",
    "format_report",
    "load_model",
    "load_normalizer",
    "load_run",
    "read_manifest",
    "record_training_setup",
    "save_run",
    "strict_json",
    "write_json",
]
