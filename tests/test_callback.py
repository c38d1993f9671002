"""TempoCallback: batched vs per-step rewards, the timeout bootstrap, logging, save/load, VecEnvs."""

from __future__ import annotations

import json
import os

import numpy as np
import pytest
import torch
from stable_baselines3.common.callbacks import BaseCallback, CallbackList
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.logger import configure
from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv, VecNormalize

import gymnasium as gym
from stable_baselines3 import PPO

from sb3_tempo.callback import LOG_KEYS, TempoCallback, TempoCheckpointCallback, level_log_keys, load_discriminator
from sb3_tempo.envs import CMUHumanoidEnv
from sb3_tempo.ppo import TempoPPO
from sb3_tempo.wrapper import TempoRewardWrapper
from test_wrapper import make_env, reference_clip, small, synthetic_clip

POLICY = dict(net_arch=[32, 32])


def vec_env(config="run1", n_envs=2, time_limit=2.0, vec_env_cls=DummyVecEnv, **kwargs):
    cfg = small(config) if isinstance(config, str) else config
    clip = reference_clip("run")
    return make_vec_env(
        CMUHumanoidEnv,
        n_envs=n_envs,
        seed=0,
        env_kwargs=dict(motion=clip, time_limit=time_limit),
        wrapper_class=TempoRewardWrapper,
        wrapper_kwargs=dict(config=cfg),
        vec_env_cls=vec_env_cls,
        **kwargs,
    )


def ppo(env, n_steps=32, **kwargs):
    return TempoPPO("MlpPolicy", env, n_steps=n_steps, n_epochs=1, policy_kwargs=POLICY, seed=0, **kwargs)


class RecordingTempoCallback(TempoCallback):
    """Keeps the wrappers scoring per step while the callback also rewrites rewards (batched).

    The wrappers' per-step rewards then are the 'placeholders', so a correct rewrite leaves the
    rollout buffer as it was; it also records the terminal observations of truncated episodes.
    """

    def _on_training_start(self) -> None:
        super()._on_training_start()
        self.training_env.env_method("set_per_step", True)
        self.push_discriminator()
        self.truncations: list[tuple[int, int, int, np.ndarray]] = []  # (rollout, step, env, terminal obs)
        self.rollouts = 0
        self.rewards_before: list[np.ndarray] = []
        self.rewards_after: list[np.ndarray] = []

    def _on_step(self) -> bool:
        for index, (done, info) in enumerate(zip(self.locals["dones"], self.locals["infos"])):
            if done and info.get("TimeLimit.truncated", False):
                self.truncations.append((self.rollouts, len(self._rollout_ends), index, info["terminal_observation"]))
        return super()._on_step()

    def _on_rollout_end(self) -> None:
        super()._on_rollout_end()
        self.rollouts += 1

    def _training_done(self, stats, updates):
        super()._training_done(stats, updates)
        self.push_discriminator()  # a batched callback pushes nothing; these wrappers score per step

    def _write_batched_rewards(self) -> None:
        buffer = self.model.rollout_buffer
        self.rewards_before.append(buffer.rewards.copy())
        super()._write_batched_rewards()
        self.rewards_after.append(buffer.rewards.copy())
        # What the rewrite must hold, computed now (before PPO and D update): per truncation
        # (written reward, style reward + γ·V(terminal_obs)).
        style = self.score_rollout()["d"]
        self.bootstrap_checks = []
        for rollout, step, index, terminal_obs in self.truncations:
            if rollout == self.rollouts:
                with torch.no_grad():
                    value = self.model.policy.predict_values(self.model.policy.obs_to_tensor(terminal_obs)[0])[0].item()
                self.bootstrap_checks.append((buffer.rewards[step, index], style[step, index] + self.model.gamma * value))
        self.gae_inputs = dict(
            rewards=buffer.rewards.copy(),
            values=buffer.values.copy(),
            episode_starts=buffer.episode_starts.copy(),
            advantages=buffer.advantages.copy(),
            last_values=self.locals["values"].numpy().ravel(),
            dones=self.locals["dones"].copy(),
        )


def test_batched_rewards_equal_per_step_rewards_and_keep_the_timeout_bootstrap():
    # float32 scoring: both paths exact, so they agree to float rounding
    env = vec_env(small("run1", score_dtype="float32"), n_envs=2, time_limit=0.2)  # 6 steps: many truncations
    model = ppo(env, n_steps=32)
    # In line: the per-step wrappers must score with the weights the batched path scores with.
    callback = RecordingTempoCallback(env, discriminator_updates=3, background_training=False)
    model.learn(128, callback=callback)  # 2 rollouts of 64 frames; D trains after each (warm start 40 frames)
    assert callback.batched and callback.disc_updates_done == 6
    assert len(callback.truncations) > 4
    for before, after in zip(callback.rewards_before, callback.rewards_after):
        np.testing.assert_allclose(after, before, atol=2e-5)
    # The last rollout: the bootstrap γ·V(terminal_obs) is still in the rewritten rewards.
    assert len(callback.bootstrap_checks) >= 2
    for written, expected in callback.bootstrap_checks:
        assert written == pytest.approx(expected, abs=1e-4)
    # Returns were recomputed from the rewritten rewards (GAE by hand).
    g = callback.gae_inputs
    gamma, lam, n_steps = model.gamma, model.gae_lambda, len(g["rewards"])
    advantages = np.zeros_like(g["rewards"])
    gae = 0.0
    for step in reversed(range(n_steps)):
        if step == n_steps - 1:
            next_non_terminal, next_values = 1.0 - g["dones"], g["last_values"]
        else:
            next_non_terminal, next_values = 1.0 - g["episode_starts"][step + 1], g["values"][step + 1]
        delta = g["rewards"][step] + gamma * next_values * next_non_terminal - g["values"][step]
        gae = delta + gamma * lam * next_non_terminal * gae
        advantages[step] = gae
    np.testing.assert_allclose(g["advantages"], advantages, atol=1e-4)


def test_background_training_gives_the_same_discriminator_rewards_and_logs_as_in_line():
    results = []
    for background in (False, True):
        env = vec_env("run1", n_envs=2, time_limit=0.5)
        model = ppo(env, n_steps=64)
        callback = TempoCallback(env, discriminator_updates=4, seed=3, background_training=background)
        model.learn(384, callback=callback)  # 3 rollouts: D trains after each (the last joined at the end)
        assert callback._pending_training is None and callback.disc_updates_done == 12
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


def test_background_training_errors_reach_the_main_thread():
    env = vec_env("run1", n_envs=1)
    model = ppo(env, n_steps=64)
    callback = TempoCallback(env, discriminator_updates=1)

    def broken_updates(batches):
        raise FloatingPointError("diverged")

    callback._run_updates = broken_updates
    with pytest.raises(FloatingPointError, match="diverged"):
        model.learn(192, callback=callback)


def test_batched_rewrite_changes_placeholders_into_style_rewards():
    env = vec_env("run1", n_envs=1, time_limit=0.2)
    model = ppo(env, n_steps=32)
    callback = TempoCallback(env, discriminator_updates=0)
    model.learn(32, callback=callback)
    assert env.env_method("get_per_step") == [False]
    buffer = model.rollout_buffer
    d = callback.score_rollout()["d"]
    plain = np.isclose(buffer.rewards, d, atol=1e-6)  # steps without a timeout: exactly D
    assert plain.mean() > 0.5
    assert np.all(buffer.rewards[~plain] != 0.0)  # timeouts: D + γ·V(terminal_obs), not the placeholder 0


def test_logs_every_key_to_csv_and_json(tmp_path):
    env = vec_env("run1", n_envs=2)
    model = ppo(env, n_steps=64)
    model.set_logger(configure(str(tmp_path), ["csv", "json"]))
    callback = TempoCallback(env, discriminator_updates=2)
    model.learn(256, callback=callback)
    rows = [json.loads(line) for line in (tmp_path / "progress.json").read_text().splitlines()]
    tempo_rows = [row for row in rows if "tempo/buffer_size" in row and "time/fps" not in row]
    assert len(tempo_rows) == 256 // 100
    for key in list(LOG_KEYS) + level_log_keys(["local", "global"]):
        assert all(np.isfinite(row[key]) for row in tempo_rows), key
    header = (tmp_path / "progress.csv").read_text().splitlines()[0].split(",")
    assert set(LOG_KEYS) <= set(header)


def test_callback_without_env_builds_from_the_model_and_keeps_history():
    env = vec_env("run1", n_envs=1)
    callback = TempoCallback(discriminator_updates=1)
    assert not callback.built
    with pytest.raises(RuntimeError, match="no env yet"):
        callback.save("unused.pt")
    model = ppo(env, n_steps=64)
    model.learn(256, callback=callback)
    assert callback.built and callback.n_envs == 1 and callback.disc_updates_done > 0
    assert [row["step"] for row in callback.history] == [100, 200]
    assert set(LOG_KEYS) <= set(callback.history[-1])


def test_bfloat16_batched_scoring_stays_close_to_the_per_step_rewards():
    env = vec_env(small("run1").replace(score_dtype="bfloat16"), n_envs=1, time_limit=0.2)
    model = ppo(env, n_steps=32)
    # in line, so that the per-step wrappers score with the weights the batched path scores with
    callback = RecordingTempoCallback(env, discriminator_updates=3, background_training=False)
    model.learn(128, callback=callback)  # D trains after rollouts 2-4: rollouts 3 and 4 score trained weights
    assert callback.score_dtype == "bfloat16" and callback.disc_updates_done == 9 and len(callback.rewards_after) == 4
    for before, after in zip(callback.rewards_before, callback.rewards_after):
        np.testing.assert_allclose(after, before, atol=5e-3)


def test_score_rollout_equals_scoring_the_windows_the_wrappers_saw():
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


def test_save_load_round_trip_gives_identical_outputs(tmp_path):
    env = vec_env("run1", n_envs=1)
    model = ppo(env, n_steps=64)
    callback = TempoCallback(env, discriminator_updates=3, save_buffer=True, seed=0)
    model.learn(128, callback=callback)
    path = callback.save(tmp_path)
    assert path == tmp_path / "tempo.pt" and not list(tmp_path.glob("*.tmp"))
    restored = TempoCallback(env)
    restored.load(path)
    windows = callback.replay.sample_windows(16, np.random.default_rng(1))
    for key, value in callback.discriminator.score(windows).items():
        np.testing.assert_array_equal(restored.discriminator.score(windows)[key], value)
    np.testing.assert_array_equal(load_discriminator(path).score(windows)["d"], callback.discriminator.score(windows)["d"])
    assert len(restored.replay) == len(callback.replay)
    assert restored.optimizer.state_dict()["state"][0]["step"] == callback.optimizer.state_dict()["state"][0]["step"]
    # The same draws and the same update after restoring: training resumes where it stopped.
    stats_a = callback.train_discriminator(1)
    stats_b = restored.train_discriminator(1)
    assert stats_a["disc_loss"] == pytest.approx(stats_b["disc_loss"], rel=1e-6)


def test_load_rejects_a_file_for_another_window(tmp_path):
    cb30 = TempoCallback(make_env("run1"))
    path = cb30.save(tmp_path / "run1.pt")
    with pytest.raises(ValueError, match="windows"):
        TempoCallback(make_env("run3")).load(path)
    (tmp_path / "junk.pt").write_bytes(b"not a checkpoint")
    with pytest.raises(ValueError, match="junk.pt: not a Tempo-Match state file"):
        cb30.load(tmp_path / "junk.pt")


def test_checkpoint_callback_saves_tempo_state_beside_each_model(tmp_path):
    env = vec_env("run1", n_envs=1)
    model = ppo(env, n_steps=32)
    tempo = TempoCallback(env, discriminator_updates=1, save_buffer=True)
    checkpoints = TempoCheckpointCallback(tempo, save_freq=32, save_path=str(tmp_path), name_prefix="rl")
    model.learn(64, callback=CallbackList([tempo, checkpoints]))
    assert (tmp_path / "rl_64_steps.zip").is_file() and (tmp_path / "rl_tempo_64_steps.pt").is_file()
    resumed = TempoPPO.load(tmp_path / "rl_64_steps.zip", env=env)
    resumed_tempo = TempoCallback(env, discriminator_updates=1)
    resumed_tempo.load(tmp_path / "rl_tempo_64_steps.pt")
    # Saved at step 64 before that rollout's D update (as the model): 0 updates, 64 frames.
    assert resumed_tempo.disc_updates_done == 0 and len(resumed_tempo.replay) == 64
    resumed.learn(32, callback=resumed_tempo, reset_num_timesteps=False)
    assert resumed.num_timesteps == 96 and resumed_tempo.disc_updates_done == 1 and len(resumed_tempo.replay) == 96


def test_clear_errors():
    env = make_env("run1")
    with pytest.raises(ValueError, match="motions: .*'run'"):
        TempoCallback(env, motions=[synthetic_clip("walk")])
    with pytest.raises(ValueError, match="same config"):
        TempoCallback(env, config=small("run3"))
    with pytest.raises(ValueError, match="task_weight=0.5 but the env's TempoRewardWrapper uses 0.0"):
        TempoCallback(env, config=small("run1", task_weight=0.5))
    TempoCallback(env, config=small("run1", disc_updates=3, warm_start=10))  # training settings may differ
    with pytest.raises(ValueError, match="not wrapped with TempoRewardWrapper"):
        TempoCallback(make_vec_env("Pendulum-v1", n_envs=1))
    mixed = DummyVecEnv([lambda: make_env("run1"), lambda: make_env("run3")])
    with pytest.raises(ValueError, match="env 1 has"):
        TempoCallback(mixed)


@pytest.mark.slow
def test_subproc_vec_env_with_two_workers(tmp_path):
    env = vec_env("run1", n_envs=2, vec_env_cls=SubprocVecEnv, vec_env_kwargs=dict(start_method="fork"))
    try:
        for batched in (True, False):
            model = ppo(env, n_steps=32)
            model.set_logger(configure(str(tmp_path / str(batched)), ["csv"]))
            callback = TempoCallback(env, discriminator_updates=2, batched=batched)
            model.learn(128, callback=callback)
            assert callback.disc_updates_done > 0 and len(callback.replay) == 128
            assert env.env_method("get_per_step") == [not batched] * 2
            header = (tmp_path / str(batched) / "progress.csv").read_text().splitlines()[0]
            assert "tempo/disc_loss" in header
        # per-step path: the workers' discriminators hold the trained weights
        expected = callback.discriminator.state_dict()
        for remote in env.get_attr("discriminator"):
            for key, value in remote.state_dict().items():
                torch.testing.assert_close(value, expected[key])
    finally:
        env.close()


def test_vec_normalize_uses_raw_states_from_infos(tmp_path):
    env = VecNormalize(vec_env("run1", n_envs=2), norm_reward=False)
    model = ppo(env, n_steps=32)
    model.set_logger(configure(str(tmp_path), ["csv"]))
    callback = TempoCallback(env, discriminator_updates=2)
    model.learn(96, callback=callback)
    windows = callback.replay.sample_windows(8, np.random.default_rng(0))
    assert np.all(windows[:, -1, 2] > 0.2)  # raw root heights (m), not normalised observations
    assert "tempo/reward_mean" in (tmp_path / "progress.csv").read_text().splitlines()[0]
    normalised = VecNormalize(vec_env("run1", n_envs=1))
    with pytest.warns(UserWarning, match="norm_reward"):
        ppo(normalised, n_steps=32).learn(32, callback=TempoCallback(normalised))


def test_quickstart_with_plain_sb3_ppo_gym_make_and_make_vec_env(tmp_path):
    # The README's two lines, with plain SB3 PPO on the registered id.
    env = TempoRewardWrapper(gym.make("sb3_tempo/CMUHumanoid-Run-v0"), small("run4"))
    model = PPO("MlpPolicy", env, n_steps=64, batch_size=32, n_epochs=1, policy_kwargs=POLICY)
    callback = TempoCallback(env, discriminator_updates=1)
    model.learn(128, callback=callback)
    assert callback.batched and callback.disc_updates_done == 2 and len(callback.replay) == 128  # warm at 64 (40 needed)
    assert all(info["r"] == 0.0 for info in model.ep_info_buffer)  # SB3's Monitor outside: batched placeholders
    venv = make_vec_env(
        "sb3_tempo/CMUHumanoid-Run-v0", n_envs=2, wrapper_class=TempoRewardWrapper, wrapper_kwargs=dict(config=small("run4"))
    )
    model = PPO("MlpPolicy", venv, n_steps=32, batch_size=32, n_epochs=1, policy_kwargs=POLICY)
    model.learn(128, callback=TempoCallback(venv, discriminator_updates=1))
    assert model.ep_info_buffer and np.mean([info["r"] for info in model.ep_info_buffer]) > 0.5  # Monitor inside: env reward
