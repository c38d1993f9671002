"""Recipes (presets as data) and policy evaluation, through the public API."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sb3_tempo.configs import PAPER_PPO, get_config
from sb3_tempo.envs import CMUHumanoidEnv
from sb3_tempo.evaluation import MIN_GAIT_SCORE, evaluate_policy, gait_cycle, gait_period, summarize
from sb3_tempo.recipes import RECIPES, PPOSettings, get_recipe
from sb3_tempo.runs import format_report


class ZeroPolicy:
    """An SB3-like model that always outputs zero actions."""

    def predict(self, obs, deterministic=True):
        return np.zeros(56, dtype=np.float32), None


def test_paper_recipe_is_the_papers_settings():
    paper = get_recipe("paper")
    kwargs = paper.ppo_kwargs()
    assert (kwargs["batch_size"], kwargs["actor_lr"], kwargs["critic_lr"], kwargs["clip_range"]) == (
        PAPER_PPO.batch_size, PAPER_PPO.actor_lr, PAPER_PPO.critic_lr, PAPER_PPO.clip_range,
    )  # fmt: skip
    assert kwargs["n_steps"] == 2048
    assert paper.tempo_config("run4") == get_config("run4")


def test_practical_recipe_sets_the_discriminator_fields_on_any_config():
    practical = get_recipe("Practical")
    for name in ("run0", "run4"):
        config = practical.tempo_config(name)
        assert config.grad_penalty == 5.0 and config.reward_transform == "neg_log"
        assert config.levels == get_config(name).levels
    assert practical.ppo.normalize_observations and practical.ppo_kwargs()["policy_kwargs"]["log_std_init"] == -1.0
    assert set(RECIPES) == {"paper", "practical", "sac", "tqc", "crossq"}
    assert practical.to_dict()["tempo"] == {
        "grad_penalty": 5.0, "logit_reg": 0.05, "weight_decay": 1e-4, "reward_transform": "neg_log", "task_weight": 1.0,
        "disc_train_dtype": "auto", "grad_penalty_every": 4,
    }  # fmt: skip
    # the task term: the env's own reward with the velocity term off, 0.2 per step standing
    env = CMUHumanoidEnv(motion="walk", **practical.env_kwargs)
    env.reset(seed=0)
    assert env.step(env.reference_action())[1] == 0.2
    # action 0 holds the clip's mean pose (the knees bent as in the clip, not the servos' mid-range 85 deg)
    mean_pose = env.motion_clip.qpos[:, env.character.root_qpos :].mean(axis=0)
    assert np.abs(env.action_to_hinge_pose(np.zeros(56)) - mean_pose).max() < 0.05
    assert practical.tempo_config("run4").task_weight == 1.0


def test_recipe_names_how_its_envs_are_vectorised():
    from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv

    practical = get_recipe("practical")
    assert (practical.ppo.n_envs, practical.ppo.n_steps, practical.ppo.subprocess_envs, practical.ppo.batched_env) == (16, 128, False, True)
    assert practical.ppo.vec_env_class() is DummyVecEnv  # all 8 in the training process
    assert practical.replace(ppo={"subprocess_envs": True}).ppo.vec_env_class() is SubprocVecEnv
    assert PPOSettings().vec_env_class(4) is SubprocVecEnv and PPOSettings().vec_env_class(1) is DummyVecEnv
    assert get_recipe("paper").ppo.vec_env_class() is DummyVecEnv


def test_recipe_errors_name_the_field():
    with pytest.raises(ValueError, match="recipe: unknown recipe 'fast'"):
        get_recipe("fast")
    with pytest.raises(ValueError, match="batch_size"):
        PPOSettings(batch_size=0)
    with pytest.raises(ValueError, match="gamma"):
        PPOSettings(gamma=1.5)
    with pytest.raises(ValueError, match="subprocess_envs: expected True or False"):
        PPOSettings(subprocess_envs="no")


def test_recipe_replace_changes_only_what_it_is_given():
    practical = get_recipe("practical")
    changed = practical.replace(ppo={"gamma": 0.95}, tempo={"style_weight": 2.0}, env_kwargs={"servo_stiffness_scale": 2.0})
    assert changed.ppo.gamma == 0.95 and changed.ppo.batch_size == practical.ppo.batch_size
    assert changed.name == "practical+gamma=0.95+style_weight=2.0+servo_stiffness_scale=2.0"
    config = changed.tempo_config("run4")
    assert config.style_weight == 2.0 and config.grad_penalty == 5.0  # the recipe's own fields stay
    assert changed.env_kwargs == {**practical.env_kwargs, "servo_stiffness_scale": 2.0}
    assert practical.replace(ppo={"gamma": 0.9}).ppo.gamma == 0.9 and practical.ppo.gamma == 0.99  # the original is untouched
    assert practical.replace(name="mine").name == "mine"
    with pytest.raises(ValueError, match="ppo: unknown field.*gama"):
        practical.replace(ppo={"gama": 0.99})
    with pytest.raises(ValueError, match="gamma"):
        practical.replace(ppo={"gamma": 2.0})


def test_recipe_ppo_kwargs_build_a_tempo_ppo():
    from sb3_tempo.ppo import TempoPPO

    kwargs = get_recipe("practical").ppo_kwargs()
    kwargs.update(n_steps=64, batch_size=32)
    model = TempoPPO("MlpPolicy", CMUHumanoidEnv(motion="walk"), **kwargs)
    assert model.n_epochs == 5 and model.gamma == 0.99
    assert math.isclose(float(model.policy.log_std.detach().mean()), -1.0)


def test_evaluate_policy_measures_falls_and_pose_error():
    env = CMUHumanoidEnv(motion="walk")
    result = evaluate_policy(ZeroPolicy(), env, seeds=[1, 2])
    episodes, summary = result["episodes"], result["summary"]
    assert [e["seed"] for e in episodes] == [1, 2]
    # zero actions fall within half a second on the walk clip
    assert all(e["fell"] and 0.2 < e["seconds"] < 0.7 for e in episodes)
    assert all(math.isfinite(e["pose_error_1s"]) and e["pose_error_1s"] > 0 for e in episodes)
    assert summary["falls"] == 2 and summary["episodes"] == 2
    assert summary["episode_seconds_mean"] == pytest.approx(np.mean([e["seconds"] for e in episodes]))
    assert summary["clip_period"] == pytest.approx(env.motion_clip.duration)
    assert math.isnan(summary["style_reward"])  # no discriminator given
    # the same seeds give the same episodes
    assert evaluate_policy(ZeroPolicy(), env, seeds=[1, 2])["episodes"] == episodes


def test_evaluate_policy_keeps_trajectories_on_request_and_says_what_ended_each_episode():
    env = CMUHumanoidEnv(motion="walk")
    (fallen,) = evaluate_policy(ZeroPolicy(), env, seeds=[1], keep_trajectories=True)["episodes"]
    steps = int(round(fallen["seconds"] * env.control_freq))
    qpos, observations = fallen["trajectory"]["qpos"], fallen["trajectory"]["observations"]
    assert qpos.shape == (steps + 1, env.model.nq) and observations.shape == (steps + 1,) + env.observation_space.shape
    first_obs, info = env.reset(seed=1)  # the first rows are the reset's, the last the final step's
    np.testing.assert_allclose(qpos[0], info["qpos"])
    np.testing.assert_allclose(observations[0], first_obs)
    assert fallen["fell"] and (fallen["ended_by"] == "head" or fallen["ended_by"].startswith("contact:"))
    assert fallen["strides"] == 0 and fallen["stride_period"] is None  # falls before a foot lands twice
    (cut,) = evaluate_policy(ZeroPolicy(), env, seeds=[1], max_seconds=0.1)["episodes"]
    assert cut["ended_by"] == "max_seconds" and "trajectory" not in cut and not cut["fell"]
    upright = CMUHumanoidEnv(motion="walk", min_head_height=None, terminate_on_contact=False, time_limit=0.2)
    (timed,) = evaluate_policy(ZeroPolicy(), upright, seeds=[1])["episodes"]
    assert timed["ended_by"] == "time limit" and timed["seconds"] == pytest.approx(0.2)


def test_evaluate_policy_scores_style_with_a_discriminator():
    from sb3_tempo.discriminators import build_discriminator
    from sb3_tempo.motion import load_motion

    config = get_config("run4").replace(hidden_sizes=(16, 16), reward_transform="neg_log")
    disc = build_discriminator(config, [load_motion("walk")])
    env = CMUHumanoidEnv(motion="walk")
    summary = evaluate_policy(ZeroPolicy(), env, seeds=[3], discriminator=disc, config=config)["summary"]
    assert math.isfinite(summary["style_reward"]) and summary["style_reward"] > 0  # -log(1 - D) of an untrained D ~ log 2


def test_gait_period_finds_the_period_of_a_repeating_signal():
    t = np.arange(0, 6, 1 / 30)
    angles = np.stack([np.sin(2 * np.pi * t / 1.25), np.cos(2 * np.pi * t / 1.25)], axis=1)
    assert gait_period(angles, 30.0, max_period=2.5) == pytest.approx(1.25, rel=0.02)
    assert gait_period(np.zeros((180, 2)), 30.0, max_period=2.5) is None


def test_gait_cycle_scores_how_strongly_the_angles_repeat():
    t = np.arange(0, 6, 1 / 30)
    cycle = np.stack([np.sin(2 * np.pi * t / 1.25), np.cos(2 * np.pi * t / 1.25)], axis=1)
    period, score = gait_cycle(cycle, 30.0, max_period=2.5)
    assert period == pytest.approx(1.25, rel=0.02) and score > 0.9
    # a random walk has peaks in its autocorrelation, but weak ones: scored, no period reported
    wander = np.cumsum(np.random.default_rng(0).normal(size=(180, 2)), axis=0)
    wander_period, wander_score = gait_cycle(wander, 30.0, max_period=2.5)
    assert wander_score is not None and wander_score < MIN_GAIT_SCORE
    assert gait_period(wander, 30.0, max_period=2.5) is None
    assert gait_cycle(np.zeros((180, 2)), 30.0, max_period=2.5) == (None, None)
    summary = summarize([{"seconds": 6.0, "fell": False, "pose_error_1s": 0.1, "pose_error_episode": 0.1,
                          "style_reward": math.nan, "gait_period": None, "gait_score": wander_score}])  # fmt: skip
    assert summary["gait_score"] == wander_score and summary["gait_scored_episodes"] == 1 and summary["gait_period"] is None


def _report_with(episode_fields: dict) -> dict:
    episode = {"seconds": 2.7, "fell": True, "pose_error_1s": 0.2, "pose_error_episode": 0.3, "style_reward": 0.1,
               "gait_period": None, "gait_score": None, "gait_searched": False}  # fmt: skip
    episode.update(episode_fields)
    summary = summarize([episode])
    summary["clip_period"] = 1.27
    return {"model": "run/model.zip", "config": "run4", "motion": "walk", "seeds": [0], "deterministic": True,
            "random_starts": True, "style_reward_from": "tempo.pt", "summary": summary}  # fmt: skip


def test_the_evaluation_report_tells_a_missing_cycle_from_a_short_episode():
    assert "no episode lasted two cycles" in format_report(_report_with({"seconds": 1.5}))
    searched = format_report(_report_with({"gait_searched": True, "gait_score": -0.1}))
    assert "no clear cycle in the 1 episodes that lasted two cycles" in searched and "gait score -0.10" in searched
    no_peak = format_report(_report_with({"gait_searched": True}))
    assert "no clear cycle" in no_peak and "no peak" in no_peak


def test_summarize_averages_only_measured_values():
    episodes = [
        {"seconds": 1.0, "fell": True, "pose_error_1s": 0.2, "pose_error_episode": 0.3, "style_reward": math.nan, "gait_period": None},
        {"seconds": 3.0, "fell": False, "pose_error_1s": 0.4, "pose_error_episode": 0.5, "style_reward": 1.0, "gait_period": 1.2},
    ]
    summary = summarize(episodes)
    assert summary["episode_seconds_mean"] == 2.0 and summary["episode_seconds_max"] == 3.0
    assert summary["falls"] == 1 and summary["style_reward"] == 1.0 and summary["gait_period"] == 1.2


def test_the_stride_period_averages_the_episodes_that_lasted_two_cycles():
    def episode(seconds, searched, stride):
        return {"seconds": seconds, "fell": True, "pose_error_1s": 0.2, "pose_error_episode": 0.3, "style_reward": math.nan,
                "gait_period": None, "gait_searched": searched, "stride_period": stride}  # fmt: skip

    env = CMUHumanoidEnv(motion="walk")
    clip = env.motion_clip.duration
    summary = summarize([episode(1.0, False, 0.5), episode(3.0, True, 1.0), episode(4.0, True, 1.2), episode(3.0, True, None)], env)
    assert summary["stride_episodes"] == 2 and summary["stride_period"] == pytest.approx(1.1)  # the short episode's stride left out
    assert summary["stride_error"] == pytest.approx(abs(1.1 - clip) / clip)
    matching = summarize([episode(3.0, True, clip * 1.08), episode(3.0, True, clip * 0.85), episode(1.0, False, clip)], env)
    assert (matching["strides_within_tolerance"], matching["stride_tolerance"]) == (1, 0.1)  # the short episode is not counted
    assert summarize([episode(1.0, False, 0.5)], env)["stride_period"] is None and "stride_error" not in summarize([episode(1.0, False, 0.5)], env)
