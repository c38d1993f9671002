"""``TempoCallback``: trains Tempo-Match's discriminator alongside any SB3 algorithm, e.g.
``model.learn(10_000, callback=TempoCallback(env))`` with ``env = TempoRewardWrapper(gym.make(...))``.

A thin adapter from SB3's hooks to a :class:`~.trainer.DiscriminatorTrainer` (the only
discriminator, its optimiser, replay buffer and reference library), a
:class:`~.recorder.RolloutRecorder`, the reward path (:mod:`.relabel`: whole rollouts for
on-policy algorithms, each step for off-policy ones, or a ``TempoVecRewardWrapper`` in the env
chain) and :class:`~.metrics.TempoMetrics`. States come from ``info``, never the observations
(from a ``TempoWarpRecorder``'s device batches on :mod:`.device_rollout`'s path).
On the batched path SB3's episode monitor sums placeholders: watch ``tempo/ep_style_reward_mean``
(each episode's summed style reward, beside SB3's ``rollout/ep_rew_mean``) and ``tempo/reward_mean``.
"""

from __future__ import annotations

import os
import time
from pathlib import Path
from typing import Sequence

import gymnasium as gym
import numpy as np
import torch
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.on_policy_algorithm import OnPolicyAlgorithm
from stable_baselines3.common.vec_env import VecEnv

from sb3_tempo.configs import TempoConfig
from sb3_tempo.discriminators import resolve_score_dtype
from sb3_tempo.model_io import record_training_setup
from sb3_tempo.motion import MotionClip
from sb3_tempo.training.state_file import load_training_state, save_inference_state, save_training_state
from sb3_tempo.training.device_rollout import DeviceRolloutRecorder, choose_rollout_recorder
from sb3_tempo.training.metrics import MetricFn, TempoMetrics
from sb3_tempo.training.recorder import RolloutRecorder, StepRecord
from sb3_tempo.training.relabel import Relabeler, ReplayRescorer, choose_relabeler
from sb3_tempo.training.setup import build_for_setup, resolve_setup
from sb3_tempo.training.trainer import DiscriminatorTrainer
from sb3_tempo.wrapper import require_tempo_envs


class TempoCallback(BaseCallback):
    """Train a Tempo-Match (or baseline AMP) discriminator while an SB3 algorithm learns.

    :param env: the training env (TempoRewardWrapper-wrapped, or a VecEnv of such envs);
        ``None``: the model's, when learning starts (rl-zoo3); :meth:`save`/:meth:`load` need it first.
    :param config: the configuration (default: the wrappers' own, which must then all agree).
    :param discriminator_updates: updates each time it trains (default ``config.disc_updates``).
    :param batched: on-policy algorithms relabel whole rollouts (``True``) or each step (``False``).
    :param disc_train_freq: train every this many env steps; ``None``: after each rollout
        (on-policy) or every 1000 steps (off-policy).
    :param motions: reference clips (names, paths or clips); default: the envs' own.
    :param device: torch device of the discriminator.
    :param seed: seed of the sampling generator (default: random).
    :param save_buffer: include the replay buffer in :meth:`save` files (default; a full
        1e5-frame buffer of 10-s episodes adds about 58 MB), so a resumed run trains on what it had gathered.
    :param log_interval: record metrics every this many env steps (the paper: 100).
    :param background_training: on the batched path, run the updates in a thread while SB3
        trains the policy and collects the next rollout (same result as in line).
    :param rescore: off-policy algorithms: after each discriminator training, give the newest
        this many transitions of SB3's replay buffer the current discriminator's rewards
        (``"all"``: every one whose window is still in this callback's replay buffer, about
        ``config.replay_capacity``); ``None`` (default): each keeps the reward it was given when
        collected. Needs a :class:`~sb3_tempo.training.TempoReplayBuffer` (the off-policy recipes
        use one; :class:`~sb3_tempo.training.relabel.ReplayRescorer`). :attr:`rescore_stats` counts the work.
    :param verbose: 1 prints the scoring precision and when the discriminator starts training.
    """

    def __init__(
        self,
        env: gym.Env | VecEnv | None = None,
        config: TempoConfig | str | None = None,
        discriminator_updates: int | None = None,
        batched: bool = True,
        disc_train_freq: int | None = None,
        motions: Sequence[str | os.PathLike | MotionClip] | None = None,
        device: str | torch.device = "cpu",
        seed: int | None = None,
        save_buffer: bool = True,
        log_interval: int = 100,
        background_training: bool = True,
        rescore: int | str | None = None,
        verbose: int = 0,
    ) -> None:
        super().__init__(verbose)
        if rescore is not None and rescore != "all" and (isinstance(rescore, bool) or not isinstance(rescore, int) or rescore < 1):
            raise ValueError(f"rescore: expected a positive number of transitions, 'all' or None, got {rescore!r}")
        self.rescore = rescore
        #: The rescorer of an off-policy replay buffer (``rescore``), made when learning starts.
        self.rescorer: ReplayRescorer | None = None
        #: ``{"calls", "transitions", "seconds"}`` of the rescoring so far.
        self.rescore_stats: dict[str, float] = {"calls": 0, "transitions": 0, "seconds": 0.0}
        if disc_train_freq is not None and disc_train_freq < 1:
            raise ValueError(f"disc_train_freq: expected a positive number of steps or None, got {disc_train_freq!r}")
        self.options = dict(config=config, motions=motions)  # what the trainer is built from
        self.discriminator_updates = discriminator_updates
        self.batched_requested = bool(batched)
        self.disc_train_freq = disc_train_freq
        self.device = torch.device(device)
        self.seed = seed
        self.save_buffer = bool(save_buffer)
        self.background_training = bool(background_training)
        self.metrics = TempoMetrics(log_interval)
        self.trainer: DiscriminatorTrainer | None = None
        self.batched = False  # decided at training start from the algorithm and the env chain
        #: The reward path, chosen when learning starts (:func:`~sb3_tempo.training.relabel.choose_relabeler`).
        self.relabeler = Relabeler()
        if env is not None:
            self._build(env)

    def _build(self, env: gym.Env | VecEnv) -> None:
        setup = resolve_setup(env, **self.options)
        self.config, self.motion_type, self.control_dt = setup.config, setup.motion_type, setup.control_dt
        self.n_envs = setup.n_envs
        discriminator = build_for_setup(setup)
        self.trainer = DiscriminatorTrainer(
            discriminator, setup.library, setup.config, setup.control_dt, setup.n_envs,
            self.discriminator_updates, self.device, self.seed, self.verbose,
        )  # fmt: skip
        self.discriminator_updates = self.trainer.updates
        #: The precision rollouts are scored in: ``config.score_dtype`` resolved for ``device``.
        self.score_dtype: str = resolve_score_dtype(self.config.score_dtype, self.device)
        self.max_window: int = discriminator.max_window
        self.state_size: int = setup.character.state_size
        self.recorder = RolloutRecorder(self.n_envs, self.max_window, self.state_size)
        self.metrics.configure(
            discriminator.level_names, len(setup.library), clip_stats=discriminator.num_clips is not None,
            task_weight=self.config.task_weight,
        )  # fmt: skip

    built = property(lambda self: self.trainer is not None, doc="Whether the discriminator, buffer and library exist.")
    discriminator = property(lambda self: self._trainer("discriminator").discriminator, doc="The trained discriminator.")
    replay = property(lambda self: self._trainer("replay").replay, doc="The replay buffer of policy frames.")
    library = property(lambda self: self._trainer("library").library, doc="The reference motion library.")
    optimizer = property(lambda self: self._trainer("optimizer").optimizer, doc="The discriminator's Adam.")
    rng = property(lambda self: self._trainer("rng").rng, doc="The sampling generator.")
    last_stats = property(lambda self: self._trainer("last_stats").last_stats, doc="Stats of the last updates.")
    disc_updates_done = property(lambda self: self._trainer("disc_updates_done").updates_done, doc="Updates run so far.")
    history = property(lambda self: self.metrics.history, doc="The logged rows: ``{'step': int, 'tempo/...': float}``.")

    def _trainer(self, what: str) -> DiscriminatorTrainer:
        if self.trainer is None:
            raise RuntimeError(
                f"TempoCallback.{what}: the callback has no env yet; pass TempoCallback(env) or call it after "
                "model.learn() has started"
            )
        return self.trainer

    def add_metric(self, fn: MetricFn) -> None:
        """Add columns to every logged row: ``fn(records, stats) -> {name: value}`` (see :class:`TempoMetrics`)."""
        self.metrics.add_metric(fn)

    # ------------------------------------------------------------------ SB3 hooks
    def _init_callback(self) -> None:
        env = self.training_env
        if self.trainer is None:  # created without an env (e.g. by rl-zoo3): use the model's
            self._build(env)
        require_tempo_envs(env, "the model's env", "tempo_history")  # one line, not an AttributeError at training start
        if env.num_envs != self.n_envs:
            raise ValueError(
                f"env: the model's env has {env.num_envs} envs but TempoCallback was built for {self.n_envs}; "
                "pass the same (vectorised) env to the model and the callback"
            )
        # a TempoWarpRecorder's batches on its device, or the info dicts (device_rollout)
        self.recorder = choose_rollout_recorder(self.model, self.recorder, self.trainer, self.batched_requested)
        self.relabeler = choose_relabeler(
            self.model, self.recorder, self.discriminator, self.config, self.score_dtype, self.batched_requested
        )
        self.batched = self.relabeler.background_safe  # the rollout is relabelled at its end
        if self.rescore is not None:
            ReplayRescorer.check_buffer(self.model)
            self.rescorer = ReplayRescorer(self.trainer, self.config, None if self.rescore == "all" else int(self.rescore))
        record_training_setup(self.model, self.config, self.motion_type)  # model.save() keeps it (render/evaluate read it)
        if self.batched and self.verbose >= 1:
            print(f"TempoCallback: batched rollout scoring in {self.score_dtype} (score_dtype={self.config.score_dtype!r})")

    def _on_training_start(self) -> None:
        for index, current in enumerate(self.training_env.env_method("tempo_history")):
            clip = int(current.get("clip_index", 0))
            self.recorder.sync(index, current["history"], clip)
            self.relabeler.sync(index, current["history"], clip)
            if not current["pending"]:  # mid-episode: the next step will not send the history
                self.replay.start_episode(index, self.recorder.last_history[index], clip_index=clip)
        self._last_train_step = self.num_timesteps
        self.metrics.start(self.num_timesteps)

    def _on_rollout_start(self) -> None:
        self.recorder.start_rollout()
        self.metrics.start_rollout()

    def _on_step(self) -> bool:
        rewards = self.locals["rewards"]
        if isinstance(self.recorder, DeviceRolloutRecorder):  # records and fills the replay buffer on the device
            step = self.recorder.add_batch(rewards, self.trainer)
            if not self.trainer.updating_in_background:  # the weights this rollout is scored by are final
                self.recorder.score_ahead(self.trainer, self.score_dtype)
        else:
            step = StepRecord.from_infos(self.locals["infos"], self.state_size, self.recorder.clip_indices)
            relabelled = self.relabeler.on_step(rewards, self.locals["infos"])
            if relabelled is not None:
                step.rewards = relabelled
            self.trainer.record(step)
            if self.rescorer is not None:  # where SB3's replay buffer will find this step's window
                self.rescorer.note(self.model.replay_buffer, step.env_rewards)
            self.recorder.add(step, rewards)  # the placeholders, before SB3 adds the timeout bootstrap
        self.metrics.record(
            self.num_timesteps, step.rewards, step.pose_errors, step.clip_indices, lambda: len(self.replay),
            env_rewards=step.env_rewards, dones=self.locals.get("dones"),
        )  # fmt: skip
        return True

    def _on_rollout_end(self) -> None:
        self.finish_training()  # the updates started after the last rollout score this one
        self.recorder.end_rollout()
        freq = self.disc_train_freq or (1 if isinstance(self.model, OnPolicyAlgorithm) else 1000)
        due = self.num_timesteps - self._last_train_step >= freq
        if due:
            self._last_train_step = self.num_timesteps
        # The rollout is scored by the weights before this rollout's updates, first, as in line:
        # scoring then has the cores to itself and the updates overlap PPO's update and the next rollout.
        rewards = self.relabeler.on_rollout_end(self.model, self.locals.get("values"), self.locals.get("dones"))
        if rewards is not None:
            self.metrics.set_rollout_rewards(rewards)
        if due and self.batched and self.background_training and self.trainer.start_background(self.num_timesteps):
            return  # this rollout's rows are logged once its updates finish
        if due:
            updates_before = self.trainer.updates_done
            self.trainer.train(step=self.num_timesteps)
            if self.rescorer is not None and self.trainer.updates_done > updates_before:
                self.rescore_replay()
        self._flush_logs()

    def _on_training_end(self) -> None:
        self.finish_training()
        self._flush_logs()

    def _flush_logs(self, up_to_step: int | None = None) -> None:
        self.metrics.flush(self.logger, self.trainer.last_stats, self.discriminator.current_weights(), up_to_step)

    # ------------------------------------------------------------------ public API
    def train_discriminator(self, updates: int | None = None) -> dict[str, float]:
        """Run ``updates`` discriminator updates now if the replay buffer is warm; return the mean stats."""
        self.finish_training()
        return self._trainer("train_discriminator").train(updates, step=self.num_timesteps)

    def rescore_replay(self) -> int:
        """Give the newest stored transitions of the off-policy replay buffer the current
        discriminator's rewards now (see ``rescore``); return how many were rescored."""
        if self.rescorer is None:
            raise RuntimeError("TempoCallback.rescore_replay: built without rescore=..., or learning has not started")
        started = time.perf_counter()
        count = self.rescorer.rescore(self.model.replay_buffer)
        seconds = time.perf_counter() - started
        self.rescore_stats = {
            "calls": self.rescore_stats["calls"] + 1,
            "transitions": self.rescore_stats["transitions"] + count,
            "seconds": self.rescore_stats["seconds"] + seconds,
        }
        self.logger.record("tempo/rescored", count)
        self.logger.record("tempo/rescore_s", seconds)
        return count

    def finish_training(self) -> None:
        """Wait for background discriminator updates (if any), take their stats and log their rows
        (and for any scoring of the rollout in the background: what comes next may change the weights)."""
        if self.trainer is None:
            return
        self.recorder.wait_scoring()
        started = self.trainer.finish()
        if started is not None:
            self._flush_logs(up_to_step=started)

    def score_rollout(self) -> dict[str, np.ndarray]:
        """Score every window of the current rollout: ``"d"``, ``"d/<level>"``, ... each ``(n_steps, n_envs)``."""
        return self.recorder.score(self.discriminator, self.score_dtype)

    def rollout_windows(self, env_index: int, start: int = 0, stop: int | None = None) -> np.ndarray:
        """Return the ``(steps, max_window, state_size)`` windows ending at rollout steps ``start:stop`` of one env."""
        return self.recorder.windows(env_index, start, stop)

    def rollout_clip_indices(self, env_index: int, start: int = 0, stop: int | None = None) -> np.ndarray:
        """Return the clip index of the episode each rollout step ``start:stop`` of one env followed."""
        return self.recorder.sequence(env_index, start, stop)[2]

    def save(self, path: str | os.PathLike, inference_only: bool = False, weights_dtype: str | None = None) -> Path:
        """Write the discriminator, its normalisers, the optimiser (and the buffer if ``save_buffer``) atomically;
        a folder gets ``tempo.pt``. Return the file written.

        :param inference_only: write only the weights and normalisers (about a third of the
            size: no Adam moments, no buffer), enough to score and evaluate but not to resume.
        :param weights_dtype: with ``inference_only``, store the weights as ``"float16"`` or
            ``"bfloat16"`` (half again); ``None`` keeps float32.
        """
        if weights_dtype is not None and not inference_only:
            raise ValueError("weights_dtype: only with inference_only=True (a file to resume from keeps full precision)")
        trainer = self._trainer("save")
        self.finish_training()
        if inference_only:
            return save_inference_state(path, trainer, self.config, self.motion_type, self.control_dt, weights_dtype)
        return save_training_state(path, trainer, self.config, self.motion_type, self.control_dt, self.save_buffer)

    def load(self, path: str | os.PathLike, use_file_config: bool = False, reweight_levels: bool = False) -> None:
        """Restore a :meth:`save` file (also of older versions) written for the same discriminator
        and configuration; a ``ValueError`` names what differs, and nothing is replaced when any
        part does not fit (call it before ``learn``).

        :param use_file_config: take the file's configuration (``disc_lr``, ``disc_batch_size``,
            ``replay_capacity``, ``warm_start``...) instead of refusing a file saved with other
            settings; :attr:`config` then is the file's. The discriminator and reward fields must match.
        :param reweight_levels: train on under this callback's level weights (same levels and
            windows, other weights, e.g. a run forked to weigh the global level more) instead of
            refusing a file saved with other weights.
        """
        trainer = self._trainer("load")
        self.finish_training()
        before = self.config
        self.config = load_training_state(path, trainer, use_file_config, reweight_levels)
        if self.config is not before:
            if self.discriminator_updates == before.disc_updates:  # it followed the config, not an argument
                self.discriminator_updates = trainer.updates = self.config.disc_updates
            self.score_dtype = resolve_score_dtype(self.config.score_dtype, self.device)
