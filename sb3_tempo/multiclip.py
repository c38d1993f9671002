"""Tempo-Match over a library of several clips, each judged with its own global window.

A :class:`MultiClipDiscriminator` holds ONE local level (a frame looks like a frame of any
clip) and one global net per distinct global window of the clips (e.g. walk 60 and run 30
under ``window="adaptive"``). A window is scored against the clip its episode follows:

``D = w_L * D_L(last frame) + w_G * D_G[window of clip](last w_clip frames)``

so the global net of a clip only ever sees reference windows of clips with its window and
policy windows of episodes that followed such a clip. Clips that share a window share that
window's net (its reference windows then come from all of them, by weight).

All windows are ``max_window`` rows long (the longest clip window): the local net reads the
last row and each global net the last ``w`` rows, so reference and policy windows of every
clip travel in one padded batch and are gathered per group inside the discriminator.

:meth:`sb3_tempo.configs.TempoConfig.build_library_discriminator` picks the class: a plain
:class:`~sb3_tempo.discriminators.TempoDiscriminator` when every clip has the same windows
(one clip, a fixed window, a multiscale hierarchy, baseline AMP), else this one.
"""

from __future__ import annotations

import math
from typing import Callable, Iterable, Sequence

import numpy as np
import torch
import torch.nn as nn

from sb3_tempo.discriminators import (
    GlobalDiscriminator,
    LocalDiscriminator,
    RunningNormalizer,
    batch_stats,
    check_regularisers,
    concatenate_scores,
    log_combined,
    regularisation,
    scoring_nets,
    scoring_setup,
    sequence_to_score,
    without_bfloat16_cache,
)
from sb3_tempo.features import FRAME_FEATURE_SIZE, as_state_tensor, window_features

#: Marks a :meth:`MultiClipDiscriminator.config` (so checkpoints rebuild the right class).
MULTICLIP_KIND = "multiclip"


class MultiClipDiscriminator(nn.Module):
    """A shared local level and one global net per distinct clip window (see the module docstring).

    Outputs and statistics use the level names ``"local"`` and ``"global"`` like a two-level
    :class:`~sb3_tempo.discriminators.TempoDiscriminator`, ``"global"`` being the net of each
    window's clip; every method that reads windows also takes their clip indices.

    :param clip_windows: the global window (frames, at least 2) of each clip, in library order.
    :param weights: ``(w_L, w_G)``, non-negative, summing to 1 (fixed).
    :param hidden_sizes: hidden layer widths of every MLP.
    :param grad_penalty: weight of ``mean ||d logit / d x||^2`` on reference samples, per level.
    :param logit_reg: weight of the squared L2 norm of every net's logit-layer weights.
    :param weight_decay: weight of the squared L2 norm of every linear weight matrix.
    """

    def __init__(
        self,
        clip_windows: Sequence[int],
        weights: Sequence[float] = (0.5, 0.5),
        hidden_sizes: Sequence[int] = (1024, 1024),
        grad_penalty: float = 0.0,
        logit_reg: float = 0.0,
        weight_decay: float = 0.0,
    ) -> None:
        super().__init__()
        clip_windows = tuple(int(w) for w in clip_windows)
        weights = tuple(float(lam) for lam in weights)
        if len(clip_windows) == 0 or min(clip_windows) < 2:
            raise ValueError(f"clip_windows: expected one global window of at least 2 frames per clip, got {clip_windows}")
        if len(weights) != 2 or any(not math.isfinite(lam) or lam < 0 for lam in weights) or abs(sum(weights) - 1) > 1e-6:
            raise ValueError(f"weights: expected (local, global) weights, non-negative, summing to 1, got {weights}")
        check_regularisers(grad_penalty=grad_penalty, logit_reg=logit_reg, weight_decay=weight_decay)
        self.clip_windows: tuple[int, ...] = clip_windows
        self.global_windows: tuple[int, ...] = tuple(sorted(set(clip_windows)))
        self.windows: tuple[int, ...] = (1, *self.global_windows)
        self.weights: tuple[float, ...] = weights
        self.weighting: str = "fixed"
        self.hidden_sizes: tuple[int, ...] = tuple(int(h) for h in hidden_sizes)
        self.grad_penalty = float(grad_penalty)
        self.logit_reg = float(logit_reg)
        self.weight_decay = float(weight_decay)
        self.max_window: int = max(clip_windows)
        self.level_names: list[str] = ["local", "global"]
        self.net_names: list[str] = ["local"] + [self.global_net_name(w) for w in self.global_windows]
        self.normalizers = nn.ModuleDict(
            {name: RunningNormalizer(w * FRAME_FEATURE_SIZE) for name, w in zip(self.net_names, self.windows)}
        )
        self.nets = nn.ModuleDict(
            {
                name: LocalDiscriminator(self.hidden_sizes) if w == 1 else GlobalDiscriminator(w, self.hidden_sizes)
                for name, w in zip(self.net_names, self.windows)
            }
        )
        self._clip_window_array = np.asarray(clip_windows, dtype=np.int64)
        self.register_buffer("_log_weights", torch.log(torch.tensor(weights, dtype=torch.float32)), persistent=False)

    @staticmethod
    def global_net_name(window: int) -> str:
        """Key in :attr:`nets` / :attr:`normalizers` of the global net over ``window`` frames."""
        return f"global_{int(window)}"

    def clip_net_name(self, clip_index: int) -> str:
        """Key of the global net that judges windows of clip ``clip_index``."""
        return self.global_net_name(self.clip_windows[clip_index])

    @property
    def num_clips(self) -> int:
        return len(self.clip_windows)

    @property
    def device(self) -> torch.device:
        return self._log_weights.device

    def config(self) -> dict:
        """Constructor keyword arguments plus ``"kind"`` (see :func:`build_discriminator_from_config`)."""
        return {
            "kind": MULTICLIP_KIND,
            "clip_windows": list(self.clip_windows),
            "weights": list(self.weights),
            "hidden_sizes": list(self.hidden_sizes),
            "grad_penalty": self.grad_penalty,
            "logit_reg": self.logit_reg,
            "weight_decay": self.weight_decay,
        }

    def current_weights(self) -> tuple[float, ...]:
        """The fixed ``(w_L, w_G)``."""
        return self.weights

    # ------------------------------------------------------------------ inputs
    def _check_states(self, states: np.ndarray | torch.Tensor, name: str) -> torch.Tensor:
        x = as_state_tensor(states, name)
        if x.ndim != 3 or x.shape[1] < self.max_window:
            raise ValueError(
                f"{name}: expected shape (batch, {self.max_window}, 125) (at least max_window frames), got {tuple(x.shape)}"
            )
        return x.to(self.device, torch.float32)

    def _check_clips(self, clip_indices: np.ndarray | torch.Tensor | Sequence[int] | None, batch: int, name: str) -> np.ndarray:
        if clip_indices is None:
            raise ValueError(f"{name}: a MultiClipDiscriminator needs the clip index of every window")
        if isinstance(clip_indices, torch.Tensor):
            clip_indices = clip_indices.detach().cpu().numpy()
        clips = np.asarray(clip_indices).reshape(-1)
        if clips.shape != (batch,) or (clips.size and (not np.issubdtype(clips.dtype, np.integer))):
            raise ValueError(f"{name}: expected {batch} integer clip indices, got {np.asarray(clip_indices).shape} {clips.dtype}")
        if clips.size and (clips.min() < 0 or clips.max() >= self.num_clips):
            raise ValueError(f"{name}: expected clip indices in [0, {self.num_clips}), got {clips.min()}..{clips.max()}")
        return clips.astype(np.int64)

    def _groups(self, clips: np.ndarray) -> list[tuple[str, int, torch.Tensor]]:
        """(net name, window, row indices) of every global net with rows in this batch."""
        windows = self._clip_window_array[clips]
        groups = []
        for window in self.global_windows:
            rows = np.flatnonzero(windows == window)
            if rows.size:
                groups.append((self.global_net_name(window), window, torch.as_tensor(rows, device=self.device)))
        return groups

    def _net_inputs(self, x: torch.Tensor, clips: np.ndarray) -> dict[str, tuple[torch.Tensor | None, torch.Tensor]]:
        """Normalised input of every net with rows: ``name -> (rows or None for all, (n, w * F))``."""
        frames = x.shape[1]
        return self._inputs_from(
            lambda rows, window: window_features((x if rows is None else x[rows])[:, frames - window :]), clips
        )

    def _inputs_from(
        self, features: Callable[[torch.Tensor | None, int], torch.Tensor], clips: np.ndarray
    ) -> dict[str, tuple[torch.Tensor | None, torch.Tensor]]:
        """:meth:`_net_inputs` from ``features(rows or None for all, window)``, the features of
        the last ``window`` frames of those rows' windows."""
        inputs: dict[str, tuple[torch.Tensor | None, torch.Tensor]] = {
            "local": (None, self.normalizers["local"](features(None, 1)))
        }
        for name, window, rows in self._groups(clips):
            inputs[name] = (rows, self.normalizers[name](features(rows, window)))
        return inputs

    def _assemble(self, batch: int, logits: dict[str, torch.Tensor], inputs: dict) -> dict[str, torch.Tensor]:
        """Per-level logits ``(B,)``: the local net's and, row by row, the global net of each row's clip."""
        global_logits = logits["local"].new_zeros(batch)
        for name, (rows, _) in inputs.items():
            if name != "local":
                global_logits = global_logits.index_copy(0, rows, logits[name])
        return {"local": logits["local"], "global": global_logits}

    def _outputs(self, logits: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        out: dict[str, torch.Tensor] = {}
        combined = 0.0
        for name, lam in zip(self.level_names, self.weights):
            d_level = torch.sigmoid(logits[name])
            out[f"logits/{name}"] = logits[name]
            out[f"d/{name}"] = d_level
            combined = combined + lam * d_level
        out["d"] = combined
        return out

    # ------------------------------------------------------------------ inference
    def forward(self, states: np.ndarray | torch.Tensor, clip_indices: np.ndarray | Sequence[int]) -> dict[str, torch.Tensor]:
        """Score windows (LAST row = the scored frame), each against its clip's global net.

        :param states: ``(B, >= max_window, 125)`` state windows.
        :param clip_indices: ``(B,)`` the clip each window is judged against.
        :return: ``"logits/local"``, ``"logits/global"``, ``"d/local"``, ``"d/global"`` and
            ``"d"`` (``w_L d_local + w_G d_global``), each ``(B,)``.
        """
        x = self._check_states(states, "states")
        clips = self._check_clips(clip_indices, x.shape[0], "clip_indices")
        inputs = self._net_inputs(x, clips)
        logits = {name: self.nets[name](value).float() for name, (_, value) in inputs.items()}
        return self._outputs(self._assemble(x.shape[0], logits, inputs))

    @torch.no_grad()
    def score(
        self,
        states: np.ndarray | torch.Tensor,
        batch_size: int = 4096,
        dtype: str = "float32",
        clip_indices: np.ndarray | Sequence[int] | None = None,
    ) -> dict[str, np.ndarray]:
        """:meth:`forward` without gradients, in chunks; numpy float32 outputs (``dtype`` as
        :meth:`TempoDiscriminator.score <sb3_tempo.discriminators.TempoDiscriminator.score>`).

        :param clip_indices: ``(B,)`` clip index of each window (required).
        """
        dtype = scoring_setup(batch_size, dtype, self.device)
        x = self._check_states(states, "states")
        clips = self._check_clips(clip_indices, x.shape[0], "clip_indices")
        spans = [slice(start, start + batch_size) for start in range(0, len(clips), batch_size)]
        chunks = ((len(clips[span]), self._net_inputs(x[span], clips[span])) for span in spans)
        return self._score_inputs(chunks, dtype)

    @torch.no_grad()
    def score_sequence(
        self,
        states: np.ndarray | torch.Tensor,
        ends: np.ndarray | Sequence[int],
        batch_size: int = 4096,
        dtype: str = "float32",
        clip_indices: np.ndarray | Sequence[int] | None = None,
    ) -> dict[str, np.ndarray]:
        """Score the windows of one state sequence that end at frames ``ends``, each against
        its clip: :meth:`TempoDiscriminator.score_sequence
        <sb3_tempo.discriminators.TempoDiscriminator.score_sequence>` with ``clip_indices``.

        :param clip_indices: ``(len(ends),)`` clip index of each window (required).
        """
        dtype = scoring_setup(batch_size, dtype, self.device)
        clips = self._check_clips(clip_indices, len(np.asarray(ends)), "clip_indices")
        sequence, ends = sequence_to_score(states, ends, self.max_window, self.device)

        def chunk_inputs(span: slice) -> dict:
            chunk_ends = ends[span]
            return self._inputs_from(
                lambda rows, window: sequence.windows(chunk_ends if rows is None else chunk_ends[rows.cpu().numpy()], window),
                clips[span],
            )

        spans = [slice(start, start + batch_size) for start in range(0, len(clips), batch_size)]
        return self._score_inputs(((len(clips[span]), chunk_inputs(span)) for span in spans), dtype)

    def _score_inputs(self, chunks: Iterable[tuple[int, dict]], dtype: str) -> dict[str, np.ndarray]:
        """Outputs of ``(batch, net inputs)`` chunks, concatenated as numpy float32."""
        nets, cast = scoring_nets(self, dtype)
        outputs = []
        for batch, inputs in chunks:
            logits = {name: nets[name](value.to(cast)).float() for name, (_, value) in inputs.items()}
            outputs.append(self._outputs(self._assemble(batch, logits, inputs)))
        return concatenate_scores(outputs, self.level_names)

    def __getstate__(self) -> dict:
        return without_bfloat16_cache(super().__getstate__() if hasattr(super(), "__getstate__") else self.__dict__)

    @torch.no_grad()
    def update_normalizers(self, states: np.ndarray | torch.Tensor, clip_indices: np.ndarray | Sequence[int]) -> None:
        """Fit the local normaliser on every window and each global one on its clips' windows."""
        x = self._check_states(states, "states")
        clips = self._check_clips(clip_indices, x.shape[0], "clip_indices")
        self.normalizers["local"].update(window_features(x[:, -1:]))
        for name, window, rows in self._groups(clips):
            self.normalizers[name].update(window_features(x[rows, x.shape[1] - window :]))

    # ------------------------------------------------------------------ training
    def loss(
        self,
        ref_states: np.ndarray | torch.Tensor,
        policy_states: np.ndarray | torch.Tensor,
        ref_clip_indices: np.ndarray | Sequence[int],
        policy_clip_indices: np.ndarray | Sequence[int],
    ) -> tuple[torch.Tensor, dict[str, float]]:
        """BCE on the combined ``D`` (reference -> 1, policy -> 0) plus the enabled regularisers.

        Each global net's logits come only from the windows of its clips, so it learns to
        tell its clips' reference windows from the windows of episodes that followed them.

        :return: the scalar loss and floats as :meth:`TempoDiscriminator.loss
            <sb3_tempo.discriminators.TempoDiscriminator.loss>` (levels ``local``/``global``)
            plus ``clip_<i>_d_ref`` / ``clip_<i>_d_policy`` for each clip present in the batch.
        """
        ref = self._check_states(ref_states, "ref_states")
        pol = self._check_states(policy_states, "policy_states")
        ref_clips = self._check_clips(ref_clip_indices, ref.shape[0], "ref_clip_indices")
        pol_clips = self._check_clips(policy_clip_indices, pol.shape[0], "policy_clip_indices")
        n_ref, batch = ref.shape[0], ref.shape[0] + pol.shape[0]
        clips = np.concatenate([ref_clips, pol_clips])
        inputs = self._net_inputs(torch.cat([ref, pol]), clips)
        if self.grad_penalty > 0:
            inputs = {name: (rows, value.detach().requires_grad_(True)) for name, (rows, value) in inputs.items()}
        net_logits = {name: self.nets[name](value) for name, (_, value) in inputs.items()}
        logits = self._assemble(batch, net_logits, inputs)
        ref_logits = {name: value[:n_ref] for name, value in logits.items()}
        pol_logits = {name: value[n_ref:] for name, value in logits.items()}
        bce = -self._log_combined(ref_logits, 1.0).mean() - self._log_combined(pol_logits, -1.0).mean()
        total = bce
        stats: dict[str, float] = {}
        if self.grad_penalty > 0:
            # One level at a time: the global level's penalty is the mean over all reference
            # rows of the gradient of the net that scored each row.
            names = list(inputs)
            is_ref = {name: (torch.arange(batch, device=self.device) if rows is None else rows) < n_ref for name, (rows, _) in inputs.items()}
            grads = torch.autograd.grad(
                [net_logits[name][is_ref[name]].sum() for name in names],
                [inputs[name][1] for name in names],
                create_graph=True,
            )
            penalty = sum(g[is_ref[name]].square().sum() for name, g in zip(names, grads)) / max(n_ref, 1)
            total = total + self.grad_penalty * penalty
            stats["grad_penalty"] = float(penalty.detach())
        total = total + regularisation(self.nets.values(), self.logit_reg, self.weight_decay, stats)
        with torch.no_grad():
            ref_out = self._outputs({k: v.detach() for k, v in ref_logits.items()})
            pol_out = self._outputs({k: v.detach() for k, v in pol_logits.items()})
        stats.update(batch_stats(ref_out, pol_out, self.level_names, total, bce))
        for side, out, side_clips in (("ref", ref_out, ref_clips), ("policy", pol_out, pol_clips)):
            d = out["d"].detach().cpu().numpy()
            for clip in np.unique(side_clips).tolist():
                stats[f"clip_{clip}_d_{side}"] = float(d[side_clips == clip].mean())
        for name, lam in zip(self.level_names, self.weights):
            stats[f"weight_{name}"] = lam
        return total, stats

    def _log_combined(self, logits: dict[str, torch.Tensor], sign: float) -> torch.Tensor:
        return log_combined(logits, self.level_names, self._log_weights, sign)


def build_discriminator_from_config(config: dict) -> nn.Module:
    """Rebuild a discriminator from its ``config()``: a :class:`MultiClipDiscriminator` when
    ``config["kind"] == "multiclip"``, else a :class:`~sb3_tempo.discriminators.TempoDiscriminator`."""
    from sb3_tempo.discriminators import TempoDiscriminator

    values = dict(config)
    if values.pop("kind", None) == MULTICLIP_KIND:
        return MultiClipDiscriminator(**values)
    return TempoDiscriminator(**values)


def is_multiclip(discriminator: nn.Module) -> bool:
    """Whether ``discriminator`` needs clip indices with its windows."""
    return isinstance(discriminator, MultiClipDiscriminator)


__all__ = ["MULTICLIP_KIND", "MultiClipDiscriminator", "build_discriminator_from_config", "is_multiclip"]
