"""make_recipe_vec_env: the env stack each recipe trains on, and TempoCallback's path through it."""

from __future__ import annotations

import numpy as np
import pytest
from helpers import POLICY, small
from stable_baselines3.common.vec_env import DummyVecEnv, VecMonitor, VecNormalize

from sb3_tempo.envs import CMUHumanoidVecEnv, TempoWarpRecorder
from sb3_tempo.recipe_env import make_recipe_vec_env
from sb3_tempo.recipes import get_recipe
from sb3_tempo.wrapper import TempoRewardWrapper


def test_the_practical_recipe_trains_on_the_batched_env():
    config = small("run1")
    venv = make_recipe_vec_env("practical", "walk", config, n_envs=2, seed=0, n_threads=1)
    assert isinstance(venv, VecNormalize) and not venv.norm_reward
    recorder = venv.venv
    assert isinstance(recorder, TempoWarpRecorder) and recorder.config == config
    assert isinstance(recorder.venv, VecMonitor) and isinstance(venv.unwrapped, CMUHumanoidVecEnv)
    assert venv.unwrapped.num_envs == 2 and venv.unwrapped.n_threads == 1 and venv.unwrapped.infos_mode == "minimal"
    venv.close()


def test_the_paper_recipe_and_batched_false_wrap_each_env():
    config = small("run1")
    paper = make_recipe_vec_env("paper", "walk", config, n_envs=1, seed=0)
    assert isinstance(paper, DummyVecEnv) and isinstance(paper.envs[0], TempoRewardWrapper)
    per_env = make_recipe_vec_env("practical", "walk", config, n_envs=2, seed=0, batched=False)
    assert isinstance(per_env, VecNormalize) and isinstance(per_env.venv, DummyVecEnv)
    assert all(isinstance(env, TempoRewardWrapper) and env.config == config for env in per_env.venv.envs)
    assert per_env.venv.envs[0].unwrapped.alive_bonus == get_recipe("practical").env_kwargs["alive_bonus"]
    bare = make_recipe_vec_env("practical", "walk", None, n_envs=2, seed=0, n_threads=1)
    assert isinstance(bare.venv, VecMonitor)  # no Tempo-Match recorder: the env's own reward
    for venv in (paper, per_env, bare):
        venv.close()
    with pytest.raises(ValueError, match="n_envs"):
        make_recipe_vec_env("practical", "walk", config, n_envs=0)
    with pytest.raises(ValueError, match="recipe"):
        make_recipe_vec_env("fastest", "walk", config)


def test_a_short_training_on_the_recipe_env_scores_in_batch_and_counts_episodes(one_torch_thread):
    from sb3_tempo import TempoCallback, TempoPPO
    from sb3_tempo.training.device_rollout import DeviceRolloutRecorder

    recipe = get_recipe("practical")
    venv = make_recipe_vec_env(recipe, "walk", small("run1"), n_envs=2, seed=0, n_threads=2)
    model = TempoPPO("MlpPolicy", venv, seed=0, **{**recipe.ppo_kwargs(), "n_steps": 64, "batch_size": 64, "policy_kwargs": POLICY})
    callback = TempoCallback(venv, seed=0)
    model.learn(256, callback=callback)
    assert isinstance(callback.recorder, DeviceRolloutRecorder) and callback.disc_updates_done > 0
    assert len(model.ep_info_buffer) > 0 and all(info["l"] > 0 for info in model.ep_info_buffer)  # VecMonitor's episodes
    assert np.any(model.rollout_buffer.rewards != 0.0)
    venv.close()


@pytest.mark.parametrize("batched", [True, False])
def test_the_recipe_env_takes_the_character(batched):
    venv = make_recipe_vec_env("practical", "walk", small("run1"), n_envs=2, seed=0, batched=batched, n_threads=1, env_kwargs={"character": "humanoid3d"})
    characters = [venv.unwrapped.character.name] if batched else [env.unwrapped.character.name for env in venv.venv.envs]
    assert characters and set(characters) == {"humanoid3d"}
    assert venv.reset().shape[0] == 2
    venv.close()
