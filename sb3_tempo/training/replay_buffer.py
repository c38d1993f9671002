"""A replay buffer of policy frames that serves state windows by index.

Every frame is stored ONCE, in a per-environment ring, together with the position where
its episode starts; a window is gathered at sampling time from the frame and its
predecessors in the same episode. Memory therefore does not grow with the window size.

Episode starts: :meth:`PolicyReplayBuffer.start_episode` stores *history* rows (the
reference frames before the reset, then the reset state) that are never sampled as window
ends but fill the start of windows ending in the episode's first frames, so that a
discriminator sees a full window from the first step on.

Many clips: each episode remembers the index of the reference clip it followed
(``start_episode(..., clip_index=i)``), and ``sample_windows(..., return_clip_indices=True)``
returns every window's clip index, so a multi-clip discriminator can judge each window
against its own clip.
"""

from __future__ import annotations

from typing import Any

import numpy as np

_MAX_CLIP_INDEX = np.iinfo(np.int16).max


class PolicyReplayBuffer:
    """Per-environment ring buffers of state rows with episode boundaries.

    A frame at absolute position ``a`` (count of rows ever written to its env) lives in slot
    ``a % env_capacity``. The window ending at ``a`` is rows ``a - max_window + 1 ... a``,
    each clamped to the first stored row of ``a``'s episode: windows never cross an episode
    boundary. With ``max_window`` history rows (the usual case) no clamping happens; with
    fewer, the earliest history row is repeated. A frame is *sampleable* while it is a policy
    frame (added with :meth:`add` / :meth:`add_env`, not a history row) and every row its
    window needs is still stored (not overwritten by the ring).

    :param capacity: total number of stored rows (history included), split evenly across
        environments (``capacity // n_envs`` each; the remainder is unused).
    :param max_window: frames per sampled window.
    :param n_envs: number of environments that write frames.
    :param warm_start: sampleable frames needed before :attr:`ready` is true.
    :param state_size: floats per state row.
    """

    def __init__(
        self,
        capacity: int = 100_000,
        max_window: int = 60,
        n_envs: int = 1,
        warm_start: int = 300,
        state_size: int = 125,
    ) -> None:
        for name, value, minimum in (("max_window", max_window, 1), ("n_envs", n_envs, 1), ("state_size", state_size, 1)):
            if int(value) != value or value < minimum:
                raise ValueError(f"{name}: expected an integer of at least {minimum}, got {value!r}")
        if int(warm_start) != warm_start or warm_start < 0:
            raise ValueError(f"warm_start: expected a non-negative integer, got {warm_start!r}")
        if int(capacity) != capacity or capacity // n_envs < max_window:
            raise ValueError(
                f"capacity: expected at least max_window * n_envs = {max_window * n_envs} rows, got {capacity!r}"
            )
        self.max_window = int(max_window)
        self.n_envs = int(n_envs)
        self.warm_start = int(warm_start)
        self.state_size = int(state_size)
        self.env_capacity = int(capacity) // self.n_envs
        self.capacity = self.env_capacity * self.n_envs
        self._states = np.zeros((self.n_envs, self.env_capacity, self.state_size), dtype=np.float32)
        # Absolute position of the first stored row of each slot's episode (its "episode id").
        self._episode_start = np.full((self.n_envs, self.env_capacity), -1, dtype=np.int64)
        self._is_policy = np.zeros((self.n_envs, self.env_capacity), dtype=bool)
        # each row's episode's clip; int16 keeps the bookkeeping at a few bytes per frame
        self._clip_index = np.zeros((self.n_envs, self.env_capacity), dtype=np.int16)
        self._current_clip = np.zeros(self.n_envs, dtype=np.int64)
        self._n_written = np.zeros(self.n_envs, dtype=np.int64)
        self._current_start = np.full(self.n_envs, -1, dtype=np.int64)  # -1: no episode begun
        self._sampleable: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None  # cache

    # ------------------------------------------------------------------ writing
    def start_episode(self, env_index: int, history: np.ndarray, clip_index: int = 0) -> None:
        """Begin a new episode in env ``env_index``.

        :param env_index: which environment.
        :param history: ``(k, state_size)`` rows, ``k >= 1``: the reference frames before the
            reset followed by the reset state. Only the last ``max_window`` rows are kept.
        :param clip_index: the reference clip the episode follows (its index in the motion library).
        """
        env_index = self._check_env_index(env_index)
        if int(clip_index) != clip_index or not 0 <= clip_index <= _MAX_CLIP_INDEX:
            raise ValueError(f"clip_index: expected an integer in [0, {_MAX_CLIP_INDEX}], got {clip_index!r}")
        self._current_clip[env_index] = int(clip_index)
        history = np.asarray(history, dtype=np.float32)
        if history.ndim != 2 or history.shape[0] < 1 or history.shape[1] != self.state_size:
            raise ValueError(f"history: expected shape (k >= 1, {self.state_size}), got {history.shape}")
        self._check_finite(history, "history")
        history = history[-self.max_window :]
        self._current_start[env_index] = self._n_written[env_index]
        for row in history:
            self._write(env_index, row, is_policy=False)

    def add(self, states: np.ndarray) -> None:
        """Append one policy frame per environment (the states after a vectorised step).

        :param states: ``(n_envs, state_size)``.
        """
        states = np.asarray(states, dtype=np.float32)
        if states.shape != (self.n_envs, self.state_size):
            raise ValueError(f"states: expected shape ({self.n_envs}, {self.state_size}), got {states.shape}")
        self._check_finite(states, "states")
        missing = np.flatnonzero(self._current_start < 0)
        if missing.size:
            raise RuntimeError(f"add: call start_episode(env_index, history) first for env(s) {missing.tolist()}")
        slots = self._n_written % self.env_capacity
        envs = np.arange(self.n_envs)
        self._states[envs, slots] = states
        self._episode_start[envs, slots] = self._current_start
        self._is_policy[envs, slots] = True
        self._clip_index[envs, slots] = self._current_clip
        self._n_written += 1
        self._sampleable = None

    def add_env(self, env_index: int, state: np.ndarray) -> None:
        """Append one policy frame to env ``env_index``.

        :param state: ``(state_size,)``.
        """
        env_index = self._check_env_index(env_index)
        state = np.asarray(state, dtype=np.float32)
        if state.shape != (self.state_size,):
            raise ValueError(f"state: expected shape ({self.state_size},), got {state.shape}")
        self._check_finite(state, "state")
        if self._current_start[env_index] < 0:
            raise RuntimeError(f"add_env: call start_episode({env_index}, history) first")
        self._write(env_index, state, is_policy=True)

    def _write(self, env_index: int, row: np.ndarray, is_policy: bool) -> None:
        slot = self._n_written[env_index] % self.env_capacity
        self._states[env_index, slot] = row
        self._episode_start[env_index, slot] = self._current_start[env_index]
        self._is_policy[env_index, slot] = is_policy
        self._clip_index[env_index, slot] = self._current_clip[env_index]
        self._n_written[env_index] += 1
        self._sampleable = None

    # ------------------------------------------------------------------ reading
    def _sampleable_frames(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Return (env, absolute position, episode start) of every sampleable frame (cached)."""
        if self._sampleable is None:
            written = self._n_written[:, None]
            slots = np.arange(self.env_capacity)[None, :]
            position = written - 1 - (written - 1 - slots) % self.env_capacity  # absolute row in each slot
            oldest_stored = np.maximum(written - self.env_capacity, 0)
            first_needed = np.maximum(position - self.max_window + 1, self._episode_start)
            ok = (position >= 0) & self._is_policy & (first_needed >= oldest_stored)
            envs, slot_index = np.nonzero(ok)
            self._sampleable = (envs, position[envs, slot_index], self._episode_start[envs, slot_index])
        return self._sampleable

    def sample_windows(
        self, batch_size: int, rng: np.random.Generator, return_clip_indices: bool = False
    ) -> np.ndarray | tuple[np.ndarray, np.ndarray]:
        """Return ``(batch_size, max_window, state_size)`` float32 windows ending at uniformly drawn sampleable frames.

        :param batch_size: number of windows.
        :param rng: the random generator (e.g. ``np.random.default_rng(seed)``).
        :param return_clip_indices: also return the ``(batch_size,)`` clip index of each
            window's episode (the draws are the same either way).
        """
        if int(batch_size) != batch_size or batch_size < 1:
            raise ValueError(f"batch_size: expected a positive integer, got {batch_size!r}")
        envs, positions, starts = self._sampleable_frames()
        if positions.size == 0:
            raise RuntimeError("sample_windows: the buffer holds no sampleable policy frames yet (see `ready`)")
        picks = rng.integers(0, positions.size, size=int(batch_size))
        offsets = np.arange(self.max_window) - (self.max_window - 1)
        rows = np.maximum(positions[picks, None] + offsets[None, :], starts[picks, None])
        flat_rows = envs[picks, None] * self.env_capacity + rows % self.env_capacity
        windows = np.take(self._states.reshape(-1, self.state_size), flat_rows, axis=0)
        if return_clip_indices:
            return windows, self._clip_index.reshape(-1)[flat_rows[:, -1]].astype(np.int64)
        return windows

    def __len__(self) -> int:
        """Number of sampleable policy frames held."""
        return int(self._sampleable_frames()[1].size)

    @property
    def ready(self) -> bool:
        """Whether at least ``warm_start`` frames are sampleable."""
        return len(self) >= self.warm_start

    @property
    def nbytes(self) -> int:
        """Bytes of storage (states, episode starts, policy flags, counters)."""
        arrays = (
            self._states,
            self._episode_start,
            self._is_policy,
            self._clip_index,
            self._n_written,
            self._current_start,
            self._current_clip,
        )
        return int(sum(a.nbytes for a in arrays))

    @property
    def bytes_per_frame(self) -> float:
        """:attr:`nbytes` per stored row; does not depend on ``max_window``."""
        return self.nbytes / self.capacity

    # ------------------------------------------------------------------ saving
    def state_dict(self) -> dict[str, Any]:
        """Return the configuration, the arrays (copies) and counters, for :meth:`load_state_dict`."""
        return {
            "capacity": self.capacity,
            "max_window": self.max_window,
            "n_envs": self.n_envs,
            "warm_start": self.warm_start,
            "state_size": self.state_size,
            "states": self._states.copy(),
            "episode_start": self._episode_start.copy(),
            "is_policy": self._is_policy.copy(),
            "n_written": self._n_written.copy(),
            "current_start": self._current_start.copy(),
            "clip_index": self._clip_index.copy(),
            "current_clip": self._current_clip.copy(),
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore a :meth:`state_dict` of a buffer with the same capacity, ``max_window``, ``n_envs``, ``state_size``."""
        for key in ("capacity", "max_window", "n_envs", "state_size"):
            if key not in state:
                raise ValueError(f"state: missing field {key!r}")
            if int(state[key]) != getattr(self, key):
                raise ValueError(f"state: {key} is {state[key]} but this buffer has {getattr(self, key)}")
        arrays = {
            "states": self._states,
            "episode_start": self._episode_start,
            "is_policy": self._is_policy,
            "n_written": self._n_written,
            "current_start": self._current_start,
        }
        for key, target in arrays.items():
            value = np.asarray(state.get(key))
            if value.shape != target.shape:
                raise ValueError(f"state: {key} expected shape {target.shape}, got {value.shape}")
        # Clip indices came later: a state without them is of single-clip episodes (clip 0).
        optional = {"clip_index": self._clip_index, "current_clip": self._current_clip}
        for key, target in optional.items():
            if key in state and np.asarray(state[key]).shape != target.shape:
                raise ValueError(f"state: {key} expected shape {target.shape}, got {np.asarray(state[key]).shape}")
        for key, target in arrays.items():
            target[...] = state[key]
        for key, target in optional.items():
            target[...] = state[key] if key in state else 0
        self.warm_start = int(state.get("warm_start", self.warm_start))
        self._sampleable = None

    # ------------------------------------------------------------------ checks
    def _check_env_index(self, env_index: int) -> int:
        if int(env_index) != env_index or not 0 <= env_index < self.n_envs:
            raise ValueError(f"env_index: expected an integer in [0, {self.n_envs}), got {env_index!r}")
        return int(env_index)

    @staticmethod
    def _check_finite(values: np.ndarray, name: str) -> None:
        if not np.all(np.isfinite(values)):
            raise ValueError(f"{name}: expected finite state values, got NaN or inf")
