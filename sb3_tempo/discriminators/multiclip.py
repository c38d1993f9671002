"""Tempo-Match over a library of clips with different global windows (walk 60, run 30, ...).

A :class:`MultiClipDiscriminator` is a :class:`~sb3_tempo.discriminators.TempoDiscriminator`
whose global level has one net per distinct clip window: a shared local level (a frame looks
like a frame of any clip) and ``D = w_L D_L(last frame) + w_G D_G[clip](last w_clip frames)``.
:func:`~sb3_tempo.discriminators.build_discriminator` makes one whenever a config's windows
differ by clip; this class only keeps the 0.1 constructor.
"""

from __future__ import annotations

import math
from typing import Sequence

from sb3_tempo.character import CharacterSpec
from sb3_tempo.discriminators.hierarchy import TempoDiscriminator

#: Marks a 0.1 ``MultiClipDiscriminator.config()`` (still read by checkpoint loading).
MULTICLIP_KIND = "multiclip"


class MultiClipDiscriminator(TempoDiscriminator):
    """A shared local level and one global net per distinct clip window (see the module docstring).

    :param clip_windows: the global window (frames, at least 2) of each clip, in library order.
    :param weights: ``(w_L, w_G)``, non-negative, summing to 1.
    :param hidden_sizes: hidden layer widths of every MLP.
    :param grad_penalty: weight of the gradient penalty on reference samples.
    :param logit_reg: weight of the logit-layer L2 penalty.
    :param weight_decay: weight of the L2 penalty on every weight matrix.
    :param objective: ``"bce"`` or ``"lsgan"``.
    :param character: the character (default the CMU humanoid).
    """

    def __init__(
        self,
        clip_windows: Sequence[int],
        weights: Sequence[float] = (0.5, 0.5),
        hidden_sizes: Sequence[int] = (1024, 1024),
        grad_penalty: float = 0.0,
        logit_reg: float = 0.0,
        weight_decay: float = 0.0,
        objective: str = "bce",
        character: str | CharacterSpec | None = None,
    ) -> None:
        clip_windows = [int(w) for w in clip_windows]
        if not clip_windows or min(clip_windows) < 2:
            raise ValueError(f"clip_windows: expected one global window of at least 2 frames per clip, got {clip_windows}")
        weights = tuple(float(lam) for lam in weights)
        if len(weights) != 2 or any(not math.isfinite(lam) or lam < 0 for lam in weights) or abs(sum(weights) - 1) > 1e-6:
            raise ValueError(f"weights: expected (local, global) weights, non-negative, summing to 1, got {weights}")
        super().__init__(
            windows=(1, clip_windows),
            weights=weights,
            hidden_sizes=hidden_sizes,
            grad_penalty=grad_penalty,
            logit_reg=logit_reg,
            weight_decay=weight_decay,
            objective=objective,
            character=character,
        )

    @property
    def clip_windows(self) -> tuple[int, ...]:
        """The global window of each clip."""
        return tuple(self.window_for_clip(i) for i in range(self.num_clips or 1))
