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


def random_windows(callback, count: int = 8) -> np.ndarray:
    return np.random.default_rng(0).normal(size=(count, callback.discriminator.max_window, callback.state_size)).astype(np.float32)


def test_a_half_precision_inference_file_is_half_the_size_and_scores_alike(normalised_run, tmp_path):
    folder, model, callback, env = normalised_run
    full = callback.save(tmp_path / "full.pt", inference_only=True)
    half = callback.save(tmp_path / "half.pt", inference_only=True, weights_dtype="float16")
    assert half.stat().st_size < 0.6 * full.stat().st_size
    payload = torch.load(half, weights_only=True)
    weights = {name for name, _ in callback.discriminator.named_parameters()}
    assert payload["weights_dtype"] == "float16"
    assert {payload["discriminator"][name].dtype for name in weights} == {torch.float16}
    others = [value for key, value in payload["discriminator"].items() if key not in weights and value.is_floating_point()]
    assert others and all(value.dtype != torch.float16 for value in others)  # the input normalisers keep their precision
    loaded = load_discriminator(half)
    assert {p.dtype for p in loaded.parameters()} == {torch.float32}  # cast back on load
    windows = random_windows(callback)
    np.testing.assert_allclose(loaded.score(windows)["d"], callback.discriminator.score(windows)["d"], atol=5e-3)
    with pytest.raises(ValueError, match="weights_dtype: only with inference_only=True"):
        callback.save(tmp_path / "x.pt", weights_dtype="float16")
    with pytest.raises(ValueError, match="weights_dtype: expected None or one of float32, float16, bfloat16, got 'int8'"):
        callback.save(tmp_path / "x.pt", inference_only=True, weights_dtype="int8")
    assert not (tmp_path / "x.pt").exists()


def test_export_inference_file_strips_a_training_file_and_leaves_it_untouched(normalised_run, tmp_path):
    from sb3_tempo.training import export_inference_file

    folder, model, callback, env = normalised_run
    source = folder / "tempo.pt"
    before = source.read_bytes()
    light = export_inference_file(folder, tmp_path / "light.pt")
    half = export_inference_file(source, tmp_path / "half", weights_dtype="bfloat16")
    assert source.read_bytes() == before
    assert half == tmp_path / "half"  # not a folder: the file itself
    assert half.stat().st_size < 0.6 * light.stat().st_size < 0.6 * len(before)
    windows = random_windows(callback)
    np.testing.assert_allclose(load_discriminator(light).score(windows)["d"], callback.discriminator.score(windows)["d"], rtol=1e-5)
    np.testing.assert_allclose(load_discriminator(half).score(windows)["d"], callback.discriminator.score(windows)["d"], atol=3e-2)
    with pytest.raises(ValueError, match="inference-only"):
        TempoCallback(vec_env("run1", n_envs=1)).load(light)
    with pytest.raises(FileNotFoundError, match="no such Tempo-Match state file"):
        export_inference_file(tmp_path / "missing.pt", tmp_path / "out.pt")


def test_save_run_can_write_a_half_precision_discriminator(normalised_run, tmp_path):
    folder, model, callback, env = normalised_run
    light = save_run(tmp_path / "light", model, callback, inference_only=True, weights_dtype="float16")
    assert json.loads((light / "run.json").read_text())["weights_dtype"] == "float16"
    run = load_run(light)
    windows = random_windows(callback)
    np.testing.assert_allclose(run.discriminator.score(windows)["d"], callback.discriminator.score(windows)["d"], atol=5e-3)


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
    with pytest.raises(ValueError, match="algorithm: 'NoSuchAlgorithm' is not one of stable_baselines3's or sb3_contrib's"):
        load_run(folder)


def test_trained_motion_reads_tempo_file_then_run_json_then_defaults():
    from sb3_tempo.model_io import trained_motion

    tempo = {"motion_type": "jog", "control_dt": 1 / 60, "discriminator_config": {"character": "humanoid3d"}}
    manifest = {"motion_type": "walk", "control_dt": 1 / 30, "env_kwargs": {"alive_bonus": 0.2}}
    from_tempo = trained_motion(tempo, manifest)
    assert (from_tempo.motion_type, from_tempo.character, from_tempo.env_kwargs) == ("jog", "humanoid3d", {"alive_bonus": 0.2})
    assert from_tempo.control_freq == pytest.approx(60.0)
    exported = trained_motion(None, {**manifest, "env_kwargs": {"character": "humanoid3d"}})  # exported without tempo.pt
    assert (exported.motion_type, exported.character) == ("walk", "humanoid3d")
    assert exported.control_freq == pytest.approx(30.0)
    bare = trained_motion(None, {})  # a model saved by hand
    assert (bare.motion_type, bare.control_freq, bare.character, bare.env_kwargs) == (None, 30.0, "cmu_humanoid", {})


def test_a_run_makes_the_env_it_trained_on_and_checks_its_policy_fits(normalised_run):
    from gymnasium import spaces

    from sb3_tempo.model_io import trained_motion

    folder, model, _, _ = normalised_run
    run = load_run(folder)
    env = run.make_env()
    assert env.unwrapped.motion_type == "run" and env.observation_space.shape == model.observation_space.shape
    walk = run.make_env("walk", random_start=False)  # another clip, an option replaced
    assert walk.unwrapped.motion_type == "walk" and walk.unwrapped.random_start is False
    trained = trained_motion({"motion_type": "walk", "control_dt": 1 / 60}, {"env_kwargs": {"motion": "run", "time_limit": 1.5}})
    saved = trained.make_env()  # run.json's options, the saved rate; a stray "motion" option does not win
    assert (saved.unwrapped.motion_type, saved.unwrapped.time_limit, saved.unwrapped.control_freq) == ("walk", 1.5, pytest.approx(60.0))

    class Mismatched:
        observation_space = spaces.Box(-1.0, 1.0, (3,))

    with pytest.raises(ValueError, match=r"--model: the policy expects observations of shape \(3,\)"):
        trained.make_env(policy=Mismatched())
    with pytest.raises(ValueError, match="--motion: no tempo.pt beside model.zip"):
        trained_motion(None, {}).make_env(where="model.zip")
