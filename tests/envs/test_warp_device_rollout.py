"""TempoCallback's device path on CMUHumanoidWarpVecEnv (warp's CPU device): TempoWarpRecorder's
batches, DeviceRolloutRecorder and DeviceReplayBuffer give the info-dict path's rewards, returns,
advantages and replay contents on the same trajectory, and PPO + Tempo-Match train on it with no
per-env ``tempo/*`` info keys."""

from __future__ import annotations

import copy

import numpy as np
import pytest

from helpers import require_mujoco_warp

require_mujoco_warp()

import torch  # noqa: E402
from helpers import POLICY, small  # noqa: E402
from stable_baselines3.common.buffers import RolloutBuffer  # noqa: E402
from stable_baselines3.common.callbacks import BaseCallback  # noqa: E402

from sb3_tempo.envs import CMUHumanoidWarpVecEnv, TempoWarpRecorder  # noqa: E402
from sb3_tempo.training import TempoCallback  # noqa: E402
from sb3_tempo.training.device_replay import DeviceReplayBuffer  # noqa: E402
from sb3_tempo.training.device_rollout import DeviceRolloutRecorder  # noqa: E402
from sb3_tempo.training.recorder import RolloutRecorder, StepRecord  # noqa: E402
from sb3_tempo.training.relabel import RolloutRelabeler  # noqa: E402
from sb3_tempo.training.setup import build_for_setup, resolve_setup  # noqa: E402
from sb3_tempo.training.trainer import DiscriminatorTrainer  # noqa: E402

WORLDS, STEPS, ROLLOUTS = 3, 16, 3
TIME_LIMIT = 0.4  # s: 12 control steps, so every rollout holds episode starts inside it
REWARD_TOL = 1e-5


@pytest.fixture(scope="module")
def venv() -> CMUHumanoidWarpVecEnv:
    env = CMUHumanoidWarpVecEnv("walk", n_envs=WORLDS, device="cpu", seed=0, time_limit=TIME_LIMIT)
    yield env
    env.close()


def _filled_rollout_buffer(recorder: TempoWarpRecorder, rng: np.random.Generator) -> RolloutBuffer:
    """A full SB3 rollout buffer of placeholder rewards, with random values and episode starts."""
    buffer = RolloutBuffer(STEPS, recorder.observation_space, recorder.action_space, n_envs=WORLDS, gamma=0.99, gae_lambda=0.95)
    for _ in range(STEPS):
        buffer.add(
            np.zeros((WORLDS, *recorder.observation_space.shape), dtype=np.float32),
            np.zeros((WORLDS, *recorder.action_space.shape), dtype=np.float32),
            np.zeros(WORLDS, dtype=np.float32) + rng.normal(0.0, 0.1, WORLDS).astype(np.float32),  # a "bootstrap"
            rng.random(WORLDS) < 0.2,
            torch.as_tensor(rng.normal(size=WORLDS), dtype=torch.float32),
            torch.zeros(WORLDS),
        )
    return buffer


def test_batched_path_gives_the_info_dict_paths_rewards_and_replay(venv):
    recorder = TempoWarpRecorder(venv, small("run1"))  # writes the infos and keeps the batches
    setup = resolve_setup(recorder)
    discriminator = build_for_setup(setup)
    window, state_size = discriminator.max_window, setup.character.state_size

    def trainer() -> DiscriminatorTrainer:
        return DiscriminatorTrainer(discriminator, setup.library, setup.config, setup.control_dt, WORLDS, seed=0)

    dict_trainer, device_trainer = trainer(), trainer()
    dict_path, device_path = RolloutRecorder(WORLDS, window, state_size), DeviceRolloutRecorder(recorder, WORLDS, window, state_size)
    venv.seed(1)
    recorder.reset()
    for index, current in enumerate(recorder.env_method("tempo_history")):
        dict_path.sync(index, current["history"], current["clip_index"])
        device_path.sync(index, current["history"], current["clip_index"])
    rng = np.random.default_rng(0)
    episode_starts = 0
    for _ in range(ROLLOUTS):
        dict_path.start_rollout()
        device_path.start_rollout()
        for _ in range(STEPS):
            _, placeholders, _, infos = recorder.step(rng.normal(0.0, 0.4, (WORLDS, 56)).astype(np.float32))
            step = StepRecord.from_infos(infos, state_size, dict_path.clip_indices)
            dict_trainer.record(step)
            dict_path.add(step, placeholders)
            batch = device_path.add_batch(placeholders, device_trainer)
            episode_starts += len(step.episode_starts)
            np.testing.assert_array_equal(batch.env_rewards, step.env_rewards)
            np.testing.assert_array_equal(batch.clip_indices, step.clip_indices)
            np.testing.assert_allclose(batch.pose_errors, step.pose_errors, rtol=1e-6)
            np.testing.assert_array_equal(batch.states.numpy(), step.states)
        dict_path.end_rollout()
        device_path.end_rollout()
        np.testing.assert_array_equal(device_path.last_history.numpy(), dict_path.last_history)
        for index in range(WORLDS):
            np.testing.assert_array_equal(device_path.windows(index), dict_path.windows(index))
        # the rewards written into SB3's buffer, and the returns and advantages recomputed from them
        dict_buffer = _filled_rollout_buffer(recorder, rng)
        device_buffer = copy.deepcopy(dict_buffer)
        last_values, dones = torch.as_tensor(rng.normal(size=WORLDS), dtype=torch.float32), np.zeros(WORLDS, dtype=bool)
        expected = RolloutRelabeler(dict_path, discriminator, setup.config, "float32").relabel(dict_buffer, last_values, dones)
        rewards = RolloutRelabeler(device_path, discriminator, setup.config, "float32").relabel(device_buffer, last_values, dones)
        np.testing.assert_allclose(rewards, expected, atol=REWARD_TOL)
        for name in ("rewards", "returns", "advantages"):
            np.testing.assert_allclose(getattr(device_buffer, name), getattr(dict_buffer, name), atol=REWARD_TOL, err_msg=name)
    assert episode_starts > 2 * WORLDS  # the trajectory held episode ends and starts
    # the same replay contents, and the same draws from the same generator
    assert isinstance(device_trainer.replay, DeviceReplayBuffer)
    assert len(device_trainer.replay) == len(dict_trainer.replay) == WORLDS * STEPS * ROLLOUTS
    expected = dict_trainer.replay.state_dict()
    for key, value in device_trainer.replay.state_dict().items():
        np.testing.assert_array_equal(value, expected[key], err_msg=key)
    dict_batch, device_batch = dict_trainer.sample_batch(64), device_trainer.sample_batch(64)
    torch.testing.assert_close(device_batch[1], dict_batch[1])
    np.testing.assert_array_equal(device_batch[3], dict_batch[3])


def test_recorder_without_infos_keeps_the_batch_only(venv):
    recorder = TempoWarpRecorder(venv, small("run1"), write_infos=False)
    with pytest.raises(RuntimeError, match="no step"):
        recorder.last_step_batch()
    recorder.reset()
    _, _, _, infos = recorder.step(np.zeros((WORLDS, 56), dtype=np.float32))
    assert not any(key.startswith("tempo/") for info in infos for key in info)
    batch = recorder.last_step_batch()
    assert batch.episode_starts.all() and batch.start_worlds.tolist() == list(range(WORLDS))  # reset: every episode began
    assert batch.histories.shape == (WORLDS, recorder.max_window, venv.character.state_size)
    torch.testing.assert_close(batch.states, recorder.windows()[:, -1])
    _, _, _, infos = recorder.step(np.zeros((WORLDS, 56), dtype=np.float32))
    assert recorder.last_step_batch().start_worlds.numel() == 0 and recorder.last_step_batch().histories.shape[0] == 0


class _InfoSpy(BaseCallback):
    """Collects the info keys of every step."""

    def __init__(self) -> None:
        super().__init__()
        self.keys: set[str] = set()

    def _on_step(self) -> bool:
        self.keys.update(key for info in self.locals["infos"] for key in info)
        return True


def test_ppo_and_tempo_match_train_on_the_device_path(venv, tmp_path, one_torch_thread):
    from stable_baselines3.common.callbacks import CallbackList

    from sb3_tempo.ppo import TempoPPO

    env = TempoWarpRecorder(venv, small("run1"))
    callback, spy = TempoCallback(env, seed=0), _InfoSpy()
    model = TempoPPO("MlpPolicy", env, n_steps=16, batch_size=48, n_epochs=1, seed=0, policy_kwargs=POLICY)
    model.learn(3 * 16 * WORLDS, callback=CallbackList([callback, spy]))
    assert isinstance(callback.recorder, DeviceRolloutRecorder) and isinstance(callback.replay, DeviceReplayBuffer)
    assert not env.write_infos and spy.keys and not any(key.startswith("tempo/") for key in spy.keys)
    assert callback.disc_updates_done > 0 and len(callback.replay) == 3 * 16 * WORLDS
    assert np.any(model.rollout_buffer.rewards != 0.0) and np.all(np.isfinite(model.rollout_buffer.rewards))
    assert np.isfinite(callback.history[-1]["tempo/disc_loss"]) and np.isfinite(callback.history[-1]["tempo/reward_mean"])
    # checkpoints hold the device buffer as the numpy one writes it
    path = callback.save(tmp_path)
    restored = TempoCallback(TempoWarpRecorder(venv, small("run1")), seed=0)
    restored.load(path)
    assert len(restored.replay) == len(callback.replay)


def test_off_policy_relabelling_keeps_the_info_dict_path(venv, one_torch_thread):
    from sb3_tempo.ppo import TempoPPO

    env = TempoWarpRecorder(venv, small("run1"), write_infos=False)
    callback = TempoCallback(env, batched=False, seed=0)
    model = TempoPPO("MlpPolicy", env, n_steps=8, batch_size=24, n_epochs=1, seed=0, policy_kwargs=POLICY)
    model.learn(8 * WORLDS, callback=callback)
    assert isinstance(callback.recorder, RolloutRecorder) and env.write_infos  # the per-step scorer reads the infos
    assert len(callback.replay) == 8 * WORLDS
