"""TempoPPO's two learning rates, and 2,000-step training runs of the five configurations."""

from __future__ import annotations

import json

import gymnasium as gym
import numpy as np
import pytest
import torch
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.logger import configure

from sb3_tempo.callback import LOG_KEYS, TempoCallback, level_log_keys
from sb3_tempo.configs import CONFIGS, PAPER_PPO
from sb3_tempo.discriminators import resolve_score_dtype
from sb3_tempo.ppo import TempoPPO, split_actor_critic_parameters
from test_wrapper import make_env, small


def test_tempo_ppo_updates_actor_and_critic_at_their_own_rates(tmp_path):
    model = TempoPPO("MlpPolicy", "Pendulum-v1", n_steps=64, n_epochs=1, policy_kwargs=dict(net_arch=[16]), seed=0)
    assert (model.clip_range(1.0), model.batch_size) == (0.2, 32)
    policy = model.policy
    actor_group, critic_group = policy.optimizer.param_groups
    ids = lambda params: {id(p) for p in params}
    assert id(policy.value_net.weight) in ids(critic_group["params"])
    assert id(policy.action_net.weight) in ids(actor_group["params"]) and id(policy.log_std) in ids(actor_group["params"])
    n_params = len(list(policy.parameters()))
    assert len(actor_group["params"]) + len(critic_group["params"]) == n_params
    # Spoil both groups' rates: one update must set them back from their own schedules.
    for group in policy.optimizer.param_groups:
        group["lr"] = 0.5
    before = {name: p.detach().clone() for name, p in policy.named_parameters()}
    model.learn(64)
    assert (actor_group["lr"], critic_group["lr"]) == (2e-4, 1e-3)
    assert model.logger.name_to_value["train/critic_learning_rate"] == 1e-3
    # Adam's first steps move each weight by about its group's rate.
    step = lambda name: (policy.state_dict()[name] - before[name]).abs().max().item()
    assert 1e-4 < step("action_net.weight") < 3e-4 * 2 and 5e-4 < step("value_net.weight") < 2e-3 * 2

    model.save(tmp_path / "model.zip")
    loaded = TempoPPO.load(tmp_path / "model.zip", env=gym.make("Pendulum-v1"))
    assert [g["name"] for g in loaded.policy.optimizer.param_groups] == ["actor", "critic"]
    for group, original in zip(loaded.policy.optimizer.param_groups, model.policy.optimizer.param_groups):
        assert group["lr"] == original["lr"] and len(group["params"]) == len(original["params"])
    loaded.learn(64)


def test_tempo_ppo_schedules_and_errors():
    model = TempoPPO(
        "MlpPolicy", "Pendulum-v1", n_steps=32, n_epochs=1, actor_lr=lambda p: 1e-3 * p, critic_lr=3e-3, policy_kwargs=dict(net_arch=[8])
    )
    rates = []
    model.learn(64, callback=_RecordRates(rates))
    # Updates after 32 and 64 of 64 steps: progress remaining 0.5 then 0; the critic's rate is constant.
    assert rates == [pytest.approx((5e-4, 3e-3)), pytest.approx((0.0, 3e-3))]
    with pytest.raises(TypeError, match="actor_lr and critic_lr"):
        TempoPPO("MlpPolicy", "Pendulum-v1", learning_rate=1e-3)
    with pytest.raises(ValueError, match="no critic parameters"):
        split_actor_critic_parameters(torch.nn.Linear(2, 2))


class _RecordRates(BaseCallback):
    """Records (actor, critic) learning rates as set by each update (read at the next rollout start)."""

    def __init__(self, rates: list) -> None:
        super().__init__()
        self.rates = rates

    def _on_rollout_start(self) -> None:
        if self.model._n_updates:
            self.rates.append(tuple(g["lr"] for g in self.model.policy.optimizer.param_groups))

    def _on_training_end(self) -> None:
        self._on_rollout_start()

    def _on_step(self) -> bool:
        return True


TRAIN_STEPS = 2000


@pytest.mark.slow
@pytest.mark.parametrize("name", list(CONFIGS))
def test_each_configuration_trains_2000_steps_and_logs_every_key(name, tmp_path):
    # run4 keeps the paper's 2x1024 discriminators; the others use small nets for speed.
    config = CONFIGS[name].replace(warm_start=300) if name == "run4" else small(name, warm_start=300)
    env = make_env(config, time_limit=2.0)
    model = TempoPPO(
        "MlpPolicy", env, n_steps=250, n_epochs=2, policy_kwargs=dict(net_arch=[64, 64]), seed=0,
        **{k: v for k, v in PAPER_PPO.ppo_kwargs().items() if k != "batch_size"}, batch_size=50,
    )
    model.set_logger(configure(str(tmp_path), ["csv", "json"]))
    callback = TempoCallback(env, discriminator_updates=4, log_interval=PAPER_PPO.log_interval, seed=0)
    model.learn(TRAIN_STEPS, callback=callback)
    assert callback.discriminator.hidden_sizes == ((1024, 1024) if name == "run4" else (64, 64))
    assert callback.disc_updates_done == 4 * 7  # every rollout once 300 frames are in (rollout 2 on)
    rows = [json.loads(line) for line in (tmp_path / "progress.json").read_text().splitlines()]
    tempo_rows = [row for row in rows if "time/fps" not in row]
    assert [row["tempo/buffer_size"] for row in tempo_rows][-1] == TRAIN_STEPS
    assert len(tempo_rows) == TRAIN_STEPS // PAPER_PPO.log_interval
    levels = ["amp"] if name == "run0" else ["local", "global"]
    for key in list(LOG_KEYS) + level_log_keys(levels):
        values = [row[key] for row in tempo_rows]
        assert np.all(np.isfinite(values)), (key, values)
    late = tempo_rows[-1]
    assert late["tempo/d_ref"] > late["tempo/d_policy"]  # the discriminator learned something
    assert 0.0 <= late["tempo/reward_mean"] <= 1.0


@pytest.mark.slow
def test_throughput_benchmark_quick_mode(capsys):
    import importlib.util
    from pathlib import Path

    path = Path(__file__).resolve().parent.parent / "benchmarks" / "throughput.py"
    spec = importlib.util.spec_from_file_location("throughput_benchmark", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    assert module.main(["--quick", "--json", "--steps", "512"]) == 0
    results = json.loads(capsys.readouterr().out)
    assert set(results["training_steps_per_s"]) == {
        "bare", "amp", "tempo_per_step", "tempo_batched", "amp_float32", "tempo_batched_float32"
    }
    assert all(value > 0 for value in results["training_steps_per_s"].values())
    assert results["ratios"]["bytes_per_frame_w60_over_w30"] == 1.0 and results["targets"]["bytes_per_frame_w60_over_w30"][2]
    for run in results["training_runs"]["tempo_batched"] + results["training_runs"]["tempo_batched_float32"]:
        assert run["disc_updates"] == CONFIGS["run4"].disc_updates  # trained once: after the second rollout
    assert results["training_runs"]["tempo_batched_float32"][0]["score_dtype"] == "float32"
    assert results["training_runs"]["tempo_batched"][0]["score_dtype"] == resolve_score_dtype("auto")
    error = results["bfloat16_error"]
    assert error["windows"] == 2048 and 0 < error["max_abs_d_error_policy"] < 0.05 and error["max_abs_d_error_reference"] < 0.05
    scoring = results["scoring_us_per_sample"]
    assert 0 < scoring["tempo_w30_rollout_us"] and 0 < scoring["tempo_w30_rollout_float32_us"]
    assert set(results["targets"]) == {"tempo_batched_over_amp", "rollout_score_over_env_step", "batched_score_over_env_step", "bytes_per_frame_w60_over_w30"}
    floor = results["float32_floor"]
    assert floor["multiply_adds_per_window"] == 127 * 1024 + 30 * 127 * 1024 + 2 * (1024 * 1024 + 1024)
    assert floor["us"] > 0 and floor["gemm_macs_per_s"] > 0
    assert results["scoring_us_per_sample"]["tempo_w30_batched_us"] < results["scoring_us_per_sample"]["tempo_w30_batch1_us"]
