"""How the style rewards reach the algorithm: one class per path.

* :class:`RolloutRelabeler` (on-policy algorithms): at the end of each rollout every env's
  frames are scored in one ``score_sequence`` pass and the rewards are written into
  ``model.rollout_buffer``, keeping SB3's timeout bootstrap ``γ·V(terminal_obs)`` that was
  added to the placeholders during collection; returns and advantages are recomputed.
* :class:`StepRelabeler` (off-policy algorithms, or ``TempoCallback(batched=False)``): after
  each env step, before SB3 stores the transition, the step's rewards are scored for all
  envs at once (:class:`~sb3_tempo.wrapper.StepScorer`) and written in place into the array
  SB3 stores (``locals["rewards"]``; for on-policy algorithms the bootstrap is added to it
  afterwards, so it is kept).
* :class:`ReplayRescorer` (off-policy algorithms, ``TempoCallback(rescore=...)``): after each
  discriminator training, the newest transitions of SB3's replay buffer (a
  :class:`~sb3_tempo.training.tempo_replay.TempoReplayBuffer`) get the current discriminator's
  rewards, their windows rebuilt from the callback's policy-frame buffer.

Every path computes a reward with the same formula (:func:`~sb3_tempo.wrapper.score_windows`).
"""

from __future__ import annotations

import warnings
from typing import Any, Sequence

import numpy as np
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.buffers import RolloutBuffer
from stable_baselines3.common.on_policy_algorithm import OnPolicyAlgorithm
from stable_baselines3.common.vec_env import VecEnv, VecNormalize, unwrap_vec_wrapper

from sb3_tempo.configs import TempoConfig
from sb3_tempo.discriminators import Discriminator
from sb3_tempo.rewards import combine_rewards
from sb3_tempo.training.recorder import RolloutRecorder
from sb3_tempo.training.tempo_replay import TempoReplayBuffer
from sb3_tempo.training.trainer import DiscriminatorTrainer
from sb3_tempo.wrapper import StepScorer, find_vec_reward_wrapper, score_windows


class Relabeler:
    """What SB3's hooks ask of a reward path; this base relabels nothing (a
    :class:`~sb3_tempo.wrapper.TempoVecRewardWrapper` in the env chain scores the steps)."""

    #: Whether discriminator updates may run in a thread during collection (nothing scores then).
    background_safe = False

    def sync(self, env_index: int, history: np.ndarray, clip_index: int = 0) -> None:
        """Take one env's current history when training starts mid-episode."""

    def on_step(self, rewards: np.ndarray, infos: Sequence[dict[str, Any]]) -> np.ndarray | None:
        """Relabel one step in place; return the rewards written (``None``: not relabelled here)."""
        return None

    def on_rollout_end(self, model: BaseAlgorithm, last_values: Any, dones: np.ndarray) -> np.ndarray | None:
        """Relabel the finished rollout; return the rewards ``(n_steps, n_envs)`` (``None``: not relabelled here)."""
        return None


class RolloutRelabeler(Relabeler):
    """Write a whole rollout's style rewards into an SB3 ``RolloutBuffer``.

    :param recorder: the rollout's frames, placeholders and env rewards.
    :param discriminator: scores the windows.
    :param config: supplies the reward weights and transform.
    :param score_dtype: scoring precision (resolved: ``"float32"`` or ``"bfloat16"``).
    """

    def __init__(self, recorder: RolloutRecorder, discriminator: Discriminator, config: TempoConfig, score_dtype: str) -> None:
        self.recorder = recorder
        self.discriminator = discriminator
        self.config = config
        self.score_dtype = score_dtype

    background_safe = True  # the rollout is scored at its end, never by weights being trained

    def on_rollout_end(self, model: BaseAlgorithm, last_values: Any, dones: np.ndarray) -> np.ndarray | None:
        if self.recorder.n_steps == 0:
            return None
        return self.relabel(model.rollout_buffer, last_values, dones)

    def relabel(self, buffer: RolloutBuffer, last_values: Any, dones: np.ndarray) -> np.ndarray:
        """Replace the placeholders in ``buffer`` and recompute its returns and advantages.

        :param buffer: the model's full rollout buffer.
        :param last_values: the values of the observations after the rollout (SB3's ``values`` local).
        :param dones: the dones of the last step.
        :return: the rewards written ``(n_steps, n_envs)``, without the bootstrap.
        """
        n_steps = self.recorder.n_steps
        if n_steps != buffer.buffer_size or not buffer.full:
            raise RuntimeError(
                f"TempoCallback: saw {n_steps} steps but the rollout buffer holds {buffer.buffer_size}; "
                "was the callback attached to another model's learn()?"
            )
        d = self.recorder.score(self.discriminator, self.score_dtype)["d"]
        rewards = combine_rewards(self.config, self.recorder.env_rewards(), d)
        # The buffer holds placeholder + (γ·V(terminal_obs) on timeouts): keep that bootstrap.
        bootstrap = buffer.rewards - self.recorder.placeholders()
        buffer.rewards[:] = rewards + bootstrap
        buffer.compute_returns_and_advantage(last_values=last_values, dones=dones)
        return rewards


class StepRelabeler(Relabeler):
    """Score each step for all envs and write the rewards where SB3 will store them.

    :param scorer: keeps the envs' windows and scores them.
    :param normalizer: the env chain's ``VecNormalize``, if any: off-policy algorithms store
        its *original* rewards, so they are overwritten too.
    """

    def __init__(self, scorer: StepScorer, normalizer: VecNormalize | None = None) -> None:
        self.scorer = scorer
        self.normalizer = normalizer

    def sync(self, env_index: int, history: np.ndarray, clip_index: int = 0) -> None:
        self.scorer.sync(env_index, history, clip_index)

    def on_step(self, rewards: np.ndarray, infos: Sequence[dict[str, Any]]) -> np.ndarray | None:
        return self.relabel(rewards, infos)

    def relabel(self, rewards: np.ndarray, infos: Sequence[dict[str, Any]]) -> np.ndarray:
        """Score the step whose ``infos`` these are; write the rewards into ``rewards`` in place.

        :param rewards: the step's reward array as SB3 holds it (``locals["rewards"]``).
        :return: the rewards written ``(n_envs,)``.
        """
        style = self.scorer.score(infos)
        rewards[...] = style
        original = getattr(self.normalizer, "old_reward", None)
        if isinstance(original, np.ndarray) and original is not rewards and original.shape == style.shape:
            original[...] = style
        return style


class ReplayRescorer:
    """Give the stored transitions of an off-policy algorithm the current discriminator's rewards.

    :meth:`note` records each step's frame positions and env rewards in the
    :class:`~sb3_tempo.training.tempo_replay.TempoReplayBuffer` (before SB3 stores the step);
    :meth:`rescore` rebuilds the windows of the newest transitions from ``trainer.replay``,
    scores them in batches and writes the rewards into the buffer. Transitions whose windows the
    trainer's buffer no longer stores (older than about its ``replay_capacity`` frames) keep the
    reward they were given.

    :param trainer: the callback's trainer (its replay buffer and discriminator, read at each call).
    :param config: supplies the reward weights and transform.
    :param last: rescore the newest ``last`` transitions (rounded up to whole steps of all envs);
        ``None``: all that can be.
    :param batch_size: windows per discriminator call (each ``max_window x state_size`` floats).
    :param dtype: scoring precision (float32, as each step is scored).
    """

    def __init__(
        self, trainer: DiscriminatorTrainer, config: TempoConfig, last: int | None = None, batch_size: int = 1024, dtype: str = "float32"
    ) -> None:
        if last is not None and (isinstance(last, bool) or int(last) != last or last < 1):
            raise ValueError(f"rescore: expected a positive number of transitions, 'all' or None, got {last!r}")
        if isinstance(batch_size, bool) or int(batch_size) != batch_size or batch_size < 1:
            raise ValueError(f"batch_size: expected a positive int, got {batch_size!r}")
        self.trainer = trainer
        self.config = config
        self.last = None if last is None else int(last)
        self.batch_size = int(batch_size)
        self.dtype = dtype

    @staticmethod
    def check_buffer(model: BaseAlgorithm) -> TempoReplayBuffer:
        """``model.replay_buffer`` if it is a :class:`TempoReplayBuffer`, else a one-line ``ValueError``."""
        buffer = getattr(model, "replay_buffer", None)
        if not isinstance(buffer, TempoReplayBuffer):
            what = "has no replay buffer (an on-policy algorithm?)" if buffer is None else f"stores transitions in a {type(buffer).__name__}"
            raise ValueError(
                f"rescore: {type(model).__name__} {what}; rescoring needs an off-policy algorithm built with "
                "replay_buffer_class=sb3_tempo.training.TempoReplayBuffer (the off-policy recipes do)"
            )
        return buffer

    def note(self, buffer: TempoReplayBuffer, env_rewards: np.ndarray) -> None:
        """Record the step just added to the trainer's buffer as the sources of the transitions SB3 stores next."""
        env_rewards = np.asarray(env_rewards, dtype=np.float32)
        buffer.note_sources(self.trainer.replay.newest_positions(), np.where(np.isfinite(env_rewards), env_rewards, 0.0))

    def rescore(self, buffer: TempoReplayBuffer) -> int:
        """Score the newest transitions again and write their rewards; return how many were rescored."""
        n_envs = buffer.n_envs
        slots = buffer.newest_slots(None if self.last is None else -(-self.last // n_envs))
        positions = buffer.frame_positions[slots]
        envs = np.broadcast_to(np.arange(n_envs), positions.shape)
        rows = np.broadcast_to(slots[:, None], positions.shape)
        frames = self.trainer.replay
        ok = (positions >= 0) & frames.holds_windows(envs, positions)
        rows, envs, positions = rows[ok], envs[ok], positions[ok]
        discriminator = self.trainer.discriminator
        for start in range(0, len(positions), self.batch_size):
            part = slice(start, start + self.batch_size)
            windows, clips = frames.windows_at(envs[part], positions[part], return_clip_indices=True)
            rewards, _ = score_windows(discriminator, self.config, windows, clips, buffer.env_rewards[rows[part], envs[part]], self.dtype)
            buffer.rewards[rows[part], envs[part]] = rewards
        return int(len(positions))


def choose_relabeler(
    model: BaseAlgorithm,
    recorder: RolloutRecorder,
    discriminator: Discriminator,
    config: TempoConfig,
    score_dtype: str,
    batched: bool = True,
) -> Relabeler:
    """Pick the reward path for ``model`` and its env chain (see the module docstring).

    A :class:`~sb3_tempo.wrapper.TempoVecRewardWrapper` in the chain is pointed at
    ``discriminator`` and scores the steps itself (a plain :class:`Relabeler`); else on-policy
    algorithms with ``batched`` get a :class:`RolloutRelabeler`, the others a :class:`StepRelabeler`.
    """
    env = model.get_env()
    vec_wrapper = find_vec_reward_wrapper(env)
    normalizer = unwrap_vec_wrapper(env, VecNormalize)
    if isinstance(normalizer, VecNormalize) and normalizer.norm_reward and not _scored_inside(env):
        warnings.warn(
            "TempoCallback: VecNormalize(norm_reward=True) does not see the style rewards (they are written after "
            "the env step, unnormalised); use norm_reward=False or put a TempoVecRewardWrapper inside VecNormalize",
            stacklevel=3,
        )
    if vec_wrapper is not None:
        vec_wrapper.discriminator = discriminator  # a reference: it scores with the weights being trained
        return Relabeler()
    if batched and isinstance(model, OnPolicyAlgorithm):
        return RolloutRelabeler(recorder, discriminator, config, score_dtype)
    scorer = StepScorer(recorder.n_envs, recorder.max_window, config, discriminator, recorder.state_size)
    return StepRelabeler(scorer, normalizer if isinstance(normalizer, VecNormalize) else None)


def _scored_inside(env: VecEnv) -> bool:
    """Whether a TempoVecRewardWrapper scores the steps inside the chain's (outermost) VecNormalize."""
    current: Any = env
    while isinstance(current, VecEnv) and not isinstance(current, VecNormalize):
        current = getattr(current, "venv", None)
    return isinstance(current, VecNormalize) and find_vec_reward_wrapper(current.venv) is not None
