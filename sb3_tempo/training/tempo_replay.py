"""``TempoReplayBuffer``: SB3's ``ReplayBuffer`` that remembers where each transition's style
reward came from, so that it can be scored again with a newer discriminator.

For every stored transition it keeps two more numbers: the absolute position of the transition's
motion frame in the :class:`~sb3_tempo.training.TempoCallback`'s
:class:`~sb3_tempo.training.PolicyReplayBuffer` (which holds each frame once, with its episode's
start, and serves the window ending at it), and the env's own reward (the task term the style
reward is combined with). That is 12 bytes per transition (12 MB for SAC's 10⁶) instead of a
window of ``max_window x state_size`` floats (30 KB for run4's 60 x 125). Windows can be
rebuilt while the callback's buffer still stores them: about its ``replay_capacity`` newest
frames (``TempoConfig.replay_capacity``, 10⁵ by default).

The off-policy recipes (:class:`~sb3_tempo.recipes.OffPolicySettings`) use it; for your own
algorithm pass ``replay_buffer_class=TempoReplayBuffer``. It pickles with the two arrays, so
``save_replay_buffer`` / ``load_replay_buffer`` keep them, and a buffer that is not yet full
pickles only its stored rows (a checkpoint at 5·10⁴ of SAC's 10⁶ holds 5 % of the file a full
one would); loading gives back the whole capacity.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from stable_baselines3.common.buffers import ReplayBuffer


class TempoReplayBuffer(ReplayBuffer):
    """SB3's ``ReplayBuffer`` (same arguments) with each transition's frame position and env reward.

    :attr:`frame_positions` ``(buffer_size, n_envs)`` int64: the transition's frame in the
    TempoCallback's policy-frame buffer, ``-1`` where none was noted (its reward cannot be
    rescored and is kept); :attr:`env_rewards` ``(buffer_size, n_envs)`` float32.
    """

    def __init__(self, buffer_size: int, observation_space: Any, action_space: Any, *args: Any, **kwargs: Any) -> None:
        super().__init__(buffer_size, observation_space, action_space, *args, **kwargs)
        self.frame_positions = np.full((self.buffer_size, self.n_envs), -1, dtype=np.int64)
        self.env_rewards = np.zeros((self.buffer_size, self.n_envs), dtype=np.float32)
        self._noted_slot: int | None = None

    def __getstate__(self) -> dict[str, Any]:
        state = self.__dict__.copy()
        if self.full:
            return state
        # the rows not yet written hold their array's initial value: leave them out of the pickle
        rows = min(self.pos + 1, self.buffer_size) if self.optimize_memory_usage else self.pos  # + the next observation
        trimmed = {}
        for name, value in state.items():
            if isinstance(value, np.ndarray) and value.ndim >= 1 and value.shape[0] == self.buffer_size:
                state[name] = value[:rows]
                # the first unwritten row stands for all of them (zeros; -1 in frame_positions)
                trimmed[name] = value[rows].copy() if rows < self.buffer_size else None
        state["_stored_rows"] = {"fill": trimmed}  # the rows kept are the trimmed arrays' length
        return state

    def __setstate__(self, state: dict[str, Any]) -> None:
        stored = state.pop("_stored_rows", None)  # absent in a full buffer's pickle and in older ones
        if stored is not None:
            for name, fill in stored["fill"].items():
                rows = state[name]
                whole = np.zeros((state["buffer_size"], *rows.shape[1:]), dtype=rows.dtype)  # untouched pages stay unallocated
                if fill is not None and np.any(fill):  # (older pickles: a number, 0 or -1)
                    whole[len(rows) :] = fill
                whole[: len(rows)] = rows
                state[name] = whole
        self.__dict__.update(state)

    def note_sources(self, frame_positions: np.ndarray, env_rewards: np.ndarray) -> None:
        """Record the sources of the transitions the next :meth:`add` stores (call it just before,
        e.g. from a callback's ``_on_step``).

        :param frame_positions: ``(n_envs,)`` each env's frame position in the policy-frame buffer.
        :param env_rewards: ``(n_envs,)`` the envs' own rewards of the step.
        """
        self.frame_positions[self.pos] = np.asarray(frame_positions, dtype=np.int64).reshape(self.n_envs)
        self.env_rewards[self.pos] = np.asarray(env_rewards, dtype=np.float32).reshape(self.n_envs)
        self._noted_slot = self.pos

    def add(self, *args: Any, **kwargs: Any) -> None:
        if self._noted_slot != self.pos:  # nobody noted this transition: it must not keep an older one's sources
            self.frame_positions[self.pos] = -1
        self._noted_slot = None
        super().add(*args, **kwargs)

    def newest_slots(self, count: int | None = None) -> np.ndarray:
        """The buffer rows of the newest ``count`` steps (all stored ones if ``None``), newest first.

        :param count: steps (each holds one transition per env).
        """
        stored = self.buffer_size if self.full else self.pos
        count = stored if count is None else min(int(count), stored)
        return (self.pos - 1 - np.arange(count)) % self.buffer_size


__all__ = ["TempoReplayBuffer"]
