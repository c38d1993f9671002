"""The per-step reward paths in the main process: SAC (the callback relabels each step before
SB3 stores it) and TempoVecRewardWrapper (scores inside VecNormalize with the callback's discriminator)."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
from stable_baselines3 import SAC
from stable_baselines3.common.callbacks import BaseCallback, CallbackList
from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv, VecNormalize

from helpers import make_env, ppo, vec_env
from sb3_tempo.training import StepRelabeler, TempoCallback
from sb3_tempo.wrapper import TempoVecRewardWrapper


class StepWindows(BaseCallback):
    """After the TempoCallback: each step's windows (as the callback scored them) and the update count then."""

    def __init__(self, tempo: TempoCallback) -> None:
        super().__init__()
        self.tempo = tempo
        self.windows: list[np.ndarray] = []
        self.updates: list[int] = []

    def _on_step(self) -> bool:
        self.windows.append(self.tempo.relabeler.scorer.windows().copy())
        self.updates.append(self.tempo.disc_updates_done)
        return True


@pytest.mark.parametrize("normalize", [False, True])
def test_sac_stores_the_discriminators_scores_of_its_windows(normalize):
    env = DummyVecEnv([lambda: make_env("run1")])
    if normalize:
        env = VecNormalize(env, norm_reward=True)  # SAC stores VecNormalize's *original* rewards
    model = SAC("MlpPolicy", env, learning_starts=10, batch_size=16, buffer_size=200, policy_kwargs=dict(net_arch=[32]), seed=0)
    tempo = TempoCallback(env, disc_train_freq=20, discriminator_updates=2)
    steps = StepWindows(tempo)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        model.learn(50, callback=CallbackList([tempo, steps]))  # trains at 20 (not warm: 40 frames needed) and 40
    assert any("norm_reward" in str(w.message) for w in caught) == normalize
    assert isinstance(tempo.relabeler, StepRelabeler) and not tempo.batched and tempo.disc_updates_done == 2
    stored = model.replay_buffer.rewards[: model.replay_buffer.pos, 0]
    assert len(stored) == 50 and np.all((stored >= 0) & (stored <= 1))
    # Steps 41-50 were scored with the final weights: SAC stored D of exactly those windows.
    after = [i for i, n in enumerate(steps.updates) if n == 2]
    assert len(after) == 10
    final = tempo.discriminator.score(np.concatenate([steps.windows[i] for i in after]))["d"]
    np.testing.assert_allclose(stored[after], final, atol=1e-6)
    # Steps before the update got the weights then, not the final ones.
    before = [i for i, n in enumerate(steps.updates) if n == 0]
    stale = tempo.discriminator.score(np.concatenate([steps.windows[i] for i in before]))["d"]
    assert np.abs(stored[before] - stale).max() > 1e-3


@pytest.mark.slow
def test_vec_reward_wrapper_inside_vec_normalize_scores_with_the_callbacks_discriminator():
    inner = TempoVecRewardWrapper(vec_env("run1", n_envs=2, vec_env_cls=SubprocVecEnv, vec_env_kwargs=dict(start_method="fork")))
    env = VecNormalize(inner, norm_obs=False, norm_reward=True)
    try:
        model = ppo(env, n_steps=32)
        tempo = TempoCallback(env, discriminator_updates=2)
        with warnings.catch_warnings():
            warnings.filterwarnings("error", message=".*norm_reward")  # VecNormalize sees the style rewards
            model.learn(128, callback=tempo)
        assert inner.discriminator is tempo.discriminator  # a reference, not a copy
        assert not tempo.batched and tempo.disc_updates_done == 4  # in line, after both rollouts (64 frames each)
        assert env.ret_rms.mean > 0.05  # returns of style rewards, not of placeholders (0)
        # The next step's rewards are the discriminator's scores of the envs' windows.
        env.step(np.zeros((2,) + env.action_space.shape, dtype=np.float32))
        original = env.get_original_reward()
        np.testing.assert_allclose(original, tempo.discriminator.score(inner.scorer.windows())["d"], atol=1e-6)
        assert np.all((original > 0) & (original < 1)) and np.isfinite(tempo.history[-1]["tempo/reward_mean"])
    finally:
        env.close()
