"""benchmarks/relabel_stride_pay.py --observe-stride-clock forks an off-policy checkpoint into the
stride clock's wider observation: the forked networks are the source's functions, the stored
observations carry the clock, the stored rewards the stride pay and the energy cost, and
efficacy.py trains on from the fork."""

from __future__ import annotations

import json
import pickle

import numpy as np
import pytest
import torch
from helpers import load_benchmark

from sb3_tempo.training import latest_checkpoint

CROSSQ = '{"algorithm": "sb3_contrib:CrossQ", "batch_size": 32}'
CLOCK_ENV = '{"stride_weight": 3.0, "observe_stride_clock": true, "energy_weight": 0.02}'


def _character():
    from sb3_tempo.character import get_character

    return get_character("cmu_humanoid")


def _env():
    from sb3_tempo.envs import CMUHumanoidEnv

    return CMUHumanoidEnv("walk", observe_stride_clock=True, stride_weight=3.0)


def _load(checkpoint):
    from sb3_contrib import CrossQ

    with open(checkpoint.vecnormalize, "rb") as handle:
        normalizer = pickle.load(handle)
    with open(checkpoint.replay_buffer, "rb") as handle:
        buffer = pickle.load(handle)
    return CrossQ.load(checkpoint.model, device="cpu"), normalizer, buffer


def test_a_checkpoint_forks_into_the_stride_clock_and_trains_on(tmp_path, one_torch_thread, capsys):
    efficacy, relabel = load_benchmark("efficacy"), load_benchmark("relabel_stride_pay")
    run = ["--quick", "--algo", "sac", "--sac", CROSSQ, "--configs", "run4", "--checkpoint-every", "384", "--eval-every", "384", "--gif-seconds", "0"]
    assert efficacy.main([*run, "--out", str(tmp_path / "out"), "--checkpoint-dir", str(tmp_path / "ck"), "--steps", "384"]) == 0
    source = latest_checkpoint(tmp_path / "ck" / "run4-seed0")
    capsys.readouterr()
    target = tmp_path / "clock" / "run4-seed0"
    argv = [str(source.model.parent), str(target), "--steps", str(source.steps), "--stride-weight", "3", "--observe-stride-clock", "--energy-weight", "0.02", "--json"]
    assert relabel.main(argv) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["observation_size"] == 139 and report["transitions"] == source.steps
    assert report["widened_tensors"] == {"policy": 15, "optimizer moments": 18}  # CrossQ: actor + 2 critics, each a BatchRenorm and a Linear

    forked = latest_checkpoint(target)
    assert forked is not None and forked.steps == source.steps  # the record's sizes match the rewritten files
    model, normalizer, buffer = _load(source)
    wide_model, wide_normalizer, wide_buffer = _load(forked)
    rows = buffer.pos
    np.testing.assert_array_equal(wide_buffer.observations[:rows, 0, :137], buffer.observations[:rows, 0])
    env = _env()
    pays, clocks, next_clocks = relabel.replay_feet(buffer, env.stride_pay, _character())
    np.testing.assert_allclose(wide_buffer.observations[:rows, 0, 137:], clocks)
    np.testing.assert_allclose(wide_buffer.next_observations[:rows, 0, 137:], next_clocks)
    costs, _ = relabel.energy_costs(buffer, env, 0.02)
    assert costs.min() >= 0.0 and costs.max() > 1e-3
    np.testing.assert_allclose(wide_buffer.rewards[:rows, 0], buffer.rewards[:rows, 0] + pays - costs, atol=1e-6)
    assert report["energy_weight"] == 0.02 and report["mean_energy_cost_per_transition"] == pytest.approx(float(costs.mean()), rel=1e-5)
    assert wide_model.observation_space.shape == wide_normalizer.observation_space.shape == (139,)

    # the same functions: actions and Q-values on the stored observations, up to float32 rounding
    narrow = normalizer.normalize_obs(buffer.observations[:rows, 0])
    wide = wide_normalizer.normalize_obs(wide_buffer.observations[:rows, 0])
    assert np.abs(wide[:, 137:]).max() > 0.5  # the clock is there, normalised
    np.testing.assert_allclose(wide_model.predict(wide, deterministic=True)[0], model.predict(narrow, deterministic=True)[0], atol=1e-5)
    actions = torch.as_tensor(buffer.actions[:rows, 0])
    model.critic.set_training_mode(False)
    wide_model.critic.set_training_mode(False)
    with torch.no_grad():
        q = torch.cat(model.critic(torch.as_tensor(narrow), actions), dim=1)
        wide_q = torch.cat(wide_model.critic(torch.as_tensor(wide), actions), dim=1)
    torch.testing.assert_close(wide_q, q, atol=1e-4, rtol=1e-5)

    # efficacy.py trains on from the fork in the env with the clock
    fork = [*run, "--out", str(tmp_path / "fork"), "--checkpoint-dir", str(tmp_path / "fork-ck"), "--fork-from", str(tmp_path / "clock")]
    assert efficacy.main([*fork, "--env", CLOCK_ENV, "--steps", str(source.steps + 384)]) == 0
    record = json.loads((tmp_path / "fork" / "runs" / "run4-seed0.json").read_text())
    assert record["forked_from"]["steps"] == source.steps and record["curve"][-1]["step"] == source.steps + 384
    trained = latest_checkpoint(tmp_path / "fork-ck" / "run4-seed0")
    assert trained.steps == source.steps + 384
    _, _, trained_buffer = _load(trained)
    assert trained_buffer.observations.shape[-1] == 139
    assert np.ptp(trained_buffer.next_observations[rows : rows + 384, 0, 137:]) > 0  # the env's clock in the new transitions

