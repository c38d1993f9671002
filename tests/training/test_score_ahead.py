"""Scoring a rollout during the rollout (DeviceRolloutRecorder.score_ahead, on CMUHumanoidVecEnv):
the chunks scored ahead give the scores the rollout's end would, a change of the weights after
them is scored anew, and TempoCallback scores ahead only while no update runs, with PPO's
rewards unchanged."""

from __future__ import annotations

import threading

import numpy as np
import pytest
import torch
from helpers import POLICY, small

from sb3_tempo.envs import CMUHumanoidVecEnv, TempoWarpRecorder
from sb3_tempo.ppo import TempoPPO
from sb3_tempo.training import TempoCallback
from sb3_tempo.training import device_rollout
from sb3_tempo.training.device_rollout import DeviceRolloutRecorder
from sb3_tempo.training.setup import build_for_setup, resolve_setup
from sb3_tempo.training.trainer import DiscriminatorTrainer

WORLDS, STEPS = 2, 24
TIME_LIMIT = 0.3  # s: 9 control steps, so the rollout holds episode starts inside it


@pytest.fixture()
def recorder():
    venv = TempoWarpRecorder(CMUHumanoidVecEnv("walk", n_envs=WORLDS, seed=0, infos="minimal", time_limit=TIME_LIMIT), small("run1"))
    yield venv
    venv.close()


def _record(venv: TempoWarpRecorder, chunk: int, every: int = 1) -> tuple[DeviceRolloutRecorder, DeviceRolloutRecorder, DiscriminatorTrainer, list[int], int]:
    """One rollout recorded twice: scoring ahead after every step, and not at all; the steps each
    ``score_ahead`` handed over, and how many episodes began after the first step.

    :param every: call ``score_ahead`` after every ``every``-th step only (as when the updates end mid-rollout).
    """
    setup = resolve_setup(venv)
    trainer = DiscriminatorTrainer(build_for_setup(setup), setup.library, setup.config, setup.control_dt, WORLDS, seed=0)
    window, size = trainer.discriminator.max_window, setup.character.state_size
    ahead = DeviceRolloutRecorder(venv, WORLDS, window, size, score_chunk=chunk, score_threads=1, score_ahead=True)
    at_end = DeviceRolloutRecorder(venv, WORLDS, window, size, score_chunk=chunk, score_threads=1, score_ahead=False)
    venv.seed(1)
    venv.reset()
    for index, current in enumerate(venv.env_method("tempo_history")):
        ahead.sync(index, current["history"], current["clip_index"])
        at_end.sync(index, current["history"], current["clip_index"])
    rng, handed, starts = np.random.default_rng(0), [], 0
    for step in range(STEPS):
        _, placeholders, _, _ = venv.step(rng.normal(0.0, 0.4, (WORLDS, 56)).astype(np.float32))
        starts += len(venv.last_step_batch().start_worlds) if step else 0
        ahead.add_batch(placeholders, trainer)
        at_end.add_batch(placeholders, trainer)
        handed.append(ahead.score_ahead(trainer) if (step + 1) % every == 0 else 0)
        assert at_end.score_ahead(trainer) == 0  # turned off
    return ahead, at_end, trainer, handed, starts


@pytest.mark.parametrize("chunk, every", [(8, 1), (7, 1), (2, 1), (10, 7), (8, 11)])
def test_chunks_scored_ahead_give_the_scores_of_the_rollouts_end(recorder, chunk, every):
    # chunk 2: every step a chunk, so chunks end on episode starts; (10, 7): chunks of the steps before the
    # last, the one at 14 steps ending on step 9, where episodes begin; (8, 11): the one at 11 steps
    # ends on step 7, before the episodes that begin on step 9
    ahead, at_end, trainer, handed, starts = _record(recorder, chunk, every)
    block = chunk // WORLDS  # steps per chunk
    last_call = STEPS // every * every
    assert sum(handed) == last_call // block * block  # every whole chunk recorded by the last call
    if every == 1:
        assert max(handed) == block  # each chunk handed over once it filled
    assert starts >= WORLDS  # episodes began inside the rollout (their histories in the chunks)
    expected = at_end.score(trainer.discriminator)
    scores = ahead.score(trainer.discriminator)
    assert scores.keys() == expected.keys() and scores["d"].shape == (STEPS, WORLDS)
    for key, value in expected.items():
        if chunk % WORLDS == 0:  # the same chunks as at the end: the same products
            np.testing.assert_array_equal(scores[key], value, err_msg=key)
        else:
            np.testing.assert_allclose(scores[key], value, rtol=1e-5, atol=1e-6, err_msg=key)


def test_weights_changed_after_scoring_ahead_are_scored_anew(recorder):
    ahead, at_end, trainer, handed, _ = _record(recorder, 8)
    assert sum(handed) == STEPS
    before = ahead.score(trainer.discriminator)["d"]
    version = trainer.weights_version
    trainer.run_updates([trainer.sample_batch(16)])
    assert trainer.weights_version == version + 1
    after, expected = ahead.score(trainer.discriminator)["d"], at_end.score(trainer.discriminator)["d"]
    np.testing.assert_array_equal(after, expected)  # by the new weights
    assert not np.allclose(after, before)
    # another discriminator is never served the chunks of this one
    assert ahead.score_ahead(trainer, "float32") == STEPS  # weights as they are: all chunks again
    other = build_for_setup(resolve_setup(recorder))
    np.testing.assert_array_equal(ahead.score(other)["d"], at_end.score(other)["d"])


def test_the_callback_scores_ahead_only_while_no_update_runs_and_ppo_gets_the_same_rewards(monkeypatch, one_torch_thread):
    monkeypatch.setattr(device_rollout, "CPU_SCORE_CHUNK", 8)  # 4 steps of 2 envs per chunk: rollouts of 32 score ahead
    calls: list[tuple[int, bool]] = []
    score_ahead = DeviceRolloutRecorder.score_ahead

    def spy(self, trainer, dtype="float32"):
        handed = score_ahead(self, trainer, dtype)
        calls.append((handed, trainer.updating_in_background))
        return handed

    def train(with_ahead: bool) -> tuple[np.ndarray, int]:
        monkeypatch.setattr(DeviceRolloutRecorder, "score_ahead", spy if with_ahead else lambda self, trainer, dtype="float32": 0)
        torch.manual_seed(0)  # the discriminator's initial weights
        venv = TempoWarpRecorder(CMUHumanoidVecEnv("walk", n_envs=WORLDS, seed=0, infos="minimal", time_limit=0.5), small("run1"))
        callback = TempoCallback(venv, seed=0, discriminator_updates=2)
        model = TempoPPO("MlpPolicy", venv, n_steps=32, batch_size=32, n_epochs=1, seed=0, policy_kwargs=POLICY)
        model.learn(128, callback=callback)
        venv.close()
        assert callback.disc_updates_done > 0
        return model.rollout_buffer.rewards.copy(), callback.disc_updates_done

    with_ahead, updates_ahead = train(True)
    without, updates = train(False)
    assert updates_ahead == updates
    np.testing.assert_array_equal(with_ahead, without)
    assert sum(handed for handed, _ in calls) > 0 and not any(updating for _, updating in calls)


def test_the_trainer_counts_changes_of_the_weights():
    venv = TempoWarpRecorder(CMUHumanoidVecEnv("walk", n_envs=1, seed=0), small("run1"))
    setup = resolve_setup(venv)
    venv.close()
    trainer = DiscriminatorTrainer(build_for_setup(setup), setup.library, setup.config, setup.control_dt, 1, seed=0)
    assert trainer.weights_version == 0 and not trainer.updating_in_background
    trainer.replay.start_episode(0, torch.zeros((trainer.discriminator.max_window, setup.character.state_size)).numpy())
    for _ in range(50):
        trainer.replay.add(torch.randn(1, setup.character.state_size).numpy())
    trainer.train(updates=1)
    assert trainer.weights_version == 1
    state = trainer.state_dict()
    trainer.load_state_dict(state)
    assert trainer.weights_version == 2
    assert trainer.start_background(step=0)
    trainer.finish()
    assert trainer.weights_version == 3 and not trainer.updating_in_background


def test_chunks_not_started_by_the_rollouts_end_are_scored_there(recorder, monkeypatch):
    from sb3_tempo.discriminators import TempoDiscriminator

    release, worker_calls = threading.Event(), []
    score_sequence = TempoDiscriminator.score_sequence

    def held_in_the_worker(self, *args, **kwargs):
        if threading.current_thread().name.startswith("sb3-tempo-score-ahead"):
            worker_calls.append(1)
            assert release.wait(10.0)
        return score_sequence(self, *args, **kwargs)

    monkeypatch.setattr(TempoDiscriminator, "score_sequence", held_in_the_worker)
    ahead, at_end, trainer, handed, _ = _record(recorder, 8, every=STEPS)  # all 6 chunks handed over at the end
    assert handed[-1] == STEPS
    threading.Timer(0.2, release.set).start()
    scores = ahead.score(trainer.discriminator)  # the first chunk is held in the worker: the 5 others are scored here
    assert len(worker_calls) == 1
    for key, value in at_end.score(trainer.discriminator).items():
        np.testing.assert_array_equal(scores[key], value, err_msg=key)
