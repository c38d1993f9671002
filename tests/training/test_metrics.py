"""TempoMetrics: one row per log_interval steps, the add_metric hook, rows to SB3's file outputs."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from stable_baselines3.common.logger import configure

from helpers import ppo, vec_env
from sb3_tempo.experiment import RecordingTempoCallback
from sb3_tempo.training import LOG_KEYS, TempoCallback, TempoMetrics


def test_rows_aggregate_the_steps_since_the_last_mark(tmp_path):
    metrics = TempoMetrics(log_interval=4)
    metrics.configure(["local", "global"], num_clips=2)
    metrics.add_metric(lambda records, stats: {"custom/steps": len(records), "custom/loss_x2": 2 * stats["disc_loss"]})
    metrics.start(0)
    metrics.start_rollout()
    for step in range(1, 11):  # 2 envs per step, as after a vectorised step
        metrics.record(step, np.full(2, np.nan), np.array([step, step], float), np.array([0, 1]), lambda: 10 * step)
    metrics.set_rollout_rewards(np.arange(20, dtype=np.float32).reshape(10, 2))  # rewards written after the rollout
    logger = configure(str(tmp_path), ["json"])
    metrics.flush(logger, {"disc_loss": 0.5, "d_local_ref": 0.9}, weights=(0.4, 0.6))
    assert [row["step"] for row in metrics.history] == [4, 8]  # step 9-10 wait for the next mark
    first = metrics.history[0]
    assert first["tempo/reward_mean"] == pytest.approx(np.arange(8).mean()) and first["tempo/pose_error"] == pytest.approx(2.5)
    assert first["tempo/buffer_size"] == 40 and first["tempo/disc_loss"] == 0.5 and math.isnan(first["tempo/d_ref"])
    assert first["tempo/d_local_ref"] == 0.9 and (first["tempo/weight_local"], first["tempo/weight_global"]) == (0.4, 0.6)
    assert first["tempo/clip_0_steps"] == first["tempo/clip_1_steps"] == 0.5 and "tempo/clip_0_d_ref" not in first
    assert first["custom/steps"] == 4 and first["custom/loss_x2"] == 1.0
    rows = [json.loads(line) for line in (tmp_path / "progress.json").read_text().splitlines()]
    assert [row["custom/steps"] for row in rows] == [4, 4] and set(LOG_KEYS) <= set(rows[0])
    with pytest.raises(ValueError, match="log_interval"):
        TempoMetrics(log_interval=0)


def test_add_metric_adds_columns_to_a_training_run(tmp_path):
    env = vec_env("run1", n_envs=2)
    model = ppo(env, n_steps=64)
    model.set_logger(configure(str(tmp_path), ["csv"]))
    callback = TempoCallback(env, discriminator_updates=1)
    seen = []
    callback.add_metric(lambda records, stats: seen.append(len(records)) or {"tempo/max_reward": max(np.nanmax(r["reward"]) for r in records)})
    model.learn(256, callback=callback)
    assert seen == [50, 50]  # 100 env steps per row, 2 envs per vectorised step
    assert all(0 < row["tempo/max_reward"] <= 1 for row in callback.history)
    assert "tempo/max_reward" in (tmp_path / "progress.csv").read_text().splitlines()[0]


def test_the_studys_callback_adds_reward_neg_log():
    env = vec_env("run1", n_envs=1)
    callback = RecordingTempoCallback(env, discriminator_updates=1)
    ppo(env, n_steps=64).learn(128, callback=callback)
    row = callback.history[-1]
    assert row["tempo/reward_neg_log"] >= row["tempo/reward_mean"] > 0  # -log(1 - D) >= D step by step


def test_style_reward_alone_total_reward_and_episode_sums():
    metrics = TempoMetrics(log_interval=3)
    metrics.configure(["local", "global"], task_weight=0.5)
    metrics.start(0)
    metrics.start_rollout()
    env_rewards = np.array([2.0, 4.0])
    for step in range(1, 7):  # env 0 ends its episode at steps 2 and 4, env 1 at step 6
        dones = np.array([step in (2, 4), step == 6])
        metrics.record(step, np.full(2, np.nan), np.zeros(2), np.zeros(2, int), lambda: 0, env_rewards=env_rewards, dones=dones)
    style = np.array([[0.1, 0.2], [0.3, 0.4], [0.5, 0.6], [0.7, 0.8], [0.9, 1.0], [1.1, 1.2]])
    metrics.set_rollout_rewards((style + 0.5 * env_rewards).astype(np.float32))  # what the policy was given
    metrics.flush(configure(None, []), {}, weights=(0.5, 0.5))
    first, second = metrics.history
    assert first["tempo/reward_mean"] == pytest.approx(style[:3].mean(), abs=1e-6)
    assert first["tempo/total_reward_mean"] == pytest.approx((style[:3] + 0.5 * env_rewards).mean(), abs=1e-6)
    assert first["tempo/ep_style_reward_mean"] == pytest.approx(0.1 + 0.3, abs=1e-6) and first["tempo/ep_count"] == 1
    # second row: env 0 ends 0.5 + 0.7, env 1 ends the sum of its six steps
    expected = np.mean([0.4, 1.2, style[:, 1].sum()])
    assert second["tempo/ep_style_reward_mean"] == pytest.approx(expected, abs=1e-6) and second["tempo/ep_count"] == 3
    plain = TempoMetrics(log_interval=1)
    plain.configure(["local"])
    plain.start(0)
    plain.record(1, np.ones(1), np.zeros(1), np.zeros(1, int), lambda: 0)
    plain.flush(configure(None, []), {}, weights=(1.0,))
    assert "tempo/total_reward_mean" not in plain.history[0] and math.isnan(plain.history[0]["tempo/ep_style_reward_mean"])


def test_training_logs_the_episode_style_reward_beside_sb3s_episode_reward(tmp_path):
    env = vec_env("run1", n_envs=2)
    model = ppo(env, n_steps=64)
    model.set_logger(configure(str(tmp_path), ["csv"]))
    callback = TempoCallback(env, discriminator_updates=1)
    model.learn(256, callback=callback)
    last = callback.history[-1]
    assert last["tempo/ep_count"] > 0  # untrained humanoids fall within a second
    assert 0 < last["tempo/ep_style_reward_mean"] and "tempo/total_reward_mean" not in last
    assert "tempo/ep_style_reward_mean" in (tmp_path / "progress.csv").read_text().splitlines()[0]
