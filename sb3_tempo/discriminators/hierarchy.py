"""Tempo-Match's discriminator: a hierarchy of levels over nested windows ending at the scored frame.

Level ``i`` scores the LAST ``w_i`` frames of a state window: it turns them into
:func:`~sb3_tempo.features.window_features`, normalises them with its own running mean/std and
scores them with its own MLP. The combined output is ``D = sum_i lambda_i d_i``
(:mod:`~sb3_tempo.discriminators.objectives`); Tempo-Match's default is a local level over one
frame and a global level over ``w`` frames, ``D = 0.5 D_L + 0.5 D_G``, trained with binary
cross-entropy on ``D``. Level names: ``"local"`` (window 1), ``"global"`` (the largest window),
``"amp"`` (AMP's single transition level, window 2), ``"w<n>"`` otherwise.

A level's window may differ by clip (``windows=(1, [60, 30])`` for a walk + run library under
``"adaptive"``): the level then has one net per distinct window and each window is judged by
the net of its clip (:mod:`~sb3_tempo.discriminators.heads`).
"""

from __future__ import annotations

from typing import Iterable, Sequence

import numpy as np
import torch
import torch.nn as nn

from sb3_tempo.character import CharacterSpec, get_character
from sb3_tempo.configs import OBJECTIVES
from sb3_tempo.discriminators.base import ClipIndices, Discriminator
from sb3_tempo.discriminators.heads import Head, assemble_levels, head_inputs, level_heads
from sb3_tempo.discriminators.nets import check_regularisers
from sb3_tempo.discriminators.objectives import get_objective
from sb3_tempo.discriminators.precision import ScoringCopies, resolve_score_dtype
from sb3_tempo.discriminators.training_loss import AdversarialTraining
from sb3_tempo.discriminators.weighting import LevelWeights
from sb3_tempo.features import SequenceFeatures, as_state_tensor, window_features

WindowEntry = int | Sequence[int]
_OLD_WEIGHT_KEYS = ("separation_ema", "separation_updates", "level_weights", "weight_scores")


def level_names_for(windows: Sequence[WindowEntry]) -> list[str]:
    """Level names of ``windows`` (see the module docstring)."""
    largest = [w if isinstance(w, (int, np.integer)) else max(w) for w in windows]
    if len(windows) == 1 and largest[0] == 2:
        return ["amp"]
    # "global" is the largest window wherever it is listed, as in 0.1 (its state_dict keys)
    return ["local" if w == 1 else "global" if w == max(largest) else f"w{w}" for w in largest]


class TempoDiscriminator(AdversarialTraining, Discriminator):
    """A hierarchy of discriminators over nested windows (see the module docstring).

    :param windows: frames per level: an int, or one int per clip of the reference library.
    :param weights: level weights ``lambda_i``, non-negative, summing to 1 (the prior of the
        adaptive weightings, :mod:`~sb3_tempo.discriminators.weighting`).
    :param hidden_sizes: hidden layer widths of every MLP.
    :param grad_penalty: weight of ``mean ||d logit_i / d x_i||^2`` on reference samples, ``x_i``
        the normalised input of level ``i``, summed over levels.
    :param logit_reg: weight of the squared L2 norm of every net's logit-layer weights.
    :param weight_decay: weight of the squared L2 norm of every linear weight matrix.
    :param weighting: ``"fixed"``, ``"separation"`` or ``"learned"``.
    :param weight_temperature: ``tau`` of the adaptive weightings.
    :param weight_floor: the least weight of any level under an adaptive weighting.
    :param weight_momentum: EMA momentum of ``"separation"``.
    :param objective: ``"bce"`` (the paper) or ``"lsgan"`` (AMP), :data:`~sb3_tempo.configs.OBJECTIVES`.
    :param character: the character whose states are judged (name or spec; default the CMU humanoid).
    """

    def __init__(
        self,
        windows: Sequence[WindowEntry] = (1, 30),
        weights: Sequence[float] = (0.5, 0.5),
        hidden_sizes: Sequence[int] = (1024, 1024),
        grad_penalty: float = 0.0,
        logit_reg: float = 0.0,
        weight_decay: float = 0.0,
        weighting: str = "fixed",
        weight_temperature: float = 0.25,
        weight_floor: float = 0.05,
        weight_momentum: float = 0.9,
        objective: str = "bce",
        character: str | CharacterSpec | None = None,
    ) -> None:
        super().__init__()
        windows = [_window_entry(w) for w in windows]
        if not windows:
            raise ValueError("windows: expected one or more levels")
        largest = [w if isinstance(w, int) else max(w) for w in windows]
        if len(set(largest)) != len(largest):
            raise ValueError(f"windows: expected different windows per level, got {windows}")
        clip_counts = {len(w) for w in windows if not isinstance(w, int)}
        if len(clip_counts) > 1:
            raise ValueError(f"windows: per-clip windows must list the same clips in every level, got {windows}")
        if len(weights) != len(windows):
            raise ValueError(f"weights: expected one weight per window ({len(windows)}), got {tuple(weights)}")
        check_regularisers(grad_penalty=grad_penalty, logit_reg=logit_reg, weight_decay=weight_decay)
        if objective not in OBJECTIVES:
            raise ValueError(f"objective: expected one of {', '.join(OBJECTIVES)}, got {objective!r}")
        if objective == "lsgan" and weighting != "fixed":
            raise ValueError(f"weighting: the 'lsgan' objective supports only 'fixed', got {weighting!r}")
        self.character: CharacterSpec = get_character(character)
        self.windows: tuple[WindowEntry, ...] = tuple(w if isinstance(w, int) else tuple(w) for w in windows)
        self.hidden_sizes: tuple[int, ...] = tuple(int(h) for h in hidden_sizes)
        self.grad_penalty = float(grad_penalty)
        self.logit_reg = float(logit_reg)
        self.weight_decay = float(weight_decay)
        self.objective = get_objective(objective)
        self.level_weighting = LevelWeights(weights, weighting, weight_temperature, weight_floor, weight_momentum)
        self.weights: tuple[float, ...] = self.level_weighting.prior
        self.weighting: str = weighting
        self.num_clips: int | None = clip_counts.pop() if clip_counts else None
        self.level_names: list[str] = level_names_for(self.windows)
        self.heads: list[Head] = [h for i, w in enumerate(self.windows) for h in level_heads(i, self.level_names[i], w)]
        self.max_window: int = max(head.window for head in self.heads)
        self.normalizers = nn.ModuleDict({h.name: h.build_normalizer(self.character) for h in self.heads})
        self.nets = nn.ModuleDict({h.name: h.build_net(self.hidden_sizes, self.character) for h in self.heads})
        self.register_buffer("_device_marker", torch.zeros(()), persistent=False)
        self._scoring_copies = ScoringCopies()

    # ------------------------------------------------------------------ construction
    @classmethod
    def tempo(cls, window: int, weights: Sequence[float] = (0.5, 0.5), **kwargs) -> "TempoDiscriminator":
        """Tempo-Match's pair: a local level (1 frame) and a global level (``window`` frames)."""
        if window < 2:
            raise ValueError(f"window: the global level needs at least 2 frames, got {window}")
        return cls(windows=(1, window), weights=weights, **kwargs)

    @classmethod
    def amp(cls, **kwargs) -> "TempoDiscriminator":
        """The AMP baseline: one discriminator on the transition ``(m_t-1, m_t)`` (window 2, weight 1)."""
        return cls(windows=(2,), weights=(1.0,), **kwargs)

    def config(self) -> dict:
        """Constructor keyword arguments as plain data: ``TempoDiscriminator(**d.config())`` is a twin."""
        return {
            "windows": [w if isinstance(w, int) else list(w) for w in self.windows],
            "weights": list(self.weights),
            "hidden_sizes": list(self.hidden_sizes),
            "grad_penalty": self.grad_penalty,
            "logit_reg": self.logit_reg,
            "weight_decay": self.weight_decay,
            "weighting": self.weighting,
            "weight_temperature": self.level_weighting.temperature,
            "weight_floor": self.level_weighting.floor,
            "weight_momentum": self.level_weighting.momentum,
            "objective": self.objective.name,
            "character": self.character.name,
        }

    @property
    def device(self) -> torch.device:
        return self._device_marker.device

    def window_for_clip(self, clip_index: int) -> int:
        """Frames of history clip ``clip_index``'s windows need: its longest level window."""
        if self.num_clips is not None and not 0 <= clip_index < self.num_clips:
            raise ValueError(f"clip_index: expected a clip in [0, {self.num_clips}), got {clip_index}")
        return max(w if isinstance(w, int) else w[clip_index] for w in self.windows)

    def invalidate_scoring_cache(self) -> None:
        self._scoring_copies.invalidate()

    # ------------------------------------------------------------------ level weights
    def current_weights(self) -> tuple[float, ...]:
        """The level weights ``lambda_i`` in use now, in :attr:`level_names` order (they sum to 1)."""
        return self.level_weighting.current()

    def update_level_weights(self, separations: Sequence[float] | torch.Tensor) -> tuple[float, ...]:
        """Feed one batch's per-level separations ``mean d_i(ref) - mean d_i(policy)`` (``"separation"`` only).

        :meth:`loss` calls this on every training batch; returns :meth:`current_weights`.
        """
        return self.level_weighting.update(separations)

    # ------------------------------------------------------------------ inputs
    def _check_states(self, states: np.ndarray | torch.Tensor, name: str) -> torch.Tensor:
        x = as_state_tensor(states, name, self.character)
        if x.ndim != 3 or x.shape[1] < self.max_window:
            raise ValueError(
                f"{name}: expected shape (batch, {self.max_window}, {self.character.state_size}) "
                f"(at least max_window frames), got {tuple(x.shape)}"
            )
        return x.to(self.device, torch.float32)

    def _check_clips(self, clip_indices: ClipIndices, batch: int, name: str) -> np.ndarray | None:
        if clip_indices is None:
            return None
        if isinstance(clip_indices, torch.Tensor):
            clip_indices = clip_indices.detach().cpu().numpy()
        clips = np.asarray(clip_indices).reshape(-1)
        if clips.shape != (batch,) or (clips.size and not np.issubdtype(clips.dtype, np.integer)):
            raise ValueError(f"{name}: expected {batch} integer clip indices, got {np.asarray(clip_indices).shape} {clips.dtype}")
        if self.num_clips is not None and clips.size and (clips.min() < 0 or clips.max() >= self.num_clips):
            raise ValueError(f"{name}: expected clip indices in [0, {self.num_clips}), got {clips.min()}..{clips.max()}")
        return clips.astype(np.int64)

    def _window_source(self, x: torch.Tensor):
        frames = x.shape[1]
        character = self.character
        return lambda rows, w: window_features((x if rows is None else x[torch.as_tensor(rows, device=x.device)])[:, frames - w :], character)

    def _outputs(self, logits: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        out: dict[str, torch.Tensor] = {}
        combined = 0.0
        for name, lam in zip(self.level_names, self.level_weighting.per_level()):
            d_level = self.objective.level_output(logits[name])
            out[f"logits/{name}"] = logits[name]
            out[f"d/{name}"] = d_level
            combined = combined + lam * d_level
        out["d"] = combined
        return out

    def _head_logits(self, inputs, nets, cast: torch.dtype = torch.float32):
        # float32 logits: with bfloat16 nets the outputs and the weighted sum keep full precision
        return [(head, rows, nets[head.name](value.to(cast)).float()) for head, rows, value in inputs]

    def level_inputs(self, states: np.ndarray | torch.Tensor, clip_indices: ClipIndices = None) -> dict[str, torch.Tensor]:
        """Every head's normalised input ``(rows, w * F)`` for windows ``(B, >= max_window, state_size)``,
        keyed by head name (a routed head's rows are its clips' windows, in batch order)."""
        x = self._check_states(states, "states")
        clips = self._check_clips(clip_indices, x.shape[0], "clip_indices")
        return {head.name: value for head, _, value in head_inputs(self.heads, self.normalizers, self._window_source(x), clips)}

    # ------------------------------------------------------------------ inference
    def forward(self, states: np.ndarray | torch.Tensor, clip_indices: ClipIndices = None) -> dict[str, torch.Tensor]:
        """Score windows whose LAST row is the frame being scored (with gradients).

        :param states: ``(B, >= max_window, state_size)`` state windows.
        :param clip_indices: ``(B,)`` clip of each window (required when :attr:`num_clips` is set).
        :return: ``"logits/<name>"`` and ``"d/<name>"`` per level, and ``"d"``, each ``(B,)``.
        """
        x = self._check_states(states, "states")
        clips = self._check_clips(clip_indices, x.shape[0], "clip_indices")
        inputs = head_inputs(self.heads, self.normalizers, self._window_source(x), clips)
        return self._outputs(assemble_levels(self.level_names, x.shape[0], self._head_logits(inputs, self.nets)))

    @torch.no_grad()
    def score(
        self, states: np.ndarray | torch.Tensor, clip_indices: ClipIndices = None, batch_size: int = 4096, dtype: str = "float32"
    ) -> dict[str, np.ndarray]:
        """:meth:`forward` without gradients, in chunks of ``batch_size``; numpy float32 outputs.

        :param dtype: ``"float32"`` (exact), ``"bfloat16"`` (the MLPs run on cached bfloat16
            copies of their weights; features, normalisation and the weighted sum stay float32;
            D moves by about 1e-3) or ``"auto"`` (bfloat16 where this device has it in hardware).
        """
        dtype = _resolve(batch_size, dtype, self.device)
        x = self._check_states(states, "states")
        clips = self._check_clips(clip_indices, x.shape[0], "clip_indices")
        chunks = (
            (len(x[start : start + batch_size]), self._window_source(x[start : start + batch_size]),
             None if clips is None else clips[start : start + batch_size])
            for start in range(0, x.shape[0], batch_size)
        )  # fmt: skip
        return self._score_chunks(chunks, dtype)

    @torch.no_grad()
    def score_sequence(
        self,
        states: np.ndarray | torch.Tensor,
        ends: np.ndarray | Sequence[int],
        clip_indices: ClipIndices = None,
        batch_size: int = 4096,
        dtype: str = "float32",
    ) -> dict[str, np.ndarray]:
        """Score the windows of one state sequence that end at frames ``ends``.

        The same as ``score(np.stack([states[e - max_window + 1 : e + 1] for e in ends]))`` (to
        float rounding), but each frame's features are computed once
        (:class:`~sb3_tempo.features.SequenceFeatures`): how a rollout is scored.

        :param states: ``(T, state_size)`` state rows in time order.
        :param ends: the scored frames, each in ``[max_window - 1, T - 1]``.
        :param clip_indices: ``(len(ends),)`` clip of each window.
        """
        dtype = _resolve(batch_size, dtype, self.device)
        sequence = SequenceFeatures(as_state_tensor(states, character=self.character).to(self.device, torch.float32), self.character)
        ends = np.asarray(ends)
        if ends.size and ends.min() < self.max_window - 1:
            raise ValueError(f"ends: every scored frame needs {self.max_window - 1} frames before it, got end {ends.min()}")
        clips = self._check_clips(clip_indices, len(ends), "clip_indices")

        def source(chunk_ends: np.ndarray):
            return lambda rows, w: sequence.windows(chunk_ends if rows is None else chunk_ends[rows], w)

        chunks = (
            (len(ends[start : start + batch_size]), source(ends[start : start + batch_size]),
             None if clips is None else clips[start : start + batch_size])
            for start in range(0, len(ends), batch_size)
        )  # fmt: skip
        return self._score_chunks(chunks, dtype)

    def _score_chunks(self, chunks: Iterable, dtype: str) -> dict[str, np.ndarray]:
        if dtype == "bfloat16":
            nets, cast = self._scoring_copies.get(self.nets), torch.bfloat16
        else:
            nets, cast = self.nets, torch.float32
        outputs = []
        for batch, source, clips in chunks:
            inputs = head_inputs(self.heads, self.normalizers, source, clips)
            outputs.append(self._outputs(assemble_levels(self.level_names, batch, self._head_logits(inputs, nets, cast))))
        if not outputs:
            keys = [f"{kind}/{name}" for name in self.level_names for kind in ("logits", "d")] + ["d"]
            return {key: np.zeros(0, dtype=np.float32) for key in keys}
        return {key: torch.cat([out[key] for out in outputs]).float().cpu().numpy() for key in outputs[0]}

    # ------------------------------------------------------------------ persistence
    def load_state_dict(self, state_dict, strict: bool = True, assign: bool = False):
        """``nn.Module.load_state_dict``, also reading 0.1 files (level-weight buffers at the top level)."""
        state = dict(state_dict)
        for key in _OLD_WEIGHT_KEYS:
            if key in state:
                state[f"level_weighting.{key}"] = state.pop(key)
        result = super().load_state_dict(state, strict=strict, assign=assign)
        self.invalidate_scoring_cache()
        return result

    def __getstate__(self) -> dict:
        state = dict(self.__dict__)
        state["_scoring_copies"] = ScoringCopies()  # never pickle the bfloat16 copies
        return state


def _window_entry(window: WindowEntry) -> int | list[int]:
    if isinstance(window, (int, np.integer)) and not isinstance(window, bool):
        if window < 1:
            raise ValueError(f"windows: expected windows of at least 1 frame, got {window}")
        return int(window)
    per_clip = [int(w) for w in window]
    if not per_clip or min(per_clip) < 1:
        raise ValueError(f"windows: expected per-clip windows of at least 1 frame, got {window!r}")
    return per_clip


def _resolve(batch_size: int, dtype: str, device: torch.device) -> str:
    if batch_size < 1:
        raise ValueError(f"batch_size: expected at least 1, got {batch_size}")
    return resolve_score_dtype(dtype, device)


__all__ = ["TempoDiscriminator", "level_names_for"]
