"""TempoPPO: the actor and critic learning rates, their schedules, saving and loading."""

from __future__ import annotations

import gymnasium as gym
import pytest
import torch
from stable_baselines3.common.callbacks import BaseCallback

from sb3_tempo.ppo import TempoPPO, split_actor_critic_parameters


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
