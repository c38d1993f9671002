"""What training keeps of each env step: :class:`StepRecord` (one vectorised step, read from
the wrappers' infos) and :class:`RolloutRecorder` (each env's frames of the current rollout)."""

from __future__ import annotations

import dataclasses
from typing import Any, Sequence

import numpy as np

from sb3_tempo.discriminators import Discriminator

#: Windows per ``score_sequence`` chunk when scoring a rollout.
SCORE_CHUNK = 1024


@dataclasses.dataclass
class StepRecord:
    """One vectorised step as the wrappers reported it.

    :param states: ``(n_envs, state_size)`` the states after the step.
    :param env_rewards: ``(n_envs,)`` the envs' own rewards.
    :param clip_indices: ``(n_envs,)`` the clip each env's episode follows.
    :param pose_errors: ``(n_envs,)`` ``info["pose_error"]`` (NaN where absent).
    :param rewards: ``(n_envs,)`` the reward given where a scorer reported it (``info["tempo/reward"]``), else NaN.
    :param episode_starts: env index -> the history rows of the episode that began with this step.
    """

    states: np.ndarray
    env_rewards: np.ndarray
    clip_indices: np.ndarray
    pose_errors: np.ndarray
    rewards: np.ndarray
    episode_starts: dict[int, np.ndarray]

    @classmethod
    def from_infos(cls, infos: Sequence[dict[str, Any]], state_size: int, clip_indices: np.ndarray) -> "StepRecord":
        """Read one step from the infos of a VecEnv of :class:`~sb3_tempo.wrapper.TempoRewardWrapper` envs.

        :param clip_indices: each env's clip before this step (kept where an info has none).
        """
        n_envs = len(infos)
        record = cls(
            states=np.empty((n_envs, state_size), dtype=np.float32),
            env_rewards=np.empty(n_envs, dtype=np.float32),
            clip_indices=np.array(clip_indices, dtype=np.int64),
            pose_errors=np.full(n_envs, np.nan, dtype=np.float32),
            rewards=np.full(n_envs, np.nan, dtype=np.float32),
            episode_starts={},
        )
        for index, info in enumerate(infos):
            if "tempo/state" not in info:
                raise KeyError(f"info: env {index} sent no 'tempo/state'; is it wrapped with TempoRewardWrapper?")
            record.clip_indices[index] = int(info.get("tempo/clip_index", record.clip_indices[index]))
            if info.get("tempo/episode_history") is not None:
                record.episode_starts[index] = np.asarray(info["tempo/episode_history"], dtype=np.float32)
            record.states[index] = info["tempo/state"]
            record.env_rewards[index] = info.get("tempo/env_reward", np.nan)
            record.pose_errors[index] = info.get("pose_error", np.nan)
            record.rewards[index] = info.get("tempo/reward", np.nan)
        return record


class RolloutRecorder:
    """Each env's frames of the current rollout, the window end of every step, and what the
    step's reward must be rebuilt from (placeholder, env reward, clip).

    Frames of one env are stored once in order: the last ``max_window`` frames before the
    rollout, then per step the episode's history rows (at an episode's first step) and the
    state after the step; window ``t`` ends at frame ``ends[t]``.

    :param n_envs: number of envs.
    :param max_window: frames per window.
    :param state_size: floats per state row.
    """

    def __init__(self, n_envs: int, max_window: int, state_size: int) -> None:
        self.n_envs = int(n_envs)
        self.max_window = int(max_window)
        #: Each env's last ``max_window`` frames before the current rollout.
        self.last_history = np.zeros((self.n_envs, self.max_window, int(state_size)), dtype=np.float32)
        #: The clip each env's current episode follows.
        self.clip_indices = np.zeros(self.n_envs, dtype=np.int64)
        self.start_rollout()

    def sync(self, env_index: int, history: np.ndarray, clip_index: int = 0) -> None:
        """Set one env's frames before the rollout (the last ``max_window`` rows of ``history``)."""
        rows = np.asarray(history, dtype=np.float32)[-self.max_window :]
        self.last_history[env_index, : -len(rows)] = rows[0]
        self.last_history[env_index, -len(rows) :] = rows
        self.clip_indices[env_index] = int(clip_index)

    def start_rollout(self) -> None:
        """Forget the previous rollout; its last frames start the new one."""
        self._frames: list[list[np.ndarray]] = [[self.last_history[index]] for index in range(self.n_envs)]
        self._frame_count = np.full(self.n_envs, self.max_window, dtype=np.int64)
        self._ends: list[np.ndarray] = []
        self._placeholders: list[np.ndarray] = []
        self._env_rewards: list[np.ndarray] = []
        self._clips: list[np.ndarray] = []

    def add(self, step: StepRecord, placeholders: np.ndarray) -> None:
        """Append one step.

        :param step: the step's states and episode starts.
        :param placeholders: ``(n_envs,)`` the rewards the envs returned (before SB3 adds a timeout bootstrap).
        """
        ends = np.empty(self.n_envs, dtype=np.int64)
        for index in range(self.n_envs):
            history = step.episode_starts.get(index)
            if history is not None:
                history = history[-self.max_window :]
                self._frames[index].append(history)
                self._frame_count[index] += len(history)
            self._frames[index].append(step.states[index : index + 1])
            ends[index] = self._frame_count[index]
            self._frame_count[index] += 1
        self.clip_indices = step.clip_indices.copy()
        self._ends.append(ends)
        self._placeholders.append(np.asarray(placeholders, dtype=np.float32).copy())
        self._env_rewards.append(step.env_rewards)
        self._clips.append(self.clip_indices)

    def end_rollout(self) -> None:
        """Keep each env's last ``max_window`` frames for the next rollout."""
        self.last_history = np.stack([np.concatenate(frames)[-self.max_window :] for frames in self._frames])

    @property
    def state_size(self) -> int:
        """Floats per state row."""
        return self.last_history.shape[2]

    @property
    def n_steps(self) -> int:
        """Steps recorded in the current rollout."""
        return len(self._ends)

    def placeholders(self) -> np.ndarray:
        """``(n_steps, n_envs)`` the rewards the envs returned."""
        return np.stack(self._placeholders)

    def env_rewards(self) -> np.ndarray:
        """``(n_steps, n_envs)`` the envs' own rewards."""
        return np.stack(self._env_rewards)

    def sequence(self, env_index: int, start: int = 0, stop: int | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Return one env's frames ``(T, state_size)``, the window ends of rollout steps
        ``start:stop`` and their clip indices (what ``score_sequence`` takes)."""
        frames = np.concatenate(self._frames[env_index])
        ends = np.array([e[env_index] for e in self._ends[start:stop]], dtype=np.int64)
        clips = np.array([c[env_index] for c in self._clips[start:stop]], dtype=np.int64)
        return frames, ends, clips

    def windows(self, env_index: int, start: int = 0, stop: int | None = None) -> np.ndarray:
        """Return the ``(steps, max_window, state_size)`` windows ending at rollout steps ``start:stop`` of one env."""
        frames, ends, _ = self.sequence(env_index, start, stop)
        offsets = np.arange(self.max_window) - (self.max_window - 1)
        return frames[ends[:, None] + offsets[None, :]]

    def score(self, discriminator: Discriminator, dtype: str = "float32", batch_size: int = SCORE_CHUNK) -> dict[str, np.ndarray]:
        """Score every window of the rollout: each output ``(n_steps, n_envs)``.

        Each env's frames go to ``discriminator.score_sequence`` once (each frame's features
        are computed once for all its windows), with every window's clip.
        """
        outputs: dict[str, np.ndarray] = {}
        for env_index in range(self.n_envs):
            frames, ends, clips = self.sequence(env_index)
            scores = discriminator.score_sequence(frames, ends, clip_indices=clips, batch_size=batch_size, dtype=dtype)
            for key, value in scores.items():
                outputs.setdefault(key, np.empty((self.n_steps, self.n_envs), dtype=np.float32))[:, env_index] = value
        return outputs

    def score_ahead(self, trainer: Any, dtype: str = "float32") -> int:
        """Score nothing ahead (this recorder scores a rollout at its end): return 0 steps handed over."""
        return 0

    def wait_scoring(self) -> None:
        """Nothing is scored in the background here."""
