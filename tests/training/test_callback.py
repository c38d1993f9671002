"""TempoCallback through SB3: the README quick start, the batched rewrite (timeout bootstrap,
returns), both reward paths agreeing, background training, logging, VecEnvs, errors."""

from __future__ import annotations

import json

import gymnasium as gym
import numpy as np
import pytest
import torch
from stable_baselines3 import PPO
from stable_baselines3.common.callbacks import BaseCallback, CallbackList
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.logger import configure
from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv, VecNormalize

import sb3_tempo.discriminators.precision as precision
from helpers import POLICY, make_env, ppo, small, synthetic_clip, vec_env
from sb3_tempo import TempoCallback, TempoPPO, TempoRewardWrapper
from sb3_tempo.training import LOG_KEYS, DiscriminatorTrainer, RolloutRecorder, level_log_keys


class Observer(BaseCallback):
    """Placed after the TempoCallback: records each step's rewards as SB3 will store them
    (relabelled, before the timeout bootstrap), truncations, and runs ``at_rollout_end``."""

    def __init__(self, tempo: TempoCallback, at_rollout_end=None) -> None:
        super().__init__()
        self.tempo, self.at_rollout_end = tempo, at_rollout_end
        self.step_rewards: list[np.ndarray] = []
        self.truncations: list[tuple[int, int, np.ndarray]] = []  # (step in rollout, env, terminal obs)
        self.checks: list = []

    def _on_rollout_start(self) -> None:
        self.step_rewards, self.truncations = [], []

    def _on_step(self) -> bool:
        for index, (done, info) in enumerate(zip(self.locals["dones"], self.locals["infos"])):
            if done and info.get("TimeLimit.truncated", False):
                self.truncations.append((len(self.step_rewards), index, info["terminal_observation"]))
        self.step_rewards.append(np.array(self.locals["rewards"], dtype=np.float32))
        return True

    def _on_rollout_end(self) -> None:
        if self.at_rollout_end is not None:
            self.checks.append(self.at_rollout_end(self))


def test_readme_quick_start_with_tempo_ppo_plain_ppo_and_make_vec_env():
    env = TempoRewardWrapper(gym.make("sb3_tempo/CMUHumanoid-Run-v0"), small("run4"))  # reward := D(m)
    model = TempoPPO("MlpPolicy", env, n_steps=64, n_epochs=1, policy_kwargs=POLICY)
    callback = TempoCallback(env, discriminator_updates=1)
    model.learn(128, callback=callback)
    assert callback.batched and callback.disc_updates_done == 2 and len(callback.replay) == 128  # warm at 64 (40 needed)
    assert all(info["r"] == 0.0 for info in model.ep_info_buffer)  # SB3's Monitor outside: batched placeholders
    assert 0.0 < callback.history[-1]["tempo/reward_mean"] < 1.0
    model = PPO("MlpPolicy", env, n_steps=64, batch_size=32, n_epochs=1, policy_kwargs=POLICY)  # plain SB3 PPO
    model.learn(64, callback=TempoCallback(env, discriminator_updates=1))
    venv = make_vec_env(
        "sb3_tempo/CMUHumanoid-Run-v0", n_envs=2, wrapper_class=TempoRewardWrapper, wrapper_kwargs=dict(config=small("run4"))
    )
    model = PPO("MlpPolicy", venv, n_steps=32, batch_size=32, n_epochs=1, policy_kwargs=POLICY)
    model.learn(128, callback=TempoCallback(venv, discriminator_updates=1))
    assert model.ep_info_buffer and np.mean([info["r"] for info in model.ep_info_buffer]) > 0.5  # Monitor inside: env reward


def test_batched_rewrite_keeps_the_timeout_bootstrap_and_recomputes_the_returns():
    env = vec_env(small("run1", score_dtype="float32"), n_envs=2, time_limit=0.2)  # 6-step episodes: many timeouts
    model = ppo(env, n_steps=32)
    # No updates: the weights that relabelled the rollout still score it at rollout end.
    tempo = TempoCallback(env, discriminator_updates=0)

    def check(observer: Observer) -> tuple[int, int]:
        buffer, gamma = model.rollout_buffer, model.gamma
        d = tempo.score_rollout()["d"]
        timeouts = np.zeros_like(d, dtype=bool)
        for step, index, terminal_obs in observer.truncations:
            with torch.no_grad():
                value = model.policy.predict_values(model.policy.obs_to_tensor(terminal_obs)[0])[0].item()
            assert buffer.rewards[step, index] == pytest.approx(d[step, index] + gamma * value, abs=1e-5)
            timeouts[step, index] = True
        np.testing.assert_allclose(buffer.rewards[~timeouts], d[~timeouts], atol=1e-6)  # elsewhere exactly D
        # Returns and advantages recomputed from the rewritten rewards (GAE by hand).
        n_steps = buffer.buffer_size
        last_values, dones = observer.locals["values"].numpy().ravel(), observer.locals["dones"]
        advantages, gae = np.zeros_like(d), 0.0
        for step in reversed(range(n_steps)):
            if step == n_steps - 1:
                non_terminal, next_values = 1.0 - dones, last_values
            else:
                non_terminal, next_values = 1.0 - buffer.episode_starts[step + 1], buffer.values[step + 1]
            delta = buffer.rewards[step] + gamma * next_values * non_terminal - buffer.values[step]
            gae = delta + gamma * model.gae_lambda * non_terminal * gae
            advantages[step] = gae
        np.testing.assert_allclose(buffer.advantages, advantages, atol=1e-4)
        np.testing.assert_allclose(buffer.returns, buffer.advantages + buffer.values, atol=1e-5)
        assert np.all(np.concatenate(observer.step_rewards) == 0.0)  # what the envs returned: placeholders
        return len(observer.truncations), int(np.ptp(d) > 0)

    observer = Observer(tempo, check)
    model.learn(128, callback=CallbackList([tempo, observer]))  # 2 rollouts of 2 x 32 steps
    assert len(observer.checks) == 2 and sum(n for n, _ in observer.checks) >= 4 and all(v for _, v in observer.checks)


@pytest.mark.parametrize("dtype, atol", [("float32", 2e-6), ("bfloat16", 5e-3)])
def test_per_step_rewards_equal_the_batched_scores_for_the_same_weights(dtype, atol):
    env = vec_env(small("run1", score_dtype=dtype), n_envs=2, time_limit=0.3)  # resets inside the rollout
    model = ppo(env, n_steps=32)
    tempo = TempoCallback(env, batched=False, discriminator_updates=5, disc_train_freq=10**9, seed=0)
    model.learn(64, callback=tempo)  # fills the replay buffer; the discriminator does not train
    assert not tempo.batched and tempo.disc_updates_done == 0
    tempo.train_discriminator()  # trained weights for the next rollout
    assert tempo.disc_updates_done == 5 and tempo.score_dtype == dtype

    def compare(observer: Observer) -> float:
        per_step = np.stack(observer.step_rewards)  # written by the per-step path during collection
        batched = tempo.score_rollout()["d"]  # the batched path, on the same windows and weights
        np.testing.assert_allclose(per_step, batched, atol=atol)
        return float(np.ptp(per_step))

    observer = Observer(tempo, compare)
    model.learn(32, callback=CallbackList([tempo, observer]), reset_num_timesteps=False)
    assert len(observer.checks) == 1 and observer.checks[0] > 0.0


def test_background_training_gives_the_same_discriminator_rewards_and_logs_as_in_line():
    results = []
    for background in (False, True):
        env = vec_env("run1", n_envs=2, time_limit=0.5)
        model = ppo(env, n_steps=64)
        callback = TempoCallback(env, discriminator_updates=4, seed=3, background_training=background)
        model.learn(384, callback=callback)  # 3 rollouts: D trains after each (the last joined at the end)
        assert callback.disc_updates_done == 12 and not callback.trainer.training_in_background
        results.append((callback.discriminator.state_dict(), model.rollout_buffer.rewards.copy(), callback.history))
    (state_a, rewards_a, history_a), (state_b, rewards_b, history_b) = results
    for key in state_a:
        torch.testing.assert_close(state_a[key], state_b[key], rtol=0, atol=0)
    np.testing.assert_array_equal(rewards_a, rewards_b)
    assert [row["step"] for row in history_b] == [100, 200, 300] and len(history_a) == len(history_b)
    for row_a, row_b in zip(history_a, history_b):
        assert row_a.keys() == row_b.keys()
        for key in row_a:
            assert row_a[key] == row_b[key] or (np.isnan(row_a[key]) and np.isnan(row_b[key])), key


def test_a_rollout_is_scored_before_its_updates_start_in_the_background(monkeypatch):
    env = vec_env("run1", n_envs=2, time_limit=0.5)
    callback = TempoCallback(env, discriminator_updates=4, seed=3)
    events = []
    score, start = RolloutRecorder.score, DiscriminatorTrainer.start_background

    def spy_score(recorder, discriminator, dtype="float32"):
        events.append(("score", discriminator is callback.discriminator, callback.trainer.training_in_background))
        return score(recorder, discriminator, dtype)

    def spy_start(trainer, step):
        started = start(trainer, step)
        events.append(("start", started, trainer.training_in_background))
        return started

    monkeypatch.setattr(RolloutRecorder, "score", spy_score)
    monkeypatch.setattr(DiscriminatorTrainer, "start_background", spy_start)
    ppo(env, n_steps=64).learn(384, callback=callback)
    # every rollout is scored by the live weights with no update running, then its updates start
    # in the background (the replay is warm from the first rollout on)
    assert events == [("score", True, False), ("start", True, True)] * 3, events


def test_background_training_errors_reach_the_main_thread(monkeypatch):
    env = vec_env("run1", n_envs=1)
    callback = TempoCallback(env, discriminator_updates=1)

    def broken_updates(batches):
        raise FloatingPointError("diverged")

    monkeypatch.setattr(callback.trainer, "run_updates", broken_updates)
    with pytest.raises(FloatingPointError, match="diverged"):
        ppo(env, n_steps=64).learn(192, callback=callback)


def test_logs_every_key_to_csv_and_json(tmp_path):
    env = vec_env("run1", n_envs=2)
    model = ppo(env, n_steps=64)
    model.set_logger(configure(str(tmp_path), ["csv", "json"]))
    callback = TempoCallback(env, discriminator_updates=2)
    model.learn(256, callback=callback)
    rows = [json.loads(line) for line in (tmp_path / "progress.json").read_text().splitlines()]
    tempo_rows = [row for row in rows if "tempo/buffer_size" in row and "time/fps" not in row]
    assert [row["tempo/buffer_size"] for row in tempo_rows] == [100, 200]
    for key in list(LOG_KEYS) + level_log_keys(["local", "global"]):
        assert all(np.isfinite(row[key]) for row in tempo_rows), key
    header = (tmp_path / "progress.csv").read_text().splitlines()[0].split(",")
    assert set(LOG_KEYS) <= set(header)
    assert [row["step"] for row in callback.history] == [100, 200]


def test_callback_without_env_builds_from_the_model():
    env = vec_env("run1", n_envs=1)
    callback = TempoCallback(discriminator_updates=1)
    assert not callback.built and callback.history == []
    with pytest.raises(RuntimeError, match="no env yet"):
        callback.save("unused.pt")
    ppo(env, n_steps=64).learn(256, callback=callback)
    assert callback.built and callback.n_envs == 1 and callback.disc_updates_done > 0
    assert [row["step"] for row in callback.history] == [100, 200] and set(LOG_KEYS) <= set(callback.history[-1])


def test_score_rollout_equals_scoring_the_windows_the_envs_recorded():
    env = vec_env("run1", n_envs=2, time_limit=0.3)  # short episodes: windows start on the reference
    callback = TempoCallback(env, discriminator_updates=2)
    ppo(env, n_steps=32).learn(64, callback=callback)
    scores = callback.score_rollout()
    for env_index in range(2):
        windows = callback.rollout_windows(env_index)
        assert windows.shape == (32, callback.max_window, 125)
        expected = callback.discriminator.score(windows, dtype=callback.score_dtype)
        for key, value in expected.items():
            np.testing.assert_array_equal(scores[key][:, env_index], value)


@pytest.mark.parametrize("native", [True, False])
def test_rollouts_are_scored_in_the_resolved_dtype(native, monkeypatch):
    monkeypatch.setattr(precision, "has_native_bfloat16", lambda device="cpu": native)
    env = vec_env("run1", n_envs=1, time_limit=0.5)
    callback = TempoCallback(env, discriminator_updates=1)
    expected = "bfloat16" if native else "float32"
    assert callback.config.score_dtype == "auto" and callback.score_dtype == expected
    seen: list[str] = []
    score = callback.discriminator.score_sequence
    monkeypatch.setattr(callback.discriminator, "score_sequence", lambda *a, **k: seen.append(k["dtype"]) or score(*a, **k))
    ppo(env, n_steps=32).learn(32, callback=callback)
    assert seen and set(seen) == {expected}


def test_clear_errors():
    env = make_env("run1")
    with pytest.raises(ValueError, match="motions: .*'run'"):
        TempoCallback(env, motions=[synthetic_clip("walk")])
    with pytest.raises(ValueError, match="same config"):
        TempoCallback(env, config=small("run3"))  # 60-frame windows; the env records 30
    with pytest.raises(ValueError, match="task_weight=0.5 but the env's TempoRewardWrapper uses 0.0"):
        TempoCallback(env, config=small("run1", task_weight=0.5))
    TempoCallback(env, config=small("run1", disc_updates=3, warm_start=10))  # training settings may differ
    with pytest.raises(ValueError, match="not wrapped with TempoRewardWrapper"):
        TempoCallback(make_vec_env("Pendulum-v1", n_envs=1))
    mixed = DummyVecEnv([lambda: make_env("run1"), lambda: make_env("run3")])
    with pytest.raises(ValueError, match="env 1 has"):
        TempoCallback(mixed)
    with pytest.raises(ValueError, match="discriminator_updates"):
        TempoCallback(env, discriminator_updates=-1)
    with pytest.raises(ValueError, match="log_interval"):
        TempoCallback(env, log_interval=0)
    with pytest.raises(ValueError, match="envs but TempoCallback was built for 1"):
        ppo(vec_env("run1", n_envs=2), n_steps=32).learn(32, callback=TempoCallback(env))


@pytest.mark.slow
def test_vec_normalize_around_subproc_vec_env_with_two_workers(tmp_path):
    env = VecNormalize(
        vec_env("run1", n_envs=2, vec_env_cls=SubprocVecEnv, vec_env_kwargs=dict(start_method="fork")), norm_reward=False
    )
    try:
        for batched in (True, False):
            model = ppo(env, n_steps=32)
            model.set_logger(configure(str(tmp_path / str(batched)), ["csv"]))
            callback = TempoCallback(env, discriminator_updates=2, batched=batched)
            model.learn(128, callback=callback)
            assert callback.batched is batched and callback.disc_updates_done > 0 and len(callback.replay) == 128
            windows = callback.replay.sample_windows(8, np.random.default_rng(0))
            assert np.all(windows[:, -1, 2] > 0.2)  # raw root heights (m), not normalised observations
            header = (tmp_path / str(batched) / "progress.csv").read_text().splitlines()[0]
            assert "tempo/disc_loss" in header and "tempo/reward_mean" in header
        # The workers hold no discriminator: nothing to keep in step.
        assert env.get_attr("discriminator") == [None, None]
    finally:
        env.close()
    normalised = VecNormalize(vec_env("run1", n_envs=1))
    with pytest.warns(UserWarning, match="norm_reward"):
        ppo(normalised, n_steps=32).learn(32, callback=TempoCallback(normalised))
