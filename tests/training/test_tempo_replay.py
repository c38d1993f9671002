"""TempoReplayBuffer pickles only the rows it has stored while it is not full, and loads back
with its whole capacity: same transitions, same sources, same place to write next."""

from __future__ import annotations

import pickle

import numpy as np
import pytest
from gymnasium import spaces
from stable_baselines3.common.save_util import load_from_pkl, save_to_pkl

from sb3_tempo.training import TempoReplayBuffer

OBSERVATION = spaces.Box(-10.0, 10.0, shape=(50,), dtype=np.float32)
ACTION = spaces.Box(-1.0, 1.0, shape=(8,), dtype=np.float32)


def filled_buffer(capacity: int, steps: int, n_envs: int = 2, **kwargs) -> TempoReplayBuffer:
    buffer = TempoReplayBuffer(capacity, OBSERVATION, ACTION, n_envs=n_envs, **kwargs)
    rng = np.random.default_rng(0)
    for step in range(steps):
        observation = rng.normal(size=(n_envs, 50)).astype(np.float32)
        if step % 3:  # some transitions have no noted sources (their frame position stays -1)
            buffer.note_sources(np.arange(n_envs) + 10 * step, rng.normal(size=n_envs))
        buffer.add(observation, observation + 1, rng.uniform(-1, 1, (n_envs, 8)), rng.normal(size=n_envs), np.zeros(n_envs), [{}] * n_envs)
    return buffer


def assert_same_buffer(loaded: TempoReplayBuffer, original: TempoReplayBuffer) -> None:
    assert (loaded.buffer_size, loaded.pos, loaded.full, loaded.n_envs) == (original.buffer_size, original.pos, original.full, original.n_envs)
    for name in ("observations", "actions", "rewards", "dones", "timeouts", "frame_positions", "env_rewards"):
        np.testing.assert_array_equal(getattr(loaded, name), getattr(original, name), err_msg=name)
    if getattr(original, "next_observations", None) is not None:
        np.testing.assert_array_equal(loaded.next_observations, original.next_observations)


def test_a_buffer_that_is_not_full_pickles_its_stored_rows_only(tmp_path):
    capacity, steps = 20_000, 300
    buffer = filled_buffer(capacity, steps)
    path = tmp_path / "buffer.pkl"
    save_to_pkl(path, buffer)
    full_bytes = capacity * 4 * (50 + 50 + 8 + 1 + 1)  # float32 observations, next ones, actions, rewards, env rewards
    assert path.stat().st_size < 2 * full_bytes * steps / (capacity // 2)  # about the stored share, not the capacity
    loaded = load_from_pkl(path)
    assert_same_buffer(loaded, buffer)
    assert loaded.observations.shape == (capacity // 2, 2, 50) and (loaded.frame_positions[steps:] == -1).all()
    # it goes on where it stopped: the next transition lands in row 300 and sampling sees every stored row
    loaded.note_sources(np.array([7, 8]), np.array([0.5, 0.25]))
    loaded.add(np.ones((2, 50)), np.ones((2, 50)), np.zeros((2, 8)), np.ones(2), np.zeros(2), [{}, {}])
    assert loaded.pos == steps + 1 and loaded.frame_positions[steps].tolist() == [7, 8]
    assert loaded.sample(64).observations.shape == (64, 50)


def test_a_full_buffer_and_one_that_wrapped_round_trip_unchanged():
    wrapped = filled_buffer(100, 130)
    assert wrapped.full and wrapped.pos == 30
    assert_same_buffer(pickle.loads(pickle.dumps(wrapped)), wrapped)


@pytest.mark.parametrize("steps", [0, 1, 57])
def test_memory_optimised_buffers_keep_the_next_observation_of_the_newest_transition(steps):
    buffer = filled_buffer(200, steps, n_envs=1, optimize_memory_usage=True, handle_timeout_termination=False)
    assert getattr(buffer, "next_observations", None) is None
    loaded = pickle.loads(pickle.dumps(buffer))
    assert_same_buffer(loaded, buffer)
    if steps:  # next_observations of row pos - 1 live in observations[pos]
        np.testing.assert_array_equal(loaded.observations[steps], buffer.observations[steps])
