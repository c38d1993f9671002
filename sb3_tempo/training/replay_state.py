"""Saving and restoring a :class:`~sb3_tempo.training.replay_buffer.PolicyReplayBuffer`:
``state_dict`` / ``check_state_dict`` / ``load_state_dict`` (a check that changes nothing comes
before any change). A mixin: it reads and writes the buffer's arrays.
"""

from __future__ import annotations

from typing import Any

import numpy as np


class ReplayBufferState:
    """The persistence half of the replay buffer (see the module docstring)."""

    def state_dict(self) -> dict[str, Any]:
        """Return the configuration, the arrays (copies of the slots written so far) and counters,
        for :meth:`load_state_dict`."""
        used = min(self._rows, int(self._n_written.max()))
        return {
            "capacity": self.capacity,
            "max_window": self.max_window,
            "n_envs": self.n_envs,
            "warm_start": self.warm_start,
            "state_size": self.state_size,
            "capacity_counts": "policy_frames",
            "rows": self._rows,
            "states": self._states[:, :used].copy(),
            "episode_start": self._episode_start[:, :used].copy(),
            "is_policy": self._is_policy[:, :used].copy(),
            "n_written": self._n_written.copy(),
            "current_start": self._current_start.copy(),
            "clip_index": self._clip_index[:, :used].copy(),
            "current_clip": self._current_clip.copy(),
        }

    @classmethod
    def from_state_dict(cls, state: dict[str, Any]) -> Any:
        """A buffer of the state's own capacity, ``max_window``, ``n_envs``, warm start and
        ``state_size``, restored from it (e.g. a state file's, to sample the policy windows it kept).

        :raises ValueError: naming the field that is missing or does not fit.
        """
        sizes = ("capacity", "max_window", "n_envs", "warm_start", "state_size")
        missing = [key for key in sizes if key not in state]
        if missing:
            raise ValueError(f"state: missing field(s) {', '.join(missing)}")
        buffer = cls(*(int(state[key]) for key in sizes))
        buffer.load_state_dict(state)
        return buffer

    def check_state_dict(self, state: dict[str, Any]) -> dict[str, np.ndarray]:
        """Check that :meth:`load_state_dict` can restore ``state`` (changing nothing); return its arrays.

        The file's ring may hold more rows than this buffer's (its histories made it grow);
        capacity, ``max_window``, ``n_envs`` and ``state_size`` must match. States of older
        versions (capacity counting rows, no clip indices) load too. Arrays may be NumPy arrays
        or CPU tensors (a state file read back with ``torch.load``).

        :raises ValueError: naming the field that does not fit.
        """
        for key in ("capacity", "max_window", "n_envs", "state_size"):
            if key not in state:
                raise ValueError(f"state: missing field {key!r}")
            if int(state[key]) != getattr(self, key):
                raise ValueError(f"state: {key} is {state[key]} but this buffer has {getattr(self, key)}")
        missing = [key for key in ("states", "episode_start", "is_policy", "n_written", "current_start") if key not in state]
        if missing:
            raise ValueError(f"state: missing field(s) {', '.join(missing)}")
        arrays = {key: np.asarray(value) for key, value in state.items() if hasattr(value, "shape")}  # ndarrays and tensors
        used = arrays["states"].shape[1] if arrays["states"].ndim == 3 else -1
        rows = int(state.get("rows", used))  # older states: every slot, no "rows"
        if not self.max_window <= rows <= max(self.max_env_rows, rows if "capacity_counts" not in state else 0):
            raise ValueError(f"state: rows is {rows}, expected {self.max_window} to {self.max_env_rows} per env")
        written = arrays["n_written"].astype(np.int64) if arrays["n_written"].shape == (self.n_envs,) else None
        if written is None or used != min(rows, int(written.max(initial=0))) and used != rows:
            raise ValueError(f"state: states expected shape ({self.n_envs}, slots written, {self.state_size}), got {arrays['states'].shape}")
        shapes = {
            "states": (self.n_envs, used, self.state_size),
            "episode_start": (self.n_envs, used),
            "is_policy": (self.n_envs, used),
            "clip_index": (self.n_envs, used),
            "n_written": (self.n_envs,),
            "current_start": (self.n_envs,),
            "current_clip": (self.n_envs,),
        }
        for key, shape in shapes.items():
            if key in arrays and arrays[key].shape != shape:
                raise ValueError(f"state: {key} expected shape {shape}, got {arrays[key].shape}")
        written, current = arrays["n_written"].astype(np.int64), arrays["current_start"].astype(np.int64)
        if np.any(written < 0) or np.any(current > written) or np.any(current < -1):
            raise ValueError("state: n_written/current_start are not consistent counters")
        if not np.all(np.isfinite(arrays["states"])):
            raise ValueError("state: states expected finite values, got NaN or inf")
        return arrays

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore a :meth:`state_dict` of a buffer with the same capacity, ``max_window``, ``n_envs``,
        ``state_size``; a state that does not fit raises a ``ValueError`` and changes nothing."""
        arrays = self.check_state_dict(state)
        used = arrays["states"].shape[1]
        self._allocate(int(state.get("rows", used)))
        self._states[:, :used] = arrays["states"]
        self._episode_start[:, :used] = arrays["episode_start"]
        self._is_policy[:, :used] = arrays["is_policy"]
        # Clip indices came later: a state without them is of single-clip episodes (clip 0).
        self._clip_index[:, :used] = arrays.get("clip_index", 0)
        self._current_clip[...] = arrays.get("current_clip", 0)
        self._n_written[...] = arrays["n_written"]
        self._current_start[...] = arrays["current_start"]
        self.warm_start = int(state.get("warm_start", self.warm_start))
        self._rebuild_kept_positions()
        self._sampleable = None

    def _rebuild_kept_positions(self) -> None:
        """Renumber the stored policy frames: the newest ``env_capacity`` of each env are kept."""
        self._policy_pos[...] = 0
        self._n_policy[...] = 0
        for env in range(self.n_envs):
            written = int(self._n_written[env])
            positions = np.arange(max(written - self._rows, 0), written)
            policy = positions[self._is_policy[env, positions % self._rows]][-self.env_capacity :]
            self._policy_pos[env, np.arange(len(policy)) % self.env_capacity] = policy
            self._n_policy[env] = len(policy)
