"""Moved to :mod:`sb3_tempo.training.replay_buffer`; this name keeps old imports working."""

from sb3_tempo.training.replay_buffer import PolicyReplayBuffer

__all__ = ["PolicyReplayBuffer"]
