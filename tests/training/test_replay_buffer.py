"""Tests of sb3_tempo.training.replay_buffer.PolicyReplayBuffer.

States encode where they came from: column 0 = env, 1 = episode id, 2 = frame index in the
episode (history rows <= 0, the reset state 0, policy frames 1, 2, ...), 3 = the row's
absolute position in its env's stream. A brute-force log of every row written gives the
expected window of every frame.
"""

from __future__ import annotations

import numpy as np
import pytest

from sb3_tempo.training.replay_buffer import PolicyReplayBuffer

STATE = 8  # small state rows keep these tests fast; the buffer does not care about 125


class Recorder:
    """Drives a buffer and keeps the full log of rows written per env."""

    def __init__(self, buffer: PolicyReplayBuffer) -> None:
        self.buffer = buffer
        self.log: list[list[tuple[np.ndarray, int, bool]]] = [[] for _ in range(buffer.n_envs)]  # (row, ep start, policy)
        self.episode_start = [-1] * buffer.n_envs
        self.frame = [0] * buffer.n_envs
        self.episode = [-1] * buffer.n_envs
        self.next_episode = 0

    def row(self, env: int, frame: int) -> np.ndarray:
        row = np.zeros(STATE, dtype=np.float32)
        row[:4] = env, self.episode[env], frame, len(self.log[env])
        return row

    def start(self, env: int, k: int) -> None:
        """Begin an episode with ``k`` history rows; the buffer keeps the last ``max_window``."""
        self.episode[env] = self.next_episode
        self.next_episode += 1
        kept = min(k, self.buffer.max_window)
        self.episode_start[env] = len(self.log[env])
        history = [self.row(env, i - k + 1) for i in range(k - kept)]  # dropped by the buffer
        for i in range(k - kept, k):
            history.append(self.row(env, i - k + 1))
            self.log[env].append((history[-1], self.episode_start[env], False))
        self.buffer.start_episode(env, np.stack(history))
        self.frame[env] = 0

    def step(self, envs: list[int] | None = None) -> None:
        if envs is None:
            rows = []
            for env in range(self.buffer.n_envs):
                self.frame[env] += 1
                rows.append(self.row(env, self.frame[env]))
                self.log[env].append((rows[-1], self.episode_start[env], True))
            self.buffer.add(np.stack(rows))
        else:
            for env in envs:
                self.frame[env] += 1
                row = self.row(env, self.frame[env])
                self.log[env].append((row, self.episode_start[env], True))
                self.buffer.add_env(env, row)

    def expected_windows(self) -> dict[tuple[int, int], np.ndarray]:
        """(env, end position) -> the window the buffer must return, for every sampleable frame:
        each env's newest ``env_capacity`` policy frames whose rows are among the ring's ``rows`` newest."""
        w, cap = self.buffer.max_window, self.buffer.env_capacity
        out = {}
        for env, log in enumerate(self.log):
            oldest = max(len(log) - self.buffer.rows, 0)
            kept = [end for end, (_, _, policy) in enumerate(log) if policy][-cap:]
            for end in kept:
                rows = [max(end - w + 1 + j, log[end][1]) for j in range(w)]
                if rows[0] >= oldest:
                    out[(env, end)] = np.stack([log[r][0] for r in rows])
        return out


def check_against_log(rec: Recorder, rng: np.random.Generator, draws: int = 4000) -> None:
    expected = rec.expected_windows()
    assert len(rec.buffer) == len(expected)
    windows = rec.buffer.sample_windows(draws, rng)
    assert windows.shape == (draws, rec.buffer.max_window, STATE) and windows.dtype == np.float32
    seen = set()
    for window in windows:
        key = (int(window[-1, 0]), int(window[-1, 3]))
        assert key in expected, f"sampled a frame that is not sampleable: {key}"
        np.testing.assert_array_equal(window, expected[key])
        # Never across an episode boundary, never from another env.
        assert np.all(window[:, 0] == window[-1, 0]) and np.all(window[:, 1] == window[-1, 1])
        seen.add(key)
    if draws >= 20 * len(expected):
        assert seen == set(expected)  # uniform over every sampleable frame


def test_windows_stay_inside_episodes_with_ring_overwrite():
    rng = np.random.default_rng(0)
    buffer = PolicyReplayBuffer(capacity=3 * 23 + 2, max_window=5, n_envs=3, warm_start=0, state_size=STATE)
    assert buffer.env_capacity == 23 and buffer.capacity == 69
    rec = Recorder(buffer)
    for env in range(3):
        rec.start(env, 5)
    remaining = rng.integers(1, 30, size=3)
    for step in range(150):
        for env in np.flatnonzero(remaining == 0):
            rec.start(int(env), int(rng.integers(1, 8)))  # k < max_window too: clamped windows
            remaining[env] = rng.integers(1, 30)
        if step % 3 == 0:
            rec.step([0, 1, 2])  # the add_env path
        else:
            rec.step()
        remaining -= 1
        if step in (4, 22, 60, 149):
            check_against_log(rec, rng)
    assert sum(len(log) for log in rec.log) > 2 * buffer.capacity  # the rings wrapped


def test_history_fills_the_first_windows():
    buffer = PolicyReplayBuffer(capacity=100, max_window=4, n_envs=1, warm_start=0, state_size=STATE)
    history = np.arange(4 * STATE, dtype=np.float32).reshape(4, STATE)  # 3 reference frames + reset state
    buffer.start_episode(0, history)
    assert len(buffer) == 0  # history rows are never window ends
    first = np.full(STATE, 100.0, dtype=np.float32)
    buffer.add(first[None])
    window = buffer.sample_windows(3, np.random.default_rng(0))
    for w in window:
        np.testing.assert_array_equal(w, np.concatenate([history[1:], first[None]]))
    # A new episode with a single history row (k = 1 < max_window): the reset state repeats.
    reset = np.full((1, STATE), -7.0, dtype=np.float32)
    buffer.start_episode(0, reset)
    second = np.full(STATE, 200.0, dtype=np.float32)
    buffer.add_env(0, second)
    windows = buffer.sample_windows(200, np.random.default_rng(1))
    ends_second = windows[windows[:, -1, 0] == 200.0]
    assert len(ends_second) > 0 and len(buffer) == 2
    np.testing.assert_array_equal(ends_second[0], np.stack([reset[0]] * 3 + [second]))
    # Longer histories keep only their last max_window rows.
    long_history = np.arange(10 * STATE, dtype=np.float32).reshape(10, STATE)
    buffer.start_episode(0, long_history)
    buffer.add_env(0, second)
    windows = buffer.sample_windows(300, np.random.default_rng(2))
    latest = windows[(windows[:, -1, 0] == 200.0) & (windows[:, 0, 0] != -7.0)]
    np.testing.assert_array_equal(latest[0], np.concatenate([long_history[-3:], second[None]]))


def test_warm_start_and_ready():
    buffer = PolicyReplayBuffer(capacity=50, max_window=3, n_envs=2, warm_start=6, state_size=STATE)
    for env in range(2):
        buffer.start_episode(env, np.zeros((3, STATE)))
    assert len(buffer) == 0 and not buffer.ready
    with pytest.raises(RuntimeError, match="sampleable"):
        buffer.sample_windows(1, np.random.default_rng(0))
    buffer.add(np.ones((2, STATE)))
    buffer.add(np.ones((2, STATE)))
    assert len(buffer) == 4 and not buffer.ready
    buffer.add(np.ones((2, STATE)))
    assert len(buffer) == 6 and buffer.ready


def test_memory_does_not_grow_with_the_window():
    small = PolicyReplayBuffer(capacity=10_000, max_window=2, n_envs=4)
    large = PolicyReplayBuffer(capacity=10_000, max_window=60, n_envs=4)
    assert small.nbytes == large.nbytes
    assert small.bytes_per_frame == large.bytes_per_frame
    assert 125 * 4 <= large.bytes_per_frame < 125 * 4 + 24  # states plus a few bytes of bookkeeping


def test_bad_arguments_name_themselves():
    with pytest.raises(ValueError, match="capacity"):
        PolicyReplayBuffer(capacity=100, max_window=60, n_envs=2)
    with pytest.raises(ValueError, match="max_window"):
        PolicyReplayBuffer(max_window=0)
    with pytest.raises(ValueError, match="n_envs"):
        PolicyReplayBuffer(n_envs=0)
    with pytest.raises(ValueError, match="warm_start"):
        PolicyReplayBuffer(warm_start=-1)
    buffer = PolicyReplayBuffer(capacity=100, max_window=4, n_envs=2, state_size=STATE)
    with pytest.raises(RuntimeError, match="start_episode"):
        buffer.add(np.zeros((2, STATE)))
    with pytest.raises(ValueError, match="history"):
        buffer.start_episode(0, np.zeros((0, STATE)))
    with pytest.raises(ValueError, match="history"):
        buffer.start_episode(0, np.zeros(STATE))
    with pytest.raises(ValueError, match="history"):
        buffer.start_episode(0, np.full((2, STATE), np.nan))
    with pytest.raises(ValueError, match="env_index"):
        buffer.start_episode(2, np.zeros((4, STATE)))
    buffer.start_episode(0, np.zeros((4, STATE)))
    buffer.start_episode(1, np.zeros((4, STATE)))
    with pytest.raises(ValueError, match="states"):
        buffer.add(np.zeros((1, STATE)))
    with pytest.raises(ValueError, match="states"):
        buffer.add(np.zeros((2, STATE + 1)))
    with pytest.raises(ValueError, match="state"):
        buffer.add_env(0, np.zeros((1, STATE)))
    with pytest.raises(ValueError, match="env_index"):
        buffer.add_env(-1, np.zeros(STATE))
    buffer.add(np.zeros((2, STATE)))
    with pytest.raises(ValueError, match="batch_size"):
        buffer.sample_windows(0, np.random.default_rng(0))


def filled_two_env_buffer(rng: np.random.Generator) -> PolicyReplayBuffer:
    """A 40-frame, window-4 buffer of two envs after one episode start each and 30 steps."""
    buffer = PolicyReplayBuffer(capacity=40, max_window=4, n_envs=2, warm_start=5, state_size=STATE)
    for env in range(2):
        buffer.start_episode(env, rng.normal(size=(4, STATE)))
    for _ in range(30):
        buffer.add(rng.normal(size=(2, STATE)))
    return buffer


def test_state_dict_round_trip():
    rng = np.random.default_rng(3)
    buffer = filled_two_env_buffer(rng)
    state = buffer.state_dict()
    twin = PolicyReplayBuffer(capacity=40, max_window=4, n_envs=2, warm_start=0, state_size=STATE)
    twin.load_state_dict(state)
    assert len(twin) == len(buffer) and twin.warm_start == 5
    np.testing.assert_array_equal(
        twin.sample_windows(64, np.random.default_rng(9)), buffer.sample_windows(64, np.random.default_rng(9))
    )
    twin.add(rng.normal(size=(2, STATE)))  # the twin carries on without touching the original
    assert state["n_written"].tolist() == buffer.state_dict()["n_written"].tolist()
    other = PolicyReplayBuffer(capacity=40, max_window=5, n_envs=2, state_size=STATE)
    with pytest.raises(ValueError, match="max_window"):
        other.load_state_dict(state)


def test_a_buffer_rebuilt_from_a_state_file_dict_of_tensors_samples_as_the_original():
    import torch

    buffer = filled_two_env_buffer(np.random.default_rng(4))
    # a state file read back with torch.load holds tensors where the buffer wrote arrays
    state = {key: torch.as_tensor(value) if isinstance(value, np.ndarray) else value for key, value in buffer.state_dict().items()}
    twin = PolicyReplayBuffer.from_state_dict(state)
    assert (twin.capacity, twin.max_window, twin.n_envs, twin.warm_start, len(twin)) == (40, 4, 2, 5, len(buffer))
    np.testing.assert_array_equal(
        twin.sample_windows(64, np.random.default_rng(9)), buffer.sample_windows(64, np.random.default_rng(9))
    )
    with pytest.raises(ValueError, match="missing field.*warm_start"):
        PolicyReplayBuffer.from_state_dict({key: value for key, value in state.items() if key != "warm_start"})


def test_the_characters_state_size():
    from sb3_tempo.character import CMU_HUMANOID

    buffer = PolicyReplayBuffer(capacity=10, max_window=2, state_size=CMU_HUMANOID.state_size)
    with pytest.raises(ValueError, match=f"\\(k >= 1, {CMU_HUMANOID.state_size}\\)"):
        buffer.start_episode(0, np.zeros((2, 8)))


def run_short_episodes(buffer: PolicyReplayBuffer, episode_steps: int, total_steps: int, seed: int = 0) -> Recorder:
    """Drive ``buffer`` with episodes of ``episode_steps`` policy frames, each after ``max_window`` history rows."""
    rec = Recorder(buffer)
    for env in range(buffer.n_envs):
        rec.start(env, buffer.max_window)
    for step in range(1, total_steps + 1):
        rec.step()
        if step % episode_steps == 0:
            for env in range(buffer.n_envs):
                rec.start(env, buffer.max_window)
    return rec


def test_a_full_buffer_holds_the_promised_policy_frames_with_13_step_episodes():
    # #14 item 3: history rows counted against the capacity; 13-step episodes with 34-row
    # histories left 28 % of the promised frames.
    buffer = PolicyReplayBuffer(capacity=2 * 1300, max_window=34, n_envs=2, warm_start=0, state_size=STATE)
    rec = run_short_episodes(buffer, 13, 3 * 1300)
    assert len(buffer) == buffer.capacity == 2600
    check_against_log(rec, np.random.default_rng(0))
    # Each kept frame costs its row plus its episode's share of history: 34 / 13 rows.
    assert buffer.rows <= 1.2 * 1300 * (1 + 34 / 13)
    assert buffer.bytes_per_frame < 1.2 * (1 + 34 / 13) * (STATE * 4 + 24)
    # Long episodes do not grow the ring beyond one episode's history.
    long = PolicyReplayBuffer(capacity=1000, max_window=30, n_envs=1, warm_start=0, state_size=STATE)
    run_short_episodes(long, 500, 3000)
    assert len(long) == 1000 and long.rows <= 1000 + 2 * 30 + 1000 // 8


def test_max_rows_bounds_the_ring_and_windows_stay_whole():
    buffer = PolicyReplayBuffer(capacity=200, max_window=10, n_envs=1, warm_start=0, state_size=STATE, max_rows=400)
    rec = run_short_episodes(buffer, 1, 1000)  # 1-step episodes would need 11 rows per frame
    assert buffer.rows == 400 and 0 < len(buffer) < 200
    check_against_log(rec, np.random.default_rng(1))
    with pytest.raises(ValueError, match="max_rows"):
        PolicyReplayBuffer(capacity=200, max_window=10, max_rows=100)


def test_a_state_that_does_not_fit_changes_nothing_and_old_states_load():
    rng = np.random.default_rng(4)
    buffer = PolicyReplayBuffer(capacity=60, max_window=4, n_envs=1, warm_start=0, state_size=STATE)
    rec = run_short_episodes(buffer, 3, 100)
    before = buffer.sample_windows(32, np.random.default_rng(0))
    state = buffer.state_dict()
    bad = dict(state, is_policy=state["is_policy"][:, :-1])
    with pytest.raises(ValueError, match="is_policy expected shape"):
        buffer.load_state_dict(bad)
    with pytest.raises(ValueError, match="finite"):
        buffer.load_state_dict(dict(state, states=np.full_like(state["states"], np.nan)))
    np.testing.assert_array_equal(buffer.sample_windows(32, np.random.default_rng(0)), before)
    check_against_log(rec, rng)
    # A state of the 0.1 layout (capacity counted rows, no clip indices, no capacity_counts).
    young = PolicyReplayBuffer(capacity=60, max_window=4, n_envs=1, warm_start=0, state_size=STATE)
    run_short_episodes(young, 20, 40)  # 2 episodes: 48 rows, the ring has not grown
    assert young.rows == 60
    legacy = {key: value for key, value in young.state_dict().items() if key not in ("capacity_counts", "clip_index", "current_clip")}
    twin = PolicyReplayBuffer(capacity=60, max_window=4, n_envs=1, warm_start=0, state_size=STATE)
    twin.load_state_dict(legacy)
    assert twin.rows == 60 and len(twin) == len(young) == 40
    np.testing.assert_array_equal(twin.sample_windows(64, np.random.default_rng(2)), young.sample_windows(64, np.random.default_rng(2)))
