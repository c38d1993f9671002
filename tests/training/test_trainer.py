"""DiscriminatorTrainer on its own: warm start, in line vs background, the scoring cache after
its optimiser steps, its checkpoint state."""

from __future__ import annotations

import copy

import numpy as np
import pytest
import torch

from helpers import reference_clip, small, vec_env
from sb3_tempo.discriminators import build_discriminator, discriminator_from_config
from sb3_tempo.motion import MotionLibrary
from sb3_tempo.training import DiscriminatorTrainer, StepRecord
from sb3_tempo.training.trainer import fused_adam


def make_trainer(seed: int = 0, updates: int = 3, n_envs: int = 2, **config_changes) -> DiscriminatorTrainer:
    config = small("run1", warm_start=30, **config_changes)
    clip = reference_clip("run")
    torch.manual_seed(seed)
    discriminator = build_discriminator(config, [clip], 30.0)
    return DiscriminatorTrainer(discriminator, MotionLibrary([clip]), config, 1 / 30, n_envs, updates=updates, seed=seed)


def fill(trainers: list[DiscriminatorTrainer], steps: int) -> None:
    """Step a 2-env VecEnv with random actions and record every step into each trainer."""
    env = vec_env("run1", n_envs=2, time_limit=0.5)
    env.seed(0)
    env.reset()
    env.action_space.seed(0)
    clips = np.zeros(2, dtype=np.int64)
    for _ in range(steps):
        _, _, _, infos = env.step(np.stack([env.action_space.sample() for _ in range(2)]))
        step = StepRecord.from_infos(infos, 125, clips)
        for trainer in trainers:
            trainer.record(step)
        clips = step.clip_indices


def test_trains_once_warm_and_evaluates_before():
    trainer = make_trainer()
    fill([trainer], 10)  # 20 frames < warm start 30
    stats = trainer.train()
    assert trainer.updates_done == 0 and stats and {"disc_loss", "d_ref", "d_policy", "accuracy"} <= set(stats)
    fill([trainer], 10)
    stats = trainer.train()
    assert trainer.updates_done == 3 and stats == trainer.last_stats and np.isfinite(stats["disc_loss"])
    assert trainer.train(updates=0) and trainer.updates_done == 3  # 0 updates: evaluate only
    with pytest.raises(ValueError, match="discriminator_updates"):
        make_trainer(updates=-1)


def test_background_updates_equal_updates_in_line():
    in_line, background = make_trainer(), make_trainer()
    fill([in_line, background], 30)
    stats = in_line.train()
    assert background.start_background(step=60) and background.training_in_background
    assert background.finish() == 60 and not background.training_in_background
    assert background.last_stats == stats and background.updates_done == in_line.updates_done == 3
    for key, value in in_line.discriminator.state_dict().items():
        torch.testing.assert_close(background.discriminator.state_dict()[key], value, rtol=0, atol=0)
    assert background.finish() is None  # nothing left to join


def test_its_optimiser_steps_refresh_the_scoring_cache():
    trainer = make_trainer()
    fill([trainer], 30)
    windows = trainer.replay.sample_windows(64, np.random.default_rng(0))
    before = trainer.discriminator.score(windows, dtype="bfloat16")["d"]  # builds the bfloat16 copies
    trainer.train()
    after = trainer.discriminator.score(windows, dtype="bfloat16")["d"]
    twin = discriminator_from_config(trainer.discriminator.config())
    twin.load_state_dict(trainer.discriminator.state_dict())
    np.testing.assert_array_equal(after, twin.score(windows, dtype="bfloat16")["d"])  # not the stale copies
    assert np.abs(after - before).max() > 1e-4


def test_state_dict_round_trip_continues_the_same_draws():
    trainer = make_trainer(seed=1)
    fill([trainer], 30)
    trainer.train()
    state = trainer.state_dict(save_buffer=True)
    assert {"discriminator_config", "discriminator", "optimizer", "disc_updates_done", "rng", "replay_buffer"} == set(state)
    twin = make_trainer(seed=5)
    twin.load_state_dict(state)
    assert twin.updates_done == 3 and len(twin.replay) == len(trainer.replay)
    assert twin.train()["disc_loss"] == pytest.approx(trainer.train()["disc_loss"], rel=1e-6)
    assert "replay_buffer" not in trainer.state_dict()


def record_penalty_scales(trainer: DiscriminatorTrainer) -> list[float]:
    """Wrap the trainer's discriminator loss; the returned list collects each update's ``penalty_scale``."""
    scales: list[float] = []
    loss = trainer.discriminator.loss

    def spy(*args, penalty_scale=1.0, **kwargs):
        scales.append(penalty_scale)
        return loss(*args, penalty_scale=penalty_scale, **kwargs)

    trainer.discriminator.loss = spy
    return scales


def test_lazy_gradient_penalty_weighs_every_kth_update_by_k():
    trainer = make_trainer(updates=3, grad_penalty=5.0, grad_penalty_every=2)
    fill([trainer], 30)
    scales = record_penalty_scales(trainer)
    trainer.train()
    stats = trainer.train()  # counted over the run: update 3 of 0..5 is the second of its pair
    assert scales == [2.0, 0.0, 2.0, 0.0, 2.0, 0.0] and "grad_penalty" in stats


def test_train_batches_counts_its_updates_as_train_does():
    trainer = make_trainer(updates=3, grad_penalty=5.0, grad_penalty_every=2)
    fill([trainer], 30)
    scales = record_penalty_scales(trainer)
    batches = [trainer.sample_batch(8) for _ in range(3)]
    trainer.train_batches(batches)
    stats = trainer.train_batches(batches)
    assert trainer.updates_done == 6 and scales == [2.0, 0.0, 2.0, 0.0, 2.0, 0.0]
    assert stats is trainer.last_stats and "grad_penalty" in stats


def test_penalty_scale_multiplies_the_penalty_and_zero_leaves_it_out():
    trainer = make_trainer(grad_penalty=5.0)
    fill([trainer], 30)
    ref, pol, _, _ = trainer.sample_batch(16)
    losses, stats = {}, {}
    for scale in (0.0, 1.0, 3.0):
        total, stats[scale] = trainer.discriminator.loss(ref, pol, penalty_scale=scale)
        losses[scale] = float(total.detach())
    assert "grad_penalty" not in stats[0.0] and stats[1.0]["grad_penalty"] > 0
    assert losses[3.0] - losses[0.0] == pytest.approx(3 * (losses[1.0] - losses[0.0]), rel=1e-4)
    assert losses[1.0] - losses[0.0] == pytest.approx(5.0 * stats[1.0]["grad_penalty"], rel=1e-4)
    with pytest.raises(ValueError, match="penalty_scale"):
        trainer.discriminator.loss(ref, pol, penalty_scale=-1.0)
    with pytest.raises(ValueError, match="grad_penalty_every"):
        small("run1", grad_penalty_every=0)


def autograd_updates(disc, batches, scales, lr: float) -> list[dict[str, float]]:
    """The trainer's updates written out with the weight decay left in the loss."""
    optimizer = fused_adam(disc, lr)
    disc.train()
    history = []
    for (ref, pol, ref_clips, pol_clips), scale in zip(batches, scales):
        disc.update_normalizers(torch.cat([ref, pol]), np.concatenate([ref_clips, pol_clips]))
        loss, stats = disc.loss(ref, pol, ref_clips, pol_clips, penalty_scale=scale)
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
        history.append(stats)
    return history


def test_updates_apply_weight_decay_as_its_loss_term_would():
    """The trainer leaves weight_decay out of the loss and adds its gradient in place: the same
    Adam steps and statistics as backward of the loss with the term in it."""
    trainer = make_trainer(updates=3, weight_decay=0.05, grad_penalty=5.0, grad_penalty_every=2)
    fill([trainer], 30)
    with_term, without_decay = copy.deepcopy(trainer.discriminator), copy.deepcopy(trainer.discriminator)
    without_decay.weight_decay = 0.0
    batches = [trainer.sample_batch(8) for _ in range(3)]
    scales = [trainer.penalty_scale(index) for index in range(3)]
    expected = autograd_updates(with_term, batches, scales, trainer.config.disc_lr)
    autograd_updates(without_decay, batches, scales, trainer.config.disc_lr)
    stats = trainer.train_batches(batches)
    trained = trainer.discriminator.state_dict()
    for key, value in with_term.state_dict().items():
        torch.testing.assert_close(trained[key], value, rtol=1e-5, atol=1e-7)
    assert any((trained[key] - value).abs().max() > 1e-4 for key, value in without_decay.state_dict().items())
    for key in ("disc_loss", "weight_decay"):
        assert stats[key] == pytest.approx(np.mean([row[key] for row in expected]), rel=1e-5)


def test_bfloat16_updates_keep_float32_weights_and_learn_alike():
    results = {}
    for dtype in ("float32", "bfloat16"):
        trainer = make_trainer(updates=20, disc_train_dtype=dtype, grad_penalty=1.0)
        fill([trainer], 30)
        stats = trainer.train()
        assert trainer.train_dtype == dtype and np.isfinite(stats["disc_loss"])
        assert all(p.dtype == torch.float32 for p in trainer.discriminator.parameters())
        results[dtype] = (stats, [p.detach().clone() for p in trainer.discriminator.parameters()])
    (stats32, weights32), (stats16, weights16) = results["float32"], results["bfloat16"]
    assert any(not torch.equal(a, b) for a, b in zip(weights32, weights16))  # autocast did run in bfloat16
    assert stats16["d_ref"] - stats16["d_policy"] == pytest.approx(stats32["d_ref"] - stats32["d_policy"], abs=0.1)
    with pytest.raises(ValueError, match="disc_train_dtype"):
        small("run1", disc_train_dtype="float16")


def test_auto_train_dtype_follows_the_hardware():
    from sb3_tempo.discriminators import has_native_bfloat16

    trainer = make_trainer(disc_train_dtype="auto")
    assert trainer.train_dtype == ("bfloat16" if has_native_bfloat16("cpu") else "float32")
