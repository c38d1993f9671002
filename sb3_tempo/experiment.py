"""One training job of the paper's study, and the metrics it records.

:class:`TrainingJob` names a run (configuration x motion x seed, with the paper's PPO
settings by default); :func:`run_training_job` trains it and returns a plain-Python result
(metrics every ``log_interval`` steps, final values, wall time, errors). The study
(``benchmarks/paper.py``) sends jobs to worker processes or to Ray workers, which import this
installed module (not the benchmark script), so a job and its result are plain dicts.

:class:`RecordingTempoCallback` is a :class:`~sb3_tempo.training.TempoCallback` whose
``history`` rows also carry ``tempo/reward_neg_log`` (see :func:`reward_neg_log`), added
through the callback's public ``add_metric`` hook.

``sb3-tempo train`` runs one job through :func:`run_training_job` too, with a recipe
(:mod:`sb3_tempo.recipes`, :meth:`TrainingJob.for_recipe`), several envs, a device, TensorBoard
and a :class:`ProgressPrinter`; the run folder is written by :func:`sb3_tempo.runs.save_run`.

The examples in ``examples/`` do not use this module: they show the plain SB3 calls.
"""

from __future__ import annotations

import dataclasses
import math
import os
import time
import traceback
from pathlib import Path
from typing import Any, Callable, Sequence

import numpy as np
from stable_baselines3.common.callbacks import BaseCallback

from sb3_tempo.character import get_character
from sb3_tempo.configs import ALL_CONFIGS, PAPER_PPO, TempoConfig, get_config
from sb3_tempo.discriminators import SCORE_DTYPES
import sb3_tempo.envs  # noqa: F401  (registers the gymnasium ids)
from sb3_tempo.recipes import free_cores
from sb3_tempo.training import TempoCallback

#: Columns of a metrics row, in order (``d_local``/``d_global`` are NaN for baseline AMP, ``d_amp``
#: is NaN for Tempo-Match). ``reward`` is the mean style reward (D) the policy received over the
#: last ``log_interval`` steps; ``reward_neg_log`` the mean of ``-log(1 - D)`` over the same
#: steps (AMP's reward scale, unbounded above; NaN unless the reward is D itself);
#: ``d_<level>`` are each level's D on the discriminator's policy batch; ``disc_loss`` is the
#: discriminator's BCE loss of its last update.
METRIC_COLUMNS: tuple[str, ...] = (
    "step",
    "reward",
    "reward_neg_log",
    "pose_error",
    "disc_loss",
    "d_ref",
    "d_policy",
    "accuracy",
    "d_local",
    "d_global",
    "d_amp",
)
_LOG_KEY_TO_COLUMN = {
    "tempo/reward_mean": "reward",
    "tempo/reward_neg_log": "reward_neg_log",
    "tempo/pose_error": "pose_error",
    "tempo/disc_loss": "disc_loss",
    "tempo/d_ref": "d_ref",
    "tempo/d_policy": "d_policy",
    "tempo/accuracy": "accuracy",
    "tempo/d_local_policy": "d_local",
    "tempo/d_global_policy": "d_global",
    "tempo/d_amp_policy": "d_amp",
}
#: Final values are means over the rows of the last this many steps (10 rows at the paper's 100).
FINAL_WINDOW_STEPS = 1000


def checked_env_options(options: Any) -> dict[str, Any]:
    """``options`` as a dict of :class:`~sb3_tempo.envs.HumanoidEnv` options, or a ValueError naming
    the first that is not one (``motion`` and ``character`` are a job's own fields)."""
    import inspect

    from sb3_tempo.envs import HumanoidEnv

    if not isinstance(options, dict):
        raise ValueError(f"env_options: expected a dict of HumanoidEnv options, got {options!r}")
    known = set(inspect.signature(HumanoidEnv.__init__).parameters) - {"self", "motion", "character"}
    for key in options:
        if key not in known:
            raise ValueError(f"env_options: {key!r} is not an option of HumanoidEnv; expected one of {', '.join(sorted(known))}")
    return dict(options)


@dataclasses.dataclass(frozen=True)
class TrainingJob:
    """One run of the study: a configuration trained on one motion with one seed.

    :param config: configuration name, ``"run0"`` ... ``"run4"`` or one beyond the paper
        (``"run5_auto"``, ``"run6_multiscale"``, ``"run7_adaptive_weights"``).
    :param motion: ``"walk"``, ``"jog"`` or ``"run"``.
    :param seed: seed of PPO, the env and the discriminator's sampling.
    :param total_timesteps: environment steps (the paper: 10,000).
    :param n_steps: PPO rollout length (SB3's default 2048).
    :param n_epochs: PPO epochs per rollout (SB3's default 10).
    :param batch_size: PPO minibatch size (the paper: 32); an off-policy recipe's comes from the
        recipe and ``algorithm`` (:meth:`for_recipe` records it here).
    :param disc_hidden: discriminator hidden sizes; ``None`` keeps the configuration's (1024, 1024).
    :param warm_start: policy frames before the discriminator trains; ``None`` keeps the configuration's.
    :param score_dtype: precision of the batched rollout scoring (``"auto"``, ``"float32"``,
        ``"bfloat16"``); ``None`` keeps the configuration's (``"auto"``).
    :param log_interval: metrics every this many steps (the paper: 100).
    :param torch_threads: torch CPU threads in the job's process (1 when several jobs share a machine).
    :param recipe: ``None`` (the paper's settings, as the study runs them) or a recipe name of
        :data:`sb3_tempo.recipes.RECIPES`: its PPO, discriminator, env and normalisation
        settings, with ``n_steps``/``n_epochs``/``batch_size`` from this job (see :meth:`for_recipe`).
    :param n_envs: parallel envs, vectorised as the recipe says
        (:func:`~sb3_tempo.recipe_env.make_recipe_vec_env`); ``None``: the recipe's, else 1.
    :param character: the character, a name of :data:`~sb3_tempo.character.CHARACTERS`
        (``None``: the CMU humanoid); its packaged ``motion`` is the env's (its gymnasium id).
    :param algorithm: an off-policy recipe's settings to change (:class:`~sb3_tempo.recipes.OffPolicySettings`
        fields, e.g. ``{"learning_starts": 1000}``); ``None``: the recipe's.
    :param rescore: an off-policy recipe: the stored transitions rescored after each
        discriminator training (``TempoCallback(rescore=...)``: a count or ``"all"``); ``None``: off.
    :param env_options: :class:`~sb3_tempo.envs.HumanoidEnv` options on top of the recipe's (e.g.
        ``{"stride_weight": 3.0}``); ``None``: the recipe's (``motion`` and ``character`` are fields of the job).
    """

    config: str
    motion: str
    seed: int = 0
    total_timesteps: int = PAPER_PPO.total_timesteps
    n_steps: int = 2048
    n_epochs: int = 10
    batch_size: int = PAPER_PPO.batch_size
    disc_hidden: tuple[int, ...] | None = None
    warm_start: int | None = None
    score_dtype: str | None = None
    log_interval: int = PAPER_PPO.log_interval
    torch_threads: int = 1
    recipe: str | None = None
    n_envs: int | None = None
    character: str | None = None
    algorithm: dict[str, Any] | None = None
    rescore: int | str | None = None
    env_options: dict[str, Any] | None = None

    def __post_init__(self) -> None:
        if isinstance(self.config, str) and self.config.lower() in ALL_CONFIGS:
            object.__setattr__(self, "config", self.config.lower())  # names are case-insensitive, as in get_config
        if self.config not in ALL_CONFIGS:
            raise ValueError(f"config: expected one of {', '.join(ALL_CONFIGS)}, got {self.config!r}")
        if self.character is not None:
            object.__setattr__(self, "character", get_character(self.character).name)
        if self.motion not in self.env_ids:
            raise ValueError(f"motion: expected one of {', '.join(self.env_ids)}, got {self.motion!r}")
        for name in ("total_timesteps", "n_steps", "n_epochs", "batch_size", "log_interval", "torch_threads"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ValueError(f"{name}: expected a positive int, got {value!r}")
        if self.disc_hidden is not None:
            object.__setattr__(self, "disc_hidden", tuple(int(h) for h in self.disc_hidden))
        if self.score_dtype is not None and self.score_dtype not in SCORE_DTYPES:
            raise ValueError(f"score_dtype: expected one of {', '.join(SCORE_DTYPES)} or None, got {self.score_dtype!r}")
        if self.recipe is not None:
            from sb3_tempo.recipes import get_recipe

            object.__setattr__(self, "recipe", get_recipe(self.recipe).name)
        if self.n_envs is not None and (isinstance(self.n_envs, bool) or not isinstance(self.n_envs, int) or self.n_envs < 1):
            raise ValueError(f"n_envs: expected a positive int or None, got {self.n_envs!r}")
        if self.algorithm is not None or self.rescore is not None:
            if not self.off_policy:
                raise ValueError(f"algorithm, rescore: only with an off-policy recipe (sac), not {self.recipe or 'paper'}")
            if self.algorithm is not None:
                object.__setattr__(self, "algorithm", dict(self.algorithm))
                self.resolved_recipe()  # unknown fields and bad values fail here, naming the field
            if self.rescore is not None and self.rescore != "all" and (isinstance(self.rescore, bool) or not isinstance(self.rescore, int) or self.rescore < 1):
                raise ValueError(f"rescore: expected a positive number of transitions, 'all' or None, got {self.rescore!r}")
        if self.env_options is not None:
            object.__setattr__(self, "env_options", checked_env_options(self.env_options))

    @property
    def off_policy(self) -> bool:
        """Whether the job's recipe trains an off-policy algorithm (SAC)."""
        from sb3_tempo.recipes import get_recipe

        return self.recipe is not None and get_recipe(self.recipe).off_policy is not None

    def resolved_recipe(self) -> Any:
        """The job's :class:`~sb3_tempo.recipes.Recipe` with :attr:`algorithm`'s changes (``None`` without a recipe)."""
        from sb3_tempo.recipes import get_recipe

        if self.recipe is None:
            return None
        recipe = get_recipe(self.recipe)
        if not self.algorithm and not self.env_options:
            return recipe
        return recipe.replace(name=recipe.name, algorithm=self.algorithm, env_kwargs=self.env_options)

    def training_recipe(self) -> Any:
        """The :class:`~sb3_tempo.recipes.Recipe` the job trains with: :meth:`resolved_recipe`, or
        without a recipe the paper's (with :attr:`env_options`)."""
        from sb3_tempo.recipes import get_recipe

        if self.recipe is not None:
            return self.resolved_recipe()
        paper = get_recipe("paper")
        return paper.replace(name=paper.name, env_kwargs=self.env_options) if self.env_options else paper

    @classmethod
    def for_recipe(cls, config: str, motion: str, recipe: str = "paper", **fields: Any) -> "TrainingJob":
        """A job whose rollout length, epochs, minibatch and env count come from ``recipe``
        unless given in ``fields`` (any other :class:`TrainingJob` field). An off-policy recipe
        gives its minibatch and env count, and torch threads as many as the cores free now
        (:func:`free_cores`) unless ``torch_threads`` is given."""
        from sb3_tempo.recipes import get_recipe

        settings = get_recipe(recipe).algorithm
        if get_recipe(recipe).off_policy is not None:
            if fields.get("algorithm"):
                settings = get_recipe(recipe).replace(algorithm=fields["algorithm"]).algorithm
            # batch_size only records the minibatch: an off-policy model takes its recipe's (with ``algorithm``)
            defaults = dict(batch_size=settings.batch_size, n_envs=settings.n_envs, torch_threads=free_cores())
        else:
            defaults = dict(n_steps=settings.n_steps, n_epochs=settings.n_epochs, batch_size=settings.batch_size, n_envs=settings.n_envs)
        for key, value in defaults.items():
            if fields.get(key) is None:
                fields[key] = value
        for key in ("n_steps", "n_epochs"):  # PPO's: an off-policy job keeps the field's default
            if key in fields and fields[key] is None:
                del fields[key]
        return cls(config, motion, recipe=get_recipe(recipe).name, **fields)

    @property
    def env_ids(self) -> dict[str, str]:
        """The character's gymnasium ids by motion (:attr:`~sb3_tempo.character.CharacterSpec.env_ids`)."""
        return get_character(self.character).env_ids

    @property
    def env_id(self) -> str:
        """The gymnasium id of the job's env (its character and motion)."""
        return self.env_ids[self.motion]

    @property
    def name(self) -> str:
        """The run's folder name, e.g. ``run4-run-seed0`` (``humanoid3d-run4-walk-seed0`` with a character)."""
        prefix = "" if self.character is None else f"{self.character}-"
        return f"{prefix}{self.config}-{self.motion}-seed{self.seed}"

    def to_dict(self) -> dict[str, Any]:
        """The fields as plain Python values (what travels to a worker); ``score_dtype`` only
        when set, so the ``done.json`` of studies made before it existed still match."""
        data = dataclasses.asdict(self)
        if data["disc_hidden"] is not None:
            data["disc_hidden"] = list(data["disc_hidden"])
        for key in ("score_dtype", "recipe", "n_envs", "character", "algorithm", "rescore", "env_options"):  # unset: as in done.json files made before they existed
            if data[key] is None:
                del data[key]
        return data

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> "TrainingJob":
        """Inverse of :meth:`to_dict`."""
        values = dict(data)
        if values.get("disc_hidden") is not None:
            values["disc_hidden"] = tuple(values["disc_hidden"])
        return cls(**values)


class RecordingTempoCallback(TempoCallback):
    """A :class:`TempoCallback` whose rows also carry ``tempo/reward_neg_log`` (:func:`reward_neg_log`).

    Takes :class:`TempoCallback`'s arguments.
    """

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self.add_metric(lambda records, stats: {"tempo/reward_neg_log": reward_neg_log(records, self.config)})


class ProgressPrinter(BaseCallback):
    """Print one line every ``every`` env steps and at the end: steps, steps/s, style reward,
    episode length, pose error (the latest logged Tempo-Match row and SB3's episode monitor).

    Place it after the :class:`TempoCallback` in the callback list.

    :param tempo_callback: the callback whose rows to read.
    :param every: env steps between lines.
    :param total: the steps asked for (shown as the target, rounded up to whole rollouts).
    :param write: where lines go (default ``print`` with flush).
    """

    def __init__(self, tempo_callback: TempoCallback, every: int, total: int, write: Callable[[str], None] | None = None) -> None:
        super().__init__(0)
        if isinstance(every, bool) or int(every) != every or every < 1:
            raise ValueError(f"every: expected a positive number of steps, got {every!r}")
        self.tempo_callback = tempo_callback
        self.every = int(every)
        self.total = int(total)
        self.write = write or (lambda line: print(line, flush=True))
        self.lines: list[str] = []

    def _on_training_start(self) -> None:
        self._started = time.perf_counter()
        self._start_steps = self.num_timesteps
        rollout = int(getattr(self.model, "n_steps", 0) or 0) * int(getattr(self.model, "n_envs", 1) or 1)
        if rollout > 0:  # on-policy algorithms collect whole rollouts: the target rounds up
            self.total = -(-self.total // rollout) * rollout
        self._next = (self.num_timesteps // self.every + 1) * self.every

    def _on_step(self) -> bool:
        if self.num_timesteps >= self._next:
            self._next = (self.num_timesteps // self.every + 1) * self.every
            self._print()
        return True

    def _on_training_end(self) -> None:
        self._print(final=True)

    def line(self) -> str:
        """The progress line for the current step."""
        elapsed = max(time.perf_counter() - self._started, 1e-9)
        rate = (self.num_timesteps - self._start_steps) / elapsed
        parts = [f"step {self.num_timesteps:,}/{self.total:,}", f"{rate:,.0f} steps/s"]
        row = self.tempo_callback.history[-1] if self.tempo_callback.history else None
        if row is None:
            parts.append("style reward: after the first rollout")
        else:
            parts.append(f"style reward {row['tempo/reward_mean']:.3f}/step")
            episode = row.get("tempo/ep_style_reward_mean", math.nan)
            if math.isfinite(episode):
                parts.append(f"{episode:.2f}/episode")
        lengths = [info["l"] for info in getattr(self.model, "ep_info_buffer", None) or []]
        if lengths:
            parts.append(f"episode {float(np.mean(lengths)) * self.tempo_callback.control_dt:.2f} s")
        if row is not None and math.isfinite(row.get("tempo/pose_error", math.nan)):
            parts.append(f"pose error {row['tempo/pose_error']:.3f}")
        return "  ".join(parts)

    def _print(self, final: bool = False) -> None:
        text = ("done: " if final else "") + self.line()
        self.lines.append(text)
        self.write(text)


def reward_neg_log(records: Sequence[dict[str, Any]], config: TempoConfig) -> float:
    """The mean of ``-log(1 - D)`` over the records' steps when the reward is D itself (the
    paper's configurations: transform ``"d"``, task weight 0, style weight 1), else NaN: a
    guess at the scale of the paper's "discriminator reward", which exceeds 1.

    :param records: a metrics row's per-step records (:class:`~sb3_tempo.training.TempoMetrics`).
    :param config: the configuration the rewards were given under.
    """
    if not (config.reward_transform == "d" and config.task_weight == 0 and config.style_weight == 1):
        return math.nan
    d = np.concatenate([record["reward"] for record in records]).astype(np.float64)
    d = d[np.isfinite(d)]
    return float(np.mean(-np.log1p(-np.clip(d, 0.0, 1.0 - 1e-6)))) if len(d) else math.nan


def _rows_from_history(history: Sequence[dict[str, float]]) -> list[dict[str, float]]:
    rows = []
    for entry in history:
        row = {column: math.nan for column in METRIC_COLUMNS}
        row["step"] = int(entry["step"])
        for key, column in _LOG_KEY_TO_COLUMN.items():
            if key in entry:
                row[column] = float(entry[key])
        rows.append(row)
    return rows


def final_values(rows: Sequence[dict[str, float]], window_steps: int = FINAL_WINDOW_STEPS) -> dict[str, float]:
    """Mean of each metric over the rows of the last ``window_steps`` steps (NaNs ignored).

    :param rows: metric rows (``METRIC_COLUMNS``) in step order.
    :param window_steps: how many final steps count.
    """
    if not rows:
        return {column: math.nan for column in METRIC_COLUMNS if column != "step"}
    last = rows[-1]["step"]
    tail = [row for row in rows if row["step"] > last - window_steps] or [rows[-1]]
    values = {}
    for column in METRIC_COLUMNS:
        if column == "step":
            continue
        data = np.array([row[column] for row in tail], dtype=np.float64)
        values[column] = float(np.nanmean(data)) if np.isfinite(data).any() else math.nan
    return values


def build_job(
    job: TrainingJob, tensorboard_log: str | None = None, device: str | None = None, verbose: int = 0
) -> tuple[Any, RecordingTempoCallback]:
    """Return the ``(model, callback)`` of ``job`` (``TempoPPO``, or an off-policy recipe's algorithm), ready for ``model.learn``.

    Without a recipe (and one env) the env is ``gym.make(job.env_id)`` wrapped with
    :class:`TempoRewardWrapper`; PPO has the paper's settings (clip 0.2, actor lr 2e-4, critic
    lr 1e-3, batch 32) and SB3's default policy network. With a recipe or several envs: the
    recipe's vectorised env (:func:`~sb3_tempo.recipe_env.make_recipe_vec_env`: the batched
    env for the practical recipe, wrapped envs in SB3's VecEnv for the paper's) and the
    recipe's PPO settings.

    :param job: the job.
    :param tensorboard_log: TensorBoard folder, or ``None``.
    :param device: torch device of the policy and the discriminator (``None``: SB3's ``"auto"``
        for the policy, the CPU for the discriminator).
    :param verbose: SB3's verbosity (1: its console table after each rollout).
    """
    import gymnasium as gym

    from sb3_tempo.ppo import TempoPPO
    from sb3_tempo.wrapper import TempoRewardWrapper

    if job.recipe not in (None, "paper") or (job.n_envs or 1) > 1:
        return _build_recipe_job(job, tensorboard_log, device, verbose)

    changes: dict[str, Any] = {}
    if job.disc_hidden is not None:
        changes["hidden_sizes"] = job.disc_hidden
    if job.warm_start is not None:
        changes["warm_start"] = job.warm_start
    if job.score_dtype is not None:
        changes["score_dtype"] = job.score_dtype
    config = get_config(job.config).replace(**changes) if changes else get_config(job.config)
    env = TempoRewardWrapper(gym.make(job.env_id, **(job.env_options or {})), config)
    ppo_kwargs = PAPER_PPO.ppo_kwargs()
    ppo_kwargs["batch_size"] = job.batch_size
    model = TempoPPO(
        "MlpPolicy",
        env,
        n_steps=job.n_steps,
        n_epochs=job.n_epochs,
        seed=job.seed,
        tensorboard_log=tensorboard_log,
        verbose=verbose,
        **_devices(device)[0],
        **ppo_kwargs,
    )
    callback = RecordingTempoCallback(env, log_interval=job.log_interval, seed=job.seed, **_devices(device)[1])
    return model, callback


def _devices(device: str | None) -> tuple[dict[str, str], dict[str, str]]:
    """The ``device`` keyword of PPO and of the callback (none where ``device`` is ``None``)."""
    return ({}, {}) if device is None else ({"device": device}, {"device": device})


def _build_recipe_job(job: TrainingJob, tensorboard_log: str | None, device: str | None, verbose: int) -> tuple[Any, RecordingTempoCallback]:
    """:func:`build_job` with a recipe: vectorised envs, the recipe's algorithm and settings."""
    from sb3_tempo.ppo import TempoPPO

    recipe = job.training_recipe()
    env = build_recipe_env(job)
    if recipe.off_policy is not None:
        kwargs = recipe.model_kwargs()
        model = recipe.algorithm.algorithm_class()(
            "MlpPolicy", env, seed=job.seed, tensorboard_log=tensorboard_log, verbose=verbose, **_devices(device)[0], **kwargs
        )
    else:
        ppo_kwargs = recipe.ppo_kwargs()
        ppo_kwargs.update(n_steps=job.n_steps, n_epochs=job.n_epochs, batch_size=job.batch_size)
        model = TempoPPO("MlpPolicy", env, seed=job.seed, tensorboard_log=tensorboard_log, verbose=verbose, **_devices(device)[0], **ppo_kwargs)
    return model, build_job_callback(job, env, device)


def job_tempo_config(job: TrainingJob) -> TempoConfig:
    """The job's configuration: its recipe's discriminator settings and the job's own changes applied."""
    recipe = job.training_recipe()
    config = recipe.tempo_config(job.config)
    changes = {key: value for key, value in (("hidden_sizes", job.disc_hidden), ("warm_start", job.warm_start), ("score_dtype", job.score_dtype)) if value is not None}
    return config.replace(**changes) if changes else config


def build_recipe_env(job: TrainingJob, normalize: bool = True) -> Any:
    """The job's vectorised envs under its recipe (``VecNormalize`` when the recipe normalises and ``normalize``).

    :param job: a job with a recipe (or several envs).
    :param normalize: wrap in a fresh ``VecNormalize`` as the recipe says (``False``: the bare envs,
        e.g. to resume from a checkpoint whose statistics wrap them).
    """
    from sb3_tempo.recipe_env import make_recipe_vec_env

    recipe = job.training_recipe()
    n_envs = job.n_envs or recipe.algorithm.n_envs
    character = {} if job.character is None else {"character": job.character}
    return make_recipe_vec_env(recipe, job.motion, job_tempo_config(job), n_envs=n_envs, seed=job.seed, env_kwargs=character, normalize=normalize)


def callback_options(job: TrainingJob, device: str | None = None) -> dict[str, Any]:
    """Keyword arguments of the job's :class:`RecordingTempoCallback` (beside its env)."""
    options: dict[str, Any] = dict(log_interval=job.log_interval, seed=job.seed, **_devices(device)[1])
    if job.rescore is not None:
        options["rescore"] = job.rescore
    return options


def build_job_callback(job: TrainingJob, env: Any, device: str | None = None) -> RecordingTempoCallback:
    """The job's :class:`RecordingTempoCallback` on ``env``."""
    return RecordingTempoCallback(env, **callback_options(job, device))


def run_training_job(
    job: TrainingJob | dict[str, Any],
    save_dir: str | os.PathLike | None = None,
    tensorboard_log: str | None = None,
    device: str | None = None,
    progress_every: int | None = None,
    write: Callable[[str], None] | None = None,
    checkpoint_dir: str | os.PathLike | None = None,
    checkpoint_every: int | None = None,
    resume: bool = False,
    eval_every: int | None = None,
    eval_episodes: int = 10,
) -> dict[str, Any]:
    """Train one job and return its result as plain Python values; never raises for a failed run.

    :param job: the job (or its :meth:`TrainingJob.to_dict`).
    :param save_dir: if given, the run folder (:func:`sb3_tempo.runs.save_run`: ``model.zip``,
        ``tempo.pt``, ``vecnormalize.pkl`` with a normalising recipe, ``run.json``).
    :param tensorboard_log: TensorBoard folder (the run is logged as ``job.name``).
    :param device: torch device of the policy and the discriminator (``None``: as :func:`build_job`).
    :param progress_every: print a :class:`ProgressPrinter` line every this many steps (``None``: silent).
    :param write: where progress lines go (default ``print``).
    :param checkpoint_dir: keep a complete checkpoint here (:class:`~sb3_tempo.training.TempoCheckpointCallback`:
        model, full ``tempo.pt``, VecNormalize statistics and an off-policy replay buffer, each
        written atomically; only the newest is kept), every ``checkpoint_every`` steps and at the end.
    :param checkpoint_every: env steps between checkpoints (``None``: only at the end).
    :param resume: go on from the newest checkpoint in ``checkpoint_dir`` up to ``job.total_timesteps``
        (:func:`~sb3_tempo.training.resume_training`); a damaged or missing file fails the run
        with a one-line ``error`` and leaves the checkpoint as it was.
    :param eval_every: evaluate the policy every this many steps
        (:class:`~sb3_tempo.eval_callback.TempoEvalCallback`, ``eval_episodes`` deterministic episodes)
        and, with ``save_dir``, keep the best one in ``save_dir/best/`` and all evaluations in
        ``save_dir/evaluations.json`` (``None``: no evaluations).
    :param eval_episodes: episodes per evaluation.
    :return: ``{"job", "status": "ok"|"error", "rows", "final", "wall_time_s", "steps",
        "steps_per_s", "error", "traceback", "host", "pid", "resumed_from"}``; ``rows`` holds one
        dict per ``log_interval`` steps with :data:`METRIC_COLUMNS` (this session's, when resumed);
        ``steps_per_s`` counts this session's steps; ``rescore`` the rescoring's work when on.
    """
    started = time.perf_counter()
    result: dict[str, Any] = {
        "job": job.to_dict() if isinstance(job, TrainingJob) else dict(job),
        "status": "error",
        "rows": [],
        "final": {},
        "wall_time_s": math.nan,
        "steps": 0,
        "steps_per_s": math.nan,
        "error": None,
        "traceback": None,
        "host": os.uname().nodename,
        "pid": os.getpid(),
        "resumed_from": None,
    }
    callback: RecordingTempoCallback | None = None
    try:
        job = job if isinstance(job, TrainingJob) else TrainingJob.from_dict(job)
        import torch

        from sb3_tempo.training.allocator import keep_freed_memory

        keep_freed_memory()  # before the physics and discriminator threads start
        torch.set_num_threads(job.torch_threads)
        if resume:
            if checkpoint_dir is None:
                raise ValueError("resume: needs checkpoint_dir, the folder of the checkpoints to go on from")
            model, callback = resume_job(job, checkpoint_dir, tensorboard_log=tensorboard_log, device=device)
            result["resumed_from"] = int(model.num_timesteps)
        else:
            model, callback = build_job(job, tensorboard_log=tensorboard_log, device=device)
        callbacks: list[BaseCallback] = [callback]
        checkpointer = None
        if checkpoint_dir is not None:
            from sb3_tempo.training.checkpoint import TempoCheckpointCallback

            every = checkpoint_every or 2**62  # only the final one
            checkpointer = TempoCheckpointCallback(
                callback, max(1, every // model.n_envs), checkpoint_dir, name_prefix=CHECKPOINT_PREFIX,
                save_replay_buffer=True, keep_last=1,
            )  # fmt: skip
            callbacks.append(checkpointer)
        metadata = run_metadata(job)
        evaluator = None
        if eval_every is not None:
            evaluator = build_evaluator(job, callback, eval_every, eval_episodes, save_dir, metadata)
            callbacks.append(evaluator)
        if progress_every is not None:
            callbacks.append(ProgressPrinter(callback, progress_every, job.total_timesteps, write))
        steps_before = int(model.num_timesteps)
        learn_started = time.perf_counter()
        model.learn(max(0, job.total_timesteps - steps_before), callback=callbacks, tb_log_name=job.name, reset_num_timesteps=not resume)
        learn_wall = time.perf_counter() - learn_started
        if checkpointer is not None:
            checkpointer.save_checkpoint()  # where a next session goes on
        if job.rescore is not None:
            result["rescore"] = {**callback.rescore_stats, "share_of_training_time": callback.rescore_stats["seconds"] / max(learn_wall, 1e-9)}
        if evaluator is not None:
            if not evaluator.evaluations or evaluator.evaluations[-1]["step"] != model.num_timesteps:
                evaluator.evaluate()  # the final policy too
            evaluator.eval_env.close()
            result["best_evaluation"] = evaluator.best
        if save_dir is not None:
            from sb3_tempo.runs import save_run

            save_run(save_dir, model, callback, metadata=metadata)
        model.get_env().close()
        result["steps"] = int(model.num_timesteps)
        result["session_steps"] = int(model.num_timesteps) - steps_before
        result["learn_wall_s"] = learn_wall
        result["status"] = "ok"
    except Exception as exc:  # a failed run is reported, not raised: the study goes on
        result["error"] = f"{type(exc).__name__}: {exc}"
        result["traceback"] = traceback.format_exc()
    wall = time.perf_counter() - started
    rows = _rows_from_history(callback.history) if callback is not None else []
    result["rows"] = rows
    result["final"] = final_values(rows)
    result["wall_time_s"] = wall
    if result["status"] == "ok" and wall > 0:
        result["steps_per_s"] = result["session_steps"] / wall
    return result


def run_metadata(job: TrainingJob) -> dict[str, Any]:
    """The ``run.json`` entries of a job's run folder: the job, its seed, its recipe and the env
    options that evaluate and render rebuild the env with (the character included)."""
    from sb3_tempo.recipes import get_recipe

    metadata: dict[str, Any] = {"job": job.to_dict(), "seed": job.seed}
    if job.recipe is not None:
        metadata["recipe"] = get_recipe(job.recipe).to_dict()
    if job.recipe is not None or job.env_options:
        metadata["env_kwargs"] = dict(job.training_recipe().env_kwargs)
    if job.character is not None:
        metadata["env_kwargs"] = {**metadata.get("env_kwargs", {}), "character": job.character}
    return metadata


#: The folder of a run's best evaluated policy, and the file of its evaluations (``run_training_job(eval_every=...)``).
BEST_FOLDER = "best"
EVALUATIONS_FILE = "evaluations.json"


def build_evaluator(
    job: TrainingJob, callback: TempoCallback, eval_every: int, episodes: int, save_dir: str | os.PathLike | None, metadata: dict[str, Any]
) -> Any:
    """The job's :class:`~sb3_tempo.eval_callback.TempoEvalCallback`: an env like its training
    envs, the best policy in ``save_dir/best/`` and the evaluations in ``save_dir/evaluations.json``."""
    from sb3_tempo.envs import HumanoidEnv
    from sb3_tempo.eval_callback import TempoEvalCallback

    env_kwargs = dict(metadata.get("env_kwargs") or {})
    eval_env = HumanoidEnv(job.motion, **env_kwargs)
    folder = Path(save_dir) if save_dir is not None else None
    return TempoEvalCallback(
        eval_env, eval_every, episodes=episodes, tempo_callback=callback, metadata=metadata,
        best_dir=folder / BEST_FOLDER if folder is not None else None,
        log_path=folder / EVALUATIONS_FILE if folder is not None else None,
    )  # fmt: skip


#: File name prefix of the checkpoints :func:`run_training_job` keeps (``train_<steps>_steps.zip``...).
CHECKPOINT_PREFIX = "train"


def resume_job(
    job: TrainingJob, checkpoint_dir: str | os.PathLike, tensorboard_log: str | None = None, device: str | None = None
) -> tuple[Any, RecordingTempoCallback]:
    """The ``(model, callback)`` of ``job`` loaded from the newest checkpoint in ``checkpoint_dir``
    (model, discriminator state, VecNormalize statistics, replay buffer), ready for
    ``model.learn(..., reset_num_timesteps=False)``.

    :param job: the job (a recipe job: its envs are rebuilt as :func:`build_recipe_env` makes them).
    :param checkpoint_dir: a :func:`run_training_job` checkpoint folder.
    :param tensorboard_log: TensorBoard folder, or ``None``.
    :param device: torch device of the policy and the discriminator.
    :raises FileNotFoundError: no complete checkpoint there.
    :raises ValueError: a file of the checkpoint does not load (it is left as it is).
    """
    from sb3_tempo.training.checkpoint import resume_training

    if job.recipe is None:
        raise ValueError("resume: only jobs with a recipe resume (sb3-tempo train --recipe ...)")
    env = build_recipe_env(job, normalize=False)
    options = callback_options(job)  # the discriminator on the CPU, as resume_training builds it
    try:
        resumed = resume_training(
            checkpoint_dir, env, name_prefix=CHECKPOINT_PREFIX, device=device or "auto", fall_back=False,
            callback_class=RecordingTempoCallback, **options,
        )  # fmt: skip
    except Exception:
        env.close()
        raise
    if tensorboard_log is not None:
        resumed.model.tensorboard_log = tensorboard_log
    return resumed.model, resumed.callback


def send_training_job_result(job: dict[str, Any], connection: Any) -> None:
    """Run :func:`run_training_job` and send its result through ``connection`` (a worker process's target).

    :param job: a :meth:`TrainingJob.to_dict`.
    :param connection: the writing end of a ``multiprocessing.Pipe``.
    """
    connection.send(run_training_job(job))
    connection.close()


__all__ = [
    "FINAL_WINDOW_STEPS",
    "METRIC_COLUMNS",
    "ProgressPrinter",
    "RecordingTempoCallback",
    "TrainingJob",
    "build_job",
    "final_values",
    "free_cores",
    "resume_job",
    "reward_neg_log",
    "run_training_job",
    "send_training_job_result",
]
