"""A replay buffer of policy frames that serves state windows by index.

Every frame is stored ONCE, in a per-environment ring of rows, together with the position
where its episode starts; a window is gathered at sampling time from the frame and its
predecessors in the same episode. Memory therefore does not grow with the window size.

Episode starts: :meth:`PolicyReplayBuffer.start_episode` stores *history* rows (the
reference frames before the reset, then the reset state) that are never sampled as window
ends but fill the start of windows ending in the episode's first frames, so that a
discriminator sees a full window from the first step on.

Capacity counts POLICY frames: the buffer keeps the newest ``capacity // n_envs`` policy
frames of each env, and the history rows their windows need come on top. The ring starts
with one row per policy frame and grows (by an eighth or more, never shrinking) when a new
row would overwrite a row a kept frame still needs, up to ``max_rows``: short episodes
cost ``max_window`` extra rows each (13-step episodes with 34-frame windows: about 3.6 rows
per kept frame).

Many clips: each episode remembers the index of the reference clip it followed
(``start_episode(..., clip_index=i)``), and ``sample_windows(..., return_clip_indices=True)``
returns every window's clip index, so a multi-clip discriminator can judge each window
against its own clip.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from sb3_tempo.training.replay_state import ReplayBufferState

_MAX_CLIP_INDEX = np.iinfo(np.int16).max
#: Default bound on stored rows per kept policy frame (history included), see ``max_rows``.
DEFAULT_MAX_ROWS_PER_FRAME = 8


class PolicyReplayBuffer(ReplayBufferState):
    """Per-environment ring buffers of state rows with episode boundaries.

    A row at absolute position ``a`` (count of rows ever written to its env) lives in slot
    ``a % rows``. The window ending at ``a`` is rows ``a - max_window + 1 ... a``, each
    clamped to the first stored row of ``a``'s episode: windows never cross an episode
    boundary. With ``max_window`` history rows (the usual case) no clamping happens; with
    fewer, the earliest history row is repeated. A frame is *sampleable* while it is one of
    its env's newest ``env_capacity`` policy frames (added with :meth:`add` / :meth:`add_env`,
    not a history row) and every row its window needs is still stored.

    :param capacity: policy frames kept (history rows do not count), split evenly across
        environments (``capacity // n_envs`` each; the remainder is unused).
    :param max_window: frames per sampled window.
    :param n_envs: number of environments that write frames.
    :param warm_start: sampleable frames needed before :attr:`ready` is true.
    :param state_size: floats per state row.
    :param max_rows: most rows stored (policy and history), all envs together; default
        ``8 * capacity``. Past it the oldest rows are overwritten even if kept frames need them
        (then fewer than ``capacity`` frames are sampleable: only with episodes of a few steps).
    """

    def __init__(
        self,
        capacity: int = 100_000,
        max_window: int = 60,
        n_envs: int = 1,
        warm_start: int = 300,
        state_size: int = 125,
        max_rows: int | None = None,
    ) -> None:
        for name, value, minimum in (("max_window", max_window, 1), ("n_envs", n_envs, 1), ("state_size", state_size, 1)):
            if int(value) != value or value < minimum:
                raise ValueError(f"{name}: expected an integer of at least {minimum}, got {value!r}")
        if int(warm_start) != warm_start or warm_start < 0:
            raise ValueError(f"warm_start: expected a non-negative integer, got {warm_start!r}")
        if int(capacity) != capacity or capacity // n_envs < max_window:
            raise ValueError(
                f"capacity: expected at least max_window * n_envs = {max_window * n_envs} policy frames, got {capacity!r}"
            )
        self.max_window = int(max_window)
        self.n_envs = int(n_envs)
        self.warm_start = int(warm_start)
        self.state_size = int(state_size)
        self.env_capacity = int(capacity) // self.n_envs
        self.capacity = self.env_capacity * self.n_envs
        max_rows = DEFAULT_MAX_ROWS_PER_FRAME * self.capacity if max_rows is None else max_rows
        if int(max_rows) != max_rows or max_rows < self.capacity:
            raise ValueError(f"max_rows: expected an integer of at least capacity = {self.capacity}, got {max_rows!r}")
        #: Most rows per env (see ``max_rows``).
        self.max_env_rows = int(max_rows) // self.n_envs
        self._allocate(self.env_capacity)
        self._current_clip = np.zeros(self.n_envs, dtype=np.int64)
        self._n_written = np.zeros(self.n_envs, dtype=np.int64)
        self._current_start = np.full(self.n_envs, -1, dtype=np.int64)  # -1: no episode begun
        # Absolute positions of the kept policy frames: ordinal o (count of policy frames
        # before it) in slot o % env_capacity; _n_policy counts them.
        self._policy_pos = np.zeros((self.n_envs, self.env_capacity), dtype=np.int64)
        self._n_policy = np.zeros(self.n_envs, dtype=np.int64)
        self._sampleable: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None  # cache

    def _allocate(self, rows: int) -> None:
        self._rows = int(rows)
        self._room = 0  # rows that may be written before _make_room checks again
        self._states = np.zeros((self.n_envs, rows, self.state_size), dtype=np.float32)
        # Absolute position of the first stored row of each slot's episode (its "episode id").
        self._episode_start = np.full((self.n_envs, rows), -1, dtype=np.int64)
        self._is_policy = np.zeros((self.n_envs, rows), dtype=bool)
        # each row's episode's clip; int16 keeps the bookkeeping at a few bytes per frame
        self._clip_index = np.zeros((self.n_envs, rows), dtype=np.int16)

    @property
    def rows(self) -> int:
        """Rows each env's ring holds now (grows from ``env_capacity`` as histories need)."""
        return self._rows

    # ------------------------------------------------------------------ ring size
    def _oldest_kept(self) -> np.ndarray:
        """Absolute position of each env's oldest kept policy frame (``n_written`` where none)."""
        n = self._n_policy
        oldest = self._policy_pos[np.arange(self.n_envs), np.maximum(n - self.env_capacity, 0) % self.env_capacity]
        return np.where(n > 0, oldest, self._n_written)

    def _make_room(self, new_rows: np.ndarray) -> None:
        """Grow the rings so that writing ``new_rows[e]`` rows to env ``e`` keeps every row a kept frame
        (or the current episode's next frames) needs; up to :attr:`max_env_rows`.

        The first needed row never moves back, so after a check the ring has room for
        ``_room`` more rows per env without checking again.
        """
        most = int(new_rows.max())
        if self._room >= most:
            self._room -= most
            return
        oldest = self._oldest_kept()
        stored = self._episode_start[np.arange(self.n_envs), oldest % self._rows]
        # a kept frame not written yet (the one being added) belongs to the current episode
        episode = np.where(oldest >= self._n_written, self._current_start, stored)
        first_needed = np.where(self._n_policy > 0, np.maximum(oldest - self.max_window + 1, episode), self._n_written)
        # the current episode's next frame needs its last max_window - 1 rows
        last = self._n_written + new_rows - 1
        current = np.where(self._current_start >= 0, np.maximum(last - self.max_window + 1, self._current_start), last)
        needed = int(np.max(last + 1 - np.minimum(first_needed, current)))
        if needed > self._rows and self._rows < self.max_env_rows:
            self._resize(min(max(needed, self._rows + self._rows // 8), self.max_env_rows))
        # at max_rows the ring overwrites what it must: nothing left to check
        self._room = max(self._rows - needed, 0) if self._rows < self.max_env_rows else 1 << 62

    def _resize(self, rows: int) -> None:
        old = (self._states, self._episode_start, self._is_policy, self._clip_index)
        old_rows = self._rows
        self._allocate(rows)
        for env in range(self.n_envs):
            written = int(self._n_written[env])
            positions = np.arange(max(written - min(old_rows, rows), 0), written)
            for new, previous in zip((self._states, self._episode_start, self._is_policy, self._clip_index), old):
                new[env, positions % rows] = previous[env, positions % old_rows]
        self._sampleable = None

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
        history = np.asarray(history, dtype=np.float32)
        if history.ndim != 2 or history.shape[0] < 1 or history.shape[1] != self.state_size:
            raise ValueError(f"history: expected shape (k >= 1, {self.state_size}), got {history.shape}")
        self._check_finite(history, "history")
        history = history[-self.max_window :]
        self._current_clip[env_index] = int(clip_index)
        self._current_start[env_index] = -1  # the ended episode's rows are no longer needed for new frames
        new_rows = np.zeros(self.n_envs, dtype=np.int64)
        new_rows[env_index] = len(history)
        self._make_room(new_rows)
        self._current_start[env_index] = self._n_written[env_index]
        for row in history:
            self._write(env_index, row, is_policy=False)

    def add(self, states: np.ndarray) -> None:
        """Append one policy frame per environment (the states after a vectorised step).

        :param states: ``(n_envs, state_size)``.
        """
        states = self._as_states(states)
        if tuple(states.shape) != (self.n_envs, self.state_size):
            raise ValueError(f"states: expected shape ({self.n_envs}, {self.state_size}), got {tuple(states.shape)}")
        self._check_finite(states, "states")
        missing = np.flatnonzero(self._current_start < 0)
        if missing.size:
            raise RuntimeError(f"add: call start_episode(env_index, history) first for env(s) {missing.tolist()}")
        envs = np.arange(self.n_envs)
        self._keep_policy(envs)
        self._make_room(np.ones(self.n_envs, dtype=np.int64))
        slots = self._n_written % self._rows
        self._store_rows(envs, slots, states)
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
        state = self._as_states(state)
        if tuple(state.shape) != (self.state_size,):
            raise ValueError(f"state: expected shape ({self.state_size},), got {tuple(state.shape)}")
        self._check_finite(state, "state")
        if self._current_start[env_index] < 0:
            raise RuntimeError(f"add_env: call start_episode({env_index}, history) first")
        self._keep_policy(np.array([env_index]))
        new_rows = np.zeros(self.n_envs, dtype=np.int64)
        new_rows[env_index] = 1
        self._make_room(new_rows)
        self._write(env_index, state, is_policy=True)

    def _as_states(self, values: Any) -> np.ndarray:
        """``values`` as the storage's array type (float32)."""
        return np.asarray(values, dtype=np.float32)

    def _store_rows(self, envs: np.ndarray | int, slots: np.ndarray | int, rows: np.ndarray) -> None:
        """Write ``rows`` into the state storage at ``(envs, slots)`` (bookkeeping is the caller's)."""
        self._states[envs, slots] = rows

    def _keep_policy(self, envs: np.ndarray) -> None:
        """Record that the next row of each of ``envs`` is a policy frame (before writing it)."""
        self._policy_pos[envs, self._n_policy[envs] % self.env_capacity] = self._n_written[envs]
        self._n_policy[envs] += 1

    def _write(self, env_index: int, row: np.ndarray, is_policy: bool) -> None:
        slot = self._n_written[env_index] % self._rows
        self._store_rows(env_index, slot, row)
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
            slots = np.arange(self._rows)[None, :]
            position = written - 1 - (written - 1 - slots) % self._rows  # absolute row in each slot
            oldest_stored = np.maximum(written - self._rows, 0)
            first_needed = np.maximum(position - self.max_window + 1, self._episode_start)
            kept = position >= self._oldest_kept()[:, None]  # one of the env's newest env_capacity policy frames
            ok = (position >= 0) & self._is_policy & kept & (first_needed >= oldest_stored)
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
        return self._gather(envs[picks], positions[picks], starts[picks], return_clip_indices)

    def newest_positions(self) -> np.ndarray:
        """The absolute position of each env's newest row ``(n_envs,)`` (``-1`` where none): right
        after :meth:`add`, the frames just added, which :meth:`windows_at` serves while they are stored."""
        return self._n_written - 1

    def holds_windows(self, env_indices: np.ndarray, positions: np.ndarray) -> np.ndarray:
        """Whether each ``(env, absolute position)`` is a policy frame whose whole window is still stored.

        :param env_indices: the envs, any shape.
        :param positions: absolute positions (e.g. from :meth:`newest_positions`), the same shape.
        """
        envs, positions = np.asarray(env_indices, dtype=np.int64), np.asarray(positions, dtype=np.int64)
        written = self._n_written[envs]
        oldest_stored = np.maximum(written - self._rows, 0)
        inside = (positions >= oldest_stored) & (positions < written)
        slots = np.where(inside, positions, 0) % self._rows
        first_needed = np.maximum(positions - self.max_window + 1, self._episode_start[envs, slots])
        return inside & self._is_policy[envs, slots] & (first_needed >= oldest_stored)

    def windows_at(
        self, env_indices: np.ndarray, positions: np.ndarray, return_clip_indices: bool = False
    ) -> np.ndarray | tuple[np.ndarray, np.ndarray]:
        """Return the ``(k, max_window, state_size)`` windows ending at given policy frames, as
        :meth:`sample_windows` builds them (e.g. to score stored frames again).

        :param env_indices: ``(k,)`` the envs.
        :param positions: ``(k,)`` absolute positions; every one must pass :meth:`holds_windows`.
        :param return_clip_indices: also return the ``(k,)`` clip index of each window's episode.
        """
        envs, positions = np.asarray(env_indices, dtype=np.int64).reshape(-1), np.asarray(positions, dtype=np.int64).reshape(-1)
        if envs.shape != positions.shape:
            raise ValueError(f"positions: expected one per env index ({envs.shape}), got {positions.shape}")
        if not np.all(self.holds_windows(envs, positions)):
            raise ValueError("positions: some windows are no longer stored whole (or are not policy frames); see holds_windows")
        starts = self._episode_start[envs, positions % self._rows]
        return self._gather(envs, positions, starts, return_clip_indices)

    def _gather(
        self, envs: np.ndarray, positions: np.ndarray, starts: np.ndarray, return_clip_indices: bool
    ) -> np.ndarray | tuple[np.ndarray, np.ndarray]:
        """The windows ending at ``(envs, positions)`` (episode starts ``starts``), clamped to their episodes."""
        offsets = np.arange(self.max_window) - (self.max_window - 1)
        rows = np.maximum(positions[:, None] + offsets[None, :], starts[:, None])
        flat_rows = envs[:, None] * self._rows + rows % self._rows
        windows = self._take_rows(flat_rows)
        if return_clip_indices:
            return windows, self._clip_index.reshape(-1)[flat_rows[:, -1]].astype(np.int64)
        return windows

    def _take_rows(self, flat_rows: np.ndarray) -> np.ndarray:
        """The state rows at ``flat_rows`` (indices into all envs' rings laid end to end)."""
        return np.take(self._states.reshape(-1, self.state_size), flat_rows, axis=0)

    def __len__(self) -> int:
        """Number of sampleable policy frames held."""
        return int(self._sampleable_frames()[1].size)

    @property
    def ready(self) -> bool:
        """Whether at least ``warm_start`` frames are sampleable."""
        return len(self) >= self.warm_start

    @property
    def nbytes(self) -> int:
        """Bytes of storage (states, episode starts, policy flags, clips, kept positions, counters)."""
        arrays = (
            self._states,
            self._episode_start,
            self._is_policy,
            self._clip_index,
            self._policy_pos,
            self._n_policy,
            self._n_written,
            self._current_start,
            self._current_clip,
        )
        return int(sum(a.nbytes for a in arrays))

    @property
    def bytes_per_frame(self) -> float:
        """:attr:`nbytes` per policy frame of capacity; does not depend on ``max_window`` until
        histories make the ring grow (:attr:`rows`)."""
        return self.nbytes / self.capacity

    # ------------------------------------------------------------------ checks
    def _check_env_index(self, env_index: int) -> int:
        if int(env_index) != env_index or not 0 <= env_index < self.n_envs:
            raise ValueError(f"env_index: expected an integer in [0, {self.n_envs}), got {env_index!r}")
        return int(env_index)

    @staticmethod
    def _check_finite(values: np.ndarray, name: str) -> None:
        if not np.all(np.isfinite(values)):
            raise ValueError(f"{name}: expected finite state values, got NaN or inf")
