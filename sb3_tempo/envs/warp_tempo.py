"""``TempoWarpRecorder``: :class:`~sb3_tempo.wrapper.TempoRewardWrapper`'s recording for a
:class:`~sb3_tempo.envs.warp_humanoid.CMUHumanoidWarpVecEnv`, batched on its device.

    venv = TempoWarpRecorder(CMUHumanoidWarpVecEnv("run", n_envs=4096), config="run4")
    model = TempoPPO("MlpPolicy", venv)
    model.learn(10**8, callback=TempoCallback(venv))

Every world's last ``max_window`` states live in one device tensor (:meth:`windows`); each step
rolls them with the step's states, and worlds whose episode began get the reference rows before
their reset time plus the reset state, computed for all of them at once.

Each step is kept as one :class:`WarpStepBatch` of device tensors (:meth:`last_step_batch`):
what :class:`~sb3_tempo.training.TempoCallback` reads on its device path
(:mod:`sb3_tempo.training.device_rollout`, chosen automatically for on-policy algorithms), with
no per-env info keys (:attr:`TempoWarpRecorder.write_infos` is then ``False``). With
``write_infos`` the infos also carry what ``TempoRewardWrapper`` puts there (``tempo/state``,
``tempo/env_reward``, ``tempo/clip_index``, ``tempo/episode_history`` on an episode's first step,
``tempo/nonfinite_state``), built from one host copy of the batched states, for the info-dict
consumers (off-policy relabelling, :class:`~sb3_tempo.wrapper.TempoVecRewardWrapper`);
``env_method("tempo_spec")`` and ``env_method("tempo_history")`` answer as the gymnasium
wrapper's methods do.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np
import torch
from stable_baselines3.common.vec_env import VecEnv, VecEnvWrapper
from stable_baselines3.common.vec_env.base_vec_env import VecEnvIndices, VecEnvObs, VecEnvStepReturn

from sb3_tempo.configs import TempoConfig, get_config
from sb3_tempo.discriminators.builder import clip_windows
from sb3_tempo.envs.batched_core import BatchedHumanoidVecEnv
from sb3_tempo.rewards import combine_rewards
from sb3_tempo.wrapper import PLACEHOLDER_REWARD, check_window_fits


@dataclasses.dataclass(frozen=True)
class WarpStepBatch:
    """One vectorised step as :class:`TempoWarpRecorder` recorded it, all tensors on its device
    (fresh tensors each step: a consumer may keep them).

    :param states: ``(n_envs, state_size)`` float32 the states after the step (the last finite
        frame where the simulation diverged), what ``info["tempo/state"]`` holds.
    :param env_rewards: ``(n_envs,)`` float32 the wrapped env's own rewards.
    :param clip_indices: ``(n_envs,)`` int64 the clip of the episode each step belonged to.
    :param episode_starts: ``(n_envs,)`` bool worlds whose step was their episode's first.
    :param start_worlds: ``(k,)`` int64 those worlds, ascending.
    :param histories: ``(k, max_window, state_size)`` float32 their episodes' histories (reference
        rows before the reset, then the reset state), what ``info["tempo/episode_history"]`` holds.
    :param pose_errors: ``(n_envs,)`` float64 each world's ``pose_error`` after the step.
    :param nonfinite: ``(n_envs,)`` bool worlds whose simulated state was not finite.
    """

    states: torch.Tensor
    env_rewards: torch.Tensor
    clip_indices: torch.Tensor
    episode_starts: torch.Tensor
    start_worlds: torch.Tensor
    histories: torch.Tensor
    pose_errors: torch.Tensor
    nonfinite: torch.Tensor


class TempoWarpRecorder(VecEnvWrapper):
    """Record the states a Tempo-Match discriminator judges, for all worlds of a warp VecEnv at once.

    Its step rewards are placeholders (``0.0``) that :class:`~sb3_tempo.training.TempoCallback`
    replaces (or a :class:`~sb3_tempo.wrapper.TempoVecRewardWrapper` around it scores); the
    env's own reward is in ``info["tempo/env_reward"]``.

    :param venv: a :class:`CMUHumanoidWarpVecEnv` (directly, or under VecEnv wrappers that keep its worlds).
    :param config: a :class:`TempoConfig` or a config name (default ``"run4"``): each clip's window and the reward weights.
    :param task_weight: weight of the env's own reward (default: the config's).
    :param style_weight: weight of the style reward (default: the config's).
    :param reward_transform: how D becomes a reward (default: the config's).
    :param write_infos: also put the per-env ``tempo/*`` keys into the infos (see the module
        docstring); ``TempoCallback`` sets :attr:`write_infos` for the path it takes.
    """

    def __init__(
        self,
        venv: VecEnv,
        config: TempoConfig | str = "run4",
        task_weight: float | None = None,
        style_weight: float | None = None,
        reward_transform: str | None = None,
        write_infos: bool = True,
    ) -> None:
        super().__init__(venv)
        base = venv.unwrapped
        if not isinstance(base, BatchedHumanoidVecEnv):
            raise TypeError(
                f"venv: expected a CMUHumanoidVecEnv or CMUHumanoidWarpVecEnv, got {type(base).__name__}; "
                "wrap gymnasium envs with TempoRewardWrapper instead"
            )
        self.base: BatchedHumanoidVecEnv = base
        overrides = {
            key: value
            for key, value in (("task_weight", task_weight), ("style_weight", style_weight), ("reward_transform", reward_transform))
            if value is not None
        }
        self.config: TempoConfig = get_config(config).replace(**overrides) if overrides else get_config(config)
        self.character = base.character
        self.control_dt = float(base.control_dt)
        self.motion_library = base.motion_library
        #: Frames of history each clip's windows need.
        self.clip_windows: list[int] = [int(w) for w in clip_windows(self.config, self.motion_library.clips, 1.0 / self.control_dt)]
        for clip, window in zip(self.motion_library.clips, self.clip_windows):
            check_window_fits(clip, window, self.control_dt)
        self.max_window: int = max(self.clip_windows)
        n, dev = self.num_envs, base.torch_device
        #: ``(n_envs, max_window, state_size)`` each world's last states, on the device.
        self.histories = torch.zeros((n, self.max_window, self.character.state_size), dtype=torch.float32, device=dev)
        #: Whether each world's next step still sends its episode's history.
        self.pending = torch.zeros(n, dtype=torch.bool, device=dev)
        #: The clip of each world's current episode.
        self.clip_indices = torch.zeros(n, dtype=torch.int64, device=dev)
        #: Whether each step writes the per-env ``tempo/*`` info keys (else only :meth:`last_step_batch`).
        self.write_infos: bool = bool(write_infos)
        self._last_batch: WarpStepBatch | None = None
        self._before = -torch.arange(self.max_window - 1, 0, -1, dtype=torch.float64, device=dev) * self.control_dt

    # ------------------------------------------------------------------ VecEnv API
    def reset(self) -> VecEnvObs:
        obs = self.venv.reset()
        self._start_episodes(torch.arange(self.num_envs, device=self.base.torch_device))
        return obs

    def step_wait(self) -> VecEnvStepReturn:
        obs, env_rewards, dones, infos = self.venv.step_wait()
        base = self.base
        states = base.step_states()
        finite = torch.isfinite(states).all(dim=1)
        # A diverged simulation ends the episode; hold the last finite frame (as TempoRewardWrapper).
        states = torch.where(finite.unsqueeze(1), states, self.histories[:, -1])
        starts = self.pending.clone()
        sent = starts.nonzero().squeeze(1)
        self._last_batch = WarpStepBatch(
            states=states,
            env_rewards=torch.as_tensor(np.asarray(env_rewards, dtype=np.float32), device=base.torch_device),
            clip_indices=base.step_clip_indices.clone(),
            episode_starts=starts,
            start_worlds=sent,
            histories=self.histories[sent],
            pose_errors=base.step_pose_errors.clone(),
            nonfinite=~finite,
        )
        self.histories = torch.cat([self.histories[:, 1:], states.unsqueeze(1)], dim=1)
        self.pending.zero_()
        self.clip_indices = self._last_batch.clip_indices.clone()
        if self.write_infos:
            self._write_infos(infos, env_rewards)
        if np.any(dones):
            self._start_episodes(torch.as_tensor(np.flatnonzero(dones), device=base.torch_device))
        return obs, np.full(self.num_envs, PLACEHOLDER_REWARD, dtype=np.float32), dones, infos

    def _write_infos(self, infos: list[dict[str, Any]], env_rewards: np.ndarray) -> None:
        """Put the last step's ``tempo/*`` keys into each world's info (one host copy of the batch)."""
        batch = self._last_batch
        states_host = batch.states.cpu().numpy()
        nonfinite = batch.nonfinite.cpu().numpy()
        clips = batch.clip_indices.tolist()
        for index, info in enumerate(infos):
            info["tempo/state"] = states_host[index]
            info["tempo/env_reward"] = float(env_rewards[index])
            info["tempo/clip_index"] = clips[index]
            if nonfinite[index]:
                info["tempo/nonfinite_state"] = True
        if len(batch.start_worlds):
            histories = batch.histories.cpu().numpy()
            for row, index in enumerate(batch.start_worlds.tolist()):
                infos[index]["tempo/episode_history"] = histories[row]

    def last_step_batch(self) -> WarpStepBatch:
        """The last step's :class:`WarpStepBatch` (device tensors, no host copy)."""
        if self._last_batch is None:
            raise RuntimeError("last_step_batch: no step recorded yet; call step() first")
        return self._last_batch

    def reset_worlds(self, worlds: torch.Tensor | list[int], **episode: Any) -> torch.Tensor:
        """Start new episodes in ``worlds`` (:meth:`CMUHumanoidWarpVecEnv.reset_worlds`, same keywords)
        and their histories; return their first observations (on the device)."""
        worlds = torch.as_tensor(worlds, dtype=torch.int64, device=self.base.torch_device).reshape(-1)
        first = self.base.reset_worlds(worlds, **episode)
        self._start_episodes(worlds)
        return first

    def _start_episodes(self, worlds: torch.Tensor) -> None:
        """Fill the histories of worlds whose episode just began: reference rows before the reset, then the reset state."""
        base = self.base
        reset_states = base.states()[worlds]
        if self.max_window > 1:
            before = base.reference_states(self._before, worlds).to(torch.float32)
            self.histories[worlds] = torch.cat([before, reset_states.unsqueeze(1)], dim=1)
        else:
            self.histories[worlds] = reset_states.unsqueeze(1)
        self.pending[worlds] = True
        self.clip_indices[worlds] = base.clip_indices[worlds]

    def env_method(self, method_name: str, *method_args: Any, indices: VecEnvIndices = None, **method_kwargs: Any) -> list[Any]:
        """Answer ``tempo_spec`` and ``tempo_history`` per world (as ``TempoRewardWrapper``); pass other methods on."""
        if method_name == "tempo_spec":
            return [self.tempo_spec() for _ in self._indices(indices)]
        if method_name == "tempo_history":  # one host copy for all the asked worlds
            worlds = self._indices(indices)
            histories = self.histories[worlds].cpu().numpy()
            pending, clips = self.pending[worlds].tolist(), self.clip_indices[worlds].tolist()
            return [{"history": histories[i], "pending": pending[i], "clip_index": clips[i]} for i in range(len(worlds))]
        return self.venv.env_method(method_name, *method_args, indices=indices, **method_kwargs)

    def _indices(self, indices: VecEnvIndices) -> list[int]:
        if indices is None:
            return list(range(self.num_envs))
        return [indices] if isinstance(indices, int) else list(indices)

    # ------------------------------------------------------------------ what trainers read
    def windows(self) -> torch.Tensor:
        """``(n_envs, max_window, state_size)`` each world's current window, on the device (a view)."""
        return self.histories

    def combine_rewards(self, env_rewards: np.ndarray, d: np.ndarray) -> np.ndarray:
        """Return ``task_weight * env_rewards + style_weight * style_reward(d)`` (float32)."""
        return combine_rewards(self.config, env_rewards, d)

    def tempo_spec(self) -> dict[str, Any]:
        """What a trainer needs to build a matching discriminator (as :meth:`TempoRewardWrapper.tempo_spec`)."""
        return {
            "config": self.config.to_dict(),
            "character": self.character.name,
            "motion_type": self.base.motion_type,
            "control_dt": self.control_dt,
            "max_window": self.max_window,
            "clip_windows": list(self.clip_windows),
            "clip": self.base.motion_clip,
            "library_clips": list(self.motion_library.clips),
            "library_weights": self.motion_library.weights.tolist(),
            "scores_steps": False,
        }

    def tempo_history(self, index: int) -> dict[str, Any]:
        """One world's current history, whether its next step still sends it, and its episode's clip."""
        return {
            "history": self.histories[index].cpu().numpy().copy(),
            "pending": bool(self.pending[index]),
            "clip_index": int(self.clip_indices[index]),
        }


__all__ = ["TempoWarpRecorder", "WarpStepBatch"]
