"""The one interface of every sb3-tempo discriminator.

Training code, reward wrappers and scorers talk to a :class:`Discriminator` only through
these methods, whatever its levels, windows or clip routing; none of them branches on the
kind of discriminator. Windows are ``(B, >= max_window, state_size)`` state rows whose LAST
row is the scored frame; ``clip_indices`` say which clip of the reference library each window
is judged against (needed only when :attr:`num_clips` is not ``None``, always accepted).
"""

from __future__ import annotations

import abc
from typing import Sequence

import numpy as np
import torch
import torch.nn as nn

from sb3_tempo.character import CharacterSpec

ClipIndices = np.ndarray | torch.Tensor | Sequence[int] | None


class Discriminator(nn.Module, abc.ABC):
    """Interface: score windows of motion, train on reference vs policy windows.

    Attributes every implementation sets: ``level_names`` (output levels, e.g.
    ``["local", "global"]``), ``max_window`` (frames every window must have), ``num_clips``
    (clips it routes by, or ``None``), ``character`` (:class:`~sb3_tempo.character.CharacterSpec`).
    """

    level_names: list[str]
    max_window: int
    num_clips: int | None
    character: CharacterSpec

    @property
    @abc.abstractmethod
    def device(self) -> torch.device:
        """The device of its parameters."""

    @abc.abstractmethod
    def window_for_clip(self, clip_index: int) -> int:
        """Frames of history the windows of clip ``clip_index`` need (``max_window`` when unrouted)."""

    @abc.abstractmethod
    def score(
        self, states: np.ndarray | torch.Tensor, clip_indices: ClipIndices = None, batch_size: int = 4096, dtype: str = "float32"
    ) -> dict[str, np.ndarray]:
        """Score windows without gradients: ``"d"``, ``"d/<level>"``, ``"logits/<level>"`` as numpy float32 ``(B,)``.

        :param states: ``(B, >= max_window, state_size)`` windows.
        :param clip_indices: ``(B,)`` the clip each window is judged against.
        :param batch_size: windows per network call.
        :param dtype: ``"float32"``, ``"bfloat16"`` or ``"auto"`` (see :func:`resolve_score_dtype`).
        """

    @abc.abstractmethod
    def score_sequence(
        self,
        states: np.ndarray | torch.Tensor,
        ends: np.ndarray | Sequence[int],
        clip_indices: ClipIndices = None,
        batch_size: int = 4096,
        dtype: str = "float32",
    ) -> dict[str, np.ndarray]:
        """Score the windows of one ``(T, state_size)`` sequence that end at frames ``ends``
        (each ``>= max_window - 1``): the same as :meth:`score` on the gathered windows."""

    @abc.abstractmethod
    def loss(
        self,
        ref_states: np.ndarray | torch.Tensor,
        policy_states: np.ndarray | torch.Tensor,
        ref_clips: ClipIndices = None,
        policy_clips: ClipIndices = None,
        penalty_scale: float = 1.0,
        weight_decay_in_loss: bool = True,
    ) -> tuple[torch.Tensor, dict[str, float]]:
        """The training loss (reference -> real, policy -> fake) and its statistics as floats;
        ``penalty_scale`` multiplies the gradient penalty's weight (0: leave it out);
        ``weight_decay_in_loss=False`` leaves any weight decay out of the loss (not out of the
        statistics) for :meth:`add_weight_decay_gradients` to add after ``backward``."""

    def add_weight_decay_gradients(self) -> None:
        """Add the gradient of the weight decay a :meth:`loss` taken with ``weight_decay_in_loss=False``
        left out to the parameters' ``.grad`` (:class:`~sb3_tempo.training.DiscriminatorTrainer`
        calls it after each ``backward``); without weight decay there is nothing to add."""

    @abc.abstractmethod
    def update_normalizers(self, states: np.ndarray | torch.Tensor, clip_indices: ClipIndices = None) -> None:
        """Fit the input normalisers on windows (pass reference and policy windows in one batch)."""

    @abc.abstractmethod
    def current_weights(self) -> tuple[float, ...]:
        """The level weights in use now, in :attr:`level_names` order."""

    @abc.abstractmethod
    def config(self) -> dict:
        """Plain-data constructor arguments: :func:`~sb3_tempo.discriminators.discriminator_from_config` rebuilds a twin."""

    @abc.abstractmethod
    def invalidate_scoring_cache(self) -> None:
        """Tell the discriminator its weights changed (call after each optimiser step you take on it)."""
