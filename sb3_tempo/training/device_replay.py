"""``DeviceReplayBuffer``: :class:`~sb3_tempo.training.replay_buffer.PolicyReplayBuffer` with its
state rows in one torch tensor on a device, written and sampled there.

The bookkeeping (episode starts, policy flags, clips, counters: a few ints per row) stays in
numpy on the host, so ring growth, which frames are sampleable, the warm start and the draws
from the generator are the numpy buffer's own code; only the ``(n_envs, rows, state_size)``
states move. A whole step's episode starts are written at once (:meth:`start_episodes`), and
:meth:`sample_windows` returns the windows as a tensor on the device (clip indices in numpy).

One difference from feeding a numpy buffer episode by episode: the ring checks its room once
per batch of episode starts instead of once per episode, so it may grow at another step; the
stored and sampleable frames are the same, but with the ring at another size the same
generator draws can pick other frames of them.
"""

from __future__ import annotations

import copy

import numpy as np
import torch

from sb3_tempo.training.replay_buffer import _MAX_CLIP_INDEX, PolicyReplayBuffer
from sb3_tempo.training.replay_state import ReplayBufferState


class DeviceReplayBuffer(PolicyReplayBuffer):
    """A :class:`PolicyReplayBuffer` (same arguments and semantics) whose states live on ``device``.

    :param device: torch device of the state rows.
    """

    def __init__(
        self,
        capacity: int = 100_000,
        max_window: int = 60,
        n_envs: int = 1,
        warm_start: int = 300,
        state_size: int = 125,
        max_rows: int | None = None,
        device: str | torch.device = "cpu",
    ) -> None:
        self.device = torch.device(device)  # before the base allocates the rows
        super().__init__(capacity, max_window, n_envs, warm_start, state_size, max_rows)

    @classmethod
    def from_buffer(cls, buffer: PolicyReplayBuffer, device: str | torch.device) -> "DeviceReplayBuffer":
        """A device buffer with ``buffer``'s configuration and contents (copied)."""
        new = cls(buffer.capacity, buffer.max_window, buffer.n_envs, buffer.warm_start, buffer.state_size,
                  buffer.max_env_rows * buffer.n_envs, device)  # fmt: skip
        new._take(buffer)
        return new

    def to_host(self) -> PolicyReplayBuffer:
        """A numpy :class:`PolicyReplayBuffer` with this buffer's contents (copied)."""
        host = PolicyReplayBuffer(self.capacity, self.max_window, self.n_envs, self.warm_start, self.state_size,
                                  self.max_env_rows * self.n_envs)  # fmt: skip
        for key, value in vars(self).items():
            if key not in ("device", "_states"):
                setattr(host, key, copy.deepcopy(value))
        host._states = self._states.cpu().numpy().copy()
        return host

    def _take(self, buffer: PolicyReplayBuffer) -> None:
        """Copy ``buffer``'s rows and bookkeeping (a numpy or device buffer of the same configuration)."""
        for key, value in vars(buffer).items():
            if key not in ("device", "_states"):
                setattr(self, key, copy.deepcopy(value))
        self._states = torch.as_tensor(buffer._states).to(self.device, torch.float32, copy=True)
        self._sampleable = None

    # ------------------------------------------------------------------ storage
    def _allocate(self, rows: int) -> None:
        self._rows = int(rows)
        self._room = 0
        self._states = torch.zeros((self.n_envs, self._rows, self.state_size), dtype=torch.float32, device=self.device)
        self._episode_start = np.full((self.n_envs, self._rows), -1, dtype=np.int64)
        self._is_policy = np.zeros((self.n_envs, self._rows), dtype=bool)
        self._clip_index = np.zeros((self.n_envs, self._rows), dtype=np.int16)

    def _resize(self, rows: int) -> None:
        """Grow the rings to ``rows`` slots, moving every env's newest rows at once."""
        old_states, old_start, old_policy, old_clip = self._states, self._episode_start, self._is_policy, self._clip_index
        old_rows = self._rows
        self._allocate(rows)
        keep = min(old_rows, rows)
        positions = self._n_written[:, None] - keep + np.arange(keep)[None, :]
        envs, column = np.nonzero(positions >= 0)
        positions = positions[envs, column]
        new_slots, old_slots = positions % rows, positions % old_rows
        self._episode_start[envs, new_slots] = old_start[envs, old_slots]
        self._is_policy[envs, new_slots] = old_policy[envs, old_slots]
        self._clip_index[envs, new_slots] = old_clip[envs, old_slots]
        envs_t = torch.as_tensor(envs, device=self.device)
        old_slots_t = torch.as_tensor(old_slots, device=self.device)
        self._states[envs_t, torch.as_tensor(new_slots, device=self.device)] = old_states[envs_t, old_slots_t]
        self._sampleable = None

    # ------------------------------------------------------------------ writing
    def start_episodes(
        self, env_indices: np.ndarray | torch.Tensor, histories: torch.Tensor | np.ndarray, clip_indices: np.ndarray | torch.Tensor
    ) -> None:
        """Begin new episodes in several envs at once (as :meth:`start_episode` for each).

        :param env_indices: ``(k,)`` distinct env indices.
        :param histories: ``(k, h, state_size)`` each episode's rows (reference frames before the
            reset, then the reset state), ``h >= 1``; only the last ``max_window`` are kept.
        :param clip_indices: ``(k,)`` the clip each episode follows.
        """
        envs = _host_ints(env_indices)
        clips = _host_ints(clip_indices)
        if len(envs) == 0:
            return
        if envs.min() < 0 or envs.max() >= self.n_envs or len(np.unique(envs)) != len(envs):
            raise ValueError(f"env_indices: expected distinct integers in [0, {self.n_envs}), got {envs.tolist()}")
        if clips.shape != envs.shape or clips.min() < 0 or clips.max() > _MAX_CLIP_INDEX:
            raise ValueError(f"clip_indices: expected {len(envs)} integers in [0, {_MAX_CLIP_INDEX}], got {clips.tolist()}")
        rows = self._as_states(histories)
        if rows.ndim != 3 or rows.shape[0] != len(envs) or rows.shape[1] < 1 or rows.shape[2] != self.state_size:
            raise ValueError(f"histories: expected shape ({len(envs)}, h >= 1, {self.state_size}), got {tuple(rows.shape)}")
        self._check_finite(rows, "history")
        rows = rows[:, -self.max_window :]
        h = rows.shape[1]
        self._current_clip[envs] = clips
        self._current_start[envs] = -1  # the ended episodes' rows are no longer needed for new frames
        new_rows = np.zeros(self.n_envs, dtype=np.int64)
        new_rows[envs] = h
        self._make_room(new_rows)
        self._current_start[envs] = self._n_written[envs]
        positions = self._n_written[envs, None] + np.arange(h)[None, :]
        slots = positions % self._rows
        self._store_rows(envs[:, None], slots, rows)
        self._episode_start[envs[:, None], slots] = self._current_start[envs, None]
        self._is_policy[envs[:, None], slots] = False
        self._clip_index[envs[:, None], slots] = clips[:, None]
        self._n_written[envs] += h
        self._sampleable = None

    def start_episode(self, env_index: int, history: np.ndarray | torch.Tensor, clip_index: int = 0) -> None:
        """Begin a new episode in env ``env_index`` (see :meth:`PolicyReplayBuffer.start_episode`)."""
        env_index = self._check_env_index(env_index)
        if int(clip_index) != clip_index or not 0 <= clip_index <= _MAX_CLIP_INDEX:
            raise ValueError(f"clip_index: expected an integer in [0, {_MAX_CLIP_INDEX}], got {clip_index!r}")
        history = torch.as_tensor(history, dtype=torch.float32)
        if history.ndim != 2 or history.shape[0] < 1 or history.shape[1] != self.state_size:
            raise ValueError(f"history: expected shape (k >= 1, {self.state_size}), got {tuple(history.shape)}")
        self.start_episodes(np.array([env_index]), history[None], np.array([int(clip_index)]))

    def _as_states(self, values: np.ndarray | torch.Tensor) -> torch.Tensor:
        """``values`` (a tensor on any device, or numpy) as float32 on this buffer's device."""
        return torch.as_tensor(values, dtype=torch.float32).to(self.device)

    def _store_rows(self, envs: np.ndarray | int, slots: np.ndarray | int, rows: torch.Tensor) -> None:
        self._states[torch.as_tensor(envs, device=self.device), torch.as_tensor(slots, device=self.device)] = rows

    # ------------------------------------------------------------------ reading
    def _take_rows(self, flat_rows: np.ndarray) -> torch.Tensor:
        """The state rows at ``flat_rows``, gathered on the device: :meth:`sample_windows` and
        :meth:`windows_at` return tensors on the device (clip indices in numpy)."""
        return self._states.reshape(-1, self.state_size)[torch.as_tensor(flat_rows, device=self.device)]

    @property
    def nbytes(self) -> int:
        """Bytes of storage: the device states plus the host bookkeeping."""
        host = (self._episode_start, self._is_policy, self._clip_index, self._policy_pos, self._n_policy,
                self._n_written, self._current_start, self._current_clip)  # fmt: skip
        return int(self._states.numel() * self._states.element_size() + sum(a.nbytes for a in host))

    # ------------------------------------------------------------------ persistence (numpy, as the base writes it)
    def state_dict(self) -> dict:
        """The numpy buffer's :meth:`~PolicyReplayBuffer.state_dict` (states copied to the host)."""
        view = copy.copy(self)
        view._states = self._states.cpu().numpy()
        return ReplayBufferState.state_dict(view)

    def load_state_dict(self, state: dict) -> None:
        """Restore a :meth:`state_dict` (of this or a numpy buffer); a state that does not fit
        raises a ``ValueError`` and changes nothing."""
        host = PolicyReplayBuffer(self.capacity, self.max_window, self.n_envs, self.warm_start, self.state_size,
                                  self.max_env_rows * self.n_envs)  # fmt: skip
        host.load_state_dict(state)
        self._take(host)

    @staticmethod
    def _check_finite(values: np.ndarray | torch.Tensor, name: str) -> None:
        finite = torch.isfinite(values).all() if isinstance(values, torch.Tensor) else np.all(np.isfinite(values))
        if not bool(finite):
            raise ValueError(f"{name}: expected finite state values, got NaN or inf")


def _host_ints(values: np.ndarray | torch.Tensor) -> np.ndarray:
    """``values`` as a 1-D int64 numpy array (one host copy of a tensor)."""
    if isinstance(values, torch.Tensor):
        values = values.detach().cpu().numpy()
    return np.asarray(values, dtype=np.int64).reshape(-1)


__all__ = ["DeviceReplayBuffer"]
