"""CMUHumanoidVecEnv (C MuJoCo in threads, the batched core): the same trajectories, falls and
truncations as CMUHumanoidEnv to float64 rounding, auto-resets, seeding, bad arguments, and
Tempo-Match's batched path chosen by TempoCallback on its own.

Measured here from the same episode start (through the public API) and the same actions: qpos
within 1e-14 over 100 control steps; the tolerance is 1e-9.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch
from helpers import POLICY, episode_frame, run_lockstep, small

from sb3_tempo.envs import CMUHumanoidEnv, CMUHumanoidVecEnv, TempoWarpRecorder
from sb3_tempo.motion import MotionLibrary, load_motion

QPOS_TOL = 1e-9
OPTIONS = dict(action_center="clip_mean", alive_bonus=0.2, velocity_weight=0.0)


def _same_starts(venv, cpu_envs, seeds):
    """Reset each CMUHumanoidEnv with its seed and start the batched env's worlds on the same episodes."""
    resets = [env.reset(seed=seed) for env, seed in zip(cpu_envs, seeds)]
    frames = [episode_frame(env, info) for env, (_, info) in zip(cpu_envs, resets)]
    first = venv.reset_worlds(list(range(len(cpu_envs))), start_times=[f[0] for f in frames], yaws=[f[1] for f in frames])
    return resets, first.numpy()


@pytest.mark.parametrize("n_threads", [1, 2])
def test_same_qpos_for_100_steps_as_cmu_humanoid_env(n_threads):
    options = dict(OPTIONS, time_limit=None, min_head_height=None, terminate_on_contact=False)  # no episode ends
    venv = CMUHumanoidVecEnv("walk", n_envs=3, seed=0, n_threads=n_threads, **options)
    venv.reset()
    cpu = [CMUHumanoidEnv("walk", **options) for _ in range(3)]
    resets, first = _same_starts(venv, cpu, [1, 2, 3])
    for i in range(3):
        np.testing.assert_allclose(first[i], resets[i][0], atol=1e-6)
    rng = np.random.default_rng(0)
    worst = 0.0
    for step in range(100):
        actions = np.stack([env.reference_action() for env in cpu]) + rng.normal(0.0, 0.3, (3, 56)).astype(np.float32)
        _, rewards, dones, infos = venv.step(actions)
        assert not dones.any()
        for i, env in enumerate(cpu):
            _, reward, *_, info = env.step(actions[i])
            worst = max(worst, float(np.abs(infos[i]["qpos"] - info["qpos"]).max()))
            assert worst <= QPOS_TOL, f"step {step} env {i}: qpos differs by {worst}"
            assert infos[i]["pose_error"] == pytest.approx(info["pose_error"], abs=1e-9)
            assert rewards[i] == pytest.approx(reward, abs=1e-6)
    venv.close()


def test_same_falls_and_truncations_as_cmu_humanoid_env():
    venv = CMUHumanoidVecEnv("walk", n_envs=2, seed=0, n_threads=2, time_limit=1.0)
    venv.reset()
    cpu = [CMUHumanoidEnv("walk", time_limit=1.0) for _ in range(2)]
    _same_starts(venv, cpu, [10, 11])

    def check(step, i, batched, single):
        np.testing.assert_allclose(batched[3]["qpos"], single[4]["qpos"], atol=QPOS_TOL, err_msg=f"step {step} env {i}")
        np.testing.assert_allclose(batched[0], single[0], atol=1e-5)

    ended = run_lockstep(venv, cpu, check)
    # with these seeds one env falls (step 26) and the other reaches the time limit (step 30)
    assert sorted((e[1], e[2]) for e in ended) == [(False, True), (True, False)], ended
    assert [e for e in ended if e[2]][0][0] == 30
    venv.close()


def test_auto_reset_and_seeding():
    venv = CMUHumanoidVecEnv("walk", n_envs=2, seed=0, n_threads=1)
    limp = np.zeros((2, 56), dtype=np.float32)
    runs = []
    for seed in (5, 5, 6):
        venv.seed(seed)
        runs.append(venv.reset())
    np.testing.assert_array_equal(runs[0], runs[1])
    assert not np.allclose(runs[0], runs[2]) and not np.allclose(runs[0][0], runs[0][1])
    for _ in range(60):
        obs, rewards, dones, infos = venv.step(limp)  # limp servos: a fall within two seconds
        if dones.any():
            break
    assert dones.any()
    for i in np.flatnonzero(dones).tolist():
        assert not np.allclose(infos[i]["terminal_observation"], obs[i])
        np.testing.assert_allclose(obs[i], venv.observations()[i].numpy(), atol=1e-6)  # the new episode's first
        reference = venv.reference_states(0.0, torch.tensor([i]))[0, 0]
        np.testing.assert_allclose(venv.states()[i].numpy(), reference.numpy(), atol=1e-5)
        assert int(venv.step_counts[i]) == 0 and bool(venv.episode_starts[i]) and rewards[i] == 0.0
    venv.close()


def test_many_clips_follow_their_options():
    library = MotionLibrary([load_motion("walk"), load_motion("run")], weights=[1.0, 3.0])
    venv = CMUHumanoidVecEnv(library, n_envs=3, seed=1, infos="minimal")
    venv.set_options([{"clip_index": 1}, {}, {"clip_index": 0}])
    venv.reset()
    clips = [info["clip_index"] for info in venv.reset_infos]
    assert clips[0] == 1 and clips[2] == 0 and set(venv.reset_infos[1]) == {"pose_error", "clip_index"}
    venv.close()


def test_bad_arguments_name_themselves():
    with pytest.raises(ValueError, match="n_threads"):
        CMUHumanoidVecEnv("walk", n_envs=2, n_threads=0)
    with pytest.raises(ValueError, match="n_envs"):
        CMUHumanoidVecEnv("walk", n_envs=0)
    with pytest.raises(ValueError, match="render_mode: CMUHumanoidVecEnv does not render"):
        CMUHumanoidVecEnv("walk", n_envs=2, render_mode="rgb_array")
    venv = CMUHumanoidVecEnv("walk", n_envs=2, n_threads=1)
    venv.reset()
    with pytest.raises(ValueError, match="actions: expected shape"):
        venv.step(np.zeros((3, 56), dtype=np.float32))
    venv.close()


def test_tempo_callback_takes_the_batched_path_by_itself(one_torch_thread):
    from sb3_tempo.ppo import TempoPPO
    from sb3_tempo.training import TempoCallback
    from sb3_tempo.training.device_rollout import DeviceRolloutRecorder

    venv = TempoWarpRecorder(CMUHumanoidVecEnv("walk", n_envs=2, seed=0, infos="minimal"), small("run1"))
    callback = TempoCallback(venv, seed=0)
    model = TempoPPO("MlpPolicy", venv, n_steps=32, batch_size=32, n_epochs=1, seed=0, policy_kwargs=POLICY)
    model.learn(128, callback=callback)
    assert isinstance(callback.recorder, DeviceRolloutRecorder) and not venv.write_infos
    assert model.num_timesteps == 128 and callback.disc_updates_done > 0 and len(callback.replay) == 128
    assert np.any(model.rollout_buffer.rewards != 0.0)  # the placeholders were relabelled
    venv.close()


def test_a_rollout_scored_in_chunks_side_by_side_scores_as_one_thread_does(one_torch_thread):
    from sb3_tempo.ppo import TempoPPO
    from sb3_tempo.training import TempoCallback
    from sb3_tempo.training.device_rollout import CPU_SCORE_CHUNK, DeviceRolloutRecorder

    venv = TempoWarpRecorder(CMUHumanoidVecEnv("walk", n_envs=2, seed=0, n_threads=2, infos="minimal"), small("run1"))
    callback = TempoCallback(venv, seed=0)
    TempoPPO("MlpPolicy", venv, n_steps=32, batch_size=32, n_epochs=1, seed=0, policy_kwargs=POLICY).learn(64, callback=callback)
    recorder = callback.recorder
    # on the CPU: small chunks, as many scoring threads as physics threads
    assert (recorder.score_chunk, recorder.score_threads) == (CPU_SCORE_CHUNK, 2)
    recorder.score_threads = 1
    whole = recorder.score(callback.discriminator, batch_size=10_000)
    alone = recorder.score(callback.discriminator, batch_size=7)  # 64 windows: 10 chunks
    recorder.score_threads = 3
    side_by_side = recorder.score(callback.discriminator, batch_size=7)  # 3 at a time
    assert whole.keys() == side_by_side.keys() and whole["d"].shape == (32, 2)
    for key, value in whole.items():
        np.testing.assert_array_equal(side_by_side[key], alone[key], err_msg=key)  # threads change nothing
        np.testing.assert_allclose(side_by_side[key], value, rtol=1e-5, atol=1e-6, err_msg=key)  # chunks: rounding
    with pytest.raises(ValueError, match="score_threads"):
        DeviceRolloutRecorder(venv, 2, recorder.max_window, recorder.state_size, score_threads=0)
    venv.close()
