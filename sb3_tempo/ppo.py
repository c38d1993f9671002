"""PPO with separate actor and critic learning rates (the paper: actor 2e-4, critic 1e-3).

SB3's ``_update_learning_rate`` writes one rate into every optimizer param group before each
update, so :class:`TempoPPO` builds the policy optimizer with two param groups and sets each
from its own schedule.

Which parameters are "actor" and which "critic":

* critic: ``mlp_extractor.value_net``, ``value_net`` and, when the features extractor is not
  shared, ``vf_features_extractor``;
* actor: everything else: ``mlp_extractor.policy_net``, ``action_net``, ``log_std`` and the
  features extractor (shared or ``pi_features_extractor``). A shared features extractor
  gets the actor's (smaller) rate so value-loss gradients cannot move it faster than the
  policy can follow. ``MlpPolicy`` on a Box observation has a parameter-free extractor, so
  the choice only matters for CNN/custom extractors.
"""

from __future__ import annotations

from typing import Any

import torch as th
from stable_baselines3 import PPO
from stable_baselines3.common.type_aliases import Schedule
from stable_baselines3.common.utils import FloatSchedule

ACTOR_GROUP = "actor"
CRITIC_GROUP = "critic"
_CRITIC_PREFIXES = ("mlp_extractor.value_net.", "value_net.", "vf_features_extractor.")


def split_actor_critic_parameters(policy: th.nn.Module) -> tuple[list[th.nn.Parameter], list[th.nn.Parameter]]:
    """Return (actor, critic) parameter lists of an SB3 ``ActorCriticPolicy`` (see module doc).

    Parameters shared by name aliases (a shared features extractor appears as
    ``features_extractor``, ``pi_features_extractor`` and ``vf_features_extractor``) are
    listed once, in the actor group.
    """
    actor: list[th.nn.Parameter] = []
    critic: list[th.nn.Parameter] = []
    seen: set[int] = set()
    # named_parameters() de-duplicates shared tensors, keeping the first name it meets; the
    # actor-side names come first in SB3's module order, so a shared extractor stays "actor".
    for name, param in policy.named_parameters():
        if id(param) in seen:
            continue
        seen.add(id(param))
        (critic if name.startswith(_CRITIC_PREFIXES) else actor).append(param)
    if not critic:
        raise ValueError(
            f"policy: found no critic parameters (expected names starting with {', '.join(_CRITIC_PREFIXES)}); "
            "TempoPPO needs an SB3 ActorCriticPolicy"
        )
    return actor, critic


class TempoPPO(PPO):
    """PPO whose actor and critic learn at their own rates, with the paper's defaults.

    All other arguments are :class:`stable_baselines3.PPO`'s. ``learning_rate`` is not used:
    pass ``actor_lr`` and ``critic_lr`` instead (a float or a schedule of the remaining
    progress, 1 → 0). Both rates are logged as ``train/actor_learning_rate`` and
    ``train/critic_learning_rate``; ``train/learning_rate`` shows the actor's.

    :param policy: the policy (``"MlpPolicy"``, ...); must be an actor-critic policy.
    :param env: the environment.
    :param actor_lr: actor learning rate or schedule (paper: 2e-4).
    :param critic_lr: critic learning rate or schedule (paper: 1e-3).
    :param batch_size: minibatch size (paper: 32).
    :param clip_range: PPO clip range (paper: 0.2).
    :param kwargs: forwarded to :class:`stable_baselines3.PPO`.
    """

    def __init__(
        self,
        policy: Any,
        env: Any,
        actor_lr: float | Schedule = 2e-4,
        critic_lr: float | Schedule = 1e-3,
        batch_size: int = 32,
        clip_range: float | Schedule = 0.2,
        **kwargs: Any,
    ) -> None:
        if "learning_rate" in kwargs:
            raise TypeError("TempoPPO: pass actor_lr and critic_lr instead of learning_rate")
        # Set before PPO.__init__, which calls _setup_model -> _setup_lr_schedule.
        self.actor_lr = actor_lr
        self.critic_lr = critic_lr
        super().__init__(policy, env, learning_rate=actor_lr, batch_size=batch_size, clip_range=clip_range, **kwargs)

    def _setup_lr_schedule(self) -> None:
        self.actor_lr_schedule = FloatSchedule(self.actor_lr)
        self.critic_lr_schedule = FloatSchedule(self.critic_lr)
        self.lr_schedule = self.actor_lr_schedule

    def _setup_model(self) -> None:
        super()._setup_model()
        actor, critic = split_actor_critic_parameters(self.policy)
        policy = self.policy
        policy.optimizer = policy.optimizer_class(  # type: ignore[call-arg]
            [
                {"params": actor, "lr": self.actor_lr_schedule(1.0), "name": ACTOR_GROUP},
                {"params": critic, "lr": self.critic_lr_schedule(1.0), "name": CRITIC_GROUP},
            ],
            **policy.optimizer_kwargs,
        )

    def _update_learning_rate(self, optimizers: list[th.optim.Optimizer] | th.optim.Optimizer) -> None:
        progress = self._current_progress_remaining
        rates = {ACTOR_GROUP: self.actor_lr_schedule(progress), CRITIC_GROUP: self.critic_lr_schedule(progress)}
        self.logger.record("train/learning_rate", rates[ACTOR_GROUP])
        self.logger.record("train/actor_learning_rate", rates[ACTOR_GROUP])
        self.logger.record("train/critic_learning_rate", rates[CRITIC_GROUP])
        if not isinstance(optimizers, list):
            optimizers = [optimizers]
        for optimizer in optimizers:
            for group in optimizer.param_groups:
                name = group.get("name")
                if name not in rates:
                    raise ValueError(f"TempoPPO: optimizer param group {name!r} is neither {ACTOR_GROUP!r} nor {CRITIC_GROUP!r}")
                group["lr"] = rates[name]

    def _excluded_save_params(self) -> list[str]:
        # The schedules are rebuilt from actor_lr / critic_lr by _setup_model on load.
        return super()._excluded_save_params() + ["actor_lr_schedule", "critic_lr_schedule"]
