"""The building blocks of every discriminator: input normalisers and MLPs."""

from __future__ import annotations

import math
from typing import Iterable, Sequence

import torch
import torch.nn as nn

from sb3_tempo.character import CMU_HUMANOID, CharacterSpec


class RunningNormalizer(nn.Module):
    """Running mean / standard deviation of feature vectors, applied as ``clip((x - mean) / std)``.

    The statistics are buffers, so they travel with ``state_dict`` and ``.to(device)``.

    :param size: number of features.
    :param clip: normalised values are clipped to ``[-clip, clip]``.
    :param epsilon: added to the variance before the square root, so that (nearly) constant
        features are not blown up.
    """

    def __init__(self, size: int, clip: float = 5.0, epsilon: float = 1e-4) -> None:
        super().__init__()
        if size < 1:
            raise ValueError(f"size: expected at least 1 feature, got {size}")
        self.size = size
        self.clip = clip
        self.epsilon = epsilon
        self.register_buffer("mean", torch.zeros(size, dtype=torch.float64))
        self.register_buffer("var", torch.ones(size, dtype=torch.float64))
        self.register_buffer("count", torch.zeros((), dtype=torch.float64))

    @torch.no_grad()
    def update(self, x: torch.Tensor) -> None:
        """Merge the statistics of a batch ``(..., size)`` into the running ones (Chan et al.)."""
        if x.shape[-1] != self.size:
            raise ValueError(f"x: expected shape (..., {self.size}), got {tuple(x.shape)}")
        batch = x.reshape(-1, self.size).to(self.mean)
        n = batch.shape[0]
        if n == 0:
            return
        batch_mean = batch.mean(dim=0)
        batch_var = batch.var(dim=0, unbiased=False)
        total = self.count + n
        delta = batch_mean - self.mean
        m2 = self.var * self.count + batch_var * n + delta.square() * self.count * n / total
        self.mean.add_(delta * n / total)
        self.var.copy_(m2 / total)
        self.count.copy_(total)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Return ``x`` normalised and clipped, in ``x``'s dtype."""
        mean = self.mean.to(x.dtype)
        inv_std = torch.rsqrt(self.var + self.epsilon).to(x.dtype)
        # One temporary, then in place: this runs on every scored window (w * 127 numbers).
        return (x - mean).mul_(inv_std).clamp_(-self.clip, self.clip)


class MLPDiscriminator(nn.Module):
    """An MLP that gives one logit per sample.

    :param in_features: input size.
    :param hidden_sizes: widths of the hidden layers.
    :param activation: activation class placed after every hidden layer.
    """

    def __init__(
        self,
        in_features: int,
        hidden_sizes: Sequence[int] = (1024, 1024),
        activation: type[nn.Module] = nn.ReLU,
    ) -> None:
        super().__init__()
        if in_features < 1:
            raise ValueError(f"in_features: expected at least 1, got {in_features}")
        if any(int(h) < 1 for h in hidden_sizes):
            raise ValueError(f"hidden_sizes: expected positive layer widths, got {tuple(hidden_sizes)}")
        self.in_features = in_features
        layers: list[nn.Module] = []
        width = in_features
        for hidden in hidden_sizes:
            layers += [nn.Linear(width, int(hidden)), activation()]
            width = int(hidden)
        self.trunk = nn.Sequential(*layers)
        self.logit_layer = nn.Linear(width, 1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Return logits ``(...)`` for inputs ``(..., in_features)``."""
        return self.logit_layer(self.trunk(x)).squeeze(-1)

    def linear_weights(self) -> list[torch.Tensor]:
        """Return the weight matrices of every linear layer (for weight decay)."""
        return [m.weight for m in self.modules() if isinstance(m, nn.Linear)]


def check_regularisers(**weights: float) -> None:
    """Raise a ``ValueError`` naming any regulariser weight that is not a finite number >= 0."""
    for name, value in weights.items():
        if not (math.isfinite(value) and value >= 0):
            raise ValueError(f"{name}: expected a non-negative number, got {value!r}")


def regularisation(
    nets: Iterable[MLPDiscriminator],
    logit_reg: float,
    weight_decay: float,
    stats: dict[str, float],
    weight_decay_in_loss: bool = True,
) -> torch.Tensor | float:
    """The enabled L2 penalties: on the output layers (``logit_reg``) and on every weight
    (``weight_decay``); their raw norms go into ``stats``. Returns 0 when both are off.

    :param weight_decay_in_loss: ``False`` leaves the weight decay out of the returned loss
        (its value still goes into ``stats``): the caller adds its gradient with
        :func:`add_weight_decay_gradients` after ``backward``.
    """
    nets = list(nets)
    total: torch.Tensor | float = 0.0
    if logit_reg > 0:
        logit_norm = sum(net.logit_layer.weight.square().sum() for net in nets)
        total = total + logit_reg * logit_norm
        stats["logit_reg"] = float(logit_norm.detach())
    if weight_decay > 0:
        if weight_decay_in_loss:
            weight_norm = sum(w.square().sum() for net in nets for w in net.linear_weights())
            total = total + weight_decay * weight_norm
            stats["weight_decay"] = float(weight_norm.detach())
        else:
            with torch.no_grad():  # a reduction: no copy of the weights
                stats["weight_decay"] = float(sum(torch.linalg.vector_norm(w).square() for net in nets for w in net.linear_weights()))
    return total


@torch.no_grad()
def add_weight_decay_gradients(nets: Iterable[MLPDiscriminator], weight_decay: float) -> None:
    """Add the gradient of ``weight_decay * ||W||^2``, ``2 * weight_decay * W``, to every linear
    weight's ``.grad`` in place: what ``backward`` of :func:`regularisation`'s term would add,
    without autograd's copies of the 2 x 1024 nets' largest matrices (which cost more than the
    products of a batch of 32).

    :param weight_decay: the penalty's weight (0: nothing is done).
    """
    if weight_decay <= 0:
        return
    for net in nets:
        for w in net.linear_weights():
            if w.grad is None:
                w.grad = torch.zeros_like(w)
            w.grad.add_(w, alpha=2.0 * weight_decay)


class LocalDiscriminator(MLPDiscriminator):
    """The local discriminator ``D_L``: an MLP over one frame's features (``character.frame_feature_size`` inputs).

    :param hidden_sizes: widths of the hidden layers.
    :param activation: activation class placed after every hidden layer.
    :param character: whose features.
    """

    def __init__(
        self,
        hidden_sizes: Sequence[int] = (1024, 1024),
        activation: type[nn.Module] = nn.ReLU,
        character: CharacterSpec = CMU_HUMANOID,
    ) -> None:
        super().__init__(character.frame_feature_size, hidden_sizes, activation)


class GlobalDiscriminator(MLPDiscriminator):
    """The global discriminator ``D_G``: an MLP over ``window`` frames' features, flattened.

    :param window: frames per window.
    :param hidden_sizes: widths of the hidden layers.
    :param activation: activation class placed after every hidden layer.
    :param character: whose features.
    """

    def __init__(
        self,
        window: int,
        hidden_sizes: Sequence[int] = (1024, 1024),
        activation: type[nn.Module] = nn.ReLU,
        character: CharacterSpec = CMU_HUMANOID,
    ) -> None:
        if window < 1:
            raise ValueError(f"window: expected at least 1 frame, got {window}")
        super().__init__(window * character.frame_feature_size, hidden_sizes, activation)
        self.window = window
