"""Tests of sb3_tempo.training.device_replay.DeviceReplayBuffer against the numpy PolicyReplayBuffer
fed the same episodes (the numpy one episode by episode, the device one a step's starts at once)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from sb3_tempo.training.device_replay import DeviceReplayBuffer
from sb3_tempo.training.replay_buffer import PolicyReplayBuffer

STATE, WINDOW, ENVS = 6, 5, 4


def _feed(numpy_buffer: PolicyReplayBuffer, device_buffer: DeviceReplayBuffer, steps: int, seed: int) -> None:
    """Random episodes (2 to 9 steps, histories of 1 to 7 rows) into both buffers."""
    rng = np.random.default_rng(seed)
    left = np.zeros(ENVS, dtype=np.int64)  # steps left in each env's episode (0: starts now)
    for _ in range(steps):
        starting = np.flatnonzero(left == 0)
        rows = int(rng.integers(1, 8))
        histories = rng.normal(size=(len(starting), rows, STATE)).astype(np.float32)
        clips = rng.integers(0, 3, size=len(starting))
        for env, history, clip in zip(starting, histories, clips):
            numpy_buffer.start_episode(int(env), history, clip_index=int(clip))
        device_buffer.start_episodes(torch.as_tensor(starting), torch.as_tensor(histories), clips)
        left[starting] = rng.integers(2, 10, size=len(starting))
        states = rng.normal(size=(ENVS, STATE)).astype(np.float32)
        numpy_buffer.add(states)
        device_buffer.add(torch.as_tensor(states))
        left -= 1


def _draws(buffer: PolicyReplayBuffer, seed: int) -> tuple[np.ndarray, np.ndarray]:
    windows, clips = buffer.sample_windows(256, np.random.default_rng(seed), return_clip_indices=True)
    return np.asarray(torch.as_tensor(windows).cpu()), clips


@pytest.mark.parametrize("max_rows", [None, 60])  # 60: the rings are bounded and overwrite
def test_same_contents_and_draws_as_the_numpy_buffer(max_rows):
    kwargs = dict(capacity=40, max_window=WINDOW, n_envs=ENVS, warm_start=12, state_size=STATE, max_rows=max_rows)
    numpy_buffer, device_buffer = PolicyReplayBuffer(**kwargs), DeviceReplayBuffer(**kwargs, device="cpu")
    for round_ in range(3):
        _feed(numpy_buffer, device_buffer, 25, seed=round_)
        assert len(device_buffer) == len(numpy_buffer) and device_buffer.ready == numpy_buffer.ready
        assert device_buffer.rows == numpy_buffer.rows
        windows, clips = _draws(device_buffer, round_)
        expected_windows, expected_clips = _draws(numpy_buffer, round_)
        np.testing.assert_array_equal(windows, expected_windows)
        np.testing.assert_array_equal(clips, expected_clips)
    assert numpy_buffer.rows > 40 // ENVS  # the histories made the rings grow
    expected = numpy_buffer.state_dict()
    for key, value in device_buffer.state_dict().items():
        np.testing.assert_array_equal(value, expected[key], err_msg=key)


def test_sampling_returns_device_tensors_and_clips_in_numpy():
    buffer = DeviceReplayBuffer(capacity=40, max_window=WINDOW, n_envs=ENVS, warm_start=4, state_size=STATE)
    buffer.start_episodes(np.arange(ENVS), torch.zeros((ENVS, WINDOW, STATE)), np.array([0, 1, 2, 1]))
    buffer.add(torch.ones((ENVS, STATE)))
    windows, clips = buffer.sample_windows(8, np.random.default_rng(0), return_clip_indices=True)
    assert isinstance(windows, torch.Tensor) and windows.shape == (8, WINDOW, STATE) and windows.device == buffer.device
    assert isinstance(clips, np.ndarray) and clips.dtype == np.int64
    torch.testing.assert_close(windows[:, -1], torch.ones((8, STATE)))  # the policy frame ends each window
    torch.testing.assert_close(windows[:, :-1], torch.zeros((8, WINDOW - 1, STATE)))  # its history before it
    assert buffer.nbytes > ENVS * buffer.rows * STATE * 4
    with pytest.raises(ValueError, match="finite"):
        buffer.add(torch.full((ENVS, STATE), float("nan")))
    with pytest.raises(ValueError, match="env_indices"):
        buffer.start_episodes(np.array([0, 0]), torch.zeros((2, 1, STATE)), np.array([0, 0]))


def test_state_dicts_move_between_the_numpy_and_the_device_buffer():
    kwargs = dict(capacity=40, max_window=WINDOW, n_envs=ENVS, warm_start=12, state_size=STATE)
    numpy_buffer, device_buffer = PolicyReplayBuffer(**kwargs), DeviceReplayBuffer(**kwargs)
    _feed(numpy_buffer, device_buffer, 30, seed=7)
    restored = PolicyReplayBuffer(**kwargs)
    restored.load_state_dict(device_buffer.state_dict())
    converted = DeviceReplayBuffer.from_buffer(numpy_buffer, "cpu")
    host = device_buffer.to_host()
    loaded = DeviceReplayBuffer(**kwargs)
    loaded.load_state_dict(numpy_buffer.state_dict())
    expected = _draws(numpy_buffer, 3)
    for buffer in (restored, converted, host, loaded):
        np.testing.assert_array_equal(_draws(buffer, 3)[0], expected[0])
    # the copies are independent: writing one leaves the other as it was
    converted.add(torch.zeros((ENVS, STATE)))
    np.testing.assert_array_equal(_draws(numpy_buffer, 3)[0], expected[0])
    # a state that does not fit changes nothing
    other = PolicyReplayBuffer(capacity=40, max_window=WINDOW + 1, n_envs=ENVS, warm_start=12, state_size=STATE)
    before = _draws(device_buffer, 4)
    with pytest.raises(ValueError, match="max_window"):
        device_buffer.load_state_dict(other.state_dict())
    np.testing.assert_array_equal(_draws(device_buffer, 4)[0], before[0])
