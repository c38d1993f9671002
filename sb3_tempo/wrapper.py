"""The reward wrappers: :class:`TempoRewardWrapper` records, :class:`TempoVecRewardWrapper` scores.

:class:`TempoRewardWrapper` (gymnasium level, one per env, in the env's process) keeps the
last ``max_window`` states of the episode (``qpos ++ qvel`` rows read from
``info["qpos"]``/``info["qvel"]``) and reports them through ``info``; it builds no network.
At reset the history is filled from the reference clip *before* the reset time
(``env.unwrapped.reference_state(-k * dt)``, ``k = max_window - 1 ... 1``) followed by the
reset state, so that the first windows of an episode are well defined. Its step reward is a
placeholder (``0.0``) that the trainer replaces, unless it was given a ``discriminator``: then
it scores each step itself (for evaluation and custom loops).

What the wrapper adds to ``info`` on every step:

=============================  ==================================================================
``tempo/env_reward``           the environment's own reward
``tempo/state``                (state_size,) float32, the state after the step
``tempo/episode_history``      (max_window, state_size) float32, only on the FIRST step after a
                               reset: reference rows before the reset + the reset state (reset
                               infos do not reach callbacks through SB3's auto-resetting VecEnvs)
``tempo/clip_index``           the index of the episode's clip in ``env.unwrapped.motion_library``
                               (0 for a single-clip env; also in the reset info)
``tempo/d``                    combined D of the window (where a discriminator scores the step)
``tempo/d_<level>``            each level's D, e.g. ``tempo/d_local``, ``tempo/d_global``
``tempo/reward``               the reward returned (where a discriminator scores the step)
=============================  ==================================================================

:class:`StepScorer` turns those infos into rewards for a batch of envs in one discriminator
call; :class:`TempoVecRewardWrapper` is a ``VecEnvWrapper`` (as SB3's ``VecNormalize``) that
uses it to return style rewards from ``step`` in the main process, so that wrappers outside
it (``VecNormalize(norm_reward=True)``) and off-policy algorithms see them.

Many clips: when the env draws its episodes from a library of clips (``motion_library``,
``info["clip_index"]``, see :class:`~sb3_tempo.envs.CMUHumanoidEnv`), each clip gets its
window from the configuration and the history holds the longest.
"""

from __future__ import annotations

from typing import Any, Sequence, SupportsFloat

import gymnasium as gym
import numpy as np
from stable_baselines3.common.vec_env import VecEnv, VecEnvWrapper
from stable_baselines3.common.vec_env.base_vec_env import VecEnvStepReturn

from sb3_tempo.character import CMU_HUMANOID, CharacterSpec, get_character
from sb3_tempo.configs import TempoConfig, get_config
from sb3_tempo.discriminators import Discriminator
from sb3_tempo.discriminators.builder import clip_windows
from sb3_tempo.features import pack_states
from sb3_tempo.motion import MotionClip, MotionLibrary
from sb3_tempo.rewards import combine_rewards

PLACEHOLDER_REWARD = 0.0
_REQUIRED_ENV_ATTRIBUTES = ("motion_clip", "motion_type", "control_dt", "reference_state")
#: ``tempo_spec()`` entries that every env of one trainer must share.
SHARED_SPEC_KEYS = ("motion_type", "control_dt", "config", "character", "clip_windows", "library_weights")


def check_window_fits(clip: MotionClip, window: int, dt: float) -> None:
    """Raise a ``ValueError`` naming ``window`` if a non-looping clip is shorter than the window.

    A looping clip extends in time without end, so any window fits; a non-looping clip must
    hold ``window`` frames ``dt`` s apart (``(window - 1) * dt <= duration``).

    :param clip: the reference clip.
    :param window: frames per window.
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


def score_windows(
    discriminator: Discriminator,
    config: TempoConfig,
    windows: np.ndarray,
    clip_indices: np.ndarray,
    env_rewards: np.ndarray,
    dtype: str = "float32",
) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """Score state windows and combine them with the env rewards: the one per-step reward formula.

    :param discriminator: scores the windows.
    :param config: supplies the reward weights and transform.
    :param windows: ``(B, >= max_window, state_size)``, each ending at the scored frame.
    :param clip_indices: ``(B,)`` clip of each window's episode.
    :param env_rewards: ``(B,)`` the envs' own rewards.
    :param dtype: scoring precision.
    :return: the rewards ``(B,)`` float32 and the discriminator's outputs.
    """
    outputs = discriminator.score(windows, clip_indices=clip_indices, batch_size=max(len(windows), 1), dtype=dtype)
    return combine_rewards(config, env_rewards, outputs["d"]), outputs


def write_score_infos(infos: Sequence[dict[str, Any]], outputs: dict[str, np.ndarray], rewards: np.ndarray, levels: Sequence[str]) -> None:
    """Add ``tempo/d``, ``tempo/d_<level>`` and ``tempo/reward`` to each env's info."""
    for index, info in enumerate(infos):
        info["tempo/d"] = float(outputs["d"][index])
        for name in levels:
            info[f"tempo/d_{name}"] = float(outputs[f"d/{name}"][index])
        info["tempo/reward"] = float(rewards[index])


def episode_start_states(env: Any, reset_state: np.ndarray, window: int, character: CharacterSpec) -> np.ndarray:
    """The ``(window, state_size)`` rows a window ending at the reset state holds: the reference
    ``window - 1`` control steps before the reset (``env.reference_state``), then the reset state.

    :param env: the unwrapped env (``reference_state``, ``control_dt``).
    :param reset_state: the ``(state_size,)`` state after the reset.
    :param window: frames per window.
    :param character: whose state layout.
    """
    reset_state = np.asarray(reset_state, dtype=np.float32).reshape(1, character.state_size)
    if window == 1:
        return reset_state
    times = -np.arange(window - 1, 0, -1, dtype=np.float64) * env.control_dt
    ref_qpos, ref_qvel = env.reference_state(times)
    before = pack_states(np.asarray(ref_qpos), np.asarray(ref_qvel), character)
    if before.shape != (window - 1, character.state_size):
        raise ValueError(
            f"env.reference_state: expected ({window - 1}, {character.nq}) qpos and (..., "
            f"{character.nv}) qvel for {window - 1} times, got states of shape {before.shape}"
        )
    return np.concatenate([before, reset_state], axis=0)


def find_tempo_wrapper(env: gym.Env) -> "TempoRewardWrapper":
    """Return the outermost :class:`TempoRewardWrapper` in a chain of gymnasium wrappers."""
    current: Any = env
    while current is not None:
        if isinstance(current, TempoRewardWrapper):
            return current
        current = getattr(current, "env", None)
    raise ValueError(f"env: no TempoRewardWrapper found in {env}; wrap the env with TempoRewardWrapper(env)")


#: What a VecEnv of envs without a TempoRewardWrapper is told.
NOT_WRAPPED = (
    "its envs are not wrapped with TempoRewardWrapper; build each as TempoRewardWrapper(env, config) "
    "(e.g. make_vec_env(..., wrapper_class=TempoRewardWrapper, wrapper_kwargs={'config': ...}))"
)


def has_tempo_envs(env: VecEnv, method: str = "tempo_spec") -> bool:
    """Whether ``env``'s envs answer ``method`` (a TempoRewardWrapper method), asked without calling it:
    a ``SubprocVecEnv`` worker asked for a missing method dies with a traceback and leaves an empty
    ``EOFError``. A VecEnv wrapper with its own ``env_method`` (e.g. ``TempoWarpRecorder``) answers itself.

    :param env: the VecEnv.
    :param method: the method to look for.
    """
    current = env
    while isinstance(current, VecEnvWrapper):
        if type(current).env_method is not VecEnvWrapper.env_method:
            return True
        current = current.venv
    return bool(current.has_attr(method))


def require_tempo_envs(env: VecEnv, who: str = "env", method: str = "tempo_spec") -> None:
    """Raise a one-line ``ValueError`` (``who: its envs are not wrapped...``) unless ``env``'s envs are TempoRewardWrapper-wrapped.

    :param env: the VecEnv.
    :param who: how the message names it (e.g. ``"the model's env"``).
    :param method: the method the caller needs.
    """
    if not has_tempo_envs(env, method):
        raise ValueError(f"{who}: {NOT_WRAPPED}")


def tempo_specs(env: gym.Env | VecEnv) -> list[dict[str, Any]]:
    """Return every env's :meth:`TempoRewardWrapper.tempo_spec` (one per sub-env of a VecEnv),
    after checking that they share :data:`SHARED_SPEC_KEYS`."""
    if isinstance(env, VecEnv):
        require_tempo_envs(env)
        try:
            specs = list(env.env_method("tempo_spec"))
        except AttributeError as exc:
            raise ValueError(f"env: its envs are not wrapped with TempoRewardWrapper ({exc})") from exc
    elif isinstance(env, gym.Env):
        specs = [find_tempo_wrapper(env).tempo_spec()]
    else:
        raise TypeError(f"env: expected a gymnasium Env or an SB3 VecEnv, got {type(env).__name__}")
    for index, other in enumerate(specs[1:], start=1):
        for key in SHARED_SPEC_KEYS:
            if other.get(key) != specs[0].get(key):
                raise ValueError(
                    f"env: env {index} has {key}={other.get(key)!r} but env 0 has {specs[0].get(key)!r}; "
                    "all envs of one trainer must share the motion, control rate and configuration"
                )
    return specs


class TempoRewardWrapper(gym.Wrapper):
    """Record the states a Tempo-Match discriminator judges; reward with it when given one.

    The wrapped env must provide (see :class:`sb3_tempo.envs.CMUHumanoidEnv`):
    ``info["qpos"]``/``info["qvel"]`` after reset and every step, and on ``env.unwrapped``
    ``motion_clip``, ``motion_type``, ``control_dt`` and ``reference_state(t)``; optionally
    ``motion_library`` (several clips), ``character`` (default: the CMU humanoid).

    :param env: the environment to wrap.
    :param config: a :class:`TempoConfig` or a name from :data:`sb3_tempo.configs.CONFIGS`
        (default ``"run4"``, adaptive windows); sets each clip's window and the reward weights.
    :param discriminator: a trained discriminator (e.g. :func:`sb3_tempo.training.load_discriminator`)
        to score every step with, here; ``None`` (training): placeholder rewards that the
        :class:`~sb3_tempo.training.TempoCallback` replaces. Used as given, never copied.
    :param task_weight: weight of the env's own reward (default: the config's, 0).
    :param style_weight: weight of the style reward (default: the config's, 1).
    :param reward_transform: how D becomes a reward (default: the config's, ``"d"``).
    """

    def __init__(
        self,
        env: gym.Env,
        config: TempoConfig | str = "run4",
        discriminator: Discriminator | None = None,
        task_weight: float | None = None,
        style_weight: float | None = None,
        reward_transform: str | None = None,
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
            for key, value in (("task_weight", task_weight), ("style_weight", style_weight), ("reward_transform", reward_transform))
            if value is not None
        }
        self.config: TempoConfig = get_config(config).replace(**overrides) if overrides else get_config(config)
        self.character: CharacterSpec = get_character(getattr(base, "character", CMU_HUMANOID))
        self.motion_type: str = str(base.motion_type)
        self.control_dt: float = float(base.control_dt)
        self.motion_clip: MotionClip = base.motion_clip
        library = getattr(base, "motion_library", None)
        self.motion_library: MotionLibrary = library if isinstance(library, MotionLibrary) else MotionLibrary([self.motion_clip])
        self.discriminator: Discriminator | None = discriminator
        #: Frames of history each clip's windows need (by the config, or the given discriminator).
        self.clip_windows: list[int] = self._clip_windows()
        for clip, window in zip(self.motion_library.clips, self.clip_windows):
            check_window_fits(clip, window, self.control_dt)
        self.max_window: int = max(self.clip_windows) if discriminator is None else int(discriminator.max_window)
        self._clip_index = 0  # the current episode's clip in motion_library
        self._history = np.zeros((self.max_window, self.character.state_size), dtype=np.float32)
        self._history_pending = False  # True until the first step after a reset has sent the history

    def _clip_windows(self) -> list[int]:
        clips = self.motion_library.clips
        if self.discriminator is None:
            return [int(w) for w in clip_windows(self.config, clips, 1.0 / self.control_dt)]
        routed = self.discriminator.num_clips
        if routed is not None and routed != len(clips):
            raise ValueError(f"discriminator: judges {routed} clips but the env's motion library has {len(clips)}")
        return [int(self.discriminator.window_for_clip(index)) for index in range(len(clips))]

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
        state = self._state_from_info(info, "step")
        if not np.all(np.isfinite(state)):
            # A diverged simulation ends the episode; hold the last finite frame so that the
            # discriminator, the replay buffer and the returns stay finite.
            state = self._history[-1].copy()
            info["tempo/nonfinite_state"] = True
        self._history = np.concatenate([self._history[1:], state[None]], axis=0)
        info["tempo/state"] = state
        info["tempo/env_reward"] = float(env_reward)
        info["tempo/clip_index"] = self._clip_index
        if self.discriminator is None:
            return obs, PLACEHOLDER_REWARD, terminated, truncated, info
        rewards, outputs = score_windows(
            self.discriminator, self.config, self._history[None], np.array([self._clip_index]), np.array([env_reward])
        )
        write_score_infos([info], outputs, rewards, self.discriminator.level_names)
        return obs, float(rewards[0]), terminated, truncated, info

    # ------------------------------------------------------------------ helpers
    def combine_rewards(self, env_rewards: np.ndarray, d: np.ndarray) -> np.ndarray:
        """Return ``task_weight * env_rewards + style_weight * style_reward(d)`` (float32)."""
        return combine_rewards(self.config, env_rewards, d)

    def _state_from_info(self, info: dict[str, Any], where: str) -> np.ndarray:
        if "qpos" not in info or "qvel" not in info:
            raise KeyError(f"info: the env's {where} info lacks 'qpos'/'qvel', which TempoRewardWrapper reads the state from")
        return pack_states(np.asarray(info["qpos"]), np.asarray(info["qvel"]), self.character).reshape(self.character.state_size)

    def _episode_start_history(self, reset_info: dict[str, Any]) -> np.ndarray:
        reset_state = self._state_from_info(reset_info, "reset")
        return episode_start_states(self.env.unwrapped, reset_state, self.max_window, self.character)

    # ------------------------------------------------------------------ read by the trainer (env_method)
    def tempo_spec(self) -> dict[str, Any]:
        """Describe what a trainer needs to build a matching discriminator and reference library."""
        return {
            "config": self.config.to_dict(),
            "character": self.character.name,
            "motion_type": self.motion_type,
            "control_dt": self.control_dt,
            "max_window": self.max_window,
            "clip_windows": list(self.clip_windows),
            "clip": self.motion_clip,
            "library_clips": list(self.motion_library.clips),
            "library_weights": self.motion_library.weights.tolist(),
            "scores_steps": self.discriminator is not None,
        }

    def tempo_history(self) -> dict[str, Any]:
        """Return the current window history, whether the next step will still send it, and the episode's clip."""
        return {"history": self._history.copy(), "pending": self._history_pending, "clip_index": self._clip_index}


class StepScorer:
    """Per-step rewards of a batch of envs, in one discriminator call per step.

    Keeps each env's last ``max_window`` states (from ``info["tempo/episode_history"]`` at an
    episode's first step and ``info["tempo/state"]`` after every step) and its episode's clip.

    :param n_envs: number of envs.
    :param max_window: rows of history per env (at least the discriminator's ``max_window``).
    :param config: supplies the reward weights and transform.
    :param discriminator: scores the windows (may be set later through :attr:`discriminator`).
    :param state_size: floats per state row.
    :param dtype: scoring precision (float32 by default, as the rewards the batched path gives).
    """

    def __init__(
        self,
        n_envs: int,
        max_window: int,
        config: TempoConfig,
        discriminator: Discriminator | None = None,
        state_size: int = CMU_HUMANOID.state_size,
        dtype: str = "float32",
    ) -> None:
        self.config = config
        self.dtype = dtype
        self.histories = np.zeros((int(n_envs), int(max_window), int(state_size)), dtype=np.float32)
        self.clip_indices = np.zeros(int(n_envs), dtype=np.int64)
        self._discriminator: Discriminator | None = None
        if discriminator is not None:
            self.discriminator = discriminator

    @property
    def discriminator(self) -> Discriminator | None:
        """The discriminator that scores the windows (a reference: its training shows at once)."""
        return self._discriminator

    @discriminator.setter
    def discriminator(self, discriminator: Discriminator | None) -> None:
        if discriminator is not None and discriminator.max_window > self.histories.shape[1]:
            raise ValueError(
                f"discriminator: needs windows of {discriminator.max_window} frames but the envs record "
                f"{self.histories.shape[1]}; wrap them with a TempoRewardWrapper of the same config"
            )
        self._discriminator = discriminator

    def sync(self, env_index: int, history: np.ndarray, clip_index: int = 0) -> None:
        """Set one env's history (e.g. from ``tempo_history()`` when joining mid-episode).

        :param history: ``(k, state_size)`` rows; the last ``max_window`` are kept (fewer:
            the first row repeats, as the replay buffer's windows do).
        """
        rows = np.asarray(history, dtype=np.float32)[-self.histories.shape[1] :]
        self.histories[env_index, : -len(rows)] = rows[0]
        self.histories[env_index, -len(rows) :] = rows
        self.clip_indices[env_index] = int(clip_index)

    def record(self, infos: Sequence[dict[str, Any]]) -> None:
        """Take one vectorised step's states (and episode starts) from the envs' infos."""
        n_envs, _, state_size = self.histories.shape
        states = np.empty((n_envs, state_size), dtype=np.float32)
        for index, info in enumerate(infos):
            if "tempo/state" not in info:
                raise KeyError(f"info: env {index} sent no 'tempo/state'; is it wrapped with TempoRewardWrapper?")
            clip = int(info.get("tempo/clip_index", self.clip_indices[index]))
            if info.get("tempo/episode_history") is not None:
                self.sync(index, info["tempo/episode_history"], clip)
            self.clip_indices[index] = clip
            states[index] = info["tempo/state"]
        self.histories[:, :-1] = self.histories[:, 1:]
        self.histories[:, -1] = states

    def windows(self) -> np.ndarray:
        """Return each env's current window ``(n_envs, max_window, state_size)`` (a view)."""
        return self.histories

    def score(self, infos: Sequence[dict[str, Any]]) -> np.ndarray:
        """Record one step and return each env's reward ``(n_envs,)`` float32; adds ``tempo/d``,
        ``tempo/d_<level>`` and ``tempo/reward`` to the infos."""
        if self._discriminator is None:
            raise RuntimeError("StepScorer.score: no discriminator yet; set StepScorer.discriminator first")
        self.record(infos)
        env_rewards = np.array([info.get("tempo/env_reward", 0.0) for info in infos], dtype=np.float32)
        rewards, outputs = score_windows(self._discriminator, self.config, self.histories, self.clip_indices, env_rewards, self.dtype)
        write_score_infos(infos, outputs, rewards, self._discriminator.level_names)
        return rewards


class TempoVecRewardWrapper(VecEnvWrapper):
    """Replace a VecEnv's step rewards with Tempo-Match's style rewards, scored for all envs at once.

    Place it directly around the envs (``make_vec_env(..., wrapper_class=TempoRewardWrapper)``)
    and inside ``VecNormalize``, which then normalises the style rewards. A
    :class:`~sb3_tempo.training.TempoCallback` training on this chain points the wrapper at
    its discriminator (a reference, never a copy); for evaluation pass a trained one.

    :param venv: envs wrapped with :class:`TempoRewardWrapper` (any SB3 VecEnv).
    :param discriminator: scores the steps; ``None``: the rewards pass through unchanged
        (the wrappers' placeholders) until :attr:`discriminator` is set.
    :param dtype: scoring precision.
    """

    def __init__(self, venv: VecEnv, discriminator: Discriminator | None = None, dtype: str = "float32") -> None:
        super().__init__(venv)
        spec = tempo_specs(venv)[0]
        self.config: TempoConfig = TempoConfig.from_dict(spec["config"])
        self.num_clips: int = len(spec["library_clips"])
        state_size = get_character(spec["character"]).state_size
        self.scorer = StepScorer(venv.num_envs, spec["max_window"], self.config, state_size=state_size, dtype=dtype)
        for index, current in enumerate(venv.env_method("tempo_history")):
            self.scorer.sync(index, current["history"], current.get("clip_index", 0))
        self.discriminator = discriminator

    @property
    def discriminator(self) -> Discriminator | None:
        """The discriminator that scores the steps."""
        return self.scorer.discriminator

    @discriminator.setter
    def discriminator(self, discriminator: Discriminator | None) -> None:
        if discriminator is not None and discriminator.num_clips not in (None, self.num_clips):
            raise ValueError(f"discriminator: judges {discriminator.num_clips} clips but the envs' library has {self.num_clips}")
        self.scorer.discriminator = discriminator

    def reset(self) -> Any:
        # The envs send each episode's history with its first step; nothing to score here.
        return self.venv.reset()

    def step_wait(self) -> VecEnvStepReturn:
        obs, rewards, dones, infos = self.venv.step_wait()
        if self.discriminator is None:
            self.scorer.record(infos)
            return obs, rewards, dones, infos
        return obs, self.scorer.score(infos), dones, infos


def find_vec_reward_wrapper(env: VecEnv) -> TempoVecRewardWrapper | None:
    """Return the :class:`TempoVecRewardWrapper` in a chain of VecEnv wrappers, or ``None``."""
    current: Any = env
    while isinstance(current, VecEnv):
        if isinstance(current, TempoVecRewardWrapper):
            return current
        current = getattr(current, "venv", None)
    return None
