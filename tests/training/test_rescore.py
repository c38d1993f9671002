"""Fresh rewards for off-policy algorithms: ``TempoCallback(rescore=...)`` gives the stored
transitions of SAC's replay buffer the current discriminator's rewards after each discriminator
training; without it they keep the rewards paid when they were collected."""

from __future__ import annotations

import numpy as np
import pytest
from stable_baselines3 import SAC
from stable_baselines3.common.callbacks import BaseCallback, CallbackList
from stable_baselines3.common.vec_env import DummyVecEnv

from helpers import make_env, small
from sb3_tempo.training import PolicyReplayBuffer, TempoCallback, TempoReplayBuffer
from sb3_tempo.wrapper import score_windows


class StepRewards(BaseCallback):
    """After the TempoCallback: the rewards each step was given when collected, and its windows."""

    def __init__(self, tempo: TempoCallback) -> None:
        super().__init__()
        self.tempo = tempo
        self.rewards: list[np.ndarray] = []
        self.windows: list[np.ndarray] = []

    def _on_step(self) -> bool:
        self.rewards.append(np.array(self.locals["rewards"], dtype=np.float32))
        self.windows.append(self.tempo.relabeler.scorer.windows().copy())
        return True


def sac_run(rescore, n_envs: int = 2, steps: int = 120, config=None, disc_train_freq: int = 30):
    config = config or small("run1", task_weight=0.5)  # a task term too: the env rewards must be kept apart
    env = DummyVecEnv([lambda: make_env(config, time_limit=1.0) for _ in range(n_envs)])
    model = SAC("MlpPolicy", env, learning_starts=20, batch_size=16, buffer_size=1000, policy_kwargs=dict(net_arch=[16]), seed=0,
                replay_buffer_class=TempoReplayBuffer)  # fmt: skip
    tempo = TempoCallback(env, disc_train_freq=disc_train_freq, discriminator_updates=2, rescore=rescore, seed=0)
    record = StepRewards(tempo)
    model.learn(steps, callback=CallbackList([tempo, record]))
    return model, tempo, record


def current_rewards(tempo: TempoCallback, windows: np.ndarray, env_rewards: np.ndarray) -> np.ndarray:
    clips = np.zeros(len(windows), dtype=np.int64)
    return score_windows(tempo.discriminator, tempo.config, windows, clips, env_rewards)[0]


def test_rescoring_gives_the_buffer_the_current_discriminators_rewards():
    model, tempo, record = sac_run("all")
    buffer = model.replay_buffer
    steps = buffer.pos
    assert steps == 60 and tempo.disc_updates_done >= 2 and tempo.rescore_stats["calls"] >= 1
    # the last training was at step 60 (120 transitions): every stored transition was rescored then
    windows = np.stack(record.windows)  # (steps, n_envs, window, state)
    expected = current_rewards(tempo, windows.reshape(-1, *windows.shape[2:]), buffer.env_rewards[:steps].reshape(-1))
    np.testing.assert_allclose(buffer.rewards[:steps].reshape(-1), expected, atol=1e-5)
    collected = np.stack(record.rewards)
    assert np.abs(collected - buffer.rewards[:steps]).max() > 1e-3  # they were stale before
    assert tempo.rescore_stats["transitions"] >= 120
    # the env's own rewards were kept apart (task_weight 0.5): they are the wrapper's
    assert np.all(np.isfinite(buffer.env_rewards[:steps])) and np.abs(buffer.env_rewards[:steps]).max() > 0


def test_without_rescoring_the_buffer_keeps_the_rewards_paid_when_collected():
    model, tempo, record = sac_run(None)
    buffer = model.replay_buffer
    assert tempo.rescorer is None and tempo.rescore_stats["calls"] == 0 and tempo.disc_updates_done >= 2
    np.testing.assert_array_equal(buffer.rewards[: buffer.pos], np.stack(record.rewards))


def test_rescoring_the_most_recent_transitions_only():
    # 50 steps of 2 envs; the discriminator trains after steps 30 and 45 (not warm at 15), and the
    # newest 40 transitions (20 steps) are rescored each time: steps 11-30, then 26-45
    model, tempo, record = sac_run(40, steps=100)
    buffer = model.replay_buffer
    windows, collected = np.stack(record.windows), np.stack(record.rewards)
    assert buffer.pos == 50 and tempo.rescore_stats["calls"] == 2 and tempo.rescore_stats["transitions"] == 80
    np.testing.assert_array_equal(buffer.rewards[:10], collected[:10])  # never among the newest 40
    # steps 26-50 have the final discriminator's rewards (rescored after step 45, or collected after it)
    expected = current_rewards(tempo, windows[25:].reshape(-1, *windows.shape[2:]), buffer.env_rewards[25:50].reshape(-1))
    np.testing.assert_allclose(buffer.rewards[25:50].reshape(-1), expected, atol=1e-5)
    # steps 11-25 have the rewards of the discriminator after step 30: neither the collected nor the final ones
    stale = current_rewards(tempo, windows[10:25].reshape(-1, *windows.shape[2:]), buffer.env_rewards[10:25].reshape(-1))
    assert np.abs(buffer.rewards[10:25].reshape(-1) - stale).max() > 1e-3
    assert np.abs(buffer.rewards[10:25] - collected[10:25]).max() > 1e-3


def test_rescoring_needs_a_tempo_replay_buffer():
    env = DummyVecEnv([lambda: make_env("run1", time_limit=1.0)])
    model = SAC("MlpPolicy", env, learning_starts=5, batch_size=8, buffer_size=100, policy_kwargs=dict(net_arch=[8]), seed=0)
    with pytest.raises(ValueError, match="rescore: SAC stores transitions in a ReplayBuffer; .*TempoReplayBuffer"):
        model.learn(5, callback=TempoCallback(env, rescore="all"))
    with pytest.raises(ValueError, match="rescore: expected a positive number"):
        TempoCallback(env, rescore=0)


def test_transitions_whose_windows_are_gone_keep_their_rewards():
    # the callback keeps about 40 frames: older ones cannot be rescored; one training (and one
    # rescoring) after the last step, so what is held now is what was held when it rescored
    config = small("run1", replay_capacity=40, warm_start=20)
    model, tempo, record = sac_run("all", n_envs=1, steps=100, config=config, disc_train_freq=100)
    buffer, collected = model.replay_buffer, np.stack(record.rewards)
    assert tempo.rescore_stats["calls"] == 1
    held = tempo.replay.holds_windows(np.zeros(buffer.pos, dtype=np.int64), buffer.frame_positions[: buffer.pos, 0])
    assert 0 < held.sum() < buffer.pos and not held[0] and held[-1]
    np.testing.assert_array_equal(buffer.rewards[: buffer.pos, 0][~held], collected[~held, 0])


def test_windows_at_serves_the_windows_sampling_builds():
    rng = np.random.default_rng(0)
    replay = PolicyReplayBuffer(capacity=30, max_window=4, n_envs=2, warm_start=0, state_size=3)
    for env in range(2):
        replay.start_episode(env, rng.normal(size=(2, 3)))
    positions = []
    for _ in range(12):
        replay.add(rng.normal(size=(2, 3)))
        positions.append(replay.newest_positions().copy())
    positions = np.array(positions)  # (12, 2)
    envs = np.broadcast_to(np.arange(2), positions.shape)
    assert replay.holds_windows(envs, positions).all() and not replay.holds_windows(np.array([0]), np.array([0])).any()  # a history row
    windows = replay.windows_at(envs[:, 0], positions[:, 0])
    assert windows.shape == (12, 4, 3)
    np.testing.assert_array_equal(windows[5, :-1], windows[4, 1:])  # consecutive frames of one episode
    np.testing.assert_array_equal(windows[0, 0], windows[0, 1])  # clamped to the episode's first row
    with pytest.raises(ValueError, match="no longer stored whole"):
        replay.windows_at(np.array([0]), np.array([999]))
