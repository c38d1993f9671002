"""sb3_tempo.wrapper: TempoRewardWrapper records (history, infos) and builds no network;
scores steps only with a given discriminator; StepScorer and TempoVecRewardWrapper score all envs at once."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
import torch
from stable_baselines3.common.vec_env import DummyVecEnv

from helpers import contains_module, make_env, reference_clip, small, synthetic_clip, vec_env
from sb3_tempo.character import CMU_HUMANOID
from sb3_tempo.discriminators import build_discriminator
from sb3_tempo.envs import CMUHumanoidEnv
from sb3_tempo.features import pack_states
from sb3_tempo.motion import MotionLibrary
from sb3_tempo.wrapper import StepScorer, TempoRewardWrapper, TempoVecRewardWrapper, check_window_fits

STATE_SIZE = CMU_HUMANOID.state_size


class ReplayReference(gym.Wrapper):
    """Reports the reference state as the env's state: a perfect imitation of the clip."""

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        base = self.env.unwrapped
        info["qpos"], info["qvel"] = base.reference_state(base.time_since_reset)
        return obs, reward, False, truncated, info


def discriminator_for(env: TempoRewardWrapper, config=None, seed: int = 0):
    torch.manual_seed(seed)
    return build_discriminator(config or env.config, env.motion_library, 1.0 / env.control_dt)


def test_history_starts_with_reference_before_reset_and_is_sent_once():
    env = make_env("run1")
    obs, info = env.reset(seed=3)
    base = env.unwrapped
    w = env.max_window
    assert w == 30 and info["tempo/clip_index"] == 0
    expected_before = pack_states(*base.reference_state(-np.arange(w - 1, 0, -1) * base.control_dt))
    reset_state = pack_states(info["qpos"], info["qvel"])
    _, reward, _, _, info1 = env.step(env.action_space.sample())
    history = info1["tempo/episode_history"]
    assert history.shape == (w, STATE_SIZE) and history.dtype == np.float32
    np.testing.assert_allclose(history[:-1], expected_before, atol=1e-6)
    np.testing.assert_allclose(history[-1], reset_state, atol=1e-6)
    assert np.linalg.norm(history[-2, :3] - history[-1, :3]) < 0.5  # no jump into the reset state
    np.testing.assert_allclose(info1["tempo/state"], pack_states(info1["qpos"], info1["qvel"]), atol=1e-6)
    _, reward2, _, _, info2 = env.step(env.action_space.sample())
    assert "tempo/episode_history" not in info2 and np.isfinite(info2["tempo/env_reward"])
    # Recording only: placeholder rewards, no scores.
    assert reward == reward2 == 0.0 and "tempo/d" not in info2 and "tempo/reward" not in info2
    np.testing.assert_array_equal(env.tempo_history()["history"][-1], info2["tempo/state"])


def test_a_recording_wrapper_holds_no_network():
    env = make_env("run4")
    env.reset(seed=0)
    env.step(env.action_space.sample())
    assert env.discriminator is None
    assert not any(contains_module(value) for value in vars(env).values())
    assert not contains_module(env.tempo_spec())
    scoring = make_env("run4", discriminator=discriminator_for(env))
    assert contains_module(vars(scoring))  # the check finds a network where there is one


def test_with_a_discriminator_the_reward_is_its_combined_d():
    env = make_env("run2")  # weights 0.7 / 0.3
    env = TempoRewardWrapper(env.env, env.config, discriminator=discriminator_for(env))
    env.reset(seed=0)
    _, reward, _, _, info = env.step(env.action_space.sample())
    _, reward, _, _, info = env.step(env.action_space.sample())
    assert reward == pytest.approx(info["tempo/d"], abs=1e-6) and reward == info["tempo/reward"]
    assert info["tempo/d"] == pytest.approx(0.7 * info["tempo/d_local"] + 0.3 * info["tempo/d_global"], abs=1e-6)
    window = env.tempo_history()["history"][None]
    assert reward == pytest.approx(float(env.discriminator.score(window)["d"][0]), abs=1e-7)
    mixed = TempoRewardWrapper(
        CMUHumanoidEnv(reference_clip("run")), small("run2"), discriminator=env.discriminator,
        task_weight=0.5, style_weight=2.0, reward_transform="neg_log",
    )  # fmt: skip
    mixed.reset(seed=0)
    _, reward, _, _, info = mixed.step(mixed.action_space.sample())
    expected = 0.5 * info["tempo/env_reward"] - 2.0 * np.log(max(1.0 - info["tempo/d"], 1e-4))
    assert reward == pytest.approx(expected, rel=1e-5)


def test_spec_describes_what_a_trainer_needs():
    env = make_env("run3")
    spec = env.tempo_spec()
    assert spec["max_window"] == 60 and spec["clip_windows"] == [60] and spec["motion_type"] == "run"
    assert spec["character"] == "cmu_humanoid" and spec["scores_steps"] is False and len(spec["library_clips"]) == 1
    assert spec["config"] == env.config.to_dict()
    env.reset(seed=0)
    assert env.tempo_history()["pending"] is True
    env.step(env.action_space.sample())
    assert env.tempo_history()["pending"] is False


def test_adaptive_window_follows_the_motion_type_and_many_clips_record_the_longest():
    assert make_env("run4", clip=synthetic_clip("walk")).max_window == 60
    assert make_env("run4", clip=synthetic_clip("jog")).max_window == 45
    assert make_env("run4", clip=synthetic_clip("run")).max_window == 30
    assert make_env("run0").max_window == 2
    both = TempoRewardWrapper(CMUHumanoidEnv(["walk", "run"]), small("run4"))
    assert both.clip_windows == [60, 30] and both.max_window == 60


def test_clear_errors():
    with pytest.raises(TypeError, match="reference clip"):
        TempoRewardWrapper(gym.make("Pendulum-v1"), small("run1"))
    with pytest.raises(ValueError, match="configuration"):
        TempoRewardWrapper(CMUHumanoidEnv(synthetic_clip()), "run99")
    with pytest.raises(ValueError, match="adaptive"):
        make_env("run4", clip=synthetic_clip("zombie_walk"))
    short = synthetic_clip("run", frames=25, loop=False)  # 0.8 s: 25 frames at 30 Hz
    with pytest.raises(ValueError, match="^window: 30 frames"):
        check_window_fits(short, 30, 1 / 30)
    check_window_fits(short, 25, 1 / 30)
    with pytest.raises(ValueError, match="window"):
        make_env("run1", clip=short)
    check_window_fits(synthetic_clip(loop=True), 600, 1 / 30)  # a looping clip fits any window
    routed = build_discriminator(small("run4"), [synthetic_clip("walk"), synthetic_clip("run")], 30.0)
    with pytest.raises(ValueError, match="judges 2 clips"):
        make_env("run4", discriminator=routed)


def test_nonfinite_state_is_replaced_by_the_last_finite_frame():
    class Diverge(gym.Wrapper):
        def step(self, action):
            out = list(self.env.step(action))
            out[4]["qvel"] = np.full(CMU_HUMANOID.nv, np.nan)
            return tuple(out)

    env = TempoRewardWrapper(Diverge(CMUHumanoidEnv(synthetic_clip())), small("run1"))
    env.reset(seed=0)
    _, reward, _, _, info = env.step(env.action_space.sample())
    assert info["tempo/nonfinite_state"] and np.isfinite(reward) and np.all(np.isfinite(info["tempo/state"]))


def test_step_scorer_scores_all_envs_as_their_own_wrappers_would():
    cfg = small("run1")
    torch.manual_seed(0)
    disc = build_discriminator(cfg, [reference_clip("run")], 30.0)
    # Each env's wrapper scores its own steps with the same discriminator (DummyVecEnv: one process).
    venv = vec_env(cfg, n_envs=3, time_limit=0.3, wrapper_kwargs=dict(discriminator=disc))
    scorer = StepScorer(3, 30, cfg, disc)
    venv.reset()
    resets = 0
    for _ in range(25):  # short episodes: histories are re-sent
        _, own_rewards, dones, infos = venv.step(np.stack([venv.action_space.sample() for _ in range(3)]))
        np.testing.assert_allclose(scorer.score(infos), own_rewards, atol=1e-6)
        resets += int(dones.sum())
    assert resets >= 3 and np.ptp(own_rewards) > 0


def test_vec_reward_wrapper_returns_style_rewards_and_follows_its_discriminator():
    venv = vec_env("run1", n_envs=2, time_limit=0.3)
    wrapped = TempoVecRewardWrapper(venv)
    wrapped.reset()
    actions = np.zeros((2,) + venv.action_space.shape, dtype=np.float32)
    _, placeholders, _, _ = wrapped.step(actions)
    assert np.all(placeholders == 0.0)  # no discriminator yet: the wrappers' placeholders pass through
    disc = build_discriminator(small("run1"), [reference_clip("run")], 30.0)
    wrapped.discriminator = disc
    for _ in range(12):
        _, rewards, _, infos = wrapped.step(actions)
        expected = disc.score(wrapped.scorer.windows())["d"]
        np.testing.assert_allclose(rewards, expected, atol=1e-7)
        assert [info["tempo/reward"] for info in infos] == pytest.approx(rewards.tolist())
    with torch.no_grad():  # a change of weights shows at once: the wrapper holds the very discriminator
        for p in disc.parameters():
            p.add_(0.1)
    disc.invalidate_scoring_cache()
    _, rewards, _, _ = wrapped.step(actions)
    np.testing.assert_allclose(rewards, disc.score(wrapped.scorer.windows())["d"], atol=1e-7)
    with pytest.raises(ValueError, match="not wrapped with TempoRewardWrapper"):
        TempoVecRewardWrapper(DummyVecEnv([lambda: gym.make("Pendulum-v1")]))


@pytest.mark.slow
def test_reward_higher_when_replaying_the_reference_than_random_actions():
    cfg = small("run1")
    clip = reference_clip("run")
    library = MotionLibrary([clip])
    disc = build_discriminator(cfg, library, 30.0)
    random_env = make_env(cfg, clip=clip)
    windows = []
    random_env.action_space.seed(0)
    random_env.reset(seed=0)
    for _ in range(300):
        _, _, terminated, truncated, _ = random_env.step(random_env.action_space.sample())
        windows.append(random_env.tempo_history()["history"])
        if terminated or truncated:
            random_env.reset()
    policy_windows = np.stack(windows)
    optimizer = torch.optim.Adam(disc.parameters(), lr=1e-3)
    rng = np.random.default_rng(0)
    for _ in range(150):
        _, ref = library.sample_windows(32, disc.max_window, random_env.control_dt, rng)
        pol = policy_windows[rng.integers(0, len(policy_windows), 32)]
        disc.update_normalizers(np.concatenate([ref, pol]))
        loss, _ = disc.loss(ref, pol)
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
        disc.invalidate_scoring_cache()

    def mean_reward(env: gym.Env, steps: int = 60) -> float:
        env.reset(seed=1)
        env.action_space.seed(1)
        total = 0.0
        for _ in range(steps):
            _, reward, terminated, truncated, _ = env.step(env.action_space.sample())
            total += reward
            if terminated or truncated:
                env.reset()
        return total / steps

    replay = TempoRewardWrapper(ReplayReference(CMUHumanoidEnv(clip, time_limit=2.0)), cfg, discriminator=disc)
    random = TempoRewardWrapper(CMUHumanoidEnv(clip, time_limit=2.0), cfg, discriminator=disc)
    replay_reward, random_reward = mean_reward(replay), mean_reward(random)
    assert replay_reward > 0.7 and random_reward < 0.3, (replay_reward, random_reward)
