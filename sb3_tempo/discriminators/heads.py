"""Heads: the (window, normaliser, net) units of a discriminator level, and their clip routing.

A level of a hierarchy judges every window with one head, or, when the clips of a library
need different windows (``"adaptive"`` over walk and run), with one head per window: each
row of a batch goes to the head of its clip. A new kind of level is a new :class:`Head`
subclass that builds its own net (:meth:`Head.build_net`).
"""

from __future__ import annotations

import dataclasses
from typing import Callable, Sequence

import numpy as np
import torch
import torch.nn as nn

from sb3_tempo.character import CharacterSpec
from sb3_tempo.discriminators.nets import GlobalDiscriminator, LocalDiscriminator, MLPDiscriminator, RunningNormalizer

#: ``features(rows, window)``: the features ``(n, window * F)`` of the last ``window`` frames of
#: the batch's windows at ``rows`` (``None``: every row).
FeatureSource = Callable[[np.ndarray | None, int], torch.Tensor]


@dataclasses.dataclass(frozen=True)
class Head:
    """One net of a level: its key, level, window and the clips it judges.

    :param name: key of its net and normaliser (``"local"``, ``"global"``, ``"global_30"``, ...).
    :param level: index of the level it scores for.
    :param window: frames it reads (the last ``window`` of each window).
    :param clips: the clip indices it judges; ``None``: every window.
    """

    name: str
    level: int
    window: int
    clips: tuple[int, ...] | None = None

    def build_net(self, hidden_sizes: Sequence[int], character: CharacterSpec) -> MLPDiscriminator:
        """Return a fresh net for this head."""
        if self.window == 1:
            return LocalDiscriminator(hidden_sizes, character=character)
        return GlobalDiscriminator(self.window, hidden_sizes, character=character)

    def build_normalizer(self, character: CharacterSpec) -> RunningNormalizer:
        """Return a fresh input normaliser for this head."""
        return RunningNormalizer(self.window * character.frame_feature_size)

    def rows(self, clips: np.ndarray | None) -> np.ndarray | None:
        """The batch rows this head judges: ``None`` for all, else their indices (maybe empty)."""
        if self.clips is None:
            return None
        if clips is None:
            raise ValueError(f"clip_indices: head {self.name!r} judges clips {list(self.clips)}; pass each window's clip index")
        return np.flatnonzero(np.isin(clips, self.clips))


def level_heads(level: int, name: str, windows: int | Sequence[int]) -> list[Head]:
    """The heads of one level: one over every window for an int, one per distinct window of
    the per-clip ``windows`` otherwise (named ``<name>_<window>``)."""
    if isinstance(windows, (int, np.integer)):
        return [Head(name, level, int(windows))]
    per_clip = np.asarray(windows, dtype=np.int64)
    distinct = sorted(set(per_clip.tolist()))
    if len(distinct) == 1:
        return [Head(name, level, distinct[0])]
    return [Head(f"{name}_{w}", level, w, tuple(np.flatnonzero(per_clip == w).tolist())) for w in distinct]


def head_inputs(
    heads: Sequence[Head], normalizers: nn.ModuleDict, features: FeatureSource, clips: np.ndarray | None
) -> list[tuple[Head, np.ndarray | None, torch.Tensor]]:
    """Normalised inputs of every head with rows in this batch: ``(head, rows, (n, window * F))``."""
    out = []
    for head in heads:
        rows = head.rows(clips)
        if rows is not None and rows.size == 0:
            continue
        out.append((head, rows, normalizers[head.name](features(rows, head.window))))
    return out


def assemble_levels(
    level_names: Sequence[str], batch: int, head_logits: Sequence[tuple[Head, np.ndarray | None, torch.Tensor]]
) -> dict[str, torch.Tensor]:
    """Per-level logits ``(batch,)``: an unrouted head's directly, routed heads' row by row."""
    logits: dict[str, torch.Tensor] = {}
    for head, rows, value in head_logits:
        name = level_names[head.level]
        if rows is None:
            logits[name] = value
            continue
        current = logits.get(name, value.new_zeros(batch))
        logits[name] = current.index_copy(0, torch.as_tensor(rows, device=value.device), value)
    return logits
