"""save_run / load_run: one folder keeps the model, the discriminator and the VecNormalize statistics."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
from stable_baselines3.common.vec_env import VecNormalize

from helpers import ppo, vec_env
from sb3_tempo.runs import TRAINING_SETUP_ATTRIBUTE, load_run, save_run
from sb3_tempo.training import TempoCallback, load_discriminator


@pytest.fixture(scope="module")
def normalised_run(tmp_path_factory):
    torch.set_num_threads(1)
    env = VecNormalize(vec_env("run1", n_envs=1), norm_reward=False)
    model = ppo(env, n_steps=64)
    callback = TempoCallback(env, discriminator_updates=1, seed=0)
    model.learn(128, callback=callback)
    folder = save_run(tmp_path_factory.mktemp("run") / "mine", model, callback, metadata={"note": float("nan")})
    return folder, model, callback, env


def test_save_run_writes_everything_with_a_strict_manifest(normalised_run):
    folder, model, callback, env = normalised_run
    assert sorted(p.name for p in folder.iterdir()) == ["model.zip", "run.json", "tempo.pt", "vecnormalize.pkl"]
    manifest = json.loads((folder / "run.json").read_text())  # NaN became null
    assert manifest["note"] is None and manifest["vecnormalize"] and manifest["trained_under_vecnormalize"]
    assert manifest["config"] == "run1" and manifest["num_timesteps"] == 128 and not manifest["inference_only"]
    machine = manifest["machine"]  # a seed repeats a run only on a like machine: say which it was
    assert machine["versions"]["torch"] == torch.__version__ and machine["versions"]["mujoco"]
    assert machine["cpu"] and machine["torch_cpu_capability"] == torch.backends.cpu.get_cpu_capability()


def test_load_run_for_watching_applies_the_saved_statistics(normalised_run):
    folder, model, callback, env = normalised_run
    run = load_run(folder)
    assert getattr(run.model, TRAINING_SETUP_ATTRIBUTE)["vecnormalize"] is True
    obs = env.get_original_obs()[0]
    np.testing.assert_allclose(run.normalizer.normalize_obs(obs), env.normalize_obs(obs), rtol=1e-6)
    assert run.motion_type == "run" and run.config.name == "run1" and run.control_freq == pytest.approx(30)
    windows = np.zeros((2, run.discriminator.max_window, callback.state_size), dtype=np.float32)
    np.testing.assert_allclose(run.discriminator.score(windows)["d"], callback.discriminator.score(windows)["d"], rtol=1e-5)


def test_load_run_resumes_training(normalised_run):
    folder, model, callback, env = normalised_run
    run = load_run(folder, env=vec_env("run1", n_envs=1))
    assert isinstance(run.env, VecNormalize) and run.callback.disc_updates_done == callback.disc_updates_done
    run.model.learn(64, callback=run.callback, reset_num_timesteps=False)
    assert run.model.num_timesteps == 192 and run.callback.disc_updates_done > callback.disc_updates_done


def test_inference_only_discriminator_file(normalised_run, tmp_path):
    folder, model, callback, env = normalised_run
    light = callback.save(tmp_path / "light.pt", inference_only=True)
    assert light.stat().st_size < 0.6 * (folder / "tempo.pt").stat().st_size  # no Adam moments
    windows = np.zeros((1, callback.discriminator.max_window, callback.state_size), dtype=np.float32)
    np.testing.assert_allclose(load_discriminator(light).score(windows)["d"], callback.discriminator.score(windows)["d"], rtol=1e-5)
    fresh = TempoCallback(vec_env("run1", n_envs=1))
    with pytest.raises(ValueError, match="inference-only"):
        fresh.load(light)


def test_a_sac_run_loads_back_as_sac_and_an_unknown_algorithm_is_refused(tmp_path):
    from stable_baselines3 import SAC

    torch.set_num_threads(1)
    env = vec_env("run1", n_envs=1)
    model = SAC("MlpPolicy", env, learning_starts=16, buffer_size=200, batch_size=16, policy_kwargs=dict(net_arch=[16]), seed=0)
    callback = TempoCallback(env, discriminator_updates=1, seed=0)
    model.learn(32, callback=callback)
    folder = save_run(tmp_path / "sac", model, callback)
    run = load_run(folder)
    assert isinstance(run.model, SAC)
    obs = np.zeros((1, *env.observation_space.shape), dtype=np.float32)
    np.testing.assert_allclose(run.model.predict(obs, deterministic=True)[0], model.predict(obs, deterministic=True)[0], rtol=1e-6)
    manifest = json.loads((folder / "run.json").read_text())
    (folder / "run.json").write_text(json.dumps({**manifest, "algorithm": "NoSuchAlgorithm"}))
    with pytest.raises(ValueError, match="algorithm 'NoSuchAlgorithm' is not one of stable_baselines3's"):
        load_run(folder)
