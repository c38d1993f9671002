"""Libraries of several reference clips with sampling weights."""

from __future__ import annotations

from typing import Sequence

import numpy as np

from sb3_tempo.character import CharacterSpec
from sb3_tempo.motion.clip import MotionClip, load_motion


class MotionLibrary:
    """Several clips of one character with sampling weights.

    :param clips: the clips (all for the same character).
    :param weights: non-negative sampling weights, one per clip (default: uniform).
    """

    def __init__(self, clips: Sequence[MotionClip], weights: Sequence[float] | None = None) -> None:
        if len(clips) == 0:
            raise ValueError("clips: a MotionLibrary needs at least one clip")
        w = np.ones(len(clips)) if weights is None else np.asarray(weights, dtype=np.float64)
        if w.shape != (len(clips),):
            raise ValueError(f"weights: expected {len(clips)} weights, got shape {w.shape}")
        if np.any(~np.isfinite(w)) or np.any(w < 0) or w.sum() <= 0:
            raise ValueError(f"weights: expected non-negative weights with a positive sum, got {w}")
        characters = sorted({clip.character.name for clip in clips})
        if len(characters) > 1:
            raise ValueError(f"clips: expected clips of one character, got clips of {', '.join(characters)}")
        self.clips: tuple[MotionClip, ...] = tuple(clips)
        self.weights: np.ndarray = w / w.sum()

    def __len__(self) -> int:
        return len(self.clips)

    def __getitem__(self, index: int) -> MotionClip:
        return self.clips[index]

    @property
    def character(self) -> CharacterSpec:
        """The clips' character."""
        return self.clips[0].character

    def sample(self, count: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        """Draw ``count`` (clip index, time) pairs: clips by weight, times uniform in each clip.

        :return: integer clip indices ``(count,)`` and times in seconds ``(count,)``.
        """
        indices = rng.choice(len(self.clips), size=count, p=self.weights)
        durations = np.array([clip.duration for clip in self.clips])
        times = rng.random(count) * durations[indices]
        return indices, times

    def sample_windows(
        self, count: int, window: int, dt: float, rng: np.random.Generator
    ) -> tuple[np.ndarray, np.ndarray]:
        """Draw ``count`` reference windows of ``window`` frames ``dt`` s apart.

        :return: clip indices ``(count,)`` and states ``(count, window, state_size)`` (float32).
        """
        indices, times = self.sample(count, rng)
        states = np.empty((count, window, self.character.state_size), dtype=np.float32)
        for clip_index in np.unique(indices):
            rows = np.flatnonzero(indices == clip_index)
            states[rows] = self.clips[clip_index].window_states(times[rows], window, dt)
        return indices, states

    @classmethod
    def from_names(cls, names: Sequence[str], weights: Sequence[float] | None = None) -> "MotionLibrary":
        """Build a library from packaged names (``"walk"``) or ``.npz`` paths."""
        return cls([load_motion(name) for name in names], weights)
