"""TempoRewardWrapper: episode history from the reference, per-step rewards, infos, errors.

The helpers at the top are shared with test_callback.py, test_training.py and test_configs.py.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
import torch

from sb3_tempo.configs import CONFIGS, TempoConfig
from sb3_tempo.envs import CMUHumanoidEnv
from sb3_tempo.features import pack_states
from sb3_tempo.humanoid import NV, STATE_SIZE, make_model
from sb3_tempo.motion import MotionClip, MotionLibrary, load_motion
from sb3_tempo.wrapper import TempoRewardWrapper, check_window_fits

torch.set_num_threads(1)

SMALL_NETS = (64, 64)


def synthetic_clip(motion_type: str = "run", frames: int = 25, fps: float = 30.0, speed: float = 3.0, loop: bool = True) -> MotionClip:
    """A looping clip: the model's default pose moving forward with swinging hinges."""
    q0 = make_model().qpos0.copy()
    q0[2] = 1.0
    t = np.arange(frames) / fps
    duration = frames / fps if loop else (frames - 1) / fps
    qpos = np.repeat(q0[None], frames, axis=0)
    qpos[:, 0] = speed * t
    qpos[:, 7:] += 0.3 * np.sin(2 * np.pi * t / duration)[:, None]
    qvel = np.zeros((frames, NV))
    qvel[:, 0] = speed
    qvel[:, 6:] = 0.3 * 2 * np.pi / duration * np.cos(2 * np.pi * t / duration)[:, None]
    return MotionClip(
        qpos, qvel, fps, loop=loop, cycle_offset=np.array([speed * duration, 0.0, 0.0]), motion_type=motion_type, source="synthetic"
    )


def reference_clip(motion: str = "run") -> MotionClip:
    """The packaged clip when it exists, else a synthetic clip of the same motion type."""
    try:
        return load_motion(motion)
    except FileNotFoundError:
        return synthetic_clip(motion)


def small(config: str | TempoConfig, **changes: Any) -> TempoConfig:
    """A configuration with small discriminator nets and a short warm start, for fast tests."""
    base = CONFIGS[config] if isinstance(config, str) else config
    return base.replace(hidden_sizes=SMALL_NETS, warm_start=changes.pop("warm_start", 40), **changes)


def make_env(config: str | TempoConfig = "run1", clip: MotionClip | None = None, time_limit: float = 2.0, **wrapper_kwargs: Any) -> TempoRewardWrapper:
    """A wrapped CMU humanoid env with small discriminator nets."""
    cfg = small(config) if isinstance(config, str) else config
    env = CMUHumanoidEnv(clip if clip is not None else reference_clip("run"), time_limit=time_limit)
    return TempoRewardWrapper(env, cfg, **wrapper_kwargs)


class ReplayReference(gym.Wrapper):
    """Reports the reference state as the env's state: a perfect imitation of the clip."""

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        base = self.env.unwrapped
        info["qpos"], info["qvel"] = base.reference_state(base.time_since_reset)
        return obs, reward, False, truncated, info


def collect_states(env: TempoRewardWrapper, steps: int, seed: int = 0) -> list[np.ndarray]:
    """Run random actions; return each episode's (history + states) rows."""
    env.action_space.seed(seed)
    obs, info = env.reset(seed=seed)
    episodes, rows = [], []
    for _ in range(steps):
        obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
        if "tempo/episode_history" in info:
            rows = [info["tempo/episode_history"]]
        rows.append(info["tempo/state"][None])
        if terminated or truncated:
            episodes.append(np.concatenate(rows))
            obs, info = env.reset()
    episodes.append(np.concatenate(rows))
    return episodes


# ---------------------------------------------------------------------- tests
def test_history_starts_with_reference_before_reset_and_is_sent_once():
    env = make_env("run1")
    obs, info = env.reset(seed=3)
    base = env.unwrapped
    w = env.max_window
    assert w == 30
    expected_before = pack_states(*base.reference_state(-np.arange(w - 1, 0, -1) * base.control_dt))
    reset_state = pack_states(info["qpos"], info["qvel"])
    _, _, _, _, info1 = env.step(env.action_space.sample())
    history = info1["tempo/episode_history"]
    assert history.shape == (w, STATE_SIZE) and history.dtype == np.float32
    np.testing.assert_allclose(history[:-1], expected_before, atol=1e-6)
    np.testing.assert_allclose(history[-1], reset_state, atol=1e-6)
    # The reference just before the reset continues into the reset state (no jump in the window).
    assert np.linalg.norm(history[-2, :3] - history[-1, :3]) < 0.5
    np.testing.assert_allclose(info1["tempo/state"], pack_states(info1["qpos"], info1["qvel"]), atol=1e-6)
    _, _, _, _, info2 = env.step(env.action_space.sample())
    assert "tempo/episode_history" not in info2
    for key in ("tempo/d", "tempo/d_local", "tempo/d_global", "tempo/reward", "tempo/env_reward"):
        assert np.isfinite(info2[key]), key


def test_reward_is_combined_d_and_env_reward_is_kept():
    env = make_env("run2")  # weights 0.7 / 0.3
    env.reset(seed=0)
    _, reward, _, _, info = env.step(env.action_space.sample())
    assert reward == pytest.approx(info["tempo/d"], abs=1e-6)
    assert info["tempo/d"] == pytest.approx(0.7 * info["tempo/d_local"] + 0.3 * info["tempo/d_global"], abs=1e-6)
    mixed = make_env("run2", task_weight=0.5, style_weight=2.0, reward_transform="neg_log")
    mixed.reset(seed=0)
    _, reward, _, _, info = mixed.step(mixed.action_space.sample())
    expected = 0.5 * info["tempo/env_reward"] - 2.0 * np.log(max(1.0 - info["tempo/d"], 1e-4))
    assert reward == pytest.approx(expected, rel=1e-5)


def test_batched_mode_returns_placeholders_without_scores():
    env = make_env("run1", per_step=False)
    env.reset(seed=0)
    _, reward, _, _, info = env.step(env.action_space.sample())
    assert reward == 0.0 and "tempo/d" not in info and "tempo/state" in info and "tempo/env_reward" in info
    env.set_per_step(True)
    _, reward, _, _, info = env.step(env.action_space.sample())
    assert reward == info["tempo/reward"] and reward > 0.0


@pytest.mark.slow
def test_reward_higher_when_replaying_the_reference_than_random_actions():
    cfg = small("run1")
    clip = reference_clip("run")
    random_env = make_env(cfg, clip=clip)
    policy_windows = []
    for rows in collect_states(random_env, 300):
        ends = np.arange(cfg.window, len(rows))
        policy_windows.append(rows[ends[:, None] + np.arange(-cfg.window + 1, 1)[None]])
    policy_windows = np.concatenate(policy_windows)
    library = MotionLibrary([clip])
    disc = cfg.build_discriminator("run")
    optimizer = torch.optim.Adam(disc.parameters(), lr=1e-3)
    rng = np.random.default_rng(0)
    for _ in range(150):
        _, ref = library.sample_windows(32, disc.max_window, random_env.control_dt, rng)
        pol = policy_windows[rng.integers(0, len(policy_windows), 32)]
        disc.update_normalizers(ref, pol)
        loss, _ = disc.loss(ref, pol)
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()

    def mean_reward(env: gym.Env, steps: int = 60) -> float:
        env.reset(seed=1)
        env.action_space.seed(1)
        total = 0.0
        for i in range(steps):
            _, reward, terminated, truncated, _ = env.step(env.action_space.sample())
            total += reward
            if terminated or truncated:
                env.reset()
        return total / steps

    replay = TempoRewardWrapper(ReplayReference(CMUHumanoidEnv(clip, time_limit=2.0)), cfg, discriminator=disc)
    random = TempoRewardWrapper(CMUHumanoidEnv(clip, time_limit=2.0), cfg, discriminator=disc)
    replay_reward, random_reward = mean_reward(replay), mean_reward(random)
    assert replay_reward > 0.7 and random_reward < 0.3, (replay_reward, random_reward)


def test_spec_history_and_state_loading_for_the_callback():
    env = make_env("run3")
    spec = env.tempo_spec()
    assert spec["max_window"] == 60 and spec["motion_type"] == "run" and spec["discriminator"]["windows"] == [1, 60]
    assert TempoConfig.from_dict(spec["config"]) == env.config
    env.reset(seed=0)
    assert env.tempo_history()["pending"] is True
    other = small("run3").build_discriminator("run")
    env.load_discriminator_state(other.state_dict())
    window = env.tempo_history()["history"][None]
    np.testing.assert_allclose(env.discriminator.score(window)["d"], other.score(window)["d"])


def test_adaptive_window_follows_the_motion_type():
    assert make_env("run4", clip=synthetic_clip("walk")).max_window == 60
    assert make_env("run4", clip=synthetic_clip("jog")).max_window == 45
    assert make_env("run4", clip=synthetic_clip("run")).max_window == 30
    assert make_env("run0").max_window == 2


def test_clear_errors():
    with pytest.raises(TypeError, match="reference clip"):
        TempoRewardWrapper(gym.make("Pendulum-v1"), small("run1"))
    with pytest.raises(ValueError, match="unknown Tempo-Match configuration"):
        TempoRewardWrapper(CMUHumanoidEnv(synthetic_clip()), "run7")
    with pytest.raises(ValueError, match="no adaptive window"):
        make_env("run4", clip=synthetic_clip("zombie_walk"))
    short = synthetic_clip("run", frames=25, loop=False)  # 0.8 s: 25 frames at 30 Hz
    with pytest.raises(ValueError, match="^window: 30 frames"):
        check_window_fits(short, 30, 1 / 30)
    check_window_fits(short, 25, 1 / 30)
    with pytest.raises(ValueError, match="window"):
        make_env("run1", clip=short)
    check_window_fits(synthetic_clip(loop=True), 600, 1 / 30)  # a looping clip fits any window


def test_nonfinite_state_is_replaced_by_the_last_finite_frame():
    class Diverge(gym.Wrapper):
        def step(self, action):
            out = list(self.env.step(action))
            out[4]["qvel"] = np.full(NV, np.nan)
            return tuple(out)

    env = TempoRewardWrapper(Diverge(CMUHumanoidEnv(synthetic_clip())), small("run1"))
    env.reset(seed=0)
    _, reward, _, _, info = env.step(env.action_space.sample())
    assert info["tempo/nonfinite_state"] and np.isfinite(reward) and np.all(np.isfinite(info["tempo/state"]))


def test_off_policy_sac_uses_the_per_step_path():
    from stable_baselines3 import SAC

    from sb3_tempo.callback import TempoCallback

    env = make_env("run1")
    model = SAC("MlpPolicy", env, learning_starts=10, batch_size=16, buffer_size=200, policy_kwargs=dict(net_arch=[32]), seed=0)
    callback = TempoCallback(env, disc_train_freq=20, discriminator_updates=2)
    model.learn(50, callback=callback)
    assert env.per_step is True and callback.batched is False
    assert callback.disc_updates_done == 2  # trains at 20 (not warm yet: 40 frames needed) and at 40 steps
    window = env.tempo_history()["history"][None]
    np.testing.assert_allclose(env.discriminator.score(window)["d"], callback.discriminator.score(window)["d"], atol=1e-6)
    stored = model.replay_buffer.rewards[: model.replay_buffer.pos, 0]
    assert np.all((stored >= 0) & (stored <= 1)) and np.ptp(stored) > 0
