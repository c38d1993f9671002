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
from sb3_tempo.wrapper import StepScorer, find_vec_reward_wrapper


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

    background_safe = True  # the rollout is scored after the updates are joined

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
