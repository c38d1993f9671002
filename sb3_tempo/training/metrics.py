"""``TempoMetrics``: the rows Tempo-Match logs every ``log_interval`` env steps.

Each env step leaves a record (the rewards given, the env's own rewards, pose errors, clip
indices, episode ends); a row aggregates the records since the last one with the
discriminator's latest statistics. Rows go to SB3's file outputs (CSV / JSON / TensorBoard)
at their own step, join SB3's next console table, and are kept in
:attr:`TempoMetrics.history`. Extra columns come from functions added with
:meth:`TempoMetrics.add_metric`.

The reward keys, the same whichever way training was started (``TempoPPO`` + ``TempoCallback``,
``examples/train.py``, rl-zoo3, ``sb3-tempo train``):

* ``tempo/reward_mean``: the style reward alone, per step (``style_weight * style_reward(D)``);
* ``tempo/total_reward_mean``: the reward the policy was given per step (style plus
  ``task_weight`` x the env's own reward); logged only when ``task_weight > 0``;
* ``tempo/ep_style_reward_mean``: the mean over the last :data:`EPISODE_WINDOW` finished
  episodes of each episode's summed style reward: the Tempo-Match counterpart of SB3's
  ``rollout/ep_rew_mean``, which sums whatever the env chain's ``step`` returned (the
  wrapper's placeholders 0, or the env's own reward when SB3's ``Monitor`` sits inside the
  wrapper, as with ``make_vec_env``); ``tempo/ep_count`` counts the episodes finished so far.
"""

from __future__ import annotations

import warnings
from collections import deque
from typing import Any, Callable, Sequence

import numpy as np
from stable_baselines3.common.logger import HumanOutputFormat, Logger

#: Keys written to SB3's logger every ``log_interval`` steps.
LOG_KEYS: tuple[str, ...] = (
    "tempo/disc_loss",
    "tempo/d_ref",
    "tempo/d_policy",
    "tempo/accuracy",
    "tempo/reward_mean",
    "tempo/ep_style_reward_mean",
    "tempo/pose_error",
    "tempo/buffer_size",
)
_FILE_FORMATS = ("tensorboard", "csv", "json")
#: Finished episodes that ``tempo/ep_style_reward_mean`` averages (SB3's ``stats_window_size``).
EPISODE_WINDOW = 100

#: ``fn(records, stats) -> {column: value}``: ``records`` are the row's per-step records
#: (``{"step", "reward", "pose_error", "clip"}``, arrays over envs), ``stats`` the
#: discriminator's latest statistics.
MetricFn = Callable[[list[dict[str, Any]], dict[str, float]], dict[str, float]]


def level_log_keys(level_names: Sequence[str]) -> list[str]:
    """Return the per-level keys logged for ``level_names``: ``tempo/d_<name>_ref``, ``tempo/d_<name>_policy``
    and ``tempo/weight_<name>`` (the level's weight in ``D``)."""
    keys = [f"tempo/d_{name}_{side}" for name in level_names for side in ("ref", "policy")]
    return keys + [f"tempo/weight_{name}" for name in level_names]


class TempoMetrics:
    """Per-step records in, one row per ``log_interval`` env steps out.

    :param log_interval: env steps per row.
    """

    def __init__(self, log_interval: int) -> None:
        if isinstance(log_interval, bool) or int(log_interval) != log_interval or log_interval < 1:
            raise ValueError(f"log_interval: expected a positive number of steps, got {log_interval!r}")
        self.log_interval = int(log_interval)
        self.level_names: list[str] = []
        self.num_clips = 1
        self.clip_stats = False
        self.task_weight = 0.0
        #: One row per ``log_interval`` mark: ``{"step": int, "tempo/disc_loss": float, ...}``.
        self.history: list[dict[str, float]] = []
        #: Extra column functions (see :meth:`add_metric`).
        self.metric_fns: list[MetricFn] = []
        self._pending: list[dict[str, Any]] = []  # records not yet in a row
        self._rollout: list[dict[str, Any]] = []  # the current rollout's records
        self._next_mark = self.log_interval
        self._file_logger: Logger | None = None
        #: The summed style rewards of the last :data:`EPISODE_WINDOW` finished episodes.
        self.episode_style_rewards: deque[float] = deque(maxlen=EPISODE_WINDOW)
        self.episodes_done = 0
        self._episode_sums: np.ndarray | None = None  # each env's style reward so far this episode

    def configure(
        self, level_names: Sequence[str], num_clips: int = 1, clip_stats: bool = False, task_weight: float = 0.0
    ) -> None:
        """Set what the rows describe (once the discriminator and library exist).

        :param level_names: the discriminator's levels (``tempo/d_<level>_*``, ``tempo/weight_<level>``).
        :param num_clips: clips in the reference library; with more than one the rows add
            ``tempo/clip_<i>_steps`` (each clip's share of the steps).
        :param clip_stats: also log ``tempo/clip_<i>_d_ref`` / ``_d_policy`` (a discriminator routed by clip).
        :param task_weight: the weight of the env's own reward in the rewards given: the style
            reward is the given reward minus ``task_weight`` x the env's reward; above 0 the rows
            add ``tempo/total_reward_mean``.
        """
        self.level_names = list(level_names)
        self.num_clips = int(num_clips)
        self.clip_stats = bool(clip_stats)
        self.task_weight = float(task_weight)

    def add_metric(self, fn: MetricFn) -> None:
        """Add columns to every row: ``fn(records, stats) -> {name: value}`` (logged as given)."""
        self.metric_fns.append(fn)

    def start(self, num_timesteps: int) -> None:
        """Begin a ``learn()``: the next row closes at the next multiple of ``log_interval``."""
        self._next_mark = (num_timesteps // self.log_interval + 1) * self.log_interval
        self._pending = []
        self._rollout = []
        self._episode_sums = None  # a new learn() may reset the envs

    def start_rollout(self) -> None:
        """Begin a rollout (see :meth:`set_rollout_rewards`)."""
        self._rollout = []

    def record(
        self,
        step: int,
        rewards: np.ndarray,
        pose_errors: np.ndarray,
        clips: np.ndarray,
        buffer_size: Callable[[], int],
        env_rewards: np.ndarray | None = None,
        dones: np.ndarray | None = None,
    ) -> None:
        """Record one vectorised env step.

        :param step: the env step count after it.
        :param rewards: ``(n_envs,)`` the rewards given (NaN until known, see :meth:`set_rollout_rewards`).
        :param pose_errors: ``(n_envs,)``.
        :param clips: ``(n_envs,)`` each env's clip.
        :param buffer_size: returns the replay buffer's size (asked at log marks only).
        :param env_rewards: ``(n_envs,)`` the envs' own rewards (``None``: taken as 0).
        :param dones: ``(n_envs,)`` whether each env's episode ended with this step (``None``: none did).
        """
        record: dict[str, Any] = {"step": step, "reward": rewards, "pose_error": pose_errors, "clip": clips}
        if env_rewards is not None:
            record["env_reward"] = np.asarray(env_rewards, dtype=np.float64)
        if dones is not None:
            record["done"] = np.asarray(dones, dtype=bool).copy()
        if step >= self._next_mark:  # a log mark: this record closes a row
            record["buffer_size"] = buffer_size()
            self._next_mark = (step // self.log_interval + 1) * self.log_interval
        self._pending.append(record)
        self._rollout.append(record)

    def set_rollout_rewards(self, rewards: np.ndarray) -> None:
        """Set the rewards of the current rollout's records (written after the rollout): ``(n_steps, n_envs)``."""
        for step, record in enumerate(self._rollout):
            record["reward"] = rewards[step]

    def flush(self, logger: Logger, stats: dict[str, float], weights: Sequence[float], up_to_step: int | None = None) -> None:
        """Write one row per ``log_interval`` mark reached (up to ``up_to_step``).

        :param logger: SB3's logger (the model's).
        :param stats: the discriminator's latest statistics.
        :param weights: the discriminator's current level weights.
        """
        while True:
            cut = next((i for i, r in enumerate(self._pending) if "buffer_size" in r), None)
            if cut is None or (up_to_step is not None and self._pending[cut]["step"] > up_to_step):
                return
            records, self._pending = self._pending[: cut + 1], self._pending[cut + 1 :]
            self._write_row(logger, self.row(records, stats, weights), records[-1]["step"])

    def row(self, records: list[dict[str, Any]], stats: dict[str, float], weights: Sequence[float]) -> dict[str, float]:
        """Return the row of ``records`` (every column, :data:`LOG_KEYS` first)."""
        nan = float("nan")
        styles = [self.style_rewards(r) for r in records]
        self._count_episodes(records, styles)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)  # all-NaN means are NaN
            values = {
                "tempo/disc_loss": stats.get("disc_loss", nan),
                "tempo/d_ref": stats.get("d_ref", nan),
                "tempo/d_policy": stats.get("d_policy", nan),
                "tempo/accuracy": stats.get("accuracy", nan),
                "tempo/reward_mean": float(np.nanmean(np.concatenate(styles))),
                "tempo/ep_style_reward_mean": float(np.mean(self.episode_style_rewards)) if self.episode_style_rewards else nan,
                "tempo/pose_error": float(np.nanmean(np.concatenate([r["pose_error"] for r in records]))),
                "tempo/buffer_size": float(records[-1]["buffer_size"]),
            }
            if self.task_weight > 0:
                values["tempo/total_reward_mean"] = float(np.nanmean(np.concatenate([r["reward"] for r in records])))
            values["tempo/ep_count"] = float(self.episodes_done)
        for name, weight in zip(self.level_names, weights):
            for side in ("ref", "policy"):
                values[f"tempo/d_{name}_{side}"] = stats.get(f"d_{name}_{side}", nan)
            values[f"tempo/weight_{name}"] = weight  # the weights the next rewards use
        if self.num_clips > 1:
            clips = np.concatenate([r["clip"] for r in records])
            for index in range(self.num_clips):
                values[f"tempo/clip_{index}_steps"] = float(np.mean(clips == index)) if clips.size else nan
                if self.clip_stats:
                    for side in ("ref", "policy"):
                        values[f"tempo/clip_{index}_d_{side}"] = stats.get(f"clip_{index}_d_{side}", nan)
        for fn in self.metric_fns:
            values.update({key: float(value) for key, value in fn(records, stats).items()})
        return values

    def style_rewards(self, record: dict[str, Any]) -> np.ndarray:
        """The style part of a record's rewards: the reward given minus ``task_weight`` x the env's reward."""
        rewards = np.asarray(record["reward"], dtype=np.float64)
        if self.task_weight and "env_reward" in record:
            return rewards - self.task_weight * record["env_reward"]
        return rewards

    def _count_episodes(self, records: list[dict[str, Any]], styles: list[np.ndarray]) -> None:
        """Add each record's style rewards to its env's episode sum; an episode end closes the sum."""
        for record, style in zip(records, styles):
            if self._episode_sums is None or self._episode_sums.shape != style.shape:
                self._episode_sums = np.zeros(style.shape, dtype=np.float64)
            self._episode_sums += np.nan_to_num(style)
            done = record.get("done")
            if done is None:
                continue
            for index in np.flatnonzero(done):
                self.episode_style_rewards.append(float(self._episode_sums[index]))
                self._episode_sums[index] = 0.0
                self.episodes_done += 1

    def _write_row(self, logger: Logger, values: dict[str, float], step: int) -> None:
        self.history.append({"step": int(step), **{key: float(value) for key, value in values.items()}})
        # Rows go to the file outputs at their own step; the latest values also join SB3's next console table.
        file_logger = self._get_file_logger(logger)
        for key, value in values.items():
            logger.record(key, value, exclude=_FILE_FORMATS)
            if file_logger is not None:
                file_logger.record(key, value)
        if file_logger is not None:
            file_logger.dump(step)

    def _get_file_logger(self, logger: Logger) -> Logger | None:
        formats = [f for f in logger.output_formats if not isinstance(f, HumanOutputFormat)]
        if self._file_logger is None or self._file_logger.output_formats != formats:
            self._file_logger = Logger(logger.get_dir(), formats) if formats else None
        return self._file_logger
