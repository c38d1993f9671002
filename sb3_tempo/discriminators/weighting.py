"""Level weights ``lambda_i`` of a hierarchy: fixed (the paper), or following the data.

With ``L`` levels, prior weights ``p``, floor ``f`` and temperature ``tau``, both adaptive
schemes use ``lambda = f + (1 - L f) * softmax(log p + s / tau)``, so every level keeps at
least ``f``, equal scores ``s`` give the prior, and a level with prior 0 keeps only ``f``.

* ``"fixed"``: ``lambda = p``, constant.
* ``"separation"``: ``s_i`` is an exponential moving average (bias-corrected like Adam's
  moments) of level ``i``'s separation ``mean d_i(ref) - mean d_i(policy)``, measured on every
  training batch: the policy is paid mostly on the time scales where it is still unlike the
  reference, while a match at one scale is kept by the floor.
* ``"learned"``: ``s = weight_scores``, a parameter trained with the discriminator's loss.
"""

from __future__ import annotations

import math
from typing import Sequence

import torch
import torch.nn as nn

from sb3_tempo.configs import LEVEL_WEIGHTINGS


class LevelWeights(nn.Module):
    """The level weights of one discriminator (see the module docstring).

    Its state (``separation_ema``, ``separation_updates``, ``level_weights`` for
    ``"separation"``; ``weight_scores`` for ``"learned"``) lives in ``state_dict``; ``"fixed"``
    adds nothing.

    :param weights: prior weights, non-negative, summing to 1.
    :param weighting: ``"fixed"``, ``"separation"`` or ``"learned"``.
    :param temperature: ``tau`` (> 0).
    :param floor: ``f`` (``0 <= f``, ``L f < 1``).
    :param momentum: EMA momentum of the separations, in [0, 1).
    """

    def __init__(
        self,
        weights: Sequence[float],
        weighting: str = "fixed",
        temperature: float = 0.25,
        floor: float = 0.05,
        momentum: float = 0.9,
    ) -> None:
        super().__init__()
        weights = tuple(float(lam) for lam in weights)
        levels = len(weights)
        if any(not math.isfinite(lam) or lam < 0 for lam in weights) or abs(sum(weights) - 1.0) > 1e-6:
            raise ValueError(f"weights: expected non-negative level weights summing to 1, got {weights}")
        if weighting not in LEVEL_WEIGHTINGS:
            raise ValueError(f"weighting: expected one of {LEVEL_WEIGHTINGS}, got {weighting!r}")
        if not (math.isfinite(temperature) and temperature > 0):
            raise ValueError(f"weight_temperature: expected a positive number, got {temperature!r}")
        if not (math.isfinite(floor) and floor >= 0 and levels * floor < 1):
            raise ValueError(f"weight_floor: expected 0 <= floor < 1 / levels = {1 / levels:.4g}, got {floor!r}")
        if not (math.isfinite(momentum) and 0 <= momentum < 1):
            raise ValueError(f"weight_momentum: expected a value in [0, 1), got {momentum!r}")
        self.prior = weights
        self.weighting = weighting
        self.temperature = float(temperature)
        self.floor = float(floor)
        self.momentum = float(momentum)
        self.register_buffer("log_prior", torch.log(torch.tensor(weights, dtype=torch.float32)), persistent=False)
        if weighting == "separation":
            self.register_buffer("separation_ema", torch.zeros(levels, dtype=torch.float64))
            self.register_buffer("separation_updates", torch.zeros((), dtype=torch.float64))
            self.register_buffer("level_weights", self._mix(torch.zeros(levels)).float())
        elif weighting == "learned":
            self.weight_scores = nn.Parameter(torch.zeros(levels))

    def _mix(self, scores: torch.Tensor) -> torch.Tensor:
        logits = self.log_prior.to(scores) + scores / self.temperature
        spread = 1.0 - len(self.prior) * self.floor
        return self.floor + spread * torch.softmax(logits, dim=-1)

    def tensor(self) -> torch.Tensor:
        """The current weights ``(L,)`` (differentiable for ``"learned"``)."""
        if self.weighting == "separation":
            return self.level_weights
        if self.weighting == "learned":
            return self._mix(self.weight_scores)
        return self.log_prior.exp()

    def log_tensor(self) -> torch.Tensor:
        """The logarithms of :meth:`tensor` (exact ``-inf`` for a fixed zero weight)."""
        if self.weighting == "fixed":
            return self.log_prior
        if self.weighting == "learned" and self.floor == 0:
            return torch.log_softmax(self.log_prior + self.weight_scores / self.temperature, dim=-1)
        return torch.log(self.tensor())

    def current(self) -> tuple[float, ...]:
        """The weights in use now, as floats."""
        if self.weighting == "fixed":
            return self.prior
        with torch.no_grad():
            return tuple(float(w) for w in self.tensor().detach().cpu())

    def per_level(self) -> Sequence[float | torch.Tensor]:
        """The weights to multiply level outputs with: floats when fixed (exact), else tensor entries."""
        return self.prior if self.weighting == "fixed" else self.tensor().unbind(0)

    @torch.no_grad()
    def update(self, separations: Sequence[float] | torch.Tensor) -> tuple[float, ...]:
        """Feed one batch's per-level separations (``"separation"`` only); return :meth:`current`."""
        if self.weighting != "separation":
            raise ValueError(f"weighting: update_level_weights needs weighting='separation', this one is {self.weighting!r}")
        gaps = torch.as_tensor(separations, dtype=torch.float64).reshape(-1).to(self.separation_ema.device)
        if gaps.shape != (len(self.prior),) or not torch.isfinite(gaps).all():
            raise ValueError(f"separations: expected {len(self.prior)} finite values, got {separations!r}")
        self.separation_ema.mul_(self.momentum).add_((1.0 - self.momentum) * gaps)
        self.separation_updates.add_(1.0)
        corrected = self.separation_ema / (1.0 - self.momentum ** float(self.separation_updates))
        self.level_weights.copy_(self._mix(corrected.float()))
        return self.current()
