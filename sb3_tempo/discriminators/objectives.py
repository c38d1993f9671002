"""Discriminator objectives: how level logits combine into ``D``, and the loss that trains them.

* :class:`BCEObjective` (the paper): ``D = sum_i lambda_i sigmoid(l_i)``, a probability,
  trained with binary cross-entropy on the combined ``D`` (reference -> 1, policy -> 0).
* :class:`LSGANObjective` (AMP): ``d = sum_i lambda_i l_i``, the raw output, trained with
  least squares towards +1 (reference) and -1 (policy); AMP's reward
  ``max(0, 1 - 0.25 (d - 1)^2)`` reads it (``reward_transform="lsgan"``).
"""

from __future__ import annotations

from typing import Sequence

import torch
import torch.nn.functional as F


class Objective:
    """What a discriminator's outputs mean and how they are trained (see the module docstring)."""

    #: Name in :data:`sb3_tempo.configs.OBJECTIVES`.
    name: str = ""
    #: Key of the objective's own loss term in the training statistics.
    loss_key: str = ""
    #: Outputs above this count as "reference" in the logged accuracy.
    threshold: float = 0.0

    def level_output(self, logits: torch.Tensor) -> torch.Tensor:
        """A level's output ``d_i`` from its logits."""
        raise NotImplementedError

    def loss(
        self,
        ref_logits: dict[str, torch.Tensor],
        policy_logits: dict[str, torch.Tensor],
        level_names: Sequence[str],
        weights: torch.Tensor,
        log_weights: torch.Tensor,
    ) -> torch.Tensor:
        """The objective's loss for one batch of reference and policy logits per level.

        :param weights: ``(L,)`` level weights (differentiable for learned weights).
        :param log_weights: their logarithms (``-inf`` for a zero weight).
        """
        raise NotImplementedError


class BCEObjective(Objective):
    """Binary cross-entropy on the combined probability ``D = sum_i lambda_i sigmoid(l_i)``,
    computed exactly from the logits: ``log D = logsumexp_i(log lambda_i + logsigmoid(l_i))``
    and ``log(1 - D) = logsumexp_i(log lambda_i + logsigmoid(-l_i))`` (no clamping needed)."""

    name = "bce"
    loss_key = "bce"
    threshold = 0.5

    def level_output(self, logits: torch.Tensor) -> torch.Tensor:
        return torch.sigmoid(logits)

    def loss(self, ref_logits, policy_logits, level_names, weights, log_weights) -> torch.Tensor:
        log_d_ref = log_combined(ref_logits, level_names, log_weights, sign=1.0)
        log_not_d_policy = log_combined(policy_logits, level_names, log_weights, sign=-1.0)
        return -log_d_ref.mean() - log_not_d_policy.mean()


class LSGANObjective(Objective):
    """Least squares on the combined raw output ``d = sum_i lambda_i l_i``:
    ``0.5 (E_ref (d - 1)^2 + E_policy (d + 1)^2)``, as AMP trains its discriminator."""

    name = "lsgan"
    loss_key = "lsq"
    threshold = 0.0

    def level_output(self, logits: torch.Tensor) -> torch.Tensor:
        return logits

    def loss(self, ref_logits, policy_logits, level_names, weights, log_weights) -> torch.Tensor:
        d_ref = sum(weights[i] * ref_logits[name] for i, name in enumerate(level_names))
        d_policy = sum(weights[i] * policy_logits[name] for i, name in enumerate(level_names))
        return 0.5 * ((d_ref - 1.0).square().mean() + (d_policy + 1.0).square().mean())


OBJECTIVE_CLASSES: dict[str, type[Objective]] = {"bce": BCEObjective, "lsgan": LSGANObjective}


def get_objective(name: str) -> Objective:
    """Return the objective named ``name`` (``"bce"`` or ``"lsgan"``)."""
    if name not in OBJECTIVE_CLASSES:
        raise ValueError(f"objective: expected one of {', '.join(OBJECTIVE_CLASSES)}, got {name!r}")
    return OBJECTIVE_CLASSES[name]()


def log_combined(
    logits: dict[str, torch.Tensor], level_names: Sequence[str], log_weights: torch.Tensor, sign: float
) -> torch.Tensor:
    """``log sum_i lambda_i sigmoid(sign * l_i)`` over levels, exact and stable for any logits.

    ``sign=1`` gives ``log D``, ``sign=-1`` gives ``log(1 - D)`` of the combined ``D``; a zero
    weight (``log_weights`` entry ``-inf``) drops its level.
    """
    terms = torch.stack([F.logsigmoid(sign * logits[name]) for name in level_names], dim=-1)
    return torch.logsumexp(terms + log_weights, dim=-1)
