"""``TempoRewardWrapper``: replaces an environment's reward with Tempo-Match's style reward.

The wrapper keeps the last ``max_window`` states of the episode (``qpos ++ qvel`` rows read
from ``info["qpos"]``/``info["qvel"]``) and scores that window with its discriminator:
``reward = task_weight * r_env + style_weight * style_reward(D)``. At reset the history is
filled from the reference clip *before* the reset time
(``env.unwrapped.reference_state(-k * dt)``, ``k = max_window - 1 ... 1``) followed by the
reset state, so that the first windows of an episode are well defined.

Two ways to compute the reward:

* per step (``per_step=True``, the default): the wrapper scores each window with its own
  discriminator copy. Works with any algorithm (PPO, SAC, ...) and for evaluation.
* batched (``set_per_step(False)``, done by :class:`sb3_tempo.callback.TempoCallback` for
  on-policy algorithms): the step reward is a placeholder (``0.0``) and the callback scores
  the whole rollout in one pass and writes the rewards into the rollout buffer.

What the wrapper adds to ``info`` on every step:

=============================  ==================================================================
``tempo/env_reward``           the environment's own reward
``tempo/state``                (125,) float32, the state after the step
``tempo/episode_history``      (max_window, 125) float32, only on the FIRST step after a reset:
                               reference rows before the reset + the reset state (reset infos do
                               not reach callbacks through SB3's auto-resetting VecEnvs)
``tempo/clip_index``           the index of the episode's clip in ``env.unwrapped.motion_library``
                               (0 for a single-clip env; also in the reset info)
``tempo/d``                    combined D of the window (per-step path only)
``tempo/d_<level>``            each level's D, e.g. ``tempo/d_local``, ``tempo/d_global``
                               (``tempo/d_amp`` for baseline AMP) (per-step path only)
``tempo/reward``               the reward returned (per-step path only)
=============================  ==================================================================

Many clips: when the env draws its episodes from a library of clips (``motion_library``,
``info["clip_index"]``, see :class:`~sb3_tempo.envs.CMUHumanoidEnv`), the default
discriminator comes from :meth:`TempoConfig.build_library_discriminator
<sb3_tempo.configs.TempoConfig.build_library_discriminator>`: with different clip windows a
:class:`~sb3_tempo.multiclip.MultiClipDiscriminator`, which judges each window with the
global net of the episode's clip. The history then holds the longest clip window.
"""

from __future__ import annotations

from typing import Any, SupportsFloat

import gymnasium as gym
import numpy as np
import torch

from sb3_tempo.configs import TempoConfig, get_config
from sb3_tempo.discriminators import TempoDiscriminator, style_reward
from sb3_tempo.features import pack_states
from sb3_tempo.humanoid import STATE_SIZE
from sb3_tempo.motion import MotionClip, MotionLibrary
from sb3_tempo.multiclip import is_multiclip

PLACEHOLDER_REWARD = 0.0
_REQUIRED_ENV_ATTRIBUTES = ("motion_clip", "motion_type", "control_dt", "reference_state")


def check_window_fits(clip: MotionClip, window: int, dt: float) -> None:
    """Raise a ``ValueError`` naming ``window`` if a non-looping clip is shorter than the window.

    A looping clip extends in time without end, so any window fits; a non-looping clip must
    hold ``window`` frames ``dt`` s apart (``(window - 1) * dt <= duration``).

    :param clip: the reference clip.
    :param window: frames per window (the discriminator's ``max_window``).
    :param dt: seconds between frames (the control step).
    """
    if clip.loop:
        return
    frames = int(np.floor(clip.duration / dt + 1e-9)) + 1
    if window > frames:
        raise ValueError(
            f"window: {window} frames at dt={dt:.4g} s need {(window - 1) * dt:.3f} s of motion, but the "
            f"non-looping clip {clip.source or clip.motion_type!r} lasts {clip.duration:.3f} s ({frames} frames); "
            "use a shorter window or a looping clip"
        )


def combine_rewards(config: TempoConfig, env_rewards: np.ndarray, d: np.ndarray) -> np.ndarray:
    """Return ``task_weight * env_rewards + style_weight * style_reward(d)`` (float32).

    The one formula of both reward paths (per-step wrapper and batched callback).
    """
    style = style_reward(np.asarray(d, dtype=np.float32), config.reward_transform)
    env_rewards = np.asarray(env_rewards, dtype=np.float32)
    return (np.float32(config.task_weight) * env_rewards + np.float32(config.style_weight) * style).astype(np.float32)


def find_tempo_wrapper(env: gym.Env) -> "TempoRewardWrapper":
    """Return the outermost :class:`TempoRewardWrapper` in a chain of gymnasium wrappers."""
    current: Any = env
    while current is not None:
        if isinstance(current, TempoRewardWrapper):
            return current
        current = getattr(current, "env", None)
    raise ValueError(f"env: no TempoRewardWrapper found in {env}; wrap the env with TempoRewardWrapper(env)")


class TempoRewardWrapper(gym.Wrapper):
    """Reward an agent for moving like the reference clip, as judged by a Tempo-Match discriminator.

    The wrapped env must provide (see :class:`sb3_tempo.envs.CMUHumanoidEnv`):
    ``info["qpos"]``/``info["qvel"]`` after reset and every step, and on ``env.unwrapped``
    ``motion_clip``, ``motion_type``, ``control_dt`` and ``reference_state(t)``.

    :param env: the environment to wrap.
    :param config: a :class:`TempoConfig` or a name from :data:`sb3_tempo.configs.CONFIGS`
        (default ``"run4"``, adaptive windows).
    :param discriminator: the discriminator to score with (default: a fresh one from
        ``config``; a :class:`~sb3_tempo.callback.TempoCallback` loads trained weights into it).
    :param task_weight: weight of the env's own reward (default: the config's, 0).
    :param style_weight: weight of the style reward (default: the config's, 1).
    :param reward_transform: ``"d"``, ``"neg_log"`` or ``"lsgan"`` (default: the config's, ``"d"``).
    :param per_step: score every step here (``True``) or leave placeholders for a batched
        scorer (``False``).

    Attributes read from the env at construction: ``motion_type`` and ``motion_clip`` (for a
    library of clips: its first clip's), ``motion_library`` (every clip, with weights; a
    single clip is a library of one) and ``control_dt``. The episode's clip is followed at
    each reset through ``info["clip_index"]``.
    """

    def __init__(
        self,
        env: gym.Env,
        config: TempoConfig | str = "run4",
        discriminator: TempoDiscriminator | None = None,
        task_weight: float | None = None,
        style_weight: float | None = None,
        reward_transform: str | None = None,
        per_step: bool = True,
    ) -> None:
        super().__init__(env)
        base = env.unwrapped
        missing = [name for name in _REQUIRED_ENV_ATTRIBUTES if not hasattr(base, name)]
        if missing:
            raise TypeError(
                f"env: {type(base).__name__} lacks {', '.join(missing)}; TempoRewardWrapper needs an env with a "
                "reference clip such as sb3_tempo/CMUHumanoid-Run-v0"
            )
        overrides = {
            key: value
            for key, value in (
                ("task_weight", task_weight),
                ("style_weight", style_weight),
                ("reward_transform", reward_transform),
            )
            if value is not None
        }
        self.config: TempoConfig = get_config(config).replace(**overrides) if overrides else get_config(config)
        self.motion_type: str = str(base.motion_type)
        self.control_dt: float = float(base.control_dt)
        self.motion_clip: MotionClip = base.motion_clip
        library = getattr(base, "motion_library", None)
        self.motion_library: MotionLibrary = library if isinstance(library, MotionLibrary) else MotionLibrary([self.motion_clip])
        if discriminator is None and len(self.motion_library) == 1:
            discriminator = self.config.build_discriminator(
                self.motion_type, clip=self.motion_clip, control_freq=1.0 / self.control_dt
            )
        elif discriminator is None:
            discriminator = self.config.build_library_discriminator(self.motion_library.clips, 1.0 / self.control_dt)
        self.discriminator: TempoDiscriminator = discriminator.eval()
        self.max_window: int = int(discriminator.max_window)
        if is_multiclip(discriminator) and discriminator.num_clips != len(self.motion_library):
            raise ValueError(
                f"discriminator: judges {discriminator.num_clips} clips but the env's motion library has "
                f"{len(self.motion_library)}"
            )
        for index, clip in enumerate(self.motion_library.clips):
            window = discriminator.clip_windows[index] if is_multiclip(discriminator) else self.max_window
            check_window_fits(clip, window, self.control_dt)
        self._clip_index = 0  # the current episode's clip in motion_library
        self.per_step: bool = bool(per_step)
        self._history = np.zeros((self.max_window, STATE_SIZE), dtype=np.float32)
        self._history_pending = False  # True until the first step after a reset has sent the history

    # ------------------------------------------------------------------ gym API
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[Any, dict[str, Any]]:
        obs, info = self.env.reset(seed=seed, options=options)
        self._clip_index = int(info.get("clip_index", 0))
        self._history = self._episode_start_history(info)
        self._history_pending = True
        info["tempo/state"] = self._history[-1].copy()
        info["tempo/clip_index"] = self._clip_index
        return obs, info

    def step(self, action: Any) -> tuple[Any, SupportsFloat, bool, bool, dict[str, Any]]:
        obs, env_reward, terminated, truncated, info = self.env.step(action)
        if self._history_pending:
            info["tempo/episode_history"] = self._history.copy()
            self._history_pending = False
        state = _state_from_info(info, "step")
        if not np.all(np.isfinite(state)):
            # A diverged simulation ends the episode; hold the last finite frame so that the
            # discriminator, the replay buffer and the returns stay finite.
            state = self._history[-1].copy()
            info["tempo/nonfinite_state"] = True
        self._history = np.concatenate([self._history[1:], state[None]], axis=0)
        info["tempo/state"] = state
        info["tempo/env_reward"] = float(env_reward)
        info["tempo/clip_index"] = self._clip_index
        if not self.per_step:
            return obs, PLACEHOLDER_REWARD, terminated, truncated, info
        clips = {"clip_indices": [self._clip_index]} if is_multiclip(self.discriminator) else {}
        outputs = self.discriminator.score(self._history[None], batch_size=1, **clips)
        reward = self.combine_rewards(np.float32(env_reward), outputs["d"])
        info["tempo/d"] = float(outputs["d"][0])
        for name in self.discriminator.level_names:
            info[f"tempo/d_{name}"] = float(outputs[f"d/{name}"][0])
        info["tempo/reward"] = float(reward[0])
        return obs, float(reward[0]), terminated, truncated, info

    # ------------------------------------------------------------------ rewards
    def combine_rewards(self, env_rewards: np.ndarray, d: np.ndarray) -> np.ndarray:
        """Return ``task_weight * env_rewards + style_weight * style_reward(d)`` (float32)."""
        return combine_rewards(self.config, env_rewards, d)

    def _episode_start_history(self, reset_info: dict[str, Any]) -> np.ndarray:
        reset_state = _state_from_info(reset_info, "reset")
        if self.max_window == 1:
            return reset_state[None]
        times = -np.arange(self.max_window - 1, 0, -1, dtype=np.float64) * self.control_dt
        ref_qpos, ref_qvel = self.env.unwrapped.reference_state(times)
        before = pack_states(np.asarray(ref_qpos), np.asarray(ref_qvel))
        if before.shape != (self.max_window - 1, STATE_SIZE):
            raise ValueError(
                f"env.reference_state: expected ({self.max_window - 1}, 63) qpos and (..., 62) qvel for "
                f"{self.max_window - 1} times, got states of shape {before.shape}"
            )
        return np.concatenate([before, reset_state[None]], axis=0)

    # ------------------------------------------------------------------ called by TempoCallback (env_method)
    def tempo_spec(self) -> dict[str, Any]:
        """Describe what a trainer needs to build a matching discriminator and reference library."""
        return {
            "config": self.config.to_dict(),
            "motion_type": self.motion_type,
            "control_dt": self.control_dt,
            "discriminator": self.discriminator.config(),
            "max_window": self.max_window,
            "clip": self.motion_clip,
            "library_clips": list(self.motion_library.clips),
            "library_weights": self.motion_library.weights.tolist(),
        }

    def tempo_history(self) -> dict[str, Any]:
        """Return the current window history, whether the next step will still send it, and the episode's clip."""
        return {"history": self._history.copy(), "pending": self._history_pending, "clip_index": self._clip_index}

    def load_discriminator_state(self, state_dict: dict[str, torch.Tensor]) -> None:
        """Load discriminator weights and normaliser statistics (from the trainer's copy)."""
        self.discriminator.load_state_dict(state_dict)
        self.discriminator.eval()

    def set_per_step(self, per_step: bool) -> None:
        """Score every step here (``True``) or return placeholders for a batched scorer (``False``)."""
        self.per_step = bool(per_step)

    def get_per_step(self) -> bool:
        """Return whether this wrapper scores every step itself."""
        return self.per_step


def _state_from_info(info: dict[str, Any], where: str) -> np.ndarray:
    if "qpos" not in info or "qvel" not in info:
        raise KeyError(f"info: the env's {where} info lacks 'qpos'/'qvel', which TempoRewardWrapper reads the state from")
    return pack_states(np.asarray(info["qpos"]), np.asarray(info["qvel"])).reshape(STATE_SIZE)
