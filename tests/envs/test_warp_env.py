"""CMUHumanoidWarpVecEnv on warp's CPU device: the same trajectories, episode ends and resets as
CMUHumanoidEnv, seeding, many clips, the Tempo-Match recorder and a short PPO + Tempo-Match run.

Tolerances (MuJoCo Warp is float32, C MuJoCo float64), from the same state and actions over
40 control steps (8 physics steps each) of walking, falls included: qpos within 1e-3 (m, rad),
observations within 2e-2 (velocities are the loosest), pose error and reward within 1e-3, and
the same step for every termination and truncation. Measured here: qpos 2.4e-5, observations
8e-4 (qvel), pose error 2.5e-6, reward 4.6e-5; the fall at step 26, the time limit at 30.
"""

from __future__ import annotations

import numpy as np
import pytest

from helpers import require_mujoco_warp

require_mujoco_warp()

import torch  # noqa: E402

from sb3_tempo.envs import CMUHumanoidEnv, CMUHumanoidWarpVecEnv, TempoWarpRecorder  # noqa: E402
from sb3_tempo.motion import MotionLibrary, load_motion  # noqa: E402
from sb3_tempo.wrapper import TempoRewardWrapper  # noqa: E402
from helpers import episode_frame as _episode_frame, run_lockstep  # noqa: E402

TIME_LIMIT = 1.0  # s: 30 control steps, so that the comparison sees a truncation too
QPOS_TOL, OBS_TOL, SCALAR_TOL = 1e-3, 2e-2, 1e-3
POWER_TOL = 5e-2  # relative: the power multiplies the velocities, the loosest


@pytest.fixture(scope="module")
def venv() -> CMUHumanoidWarpVecEnv:
    """One compiled env of 2 worlds for the module (the first build compiles the kernels)."""
    env = CMUHumanoidWarpVecEnv("walk", n_envs=2, device="cpu", seed=0, time_limit=TIME_LIMIT)
    yield env
    env.close()


def test_same_trajectories_and_episode_ends_as_cmu_humanoid_env(venv):
    cpu = [CMUHumanoidEnv("walk", time_limit=TIME_LIMIT) for _ in range(2)]
    resets = [env.reset(seed=10 + i) for i, env in enumerate(cpu)]
    frames = [_episode_frame(env, info) for env, (_, info) in zip(cpu, resets)]
    first = venv.reset_worlds([0, 1], start_times=[f[0] for f in frames], yaws=[f[1] for f in frames]).numpy()
    for i, env in enumerate(cpu):
        np.testing.assert_allclose(venv.states()[i].numpy(), np.concatenate([env.data.qpos, env.data.qvel]), atol=1e-6)
        np.testing.assert_allclose(first[i], resets[i][0], atol=1e-5)

    def check(step, i, batched, single):
        obs, reward, done, info = batched
        cpu_obs, cpu_reward, _, _, cpu_info = single
        np.testing.assert_allclose(info["qpos"], cpu_info["qpos"], atol=QPOS_TOL, err_msg=f"step {step} world {i}")
        np.testing.assert_allclose(obs, cpu_obs, atol=OBS_TOL, err_msg=f"step {step} world {i}")
        for key in ("pose_error", "pose_error/root_pos", "pose_error/root_rot", "pose_error/joints"):
            assert info[key] == pytest.approx(cpu_info[key], abs=SCALAR_TOL), (key, step, i)
        assert info["ref_time"] == pytest.approx(cpu_info["ref_time"]) and info["clip_index"] == 0
        assert reward == pytest.approx(cpu_reward, abs=SCALAR_TOL)
        if not done:  # the servos' power, which energy_weight charges for (an ended world's is its new episode's)
            assert venv.power()[i].item() == pytest.approx(cpu[i].power(), rel=POWER_TOL), (step, i)

    ended = run_lockstep(venv, cpu, check)
    # with these seeds one world falls and the other reaches the time limit
    assert sorted((e[1], e[2]) for e in ended) == [(False, True), (True, False)], ended
    assert [e for e in ended if e[2]][0][0] == 30


def test_pose_error_re_anchors_as_cmu_humanoid_env():
    options = dict(time_limit=None, min_head_height=None, terminate_on_contact=False)
    warp = CMUHumanoidWarpVecEnv("walk", n_envs=1, device="cpu", seed=0, **options)
    cpu = CMUHumanoidEnv("walk", **options)
    warp.pose_anchor_period = cpu.pose_anchor_period = 0.25  # every 8 control steps
    _, info = cpu.reset(seed=2)
    start, yaw = _episode_frame(cpu, info)
    warp.reset_worlds([0], start_times=[start], yaws=[yaw])
    rng = np.random.default_rng(1)
    cpu_root, warp_root = [], []
    for step in range(1, 25):  # anchors at steps 8 and 16
        action = (cpu.reference_action() + rng.normal(0.0, 0.3, 56)).astype(np.float32)
        _, _, _, infos = warp.step(action[None])
        *_, cpu_info = cpu.step(action)
        for key in ("pose_error", "pose_error/root_pos"):
            assert infos[0][key] == pytest.approx(cpu_info[key], abs=SCALAR_TOL), (key, step)
        cpu_root.append(cpu_info["pose_error/root_pos"])
        warp_root.append(infos[0]["pose_error/root_pos"])
    # without re-anchoring the root term differs after the first anchor (step 8)
    cpu.pose_anchor_period = None
    cpu.reset(seed=2)
    rng = np.random.default_rng(1)
    runaway = [cpu.step((cpu.reference_action() + rng.normal(0.0, 0.3, 56)).astype(np.float32))[4]["pose_error/root_pos"] for _ in range(24)]
    np.testing.assert_allclose(warp_root[:8], runaway[:8], atol=SCALAR_TOL)
    assert np.max(np.abs(np.array(warp_root[8:]) - runaway[8:])) > 10 * SCALAR_TOL
    warp.close()


def test_auto_reset_starts_the_next_episode_on_the_reference(venv):
    venv.seed(3)
    venv.reset()
    falling = np.zeros((2, 56), dtype=np.float32)  # limp servos: the humanoid falls within a second
    for _ in range(30):
        obs, rewards, dones, infos = venv.step(falling)
        if dones.any():
            break
    assert dones.any()
    for i in np.flatnonzero(dones).tolist():
        info = infos[i]
        assert "terminal_observation" in info and not np.allclose(info["terminal_observation"], obs[i])
        # the returned row is the new episode's first observation, its state the reference at its reset
        np.testing.assert_allclose(obs[i], venv.observations()[i].numpy(), atol=1e-6)
        reference = venv.reference_states(0.0, torch.tensor([i]))[0, 0].float()
        np.testing.assert_allclose(venv.states()[i].numpy(), reference.numpy(), atol=1e-5)
        assert int(venv.step_counts[i]) == 0 and bool(venv.episode_starts[i])
        # the step's own state is the terminal one, as info["qpos"] reports it
        np.testing.assert_allclose(venv.step_states()[i, :63].numpy(), info["qpos"], atol=1e-6)
        assert rewards[i] == 0.0 or info["TimeLimit.truncated"]  # a fall earns nothing


def test_seeding_repeats_episodes(venv):
    actions = np.full((2, 56), 0.1, dtype=np.float32)
    runs = []
    for seed in (5, 5, 6):
        venv.seed(seed)
        first = venv.reset()
        obs, rewards, _, _ = venv.step(actions)
        runs.append((first, obs, rewards))
    np.testing.assert_array_equal(runs[0][0], runs[1][0])
    np.testing.assert_array_equal(runs[0][1], runs[1][1])
    np.testing.assert_array_equal(runs[0][2], runs[1][2])
    assert not np.allclose(runs[0][0], runs[2][0])
    # each world starts at its own random clip time and heading
    assert not np.allclose(runs[0][0][0], runs[0][0][1])


def test_many_clips_reset_on_their_own_reference():
    library = MotionLibrary([load_motion("walk"), load_motion("run")], weights=[1.0, 3.0])
    env = CMUHumanoidWarpVecEnv(library, n_envs=4, device="cpu", seed=1, infos="minimal")
    env.set_options([{"clip_index": 1}, {}, {}, {"clip_index": 0}])
    env.reset()
    clips = [info["clip_index"] for info in env.reset_infos]
    assert clips[0] == 1 and clips[3] == 0 and env.get_attr("clip_index") == clips
    for i, info in enumerate(env.reset_infos):
        assert set(info) == {"pose_error", "clip_index"}
        assert info["pose_error"] < 1e-4  # the reset state is the episode's reference
        time = float(env.start_times[i])
        clip_qpos = library[clips[i]].qpos_at(time)
        np.testing.assert_allclose(env.states()[i, 7:63].numpy(), clip_qpos[7:], atol=1e-6)  # hinges are frame-free
    with pytest.raises(ValueError, match="clip_index"):
        env.set_options({"clip_index": 2})
        env.reset()
    env.close()


def test_recorder_sends_what_tempo_reward_wrapper_sends(venv):
    recorder = TempoWarpRecorder(venv, "run1")
    cpu = TempoRewardWrapper(CMUHumanoidEnv("walk", time_limit=TIME_LIMIT), "run1")
    spec, cpu_spec = recorder.env_method("tempo_spec")[0], cpu.tempo_spec()
    for key in ("config", "character", "motion_type", "control_dt", "max_window", "clip_windows", "library_weights"):
        assert spec[key] == cpu_spec[key], key
    _, reset_info = cpu.reset(seed=4)
    recorder.reset()
    start, yaw = _episode_frame(cpu.unwrapped, reset_info)
    recorder.reset_worlds([0], start_times=[start], yaws=[yaw])
    assert recorder.env_method("tempo_history", indices=[0])[0]["pending"]
    action = cpu.unwrapped.reference_action()
    _, _, _, infos = recorder.step(np.stack([action, action]))
    *_, cpu_info = cpu.step(action)
    for key in ("tempo/episode_history", "tempo/state"):
        np.testing.assert_allclose(infos[0][key], cpu_info[key], atol=QPOS_TOL, err_msg=key)
    assert infos[0]["tempo/env_reward"] == pytest.approx(cpu_info["tempo/env_reward"], abs=SCALAR_TOL)
    assert infos[0]["tempo/clip_index"] == 0 and "tempo/episode_history" in infos[1]
    _, rewards, _, infos = recorder.step(np.stack([action, action]))
    assert "tempo/episode_history" not in infos[0] and np.all(rewards == 0.0)  # placeholders
    history = recorder.env_method("tempo_history", indices=0)[0]
    np.testing.assert_allclose(history["history"][-1], infos[0]["tempo/state"])
    assert not history["pending"]


def test_ppo_and_tempo_match_train_on_the_warp_env(venv, one_torch_thread):
    from helpers import POLICY, small

    from sb3_tempo.ppo import TempoPPO
    from sb3_tempo.training import TempoCallback

    env = TempoWarpRecorder(venv, small("run1"))
    callback = TempoCallback(env, seed=0)
    model = TempoPPO("MlpPolicy", env, n_steps=32, batch_size=32, n_epochs=1, seed=0, policy_kwargs=POLICY)
    model.learn(128, callback=callback)
    assert model.num_timesteps == 128 and callback.disc_updates_done > 0 and len(callback.replay) == 128
    assert np.any(model.rollout_buffer.rewards != 0.0)  # the placeholders were relabelled
    assert np.isfinite(callback.history[-1]["tempo/disc_loss"])


def test_gpu_throughput_benchmark_smoke(tmp_path, capsys):
    import json

    from helpers import load_benchmark

    out = tmp_path / "throughput.json"
    argv = ["--device", "cpu", "--envs", "2", "4", "--steps", "4", "--warmup", "1", "--cpu-steps", "16", "--rollouts", "2",
            "--disc-hidden", "16", "--json", "--out", str(out)]  # fmt: skip
    load_benchmark("gpu_throughput").main(argv)
    figures = json.loads(out.read_text())
    assert json.loads(capsys.readouterr().out) == figures
    assert [row["n_envs"] for row in figures["warp"]] == [2, 4]
    assert all(row["env_steps_per_s"] > 0 and row["train_steps_per_s"] > 0 for row in figures["warp"])
    assert {row["rollout_recorder"] for row in figures["warp"]} == {"DeviceRolloutRecorder"}
    assert {row["vec_env"] for row in figures["cpu"]} == {"DummyVecEnv", "SubprocVecEnv"}
    assert figures["settings"]["disc_hidden"] == [16]


def test_velocity_weight_zero_pays_for_staying_up_alone():
    env = CMUHumanoidWarpVecEnv("walk", n_envs=2, device="cpu", seed=1, alive_bonus=0.2, velocity_weight=0.0)
    env.reset()
    for _ in range(3):
        _, rewards, dones, _ = env.step(np.zeros((2, 56), dtype=np.float32))
        assert not dones.any()
        np.testing.assert_allclose(rewards, 0.2, rtol=1e-6)
    env.close()


def test_action_center_moves_action_zero_as_in_cmu_humanoid_env():
    warp = CMUHumanoidWarpVecEnv("walk", n_envs=1, device="cpu", seed=0, action_center="clip_mean")
    cpu = CMUHumanoidEnv("walk", action_center="clip_mean")
    np.testing.assert_array_equal(warp.action_space.low, cpu.action_space.low)
    _, info = cpu.reset(seed=5)
    start, yaw = _episode_frame(cpu, info)
    warp.reset_worlds([0], start_times=[start], yaws=[yaw])
    held = cpu.action_to_hinge_pose(np.zeros(56, np.float32))
    for step in range(1, 16):
        _, _, dones, infos = warp.step(np.zeros((1, 56), dtype=np.float32))
        *_, cpu_info = cpu.step(np.zeros(56, np.float32))
        assert not dones[0], step
        np.testing.assert_allclose(infos[0]["qpos"], cpu_info["qpos"], atol=QPOS_TOL, err_msg=f"step {step}")
    # action 0 held the clips' mean pose, not the middle of the servo ranges
    assert np.abs(infos[0]["qpos"][7:] - held).mean() < np.abs(infos[0]["qpos"][7:] - CMUHumanoidEnv("walk").action_to_hinge_pose(np.zeros(56))).mean() / 3
    warp.close()
