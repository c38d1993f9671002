"""``TempoCallback``: trains Tempo-Match's discriminator alongside any SB3 algorithm.

Usage::

    env = TempoRewardWrapper(gym.make("sb3_tempo/CMUHumanoid-Run-v0"))
    model = TempoPPO("MlpPolicy", env)
    model.learn(10_000, callback=TempoCallback(env))

The callback owns the trainable :class:`~sb3_tempo.discriminators.TempoDiscriminator` (in the
main process), its Adam optimiser, a :class:`~sb3_tempo.replay_buffer.PolicyReplayBuffer` of
policy frames and a :class:`~sb3_tempo.motion.MotionLibrary` of reference clips. It reads the
raw simulator states from ``info`` (never the observations, which VecNormalize rescales), so
it works with DummyVecEnv, SubprocVecEnv and VecNormalize alike.

Two reward paths:

* **batched** (on-policy algorithms, the default): the wrappers return placeholder rewards;
  at the end of each rollout the callback scores all ``n_steps × n_envs`` windows in one
  batched pass, writes the rewards into ``model.rollout_buffer`` (keeping SB3's timeout
  bootstrap ``γ·V(terminal_obs)`` that was added to the placeholders during collection) and
  recomputes returns and advantages.
* **per step** (off-policy algorithms, or ``batched=False``): each wrapper scores its own
  steps with a copy of the discriminator; the callback pushes new weights to the wrappers
  after each discriminator update.

Both paths give the same rewards for the same weights and trajectory (up to float32
round-off). A ``Monitor`` outside the wrapper (SB3 adds one when given a bare gymnasium env)
sums the placeholders on the batched path, so ``rollout/ep_rew_mean`` reads 0 there; watch
``tempo/reward_mean`` instead (``make_vec_env`` puts its Monitor inside the wrapper, so
``ep_rew_mean`` shows the env's own reward). Note: with ``VecNormalize(norm_reward=True)`` the batched path writes
*unnormalised* rewards (the style reward ``D`` is already in [0, 1]); use
``norm_reward=False`` or the per-step path if you want VecNormalize to scale them.

Many clips: with envs that draw their episodes from a library of clips
(``CMUHumanoidEnv(motion=["walk", "run"], motion_weights=[3, 1])``) the reference library is
the envs' own (clips and weights), every rollout step and replay episode keeps the index of
the clip its episode follows, and a :class:`~sb3_tempo.multiclip.MultiClipDiscriminator`
(clips with different windows) is trained on reference windows drawn by clip weight and
policy windows of each clip's episodes, each judged by its clip's global net. The logs add
``tempo/clip_<i>_steps`` (the share of the interval's steps that followed clip ``i``) and,
for a MultiClipDiscriminator, ``tempo/clip_<i>_d_ref`` / ``tempo/clip_<i>_d_policy``.
"""

from __future__ import annotations

import os
import threading
import warnings
from pathlib import Path
from typing import Any, Sequence

import gymnasium as gym
import numpy as np
import torch
from stable_baselines3.common.callbacks import BaseCallback, CheckpointCallback
from stable_baselines3.common.logger import HumanOutputFormat, Logger
from stable_baselines3.common.on_policy_algorithm import OnPolicyAlgorithm
from stable_baselines3.common.vec_env import VecEnv, VecNormalize
from stable_baselines3.common.vec_env import unwrap_vec_wrapper

from sb3_tempo.configs import TempoConfig, get_config
from sb3_tempo.discriminators import TempoDiscriminator, resolve_score_dtype
from sb3_tempo.humanoid import STATE_SIZE
from sb3_tempo.motion import MotionClip, MotionLibrary, load_motion
from sb3_tempo.multiclip import build_discriminator_from_config, is_multiclip
from sb3_tempo.replay_buffer import PolicyReplayBuffer
from sb3_tempo.wrapper import check_window_fits, combine_rewards, find_tempo_wrapper

CHECKPOINT_FORMAT = "sb3_tempo.TempoCallback/1"
#: Keys written to SB3's logger every ``log_interval`` steps.
LOG_KEYS: tuple[str, ...] = (
    "tempo/disc_loss",
    "tempo/d_ref",
    "tempo/d_policy",
    "tempo/accuracy",
    "tempo/reward_mean",
    "tempo/pose_error",
    "tempo/buffer_size",
)
_SCORE_CHUNK = 1024
_FILE_FORMATS = ("tensorboard", "csv", "json")


def level_log_keys(level_names: Sequence[str]) -> list[str]:
    """Return the per-level keys logged for ``level_names``: ``tempo/d_<name>_ref``, ``tempo/d_<name>_policy``
    and ``tempo/weight_<name>`` (the level's weight in ``D``)."""
    keys = [f"tempo/d_{name}_{side}" for name in level_names for side in ("ref", "policy")]
    return keys + [f"tempo/weight_{name}" for name in level_names]


class TempoCallback(BaseCallback):
    """Train a Tempo-Match (or baseline AMP) discriminator while an SB3 algorithm learns.

    :param env: the training env: a :class:`~sb3_tempo.wrapper.TempoRewardWrapper`-wrapped
        gymnasium env, or a VecEnv (VecNormalize, DummyVecEnv, SubprocVecEnv) whose envs are.
        ``None``: taken from the model when learning starts (for tools such as rl-zoo3 that
        create callbacks without an env); :meth:`save`/:meth:`load` need it first.
    :param config: the configuration (default: the wrappers' own, which must then all agree).
    :param discriminator_updates: discriminator updates (batch ``config.disc_batch_size``)
        each time it trains (default: ``config.disc_updates``).
    :param batched: on-policy algorithms score whole rollouts here in one pass (``True``) or
        let the wrappers score each step (``False``). Off-policy algorithms always use the
        per-step path.
    :param disc_train_freq: train the discriminator every this many env steps; ``None``: after
        each rollout (on-policy) or every 1000 steps (off-policy).
    :param motions: reference clips for the discriminator (names, paths or clips); default:
        the envs' own clip. Must contain the envs' motion type. Envs with several clips
        always use their own library (pass ``None``).
    :param device: torch device of the discriminator.
    :param seed: seed of the sampling generator (default: random).
    :param save_buffer: include the policy replay buffer in :meth:`save` files.
    :param log_interval: record metrics every this many env steps (the paper: 100).
    :param background_training: on the batched path, run each rollout's discriminator updates
        in a background thread while SB3 trains the policy and collects the next rollout
        (their batches are drawn first, so the result is the same as training in line; the
        updates are joined before the next rollout is scored). Uses a second CPU core or
        overlaps with the GPU; ``False`` trains in line.
    :param verbose: 0 silent, 1 prints the scoring precision and when the discriminator starts training.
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
        save_buffer: bool = False,
        log_interval: int = 100,
        background_training: bool = True,
        verbose: int = 0,
    ) -> None:
        super().__init__(verbose)
        self.background_training = bool(background_training)
        self._pending_training: _BackgroundUpdates | None = None
        self._options: dict[str, Any] = dict(
            config=config,
            discriminator_updates=discriminator_updates,
            batched=batched,
            disc_train_freq=disc_train_freq,
            motions=motions,
            device=device,
            seed=seed,
            save_buffer=save_buffer,
            log_interval=log_interval,
        )
        #: One row per ``log_interval`` mark: ``{"step": int, "tempo/disc_loss": float, ...}``,
        #: the values written to SB3's logger (kept in memory for scripts and studies).
        self.history: list[dict[str, float]] = []
        self._built = False
        if env is not None:
            self._build(env, **self._options)

    @property
    def built(self) -> bool:
        """Whether the discriminator, buffer and library exist (after ``env`` is known)."""
        return self._built

    def _build(
        self,
        env: gym.Env | VecEnv,
        config: TempoConfig | str | None,
        discriminator_updates: int | None,
        batched: bool,
        disc_train_freq: int | None,
        motions: Sequence[str | os.PathLike | MotionClip] | None,
        device: str | torch.device,
        seed: int | None,
        save_buffer: bool,
        log_interval: int,
    ) -> None:
        """Create the discriminator, optimiser, replay buffer and reference library for ``env``."""
        specs = _env_specs(env)
        spec = specs[0]
        for index, other in enumerate(specs[1:], start=1):
            for key in ("motion_type", "control_dt", "discriminator", "config", "library_weights"):
                if other.get(key) != spec.get(key):
                    raise ValueError(
                        f"env: env {index} has {key}={other.get(key)!r} but env 0 has {spec.get(key)!r}; "
                        "all envs of one TempoCallback must share the motion, control rate and configuration"
                    )
        wrapper_config = TempoConfig.from_dict(spec["config"])
        self.config: TempoConfig = wrapper_config if config is None else get_config(config)
        for field in ("task_weight", "style_weight", "reward_transform"):
            if getattr(self.config, field) != getattr(wrapper_config, field):
                raise ValueError(
                    f"config: {field}={getattr(self.config, field)!r} but the env's TempoRewardWrapper uses "
                    f"{getattr(wrapper_config, field)!r}; both reward paths must combine rewards alike"
                )
        self.motion_type: str = spec["motion_type"]
        self.control_dt: float = float(spec["control_dt"])
        self.n_envs: int = len(specs)
        env_clips = list(spec.get("library_clips", [spec["clip"]]))
        #: Whether the envs draw their episodes from several clips.
        self.multi_clip: bool = len(env_clips) > 1
        if self.multi_clip:
            self.discriminator = self.config.build_library_discriminator(env_clips, 1.0 / self.control_dt).to(device)
        else:
            self.discriminator: TempoDiscriminator = self.config.build_discriminator(
                self.motion_type, clip=spec["clip"], control_freq=1.0 / self.control_dt
            ).to(device)
        if self.discriminator.config() != spec["discriminator"]:
            raise ValueError(
                f"config: {self.config.name} builds a discriminator {self.discriminator.config()} but the env's "
                f"TempoRewardWrapper has {spec['discriminator']}; wrap the env with the same config"
            )
        self.discriminator.eval()
        self.max_window: int = self.discriminator.max_window
        if self.multi_clip:
            if motions is not None:
                raise ValueError(
                    "motions: the envs draw their episodes from several clips, and each window is judged against "
                    "its episode's clip: the reference library is the envs' own; pass motions=None"
                )
            self.library: MotionLibrary = MotionLibrary(env_clips, spec["library_weights"])
        else:
            self.library = _reference_library(motions, spec["clip"], self.motion_type)
        self._multiclip_discriminator = is_multiclip(self.discriminator)
        for index, clip in enumerate(self.library.clips):
            window = self.discriminator.clip_windows[index] if self._multiclip_discriminator else self.max_window
            check_window_fits(clip, window, self.control_dt)
        self.optimizer = _adam(self.discriminator, self.config.disc_lr)
        self.replay = PolicyReplayBuffer(
            capacity=max(self.config.replay_capacity, self.max_window * self.n_envs),
            max_window=self.max_window,
            n_envs=self.n_envs,
            warm_start=self.config.warm_start,
        )
        updates = self.config.disc_updates if discriminator_updates is None else int(discriminator_updates)
        if updates < 0:
            raise ValueError(f"discriminator_updates: expected a non-negative int, got {discriminator_updates!r}")
        if log_interval < 1:
            raise ValueError(f"log_interval: expected a positive number of steps, got {log_interval!r}")
        if disc_train_freq is not None and disc_train_freq < 1:
            raise ValueError(f"disc_train_freq: expected a positive number of steps or None, got {disc_train_freq!r}")
        self.discriminator_updates = updates
        self.batched_requested = bool(batched)
        self.disc_train_freq = disc_train_freq
        self.device = torch.device(device)
        #: The precision the batched path scores rollouts in: ``config.score_dtype`` resolved
        #: for ``device`` (``"auto"`` becomes ``"bfloat16"`` or ``"float32"``).
        self.score_dtype: str = resolve_score_dtype(self.config.score_dtype, self.device)
        self.save_buffer = bool(save_buffer)
        self.log_interval = int(log_interval)
        self.rng = np.random.default_rng(seed)
        self.batched = False  # decided at training start from the algorithm
        self.disc_updates_done = 0
        self.last_stats: dict[str, float] = {}
        self._last_train_step = 0
        self._next_log_step = self.log_interval
        self._file_logger: Logger | None = None
        self._pending: list[dict[str, Any]] = []  # per-step records not yet logged
        self._reset_rollout_storage()
        self._history = np.zeros((self.n_envs, self.max_window, STATE_SIZE), dtype=np.float32)
        self._episode_clip = np.zeros(self.n_envs, dtype=np.int64)  # each env's current episode's clip
        self._built = True

    def _require_built(self, what: str) -> None:
        if not self._built:
            raise RuntimeError(
                f"TempoCallback.{what}: the callback has no env yet; pass TempoCallback(env) or call it after "
                "model.learn() has started"
            )

    # ------------------------------------------------------------------ SB3 hooks
    def _init_callback(self) -> None:
        env = self.training_env
        if not self._built:  # created without an env (e.g. by rl-zoo3): use the model's
            self._build(env, **self._options)
        if env.num_envs != self.n_envs:
            raise ValueError(
                f"env: the model's env has {env.num_envs} envs but TempoCallback was built for {self.n_envs}; "
                "pass the same (vectorised) env to the model and the callback"
            )
        self.batched = self.batched_requested and isinstance(self.model, OnPolicyAlgorithm)
        if self.batched and self.verbose >= 1:
            print(f"TempoCallback: batched rollout scoring in {self.score_dtype} (score_dtype={self.config.score_dtype!r})")
        normalizer = unwrap_vec_wrapper(env, VecNormalize)
        if self.batched and isinstance(normalizer, VecNormalize) and normalizer.norm_reward:
            warnings.warn(
                "TempoCallback: VecNormalize(norm_reward=True) does not see the batched style rewards (they are "
                "written after collection, unnormalised); use norm_reward=False or TempoCallback(batched=False)",
                stacklevel=2,
            )

    def _on_training_start(self) -> None:
        env = self.training_env
        env.env_method("set_per_step", not self.batched)
        if not self.batched:
            self.push_discriminator()
        for index, current in enumerate(env.env_method("tempo_history")):
            history = np.asarray(current["history"], dtype=np.float32)
            self._history[index] = history
            self._episode_clip[index] = int(current.get("clip_index", 0))
            if not current["pending"]:  # mid-episode: the next step will not send the history
                self.replay.start_episode(index, history, clip_index=int(self._episode_clip[index]))
        self._last_train_step = self.num_timesteps
        self._next_log_step = (self.num_timesteps // self.log_interval + 1) * self.log_interval
        self._pending = []  # a new learn() may restart the step count

    def _on_rollout_start(self) -> None:
        self._reset_rollout_storage()
        for index in range(self.n_envs):
            self._frames[index].append(self._history[index])
            self._frame_count[index] = self.max_window

    def _on_step(self) -> bool:
        infos = self.locals["infos"]
        rewards = np.asarray(self.locals["rewards"], dtype=np.float32).copy()  # before SB3 adds the bootstrap
        states = np.empty((self.n_envs, STATE_SIZE), dtype=np.float32)
        ends = np.empty(self.n_envs, dtype=np.int64)
        env_rewards = np.empty(self.n_envs, dtype=np.float32)
        pose_errors = np.full(self.n_envs, np.nan, dtype=np.float32)
        style = np.full(self.n_envs, np.nan, dtype=np.float32)
        for index, info in enumerate(infos):
            if "tempo/state" not in info:
                raise KeyError(f"info: env {index} sent no 'tempo/state'; is it wrapped with TempoRewardWrapper?")
            self._episode_clip[index] = int(info.get("tempo/clip_index", self._episode_clip[index]))
            history = info.get("tempo/episode_history")
            if history is not None:
                self.replay.start_episode(index, history, clip_index=int(self._episode_clip[index]))
                self._frames[index].append(history)
                self._frame_count[index] += len(history)
            states[index] = info["tempo/state"]
            self._frames[index].append(states[index : index + 1])
            ends[index] = self._frame_count[index]
            self._frame_count[index] += 1
            env_rewards[index] = info.get("tempo/env_reward", np.nan)
            pose_errors[index] = info.get("pose_error", np.nan)
            style[index] = info.get("tempo/reward", np.nan)
        self.replay.add(states)
        self._rollout_placeholders.append(rewards)
        self._rollout_ends.append(ends)
        self._rollout_env_rewards.append(env_rewards)
        self._rollout_clips.append(self._episode_clip.copy())
        record: dict[str, Any] = {"step": self.num_timesteps, "reward": style, "pose_error": pose_errors}
        if self.multi_clip:
            record["clip"] = self._episode_clip.copy()
        if self.num_timesteps >= self._next_log_step:  # a log mark: this record closes a row
            record["buffer_size"] = len(self.replay)
            self._next_log_step = (self.num_timesteps // self.log_interval + 1) * self.log_interval
        self._pending.append(record)
        self._rollout_records.append(record)
        return True

    def _on_rollout_end(self) -> None:
        self.finish_training()  # the updates started after the last rollout score this one
        self._history = np.stack([np.concatenate(frames)[-self.max_window :] for frames in self._frames])
        if self.batched and self._rollout_ends:
            self._write_batched_rewards()
        freq = self.disc_train_freq
        if freq is None:
            freq = 1 if isinstance(self.model, OnPolicyAlgorithm) else 1000
        if self.num_timesteps - self._last_train_step >= freq:
            self._last_train_step = self.num_timesteps
            if self.batched and self.background_training and self._start_background_training():
                return  # this rollout's rows are logged once its updates finish
            self.train_discriminator()
        self._flush_logs()

    def _on_training_end(self) -> None:
        self.finish_training()
        self._flush_logs()

    # ------------------------------------------------------------------ batched rewards
    def _reset_rollout_storage(self) -> None:
        self._frames: list[list[np.ndarray]] = [[] for _ in range(self.n_envs)]
        self._frame_count = np.zeros(self.n_envs, dtype=np.int64)
        self._rollout_ends: list[np.ndarray] = []
        self._rollout_placeholders: list[np.ndarray] = []
        self._rollout_env_rewards: list[np.ndarray] = []
        self._rollout_clips: list[np.ndarray] = []  # (n_envs,) clip index of each step's episode
        self._rollout_records: list[dict[str, Any]] = []

    def rollout_windows(self, env_index: int, start: int = 0, stop: int | None = None) -> np.ndarray:
        """Return the ``(steps, max_window, 125)`` windows ending at rollout steps ``start:stop`` of one env.

        Window ``t`` is the state history the env's wrapper scored at step ``t``: the episode's
        reference-filled start rows, then the states after each step.
        """
        frames = np.concatenate(self._frames[env_index])
        ends = np.array([e[env_index] for e in self._rollout_ends[start:stop]], dtype=np.int64)
        offsets = np.arange(self.max_window) - (self.max_window - 1)
        return frames[ends[:, None] + offsets[None, :]]

    def rollout_clip_indices(self, env_index: int, start: int = 0, stop: int | None = None) -> np.ndarray:
        """Return the clip index of the episode each rollout step ``start:stop`` of one env followed."""
        return np.array([c[env_index] for c in self._rollout_clips[start:stop]], dtype=np.int64)

    def score_rollout(self) -> dict[str, np.ndarray]:
        """Score every window of the current rollout: ``"d"`` and ``"d/<level>"``, each ``(n_steps, n_envs)``.

        Each env's frames go to the discriminator's ``score_sequence`` with the ends of its
        windows; with a :class:`~sb3_tempo.multiclip.MultiClipDiscriminator` each window is
        judged against its episode's clip.
        """
        n_steps = len(self._rollout_ends)
        outputs: dict[str, np.ndarray] = {}
        for env_index in range(self.n_envs):
            # The env's frames once: each frame's features are computed once for all its windows.
            frames = np.concatenate(self._frames[env_index])
            ends = np.array([e[env_index] for e in self._rollout_ends], dtype=np.int64)
            clips = {"clip_indices": self.rollout_clip_indices(env_index)} if self._multiclip_discriminator else {}
            scores = self.discriminator.score_sequence(frames, ends, batch_size=_SCORE_CHUNK, dtype=self.score_dtype, **clips)
            for key, value in scores.items():
                outputs.setdefault(key, np.empty((n_steps, self.n_envs), dtype=np.float32))[:, env_index] = value
        return outputs

    def _write_batched_rewards(self) -> None:
        buffer = self.model.rollout_buffer
        n_steps = len(self._rollout_ends)
        if n_steps != buffer.buffer_size or not buffer.full:
            raise RuntimeError(
                f"TempoCallback: saw {n_steps} steps but the rollout buffer holds {buffer.buffer_size}; "
                "was the callback attached to another model's learn()?"
            )
        d = self.score_rollout()["d"]
        rewards = combine_rewards(self.config, np.stack(self._rollout_env_rewards), d)
        # The buffer holds placeholder + (γ·V(terminal_obs) on timeouts): keep that bootstrap.
        bootstrap = buffer.rewards - np.stack(self._rollout_placeholders)
        buffer.rewards[:] = rewards + bootstrap
        buffer.compute_returns_and_advantage(last_values=self.locals["values"], dones=self.locals["dones"])
        for step, record in enumerate(self._rollout_records):
            record["reward"] = rewards[step]

    # ------------------------------------------------------------------ discriminator
    def train_discriminator(self, updates: int | None = None) -> dict[str, float]:
        """Run ``updates`` discriminator updates if the replay buffer is warm; return the mean stats.

        Each update draws ``disc_batch_size`` reference windows from the library and as many
        policy windows from the buffer, updates the input normalisers on both and takes one
        Adam step on the BCE loss. Afterwards per-step wrappers get the new weights.
        """
        self.finish_training()
        batches = self._draw_training_batches(updates)
        if batches is None:
            self.last_stats = self._evaluate_stats()
            return self.last_stats
        self._training_done(self._run_updates(batches), len(batches))
        return self.last_stats

    def finish_training(self) -> None:
        """Wait for background discriminator updates (if any), take their stats and log their rows."""
        job, self._pending_training = self._pending_training, None
        if job is not None:
            self._training_done(job.result(), job.updates)
            self._flush_logs(up_to_step=job.started_at_step)

    def _start_background_training(self) -> bool:
        """Start this rollout's updates in a thread; ``False`` when there is nothing to train yet."""
        batches = self._draw_training_batches(None)
        if batches is None:
            return False
        self._pending_training = _BackgroundUpdates(self._run_updates, batches, self.num_timesteps)
        return True

    def _draw_training_batches(self, updates: int | None) -> list[tuple[torch.Tensor, ...]] | None:
        """The (reference, policy) batches of ``updates`` updates, or ``None`` before the warm start."""
        updates = self.discriminator_updates if updates is None else int(updates)
        if updates == 0 or not self.replay.ready:
            return None
        if self.disc_updates_done == 0 and self.verbose >= 1:
            print(f"TempoCallback: discriminator training starts at {self.num_timesteps} steps")
        return [self._sample_batches(self.config.disc_batch_size) for _ in range(updates)]

    def _run_updates(self, batches: list[tuple[torch.Tensor, ...]]) -> dict[str, float]:
        """Normaliser update + one Adam step on the BCE loss per batch; return the mean stats.

        A batch is ``(ref, policy)``, or ``(ref, policy, ref_clips, policy_clips)`` for a
        MultiClipDiscriminator. A statistic is averaged over the batches that report it (a
        clip's ``clip_<i>_d_*`` only where the batch holds that clip).
        """
        totals: dict[str, float] = {}
        counts: dict[str, int] = {}
        self.discriminator.train()
        for batch in batches:
            loss, stats = self._batch_loss(batch, update_normalizers=True)
            self.optimizer.zero_grad(set_to_none=True)
            loss.backward()
            self.optimizer.step()
            for key, value in stats.items():
                totals[key] = totals.get(key, 0.0) + value
                counts[key] = counts.get(key, 0) + 1
        self.discriminator.eval()
        return {key: value / counts[key] for key, value in totals.items()}

    def _batch_loss(self, batch: tuple[torch.Tensor, ...], update_normalizers: bool) -> tuple[torch.Tensor, dict[str, float]]:
        if self._multiclip_discriminator:
            ref, policy, ref_clips, policy_clips = batch
            if update_normalizers:
                self.discriminator.update_normalizers(torch.cat([ref, policy]), np.concatenate([ref_clips, policy_clips]))
            return self.discriminator.loss(ref, policy, ref_clips, policy_clips)
        ref, policy = batch
        if update_normalizers:
            self.discriminator.update_normalizers(ref, policy)
        return self.discriminator.loss(ref, policy)

    def _training_done(self, stats: dict[str, float], updates: int) -> None:
        self.disc_updates_done += updates
        self.last_stats = stats
        if not self.batched:
            self.push_discriminator()

    def _sample_batches(self, batch: int) -> tuple[torch.Tensor, ...]:
        """Reference windows (clips by weight) and policy windows; with their clip indices for a MultiClipDiscriminator."""
        ref_clips, ref = self.library.sample_windows(batch, self.max_window, self.control_dt, self.rng)
        if not self._multiclip_discriminator:
            policy = self.replay.sample_windows(batch, self.rng)
            return torch.as_tensor(ref, device=self.device), torch.as_tensor(policy, device=self.device)
        policy, policy_clips = self.replay.sample_windows(batch, self.rng, return_clip_indices=True)
        return (
            torch.as_tensor(ref, device=self.device),
            torch.as_tensor(policy, device=self.device),
            np.asarray(ref_clips, dtype=np.int64),
            policy_clips,
        )

    def _evaluate_stats(self) -> dict[str, float]:
        """Discriminator statistics on one batch, without training (before warm start)."""
        if len(self.replay) == 0:
            return {}
        batch = self._sample_batches(self.config.disc_batch_size)
        with torch.no_grad():
            _, stats = self._batch_loss(batch, update_normalizers=False)
        return stats

    def push_discriminator(self) -> None:
        """Copy the discriminator's weights and normalisers into every env's wrapper (once attached to a model)."""
        if getattr(self, "model", None) is None:
            return
        state = {key: value.detach().cpu() for key, value in self.discriminator.state_dict().items()}
        self.training_env.env_method("load_discriminator_state", state)

    # ------------------------------------------------------------------ logging
    def _flush_logs(self, up_to_step: int | None = None) -> None:
        """Write one row per ``log_interval`` mark reached (up to ``up_to_step``), aggregating the steps since the last row."""
        while True:
            cut = next((i for i, r in enumerate(self._pending) if "buffer_size" in r), None)
            if cut is None or (up_to_step is not None and self._pending[cut]["step"] > up_to_step):
                return
            records, self._pending = self._pending[: cut + 1], self._pending[cut + 1 :]
            self._write_row(self._row(records), records[-1]["step"])

    def _row(self, records: list[dict[str, Any]]) -> dict[str, float]:
        stats = self.last_stats
        nan = float("nan")
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)  # all-NaN means are NaN
            values = {
                "tempo/disc_loss": stats.get("disc_loss", nan),
                "tempo/d_ref": stats.get("d_ref", nan),
                "tempo/d_policy": stats.get("d_policy", nan),
                "tempo/accuracy": stats.get("accuracy", nan),
                "tempo/reward_mean": float(np.nanmean(np.concatenate([r["reward"] for r in records]))),
                "tempo/pose_error": float(np.nanmean(np.concatenate([r["pose_error"] for r in records]))),
                "tempo/buffer_size": float(records[-1]["buffer_size"]),
            }
        for name, weight in zip(self.discriminator.level_names, self.discriminator.current_weights()):
            for side in ("ref", "policy"):
                values[f"tempo/d_{name}_{side}"] = stats.get(f"d_{name}_{side}", nan)
            values[f"tempo/weight_{name}"] = weight  # the weights the next rewards use
        if self.multi_clip:
            clips = np.concatenate([r["clip"] for r in records if "clip" in r])
            for index in range(len(self.library)):
                values[f"tempo/clip_{index}_steps"] = float(np.mean(clips == index)) if clips.size else nan
                if self._multiclip_discriminator:
                    for side in ("ref", "policy"):
                        values[f"tempo/clip_{index}_d_{side}"] = stats.get(f"clip_{index}_d_{side}", nan)
        return values

    def _write_row(self, values: dict[str, float], step: int) -> None:
        self.history.append({"step": int(step), **{key: float(value) for key, value in values.items()}})
        # Rows go to the file outputs (CSV/JSON/TensorBoard) at their own step; the latest
        # values also join SB3's next console table.
        logger = self._get_file_logger()
        for key, value in values.items():
            self.logger.record(key, value, exclude=_FILE_FORMATS)
            if logger is not None:
                logger.record(key, value)
        if logger is not None:
            logger.dump(step)

    def _get_file_logger(self) -> Logger | None:
        if self._file_logger is None or self._file_logger.output_formats != self._file_formats():
            formats = self._file_formats()
            self._file_logger = Logger(self.logger.get_dir(), formats) if formats else None
        return self._file_logger

    def _file_formats(self) -> list[Any]:
        return [f for f in self.logger.output_formats if not isinstance(f, HumanOutputFormat)]

    # ------------------------------------------------------------------ saving
    def save(self, path: str | os.PathLike) -> Path:
        """Write the discriminator, its normalisers, the optimiser (and the buffer if ``save_buffer``).

        The write is atomic (temporary file + ``os.replace``). ``path`` may be a folder, which
        gets ``tempo.pt``.

        :return: the file written.
        """
        self._require_built("save")
        self.finish_training()
        path = Path(path)
        if path.is_dir():
            path = path / "tempo.pt"
        path.parent.mkdir(parents=True, exist_ok=True)
        payload: dict[str, Any] = {
            "format": CHECKPOINT_FORMAT,
            "config": self.config.to_dict(),
            "motion_type": self.motion_type,
            "control_dt": self.control_dt,
            "discriminator_config": self.discriminator.config(),
            "discriminator": self.discriminator.state_dict(),
            "optimizer": self.optimizer.state_dict(),
            "disc_updates_done": self.disc_updates_done,
            "rng": _rng_state_to_tensors(self.rng),
        }
        if self.save_buffer:
            payload["replay_buffer"] = {
                key: torch.from_numpy(value) if isinstance(value, np.ndarray) else value
                for key, value in self.replay.state_dict().items()
            }
        tmp = path.with_name(path.name + ".tmp")
        torch.save(payload, tmp)
        os.replace(tmp, path)
        return path

    def load(self, path: str | os.PathLike) -> None:
        """Restore a :meth:`save` file written for the same configuration and motion.

        Raises a ``ValueError`` naming the mismatch (window, levels, hidden sizes, ...) when
        the file was saved for another configuration.
        """
        self._require_built("load")
        self.finish_training()
        path = Path(path)
        if path.is_dir():
            path = path / "tempo.pt"
        payload = load_tempo_file(path)
        saved = payload["discriminator_config"]
        mine = self.discriminator.config()
        if saved != mine:
            diffs = ", ".join(f"{k}: file {saved.get(k)!r} vs this callback {mine.get(k)!r}" for k in mine if saved.get(k) != mine[k])
            raise ValueError(
                f"{path}: saved for discriminator windows/sizes that do not match ({diffs}); "
                f"the file's config is {payload['config'].get('name')!r} for motion {payload['motion_type']!r}"
            )
        self.discriminator.load_state_dict(payload["discriminator"])
        self.discriminator.eval()
        self.optimizer.load_state_dict(payload["optimizer"])
        self.disc_updates_done = int(payload.get("disc_updates_done", 0))
        if "rng" in payload:
            self.rng.bit_generator.state = _rng_state_from_tensors(payload["rng"])
        if "replay_buffer" in payload:
            buffer_state = {
                key: value.numpy() if isinstance(value, torch.Tensor) else value for key, value in payload["replay_buffer"].items()
            }
            try:
                self.replay.load_state_dict(buffer_state)
            except ValueError as exc:
                raise ValueError(f"{path}: replay buffer: {exc}") from exc
        if not self.batched:
            self.push_discriminator()


class TempoCheckpointCallback(CheckpointCallback):
    """SB3's ``CheckpointCallback`` that also saves the Tempo-Match state beside each model.

    Writes ``<name_prefix>_tempo_<steps>_steps.pt`` next to ``<name_prefix>_<steps>_steps.zip``.
    Resume with ``TempoPPO.load(zip, env)``, ``TempoCallback(env).load(pt)`` and
    ``model.learn(..., reset_num_timesteps=False)``. Place it after the TempoCallback in a
    ``CallbackList``.

    :param tempo_callback: the :class:`TempoCallback` whose state to save.
    :param save_freq: save every this many calls of ``env.step()`` (as ``CheckpointCallback``).
    :param save_path: folder of the checkpoints.
    :param kwargs: forwarded to ``CheckpointCallback`` (``name_prefix``, ``save_vecnormalize``...).
    """

    def __init__(self, tempo_callback: TempoCallback, save_freq: int, save_path: str, **kwargs: Any) -> None:
        super().__init__(save_freq, save_path, **kwargs)
        self.tempo_callback = tempo_callback

    def _on_step(self) -> bool:
        result = super()._on_step()
        if self.n_calls % self.save_freq == 0:
            path = self.tempo_callback.save(self._checkpoint_path("tempo_", extension="pt"))
            if self.verbose >= 2:
                print(f"Saving Tempo-Match state to {path}")
        return result


def load_tempo_file(path: str | os.PathLike) -> dict[str, Any]:
    """Read a :meth:`TempoCallback.save` file; errors name the file and what is wrong with it."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such Tempo-Match state file")
    try:
        payload = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:
        raise ValueError(f"{path}: not a Tempo-Match state file ({exc})") from exc
    if not isinstance(payload, dict) or payload.get("format") != CHECKPOINT_FORMAT:
        raise ValueError(f"{path}: not a Tempo-Match state file (expected format {CHECKPOINT_FORMAT!r})")
    return payload


def load_discriminator(path: str | os.PathLike) -> TempoDiscriminator:
    """Return the trained discriminator stored in a :meth:`TempoCallback.save` file (for evaluation):
    a TempoDiscriminator, or a :class:`~sb3_tempo.multiclip.MultiClipDiscriminator` if it was one."""
    payload = load_tempo_file(path)
    discriminator = build_discriminator_from_config(payload["discriminator_config"])
    discriminator.load_state_dict(payload["discriminator"])
    return discriminator.eval()


# ---------------------------------------------------------------------- helpers
class _BackgroundUpdates:
    """Discriminator updates running in a thread (torch and MuJoCo release the GIL)."""

    def __init__(self, run: Any, batches: list[tuple[torch.Tensor, ...]], started_at_step: int) -> None:
        self.updates = len(batches)
        self.started_at_step = started_at_step
        self._result: dict[str, float] | None = None
        self._error: BaseException | None = None
        self._thread = threading.Thread(target=self._target, args=(run, batches), name="tempo-discriminator", daemon=True)
        self._thread.start()

    def _target(self, run: Any, batches: list[tuple[torch.Tensor, ...]]) -> None:
        try:
            self._result = run(batches)
        except BaseException as exc:  # re-raised in the main thread by result()
            self._error = exc

    def result(self) -> dict[str, float]:
        """Wait for the updates; re-raise their exception, if any."""
        self._thread.join()
        if self._error is not None:
            raise self._error
        assert self._result is not None
        return self._result


def _env_specs(env: gym.Env | VecEnv) -> list[dict[str, Any]]:
    """Return every env's ``tempo_spec()`` (one per sub-env of a VecEnv)."""
    if isinstance(env, VecEnv):
        try:
            return list(env.env_method("tempo_spec"))
        except AttributeError as exc:
            raise ValueError(f"env: its envs are not wrapped with TempoRewardWrapper ({exc})") from exc
    if isinstance(env, gym.Env):
        return [find_tempo_wrapper(env).tempo_spec()]
    raise TypeError(f"env: expected a gymnasium Env or an SB3 VecEnv, got {type(env).__name__}")


def _adam(module: torch.nn.Module, lr: float) -> torch.optim.Adam:
    """Adam with the fused kernel where torch has it (about 5x faster than the default on CPU for 2x1024 nets)."""
    try:
        return torch.optim.Adam(module.parameters(), lr=lr, fused=True)
    except (RuntimeError, TypeError, ValueError):
        return torch.optim.Adam(module.parameters(), lr=lr)


def _reference_library(
    motions: Sequence[str | os.PathLike | MotionClip] | None, env_clip: MotionClip, motion_type: str
) -> MotionLibrary:
    if motions is None:
        return MotionLibrary([env_clip])
    clips = [load_motion(motion) for motion in motions]
    types = sorted({clip.motion_type for clip in clips})
    if motion_type not in types:
        raise ValueError(
            f"motions: the reference library has motion types {types} but the env follows {motion_type!r}; "
            f"add a {motion_type!r} clip"
        )
    return MotionLibrary(clips)


def _rng_state_to_tensors(rng: np.random.Generator) -> dict[str, Any]:
    """Return the generator state with its big integers as strings (safe for ``weights_only`` loading)."""
    state = rng.bit_generator.state
    return {
        "bit_generator": state["bit_generator"],
        "state": {key: str(value) for key, value in state["state"].items()},
        "has_uint32": int(state.get("has_uint32", 0)),
        "uinteger": int(state.get("uinteger", 0)),
    }


def _rng_state_from_tensors(saved: dict[str, Any]) -> dict[str, Any]:
    return {
        "bit_generator": saved["bit_generator"],
        "state": {key: int(value) for key, value in saved["state"].items()},
        "has_uint32": saved["has_uint32"],
        "uinteger": saved["uinteger"],
    }
