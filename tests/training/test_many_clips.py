"""Envs with several clips: each clip's window, every window judged by its episode's clip, the
reference library by clip weight, per-clip logs, save/load, one unrouted net for shared windows."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from stable_baselines3.common.callbacks import BaseCallback, CallbackList

from helpers import ppo, reference_clip, small, vec_env
from sb3_tempo.character import CMU_HUMANOID
from sb3_tempo.envs import CMUHumanoidEnv
from sb3_tempo.features import pack_states
from sb3_tempo.training import TempoCallback, load_discriminator
from sb3_tempo.wrapper import TempoRewardWrapper


def walk_run_env(config: str = "run4", n_envs: int = 2, time_limit: float = 1.0, weights=(3, 1), **changes):
    clips = [reference_clip("walk"), reference_clip("run")]
    cfg = small(config, warm_start=20, **changes)
    return vec_env(cfg, n_envs, time_limit, motion=clips, env_kwargs=dict(motion_weights=list(weights)))


def test_wrapper_records_the_longest_window_and_each_episodes_clip():
    env = TempoRewardWrapper(CMUHumanoidEnv(motion=[reference_clip("walk"), reference_clip("run")], time_limit=1.0), small("run4"))
    assert env.clip_windows == [60, 30] and env.max_window == 60 and env.discriminator is None
    seen = set()
    for seed in range(6):
        _, info = env.reset(seed=seed)
        base = env.unwrapped
        assert info["tempo/clip_index"] == base.clip_index
        history = env.tempo_history()
        assert history["history"].shape == (60, CMU_HUMANOID.state_size) and history["clip_index"] == base.clip_index
        ref = pack_states(*base.reference_state(-np.arange(59, 0, -1) / 30.0))
        np.testing.assert_allclose(history["history"][:-1], ref, atol=1e-5)
        _, _, _, _, step_info = env.step(env.action_space.sample())
        assert step_info["tempo/clip_index"] == base.clip_index
        seen.add(base.clip_index)
    assert seen == {0, 1}


class Rewards(BaseCallback):
    """After the TempoCallback: the rewards each step got (relabelled, before SB3's bootstrap)."""

    def __init__(self) -> None:
        super().__init__()
        self.rewards: list[np.ndarray] = []

    def _on_rollout_start(self) -> None:
        self.rewards = []

    def _on_step(self) -> bool:
        self.rewards.append(np.array(self.locals["rewards"], dtype=np.float32))
        return True


def test_each_window_is_judged_by_its_clip_and_both_paths_agree():
    env = walk_run_env(n_envs=2, time_limit=0.5, weights=(1, 1), score_dtype="float32")
    model = ppo(env, n_steps=32)
    tempo = TempoCallback(env, batched=False, discriminator_updates=3, disc_train_freq=10**9, seed=0)
    model.learn(64, callback=tempo)
    tempo.train_discriminator()
    disc = tempo.discriminator
    assert disc.num_clips == 2 and [disc.window_for_clip(i) for i in (0, 1)] == [60, 30] and disc.max_window == 60
    rewards = Rewards()
    model.learn(64, callback=CallbackList([tempo, rewards]), reset_num_timesteps=False)
    per_step = np.stack(rewards.rewards)  # the per-step path, during collection
    np.testing.assert_allclose(per_step, tempo.score_rollout()["d"], atol=2e-6)  # the batched path
    clips = np.stack([tempo.rollout_clip_indices(i) for i in range(2)], axis=1)
    assert set(clips.ravel().tolist()) == {0, 1}
    for index in range(2):
        windows = tempo.rollout_windows(index)
        judged = disc.score(windows, clip_indices=clips[:, index])["d"]
        np.testing.assert_allclose(per_step[:, index], judged, atol=2e-6)
        swapped = disc.score(windows, clip_indices=1 - clips[:, index])["d"]
        assert np.abs(swapped - judged).max() > 1e-3  # the clip index matters


def test_many_clip_training_trains_logs_saves_and_loads(tmp_path):
    env = walk_run_env(n_envs=2, time_limit=1.0)
    model = ppo(env, n_steps=64)
    callback = TempoCallback(env, discriminator_updates=2, seed=0, save_buffer=True)
    disc = callback.discriminator
    assert callback.library.weights.tolist() == [0.75, 0.25] and disc.num_clips == 2
    initial = {name: p.detach().clone() for name, p in disc.named_parameters()}
    model.learn(384, callback=callback)
    assert callback.disc_updates_done >= 4
    for name, p in disc.named_parameters():
        assert not torch.equal(p, initial[name]), f"{name} did not train"
    rows = callback.history
    assert [row["step"] for row in rows] == [100, 200, 300]
    last = rows[-1]
    assert last["tempo/clip_0_steps"] + last["tempo/clip_1_steps"] == pytest.approx(1.0)
    for key in ("tempo/disc_loss", "tempo/d_global_policy", "tempo/clip_0_d_ref", "tempo/clip_0_d_policy", "tempo/clip_1_d_ref", "tempo/clip_1_d_policy"):
        assert np.isfinite(last[key]), key
    _, labels = callback.replay.sample_windows(200, np.random.default_rng(0), return_clip_indices=True)
    assert set(labels.tolist()) == {0, 1}  # the replay buffer's episodes carry both clips
    path = callback.save(tmp_path)
    restored = TempoCallback(env)
    restored.load(path)
    windows, labels = callback.replay.sample_windows(16, np.random.default_rng(1), return_clip_indices=True)
    expected = disc.score(windows, clip_indices=labels)["d"]
    np.testing.assert_array_equal(restored.discriminator.score(windows, clip_indices=labels)["d"], expected)
    np.testing.assert_array_equal(load_discriminator(path).score(windows, clip_indices=labels)["d"], expected)
    np.testing.assert_array_equal(restored.replay.sample_windows(16, np.random.default_rng(1), True)[1], labels)
    stats_a, stats_b = callback.train_discriminator(1), restored.train_discriminator(1)
    assert stats_a["disc_loss"] == pytest.approx(stats_b["disc_loss"], rel=1e-6)
    with pytest.raises(ValueError, match="motions=None"):
        TempoCallback(env, motions=["walk"])


def test_clips_sharing_a_window_train_one_unrouted_discriminator():
    env = walk_run_env("run1", n_envs=2, time_limit=0.5)
    callback = TempoCallback(env, discriminator_updates=2, seed=0)
    assert callback.discriminator.num_clips is None and callback.max_window == 30
    ppo(env, n_steps=64).learn(256, callback=callback)
    assert callback.disc_updates_done >= 2
    last = callback.history[-1]
    assert last["tempo/clip_0_steps"] + last["tempo/clip_1_steps"] == pytest.approx(1.0)
    assert "tempo/clip_0_d_policy" not in last and np.isfinite(last["tempo/d_global_policy"])
