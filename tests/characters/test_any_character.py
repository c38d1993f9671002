"""Everything the library does, on both characters: the env (registered ids, shapes, falls, render),
the batched CPU env, the wrapper, the callback, evaluation, a short training and the command line.

Each test is parametrised over the CMU humanoid and DeepMimic's humanoid3d and reads every
size from the character's spec, so a third character only has to join :data:`CHARACTERS`.
"""

from __future__ import annotations

import json

import gymnasium as gym
import numpy as np
import pytest
from helpers import POLICY, episode_frame, small

from sb3_tempo import TempoCallback, TempoPPO, TempoRewardWrapper, get_character
from sb3_tempo.envs import CHARACTER_ENV_IDS, CMUHumanoidEnv, CMUHumanoidVecEnv, HumanoidEnv
from sb3_tempo.evaluation import evaluate_policy
from sb3_tempo.features import window_features
from sb3_tempo.motion import load_motion

CHARACTERS = ["cmu_humanoid", "humanoid3d"]
#: Options that keep an episode going whatever the actions (for trajectory comparisons).
NO_END = dict(time_limit=None, min_head_height=None, terminate_on_contact=False)


@pytest.fixture(params=CHARACTERS)
def spec(request):
    return get_character(request.param)


def test_every_character_registers_walk_jog_and_run(spec) -> None:
    assert set(CHARACTER_ENV_IDS[spec.name]) == {"walk", "jog", "run"}
    for motion, env_id in CHARACTER_ENV_IDS[spec.name].items():
        env = gym.make(env_id)
        base = env.unwrapped
        assert isinstance(base, HumanoidEnv) and base.character == spec and base.motion_type == motion
        obs, info = env.reset(seed=0)
        size = 10 + 2 * spec.num_hinges + 3 * len(spec.end_effectors)
        assert obs.shape == env.observation_space.shape == (size,)
        assert env.action_space.shape == (spec.num_hinges,)
        assert info["qpos"].shape == (spec.nq,) and info["qvel"].shape == (spec.nv,)
        env.close()


def test_the_env_follows_its_clip_and_starts_on_it(spec) -> None:
    env = HumanoidEnv("walk", character=spec, random_start=False, randomize_heading=False)
    obs, info = env.reset(seed=0)
    clip = env.motion_clip
    np.testing.assert_allclose(info["qpos"][7:], clip.qpos[0, 7:], atol=1e-9)
    assert info["pose_error"] == pytest.approx(0.0, abs=1e-9)
    assert obs[0] == pytest.approx(clip.qpos[0, 2])  # root height
    forward = np.eye(3)[spec.forward_axis]
    root = env.data.xmat[env.layout.root_body].reshape(3, 3)
    heading = root @ forward  # the clip starts walking along its heading
    velocity = clip.qvel[:8, :2].mean(axis=0)
    assert heading[:2] @ velocity > 0.5 * np.linalg.norm(velocity)
    steps = 0
    for steps in range(1, 16):  # the clip's own targets hold it up for half a second at least
        _, reward, terminated, _, info = env.step(env.reference_action())
        assert not terminated and reward > 0
    assert info["pose_error"] < 0.5
    env.close()


def test_falls_name_the_characters_own_bodies(spec) -> None:
    env = HumanoidEnv("run", character=spec, min_head_height=None)
    env.reset(seed=1)
    for _ in range(90):  # no torques worth the name: it collapses
        _, _, terminated, _, _ = env.step(np.zeros(env.action_space.shape, dtype=np.float32))
        if terminated:
            break
    assert terminated
    cause = env.fall_cause()
    assert cause.startswith("contact:")
    feet = set(spec.contact_preset_map["feet"])
    bodies = set(cause.removeprefix("contact:").split(","))
    assert bodies and not bodies & feet and all(not name.startswith(spec.body_prefix or "\0") for name in bodies)
    env.close()


def test_contact_presets_and_errors_come_from_the_character(spec) -> None:
    env = HumanoidEnv("walk", character=spec, allowed_contacts="all")
    assert env.allowed_contacts is None
    with pytest.raises(ValueError, match="allowed_contacts: expected one of"):
        HumanoidEnv("walk", character=spec, allowed_contacts="paws")
    other = "humanoid3d" if spec.name == "cmu_humanoid" else "cmu_humanoid"
    with pytest.raises(ValueError, match=f"is for {other}, expected {spec.name}"):
        HumanoidEnv(load_motion("walk", character=other), character=spec)


def test_the_character_comes_from_the_clips_when_not_named() -> None:
    clip = load_motion("jog", character="humanoid3d")
    env = HumanoidEnv(clip)
    assert env.character.name == "humanoid3d" and env.action_space.shape == (28,)
    assert HumanoidEnv("walk").character.name == "cmu_humanoid"  # names are the CMU humanoid's clips
    with pytest.raises(ValueError, match="character: CMUHumanoidEnv is the CMU humanoid, got 'humanoid3d'"):
        CMUHumanoidEnv(clip, character="humanoid3d")
    with pytest.raises(ValueError, match="character: unknown character 'robot9'"):
        HumanoidEnv("walk", character="robot9")


def test_seeded_episodes_repeat(spec) -> None:
    runs = []
    for _ in range(2):
        env = HumanoidEnv("walk", character=spec)
        env.reset(seed=7)
        rng = np.random.default_rng(0)
        qpos = []
        for _ in range(10):
            action = env.reference_action() + rng.normal(0, 0.1, env.action_space.shape).astype(np.float32)
            qpos.append(env.step(action)[4]["qpos"])
        runs.append(np.array(qpos))
    np.testing.assert_array_equal(runs[0], runs[1])


def test_the_batched_cpu_env_follows_the_same_trajectories(spec) -> None:
    """The batched env's reset state differs from the env's by float64 rounding (1e-16, its
    reference is computed with torch); humanoid3d's box feet amplify that about tenfold per step
    (1e-11 after 10 steps, 1e-8 after 20; the CMU humanoid stays within 1e-14 over 100), so the
    comparison runs 12 steps."""
    venv = CMUHumanoidVecEnv("walk", n_envs=2, seed=0, n_threads=2, character=spec.name, **NO_END)
    venv.reset()
    envs = [HumanoidEnv("walk", character=spec, **NO_END) for _ in range(2)]
    resets = [env.reset(seed=seed) for env, seed in zip(envs, (3, 4))]
    frames = [episode_frame(env, info) for env, (_, info) in zip(envs, resets)]
    first = venv.reset_worlds([0, 1], start_times=[f[0] for f in frames], yaws=[f[1] for f in frames]).numpy()
    for i in range(2):
        np.testing.assert_allclose(first[i], resets[i][0], atol=1e-5)
    assert venv.character == spec and venv.observation_space.shape == envs[0].observation_space.shape
    rng = np.random.default_rng(0)
    for _ in range(12):
        actions = np.stack([env.reference_action() for env in envs]) + rng.normal(0, 0.2, (2, spec.num_hinges)).astype(np.float32)
        obs, rewards, _, infos = venv.step(actions)
        for i, env in enumerate(envs):
            env_obs, reward, *_, info = env.step(actions[i])
            np.testing.assert_allclose(infos[i]["qpos"], info["qpos"], atol=1e-8)
            np.testing.assert_allclose(obs[i], env_obs, atol=1e-4)
            assert rewards[i] == pytest.approx(reward, abs=1e-6)
    venv.close()


def test_the_wrapper_records_the_characters_states(spec) -> None:
    env = TempoRewardWrapper(HumanoidEnv("walk", character=spec, time_limit=1.0), small("run1"))
    _, info = env.reset(seed=0)
    assert env.character == spec and env.tempo_spec()["character"] == spec.name
    for _ in range(5):
        _, reward, terminated, _, info = env.step(env.unwrapped.reference_action())
        assert np.isfinite(reward) and not terminated
    assert info["tempo/state"].shape == (spec.state_size,)
    history = env.tempo_history()["history"]
    assert history.shape[-1] == spec.state_size
    features = window_features(history[None, -3:], spec)
    assert features.shape == (1, 3 * spec.frame_feature_size)


def test_a_short_training_learns_on_the_character(spec, one_torch_thread) -> None:
    from stable_baselines3.common.env_util import make_vec_env

    venv = make_vec_env(
        HumanoidEnv, n_envs=2, seed=0, env_kwargs=dict(motion="walk", character=spec.name, time_limit=2.0),
        wrapper_class=TempoRewardWrapper, wrapper_kwargs=dict(config=small("run4")),
    )  # fmt: skip
    callback = TempoCallback(venv, seed=0)
    model = TempoPPO("MlpPolicy", venv, n_steps=64, batch_size=64, n_epochs=1, seed=0, policy_kwargs=POLICY)
    model.learn(256, callback=callback)
    assert model.num_timesteps == 256 and callback.disc_updates_done > 0
    assert callback.discriminator.character == spec
    assert callback.history and np.isfinite(callback.history[-1]["tempo/reward_mean"])
    env = HumanoidEnv("walk", character=spec, time_limit=1.0)
    report = evaluate_policy(model, env, [0, 1], discriminator=callback.discriminator, config=callback.config)
    assert report["summary"]["episodes"] == 2 and 0 < report["summary"]["episode_seconds_mean"] <= 1.0
    assert np.isfinite(report["summary"]["style_reward"])
    venv.close()


def test_render_draws_the_character_with_its_ghost(spec) -> None:
    env = HumanoidEnv("walk", character=spec, render_mode="rgb_array", render_width=64, render_height=48, render_reference=True)
    env.reset(seed=0)
    env.step(env.reference_action())
    image = env.render()
    env.close()
    assert image.shape == (48, 64, 3) and image.dtype == np.uint8 and image.std() > 1.0


def test_the_command_line_trains_evaluates_and_renders_humanoid3d(tmp_path, capsys, one_torch_thread) -> None:
    from sb3_tempo.cli import main

    out = tmp_path / "run"
    argv = ["train", "--character", "humanoid3d", "--config", "run1", "--motion", "walk", "--steps", "256", "--n-steps", "256",
            "--disc-hidden", "16", "--progress-every", "0", "-o", str(out)]  # fmt: skip
    assert main(argv) == 0
    capsys.readouterr()
    assert json.loads((out / "run.json").read_text())["env_kwargs"]["character"] == "humanoid3d"
    assert main(["evaluate", "--model", str(out), "--episodes", "1", "--json"]) == 0
    report = capsys.readouterr().out
    assert '"character": "humanoid3d"' in report
    assert main(["render", "--model", str(out), "-o", str(tmp_path / "policy.gif"), "--seconds", "0.2", "--width", "32", "--height", "24"]) == 0
    assert (tmp_path / "policy.gif").stat().st_size > 0
    assert main(["train", "--character", "robot9", "--steps", "10"]) == 2
    assert "--character: unknown character 'robot9'" in capsys.readouterr().err
    strip = tmp_path / "walk.png"
    assert main(["render", "walk", "--character", "humanoid3d", "-o", str(strip), "--frames", "2", "--width", "32", "--height", "24"]) == 0
    assert strip.stat().st_size > 0


def test_a_third_character_is_a_spec_and_two_registrations() -> None:
    import dataclasses

    from sb3_tempo import map_deepmimic_motion, register_character
    from sb3_tempo.character import CHARACTERS, HUMANOID3D
    from sb3_tempo.envs import register_envs
    from sb3_tempo.motion.deepmimic import packaged_deepmimic_dir

    third = dataclasses.replace(HUMANOID3D, name="humanoid3d_copy", env_name="Humanoid3DCopy")
    try:
        assert register_character(third) is third and register_character(third) is third  # again: nothing new
        ids = register_envs(third)
        assert ids["walk"] == "sb3_tempo/Humanoid3DCopy-Walk-v0"
        clip = map_deepmimic_motion(packaged_deepmimic_dir() / "motions" / "humanoid3d_walk.txt", character="humanoid3d_copy")
        env = HumanoidEnv(clip)
        assert env.character is third and env.action_space.shape == (28,)
        env.reset(seed=0)
        assert np.isfinite(env.step(env.reference_action())[4]["pose_error"])
        with pytest.raises(ValueError, match="a different character is already named 'humanoid3d_copy'"):
            register_character(dataclasses.replace(third, forward_axis=2))
        with pytest.raises(ValueError, match="is for humanoid3d_copy, expected humanoid3d"):
            HumanoidEnv(clip, character="humanoid3d")
    finally:
        CHARACTERS.pop(third.name, None)
        CHARACTER_ENV_IDS.pop(third.name, None)
        for env_id in third.env_ids.values():
            gym.registry.pop(env_id, None)
