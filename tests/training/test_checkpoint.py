"""tempo.pt files: save/load round trip, files written by sb3-tempo 0.1, mismatches, checkpoints beside SB3's."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch
from stable_baselines3.common.callbacks import CallbackList

from helpers import make_env, ppo, vec_env
from sb3_tempo.configs import TempoConfig
from sb3_tempo.envs import CMUHumanoidEnv
from sb3_tempo.ppo import TempoPPO
from sb3_tempo.training import CHECKPOINT_FORMAT, TempoCallback, TempoCheckpointCallback, load_discriminator, load_tempo_file
from sb3_tempo.training.state_file import UncheckedStateFileWarning
from sb3_tempo.wrapper import TempoRewardWrapper

DATA = Path(__file__).resolve().parent / "data"
#: Keys of a tempo.pt file (the same as sb3-tempo 0.1 wrote), besides the checksum (#14).
FILE_KEYS = {"format", "config", "motion_type", "control_dt", "discriminator_config", "discriminator", "optimizer", "disc_updates_done", "rng"}


def test_save_load_round_trip_gives_identical_outputs_and_resumes_the_same_draws(tmp_path):
    env = vec_env("run1", n_envs=1)
    model = ppo(env, n_steps=64)
    callback = TempoCallback(env, discriminator_updates=3, save_buffer=True, seed=0)
    model.learn(128, callback=callback)
    path = callback.save(tmp_path)
    assert path == tmp_path / "tempo.pt" and not list(tmp_path.glob("*.tmp"))
    payload = load_tempo_file(path)
    assert set(payload) == FILE_KEYS | {"replay_buffer", "checksum"} and payload["format"] == CHECKPOINT_FORMAT
    assert payload["config"] == callback.config.to_dict() and payload["disc_updates_done"] == 6
    restored = TempoCallback(env)
    restored.load(path)
    windows = callback.replay.sample_windows(16, np.random.default_rng(1))
    for key, value in callback.discriminator.score(windows).items():
        np.testing.assert_array_equal(restored.discriminator.score(windows)[key], value)
    np.testing.assert_array_equal(load_discriminator(path).score(windows)["d"], callback.discriminator.score(windows)["d"])
    assert len(restored.replay) == len(callback.replay) and restored.disc_updates_done == 6
    assert restored.optimizer.state_dict()["state"][0]["step"] == callback.optimizer.state_dict()["state"][0]["step"]
    # The same draws and the same update after restoring: training resumes where it stopped.
    stats_a = callback.train_discriminator(1)
    stats_b = restored.train_discriminator(1)
    assert stats_a["disc_loss"] == pytest.approx(stats_b["disc_loss"], rel=1e-6)
    for key, value in callback.discriminator.state_dict().items():
        torch.testing.assert_close(restored.discriminator.state_dict()[key], value)
    without_buffer = TempoCallback(env, save_buffer=False)
    assert "replay_buffer" not in load_tempo_file(without_buffer.save(tmp_path / "plain.pt"))


@pytest.mark.parametrize("name, motion", [("v1_windows_1_4", "run"), ("v1_multiclip_jog_run", ["jog", "run"])])
def test_files_written_by_sb3_tempo_0_1_still_load_and_score_as_they_did(name, motion):
    # Written by tests/training/data/make_v1_files.py on the 0.1 tree, with the scores it gave.
    path, expected = DATA / f"{name}.pt", np.load(DATA / f"{name}.npz")
    with pytest.warns(UncheckedStateFileWarning, match=f"{name}.pt: no checksum"):  # 0.1 wrote none
        payload = load_tempo_file(path)
    assert payload["format"] == CHECKPOINT_FORMAT and payload["disc_updates_done"] == 6
    config = TempoConfig.from_dict(payload["config"])
    env = TempoRewardWrapper(CMUHumanoidEnv(motion, time_limit=1.0), config)
    callback = TempoCallback(env, discriminator_updates=1)
    with pytest.warns(UncheckedStateFileWarning):
        callback.load(path)
        discriminators = (callback.discriminator, load_discriminator(path))
    for disc in discriminators:
        scores = disc.score(expected["windows"], clip_indices=expected["clip_indices"])
        for key in ("d", "d/local", "d/global", "logits/global"):
            np.testing.assert_allclose(scores[key], expected[key], atol=1e-6, err_msg=key)
    assert callback.disc_updates_done == 6 and callback.optimizer.state_dict()["state"][0]["step"] == 6
    ppo(env, n_steps=32).learn(64, callback=callback)  # training carries on from the file (warm start 20)
    assert callback.disc_updates_done == 8


def test_load_names_what_does_not_match(tmp_path):
    cb30 = TempoCallback(make_env("run1"))
    path = cb30.save(tmp_path / "run1.pt")
    with pytest.raises(ValueError, match="run1.pt: saved for discriminator windows/sizes that do not match.*windows"):
        TempoCallback(make_env("run3")).load(path)
    (tmp_path / "junk.pt").write_bytes(b"not a checkpoint")
    with pytest.raises(ValueError, match="junk.pt: not a Tempo-Match state file, or a damaged or truncated one"):
        cb30.load(tmp_path / "junk.pt")
    torch.save({"format": "something else"}, tmp_path / "other.pt")
    with pytest.raises(ValueError, match="expected format"):
        load_tempo_file(tmp_path / "other.pt")
    with pytest.raises(FileNotFoundError, match="missing.pt"):
        load_discriminator(tmp_path / "missing.pt")


def test_checkpoint_callback_saves_tempo_state_beside_each_model_and_resumes(tmp_path):
    env = vec_env("run1", n_envs=1)
    model = ppo(env, n_steps=32)
    tempo = TempoCallback(env, discriminator_updates=1, save_buffer=True)
    checkpoints = TempoCheckpointCallback(tempo, save_freq=32, save_path=str(tmp_path), name_prefix="rl")
    model.learn(64, callback=CallbackList([tempo, checkpoints]))
    assert (tmp_path / "rl_64_steps.zip").is_file() and (tmp_path / "rl_tempo_64_steps.pt").is_file()
    resumed = TempoPPO.load(tmp_path / "rl_64_steps.zip", env=env)
    resumed_tempo = TempoCallback(env, discriminator_updates=1)
    resumed_tempo.load(tmp_path / "rl_tempo_64_steps.pt")
    # Saved at step 64 before that rollout's D update (as the model): 0 updates, 64 frames.
    assert resumed_tempo.disc_updates_done == 0 and len(resumed_tempo.replay) == 64
    resumed.learn(32, callback=resumed_tempo, reset_num_timesteps=False)
    assert resumed.num_timesteps == 96 and resumed_tempo.disc_updates_done == 1 and len(resumed_tempo.replay) == 96


def test_reweight_levels_forks_a_file_under_other_level_weights(tmp_path):
    env = make_env("run1")
    source = TempoCallback(env, discriminator_updates=2, seed=0)
    ppo(env, n_steps=32).learn(64, callback=source)
    path = source.save(tmp_path / "run1.pt")
    target = TempoCallback(make_env("run2"))  # run1's windows, weights 0.7 / 0.3
    with pytest.raises(ValueError, match=r"weights: file \[0.5, 0.5\] vs this callback \[0.7, 0.3\]"):
        target.load(path)
    target.load(path, reweight_levels=True)
    assert target.config.weights == (0.7, 0.3) and target.trainer.discriminator.current_weights() == pytest.approx((0.7, 0.3))
    assert target.trainer.updates_done == source.trainer.updates_done and len(target.replay) == len(source.replay)
    loaded, saved = target.trainer.discriminator.state_dict(), source.trainer.discriminator.state_dict()
    assert loaded.keys() == saved.keys() and all(torch.equal(loaded[key], saved[key]) for key in saved)
    with pytest.raises(ValueError, match="windows"):  # other windows are other nets: never forked
        TempoCallback(make_env("run3")).load(path, reweight_levels=True)
