"""Tempo-Match discriminators: a hierarchy of MLPs over windows of motion features.

Each *level* of a :class:`TempoDiscriminator` looks at the last ``w_i`` frames of a state
window, turns them into :func:`sb3_tempo.features.window_features`, normalises them with its
own :class:`RunningNormalizer` and scores them with its own :class:`MLPDiscriminator`. The
combined discriminator is ``D = sum_i lambda_i * sigmoid(logit_i)``; Tempo-Match's default
is a local level over one frame and a global level over ``w`` frames, ``D = 0.5 D_L + 0.5 D_G``,
trained with binary cross-entropy on ``D`` (reference -> 1, policy -> 0).

The level weights ``lambda_i`` are constant by default (``weighting="fixed"``, the paper).
Two motion-aware schemes let them follow the data instead (see :class:`TempoDiscriminator`):
``"separation"`` gives more weight to the levels that still tell the policy from the
reference, ``"learned"`` learns a softmax over the levels with the discriminator's BCE.
"""

from __future__ import annotations

import copy
import math
from typing import Iterable, Sequence

import numpy as np
import torch
import torch.nn as nn
import torch.nn.functional as F
from torch.optim.optimizer import register_optimizer_step_post_hook

from sb3_tempo.features import FRAME_FEATURE_SIZE, SequenceFeatures, as_state_tensor, window_features

WINDOWS_BY_MOTION: dict[str, int] = {"walk": 60, "jog": 45, "run": 30}
STYLE_REWARD_TRANSFORMS: tuple[str, ...] = ("d", "neg_log", "lsgan")
#: How a :class:`TempoDiscriminator` sets its level weights.
LEVEL_WEIGHTINGS: tuple[str, ...] = ("fixed", "separation", "learned")


def window_for_motion(motion_type: str) -> int:
    """Return Tempo-Match's global window (frames) for a motion type: 60 walk, 45 jog, 30 run.

    :param motion_type: one of :data:`WINDOWS_BY_MOTION`'s keys.
    """
    try:
        return WINDOWS_BY_MOTION[motion_type]
    except KeyError:
        known = ", ".join(f"{name!r}" for name in WINDOWS_BY_MOTION)
        raise ValueError(
            f"motion_type: no adaptive window for motion type {motion_type!r}; known: {known} "
            "(pass a window explicitly for other motions)"
        ) from None


# Every optimiser step in this process, counted by a global torch hook: fused optimisers
# (such as the callback's Adam) update parameters without bumping their ``_version``, so the
# bfloat16 scoring copies could not otherwise tell that the weights moved.
_optimizer_steps = 0


def _count_optimizer_step(optimizer: torch.optim.Optimizer, args: tuple, kwargs: dict) -> None:
    global _optimizer_steps
    _optimizer_steps += 1


register_optimizer_step_post_hook(_count_optimizer_step)

#: Precisions :meth:`TempoDiscriminator.score` can run in; ``"auto"`` is resolved by
#: :func:`resolve_score_dtype`.
SCORE_DTYPES: tuple[str, ...] = ("auto", "float32", "bfloat16")


def has_native_bfloat16(device: str | torch.device = "cpu") -> bool:
    """Return whether ``device`` multiplies bfloat16 matrices in hardware.

    True for an NVIDIA GPU of compute capability 8.0 or later (Ampere on), an AMD GPU, and a
    CPU with AMX-BF16 or AVX-512 BF16 (through oneDNN). Elsewhere bfloat16 is emulated,
    slower than float32 and pointless.

    :param device: the torch device that scores.
    """
    device = torch.device(device)
    if device.type == "cuda":
        if not torch.cuda.is_available():
            return False
        if torch.version.hip:
            return True
        index = device.index if device.index is not None else torch.cuda.current_device()
        return torch.cuda.get_device_capability(index)[0] >= 8
    if device.type != "cpu" or not torch.backends.mkldnn.is_available():
        return False
    # Private helpers (present since torch 2.1); a torch without them gets float32.
    checks = [getattr(torch.cpu, name, None) for name in ("_is_amx_tile_supported", "_is_avx512_bf16_supported")]
    return any(bool(check()) for check in checks if check is not None)


def resolve_score_dtype(dtype: str, device: str | torch.device = "cpu") -> str:
    """Return the precision scoring with ``dtype`` uses on ``device``: ``"float32"`` or ``"bfloat16"``.

    ``"auto"`` is ``"bfloat16"`` where :func:`has_native_bfloat16` holds (where it is several
    times faster) and ``"float32"`` elsewhere; the other two are returned as they are.

    :param dtype: one of :data:`SCORE_DTYPES`.
    :param device: the torch device that scores.
    """
    if dtype not in SCORE_DTYPES:
        raise ValueError(f"dtype: expected one of {', '.join(SCORE_DTYPES)}, got {dtype!r}")
    if dtype != "auto":
        return dtype
    return "bfloat16" if has_native_bfloat16(device) else "float32"


def style_reward(d: np.ndarray | torch.Tensor, transform: str = "d") -> np.ndarray | torch.Tensor:
    """Turn combined discriminator outputs ``D`` in [0, 1] into style rewards (same type as ``d``).

    * ``"d"``: the paper's reward, ``D`` itself, in [0, 1].
    * ``"neg_log"``: ``-log(max(1 - D, 1e-4))``, in [0, 9.21] (GAIL/most AMP code).
    * ``"lsgan"``: AMP's clipped least-squares reward ``max(0, 1 - 0.25 (y - 1)^2)`` with
      ``y = 2 D - 1`` mapping ``D`` onto AMP's -1 (policy) / +1 (reference) targets; for
      ``D`` in [0, 1] this equals ``1 - (1 - D)^2``, in [0, 1].

    :param d: combined discriminator outputs, numpy or torch.
    :param transform: one of :data:`STYLE_REWARD_TRANSFORMS`.
    """
    if transform not in STYLE_REWARD_TRANSFORMS:
        raise ValueError(f"transform: unknown style reward transform {transform!r}; expected one of {STYLE_REWARD_TRANSFORMS}")
    lib = torch if isinstance(d, torch.Tensor) else np
    if transform == "d":
        return d
    if transform == "neg_log":
        return -lib.log(lib.clip(1.0 - d, 1e-4, None))
    y = 2.0 * d - 1.0
    return lib.clip(1.0 - 0.25 * (y - 1.0) ** 2, 0.0, None)


def bfloat16_copies(owner: nn.Module, nets: nn.ModuleDict) -> dict[str, nn.Module]:
    """bfloat16 copies of ``nets`` for scoring, cached on ``owner`` and refreshed when the weights
    may have changed: after any optimiser step in the process (fused ones included),
    ``load_state_dict`` or other in-place edits that torch versions (not edits through ``.data``).

    A refresh casts the weights into the existing copies (about 4 ms for Run 4's two 2 x 1024
    nets on one core; building new copies takes about 16 ms, and casting on every call would
    cost about a quarter of the scoring time). The cache is a plain attribute, never in
    ``state_dict`` and never trained; an owner drops it when pickled (``without_bfloat16_cache``).
    """
    key = (_optimizer_steps, tuple((p.data_ptr(), p._version) for p in nets.parameters()))
    cache = owner.__dict__.get("_bfloat16_cache")
    if cache is not None and cache[0] == key:
        return cache[1]
    layout = {name: [(p.shape, p.device) for p in net.parameters()] for name, net in nets.items()}
    if cache is not None and cache[2] == layout:
        copies = cache[1]
        with torch.no_grad():
            for name, net in nets.items():
                for target, source in zip(copies[name].parameters(), net.parameters()):
                    target.copy_(source)
    else:
        copies = {name: copy.deepcopy(net).to(torch.bfloat16).eval() for name, net in nets.items()}
    owner.__dict__["_bfloat16_cache"] = (key, copies, layout)
    return copies


def without_bfloat16_cache(state: dict) -> dict:
    """A module's pickled ``__dict__`` without the copies of :func:`bfloat16_copies` (rebuilt on demand)."""
    state = dict(state)
    state.pop("_bfloat16_cache", None)
    return state


def scoring_setup(batch_size: int, dtype: str, device: torch.device) -> str:
    """Check ``score``'s ``batch_size`` and return its ``dtype`` resolved for ``device``."""
    if batch_size < 1:
        raise ValueError(f"batch_size: expected at least 1, got {batch_size}")
    return resolve_score_dtype(dtype, device)


def scoring_nets(owner: nn.Module, dtype: str) -> tuple[dict[str, nn.Module] | nn.ModuleDict, torch.dtype]:
    """The nets a resolved ``dtype`` scores with (``owner.nets``, or their cached bfloat16
    copies) and the dtype their inputs are cast to."""
    if dtype == "bfloat16":
        return bfloat16_copies(owner, owner.nets), torch.bfloat16
    return owner.nets, torch.float32


def sequence_to_score(
    states: np.ndarray | torch.Tensor, ends: np.ndarray | Sequence[int], max_window: int, device: torch.device
) -> tuple[SequenceFeatures, np.ndarray]:
    """``score_sequence``'s inputs: the sequence's features on ``device`` and ``ends`` as an
    array, each end with the ``max_window - 1`` frames before it that its windows need."""
    sequence = SequenceFeatures(as_state_tensor(states).to(device, torch.float32))
    ends = np.asarray(ends)
    if ends.size and ends.min() < max_window - 1:
        raise ValueError(f"ends: every scored frame needs {max_window - 1} frames before it, got end {ends.min()}")
    return sequence, ends


def concatenate_scores(outputs: list[dict[str, torch.Tensor]], level_names: Sequence[str]) -> dict[str, np.ndarray]:
    """The chunks' outputs of ``score``, concatenated as numpy float32 (empty arrays under
    every output key when there are no chunks)."""
    if not outputs:
        keys = [f"{kind}/{name}" for name in level_names for kind in ("logits", "d")] + ["d"]
        return {key: np.zeros(0, dtype=np.float32) for key in keys}
    return {key: torch.cat([out[key] for out in outputs]).float().cpu().numpy() for key in outputs[0]}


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


def log_combined(
    logits: dict[str, torch.Tensor], level_names: Sequence[str], log_weights: torch.Tensor, sign: float
) -> torch.Tensor:
    """``log sum_i lambda_i sigmoid(sign * l_i)`` over levels, exact and stable for any logits.

    ``sign=1`` gives ``log D``, ``sign=-1`` gives ``log(1 - D)`` of the combined ``D``; a zero
    weight (``log_weights`` entry ``-inf``) drops its level.
    """
    terms = torch.stack([F.logsigmoid(sign * logits[name]) for name in level_names], dim=-1)
    return torch.logsumexp(terms + log_weights, dim=-1)


def regularisation(
    nets: Iterable[MLPDiscriminator], logit_reg: float, weight_decay: float, stats: dict[str, float]
) -> torch.Tensor | float:
    """The enabled L2 penalties: on the output layers (``logit_reg``) and on every weight
    (``weight_decay``); their raw norms go into ``stats``. Returns 0 when both are off."""
    nets = list(nets)
    total: torch.Tensor | float = 0.0
    if logit_reg > 0:
        logit_norm = sum(net.logit_layer.weight.square().sum() for net in nets)
        total = total + logit_reg * logit_norm
        stats["logit_reg"] = float(logit_norm.detach())
    if weight_decay > 0:
        weight_norm = sum(w.square().sum() for net in nets for w in net.linear_weights())
        total = total + weight_decay * weight_norm
        stats["weight_decay"] = float(weight_norm.detach())
    return total


def batch_stats(
    ref_out: dict[str, torch.Tensor],
    pol_out: dict[str, torch.Tensor],
    level_names: Sequence[str],
    total: torch.Tensor,
    bce: torch.Tensor,
) -> dict[str, float]:
    """The logged statistics of one training batch: ``disc_loss``, ``bce``, ``d_ref``,
    ``d_policy``, ``d_<level>_ref``/``_policy`` and ``accuracy`` (D > 0.5 on reference, < 0.5 on policy)."""
    stats = {
        "disc_loss": float(total.detach()),
        "bce": float(bce.detach()),
        "d_ref": float(ref_out["d"].mean()),
        "d_policy": float(pol_out["d"].mean()),
    }
    for name in level_names:
        stats[f"d_{name}_ref"] = float(ref_out[f"d/{name}"].mean())
        stats[f"d_{name}_policy"] = float(pol_out[f"d/{name}"].mean())
    correct = (ref_out["d"] > 0.5).sum() + (pol_out["d"] < 0.5).sum()
    stats["accuracy"] = float(correct) / (ref_out["d"].numel() + pol_out["d"].numel())
    return stats


class LocalDiscriminator(MLPDiscriminator):
    """The local discriminator ``D_L``: an MLP over one frame's features (``FRAME_FEATURE_SIZE`` inputs)."""

    def __init__(self, hidden_sizes: Sequence[int] = (1024, 1024), activation: type[nn.Module] = nn.ReLU) -> None:
        super().__init__(FRAME_FEATURE_SIZE, hidden_sizes, activation)


class GlobalDiscriminator(MLPDiscriminator):
    """The global discriminator ``D_G``: an MLP over ``window`` frames' features, flattened.

    :param window: frames per window.
    """

    def __init__(
        self, window: int, hidden_sizes: Sequence[int] = (1024, 1024), activation: type[nn.Module] = nn.ReLU
    ) -> None:
        if window < 1:
            raise ValueError(f"window: expected at least 1 frame, got {window}")
        super().__init__(window * FRAME_FEATURE_SIZE, hidden_sizes, activation)
        self.window = window


class TempoDiscriminator(nn.Module):
    """A hierarchy of discriminators over nested windows ending at the scored frame.

    Level ``i`` scores the LAST ``windows[i]`` frames of a state window; the combined output
    is ``D = sum_i weights[i] * sigmoid(logit_i)`` in [0, 1]. Level names: ``"local"`` for a
    window of 1, ``"global"`` for the largest window, ``"amp"`` for AMP's single transition
    level (``windows == (2,)``), ``"w<n>"`` for any other level.

    The loss (:meth:`loss`) is BCE on the combined ``D`` (paper eq. 3) plus optional AMP-style
    regularisers, all off by default as in the paper: a gradient penalty on reference
    samples, a logit-layer L2 penalty and an L2 weight decay on every linear weight. Since the
    weight decay is part of the loss, train with a plain optimizer (e.g. ``Adam``).

    **Level weights** (``weighting``; :meth:`current_weights` gives them, :meth:`loss` reports
    them as ``weight_<name>``, ``state_dict`` carries them). With ``L`` levels, prior weights
    ``p`` (``weights``), floor ``f`` and temperature ``tau``, both adaptive schemes use

    ``lambda = f + (1 - L f) * softmax(log p + s / tau)``

    so every level keeps at least ``f``, equal scores ``s`` give the prior (``f + (1 - L f) p``,
    exactly ``p`` when it is uniform or ``f = 0``), and a level with prior 0 keeps only ``f``.

    * ``"fixed"`` (default, the paper): ``lambda = weights``, constant.
    * ``"separation"``: ``s_i`` is an exponential moving average (momentum
      ``weight_momentum``, bias-corrected like Adam's moments) of level ``i``'s separation
      ``mean d_i(ref) - mean d_i(policy)`` in [-1, 1], measured on every training batch. The
      rationale: the style reward is ``D``, so the weights decide what the policy is paid
      for; paying it mostly on the time scales where it is still unlike the reference
      (large separation) and little on those it already matches (separation near 0) pushes
      it where it is wrong, while a match at one scale is kept by the floor. Edge cases: at
      the start (no batch yet) and whenever all levels separate alike, the weights are the
      prior; a level whose separation is negative (it prefers the policy: a level that lags or
      overfits) falls towards the floor; one level always has weight 1. A level with more
      weight also gets a larger share of the BCE gradient (``d BCE / d logit_i`` scales with
      ``lambda_i``), a discriminator-side rich-get-richer effect that the floor and the
      temperature bound; on the policy side the feedback is negative (a level it learns to
      match loses its weight). Updates happen in :meth:`loss` while training (module in
      train mode and gradients enabled, i.e. not in ``score`` or under ``torch.no_grad``),
      or explicitly with :meth:`update_level_weights`.
    * ``"learned"``: ``s = weight_scores``, a parameter (initially 0, so the prior) trained by
      the optimizer with the rest of the discriminator on the BCE of the combined ``D``: the
      mixture moves towards the levels that separate best (the most informative ones).
      Dividing by ``tau`` makes Adam move the logits ``1 / tau`` times faster than a plain
      parameter.

    :param windows: frames per level, each at least 1, all different.
    :param weights: level weights ``lambda_i``, non-negative, summing to 1 (the prior of the
        adaptive weightings).
    :param hidden_sizes: hidden layer widths of every level's MLP.
    :param grad_penalty: weight of ``mean ||d logit_i / d x_i||^2`` on reference samples,
        ``x_i`` the normalised input of level ``i``, summed over levels.
    :param logit_reg: weight of the squared L2 norm of every level's logit-layer weights.
    :param weight_decay: weight of the squared L2 norm of every linear weight matrix.
    :param weighting: ``"fixed"``, ``"separation"`` or ``"learned"`` (:data:`LEVEL_WEIGHTINGS`).
    :param weight_temperature: ``tau`` of the adaptive weightings (> 0; smaller is sharper).
    :param weight_floor: ``f``, the least weight of any level under an adaptive weighting
        (``0 <= f``, ``L f < 1``).
    :param weight_momentum: EMA momentum of the separations (``"separation"``), in [0, 1).
    """

    def __init__(
        self,
        windows: Sequence[int] = (1, 30),
        weights: Sequence[float] = (0.5, 0.5),
        hidden_sizes: Sequence[int] = (1024, 1024),
        grad_penalty: float = 0.0,
        logit_reg: float = 0.0,
        weight_decay: float = 0.0,
        weighting: str = "fixed",
        weight_temperature: float = 0.25,
        weight_floor: float = 0.05,
        weight_momentum: float = 0.9,
    ) -> None:
        super().__init__()
        windows = tuple(int(w) for w in windows)
        weights = tuple(float(lam) for lam in weights)
        if len(windows) == 0 or any(w < 1 for w in windows):
            raise ValueError(f"windows: expected one or more windows of at least 1 frame, got {windows}")
        if len(set(windows)) != len(windows):
            raise ValueError(f"windows: expected different windows per level, got {windows}")
        if len(weights) != len(windows):
            raise ValueError(f"weights: expected one weight per window ({len(windows)}), got {weights}")
        if any(not math.isfinite(lam) or lam < 0 for lam in weights) or abs(sum(weights) - 1.0) > 1e-6:
            raise ValueError(f"weights: expected non-negative level weights summing to 1, got {weights}")
        check_regularisers(grad_penalty=grad_penalty, logit_reg=logit_reg, weight_decay=weight_decay)
        if weighting not in LEVEL_WEIGHTINGS:
            raise ValueError(f"weighting: expected one of {LEVEL_WEIGHTINGS}, got {weighting!r}")
        if not (math.isfinite(weight_temperature) and weight_temperature > 0):
            raise ValueError(f"weight_temperature: expected a positive number, got {weight_temperature!r}")
        if not (math.isfinite(weight_floor) and weight_floor >= 0 and len(windows) * weight_floor < 1):
            raise ValueError(
                f"weight_floor: expected 0 <= floor < 1 / levels = {1 / len(windows):.4g}, got {weight_floor!r}"
            )
        if not (math.isfinite(weight_momentum) and 0 <= weight_momentum < 1):
            raise ValueError(f"weight_momentum: expected a value in [0, 1), got {weight_momentum!r}")
        self.windows: tuple[int, ...] = windows
        self.weights: tuple[float, ...] = weights
        self.hidden_sizes: tuple[int, ...] = tuple(int(h) for h in hidden_sizes)
        self.grad_penalty = float(grad_penalty)
        self.logit_reg = float(logit_reg)
        self.weight_decay = float(weight_decay)
        self.weighting: str = weighting
        self.weight_temperature = float(weight_temperature)
        self.weight_floor = float(weight_floor)
        self.weight_momentum = float(weight_momentum)
        self.max_window: int = max(windows)
        self.level_names: list[str] = [self._level_name(w) for w in windows]
        self.normalizers = nn.ModuleDict(
            {name: RunningNormalizer(w * FRAME_FEATURE_SIZE) for name, w in zip(self.level_names, windows)}
        )
        self.nets = nn.ModuleDict(
            {
                name: LocalDiscriminator(self.hidden_sizes) if w == 1 else GlobalDiscriminator(w, self.hidden_sizes)
                for name, w in zip(self.level_names, windows)
            }
        )
        self.register_buffer("_log_weights", torch.log(torch.tensor(weights, dtype=torch.float32)), persistent=False)
        # Adaptive weightings keep their state in state_dict; "fixed" adds nothing (old checkpoints still load).
        if weighting == "separation":
            self.register_buffer("separation_ema", torch.zeros(len(windows), dtype=torch.float64))
            self.register_buffer("separation_updates", torch.zeros((), dtype=torch.float64))
            self.register_buffer("level_weights", self._mix(torch.zeros(len(windows))).float())
        elif weighting == "learned":
            self.weight_scores = nn.Parameter(torch.zeros(len(windows)))

    # ------------------------------------------------------------------ construction
    @classmethod
    def tempo(cls, window: int, weights: Sequence[float] = (0.5, 0.5), **kwargs) -> "TempoDiscriminator":
        """Tempo-Match's pair: a local level (1 frame) and a global level (``window`` frames)."""
        if window < 2:
            raise ValueError(f"window: the global level needs at least 2 frames, got {window}")
        return cls(windows=(1, window), weights=weights, **kwargs)

    @classmethod
    def amp(cls, **kwargs) -> "TempoDiscriminator":
        """The AMP baseline: one discriminator on the transition ``(m_t, m_t+1)`` (window 2, weight 1)."""
        return cls(windows=(2,), weights=(1.0,), **kwargs)

    def config(self) -> dict:
        """Return the constructor keyword arguments, so that ``TempoDiscriminator(**d.config())`` is a twin."""
        return {
            "windows": list(self.windows),
            "weights": list(self.weights),
            "hidden_sizes": list(self.hidden_sizes),
            "grad_penalty": self.grad_penalty,
            "logit_reg": self.logit_reg,
            "weight_decay": self.weight_decay,
            "weighting": self.weighting,
            "weight_temperature": self.weight_temperature,
            "weight_floor": self.weight_floor,
            "weight_momentum": self.weight_momentum,
        }

    def _level_name(self, window: int) -> str:
        if self.windows == (2,):
            return "amp"
        if window == 1:
            return "local"
        if window == self.max_window:
            return "global"
        return f"w{window}"

    @property
    def device(self) -> torch.device:
        return self._log_weights.device

    # ------------------------------------------------------------------ level weights
    def _mix(self, scores: torch.Tensor) -> torch.Tensor:
        """``f + (1 - L f) * softmax(log p + scores / tau)`` (see the class docstring)."""
        logits = self._log_weights.to(scores) + scores / self.weight_temperature
        spread = 1.0 - len(self.windows) * self.weight_floor
        return self.weight_floor + spread * torch.softmax(logits, dim=-1)

    def _weight_tensor(self) -> torch.Tensor:
        """The current level weights ``(L,)`` (differentiable for ``"learned"``)."""
        if self.weighting == "separation":
            return self.level_weights
        if self.weighting == "learned":
            return self._mix(self.weight_scores)
        return self._log_weights.exp()

    def _log_weight_tensor(self) -> torch.Tensor:
        if self.weighting == "fixed":
            return self._log_weights  # exact, -inf for a zero weight
        if self.weighting == "learned" and self.weight_floor == 0:
            return torch.log_softmax(self._log_weights + self.weight_scores / self.weight_temperature, dim=-1)
        return torch.log(self._weight_tensor())

    def current_weights(self) -> tuple[float, ...]:
        """Return the level weights ``lambda_i`` in use now, in :attr:`level_names` order (they sum to 1)."""
        with torch.no_grad():
            return tuple(float(w) for w in self._weight_tensor().detach().cpu())

    @torch.no_grad()
    def update_level_weights(self, separations: Sequence[float] | torch.Tensor) -> tuple[float, ...]:
        """Feed one batch's per-level separations ``mean d_i(ref) - mean d_i(policy)`` (``"separation"`` only).

        :meth:`loss` calls this on every training batch; call it yourself to drive the
        weights from other measurements. Returns :meth:`current_weights`.

        :param separations: one value per level, in :attr:`level_names` order.
        """
        if self.weighting != "separation":
            raise ValueError(f"weighting: update_level_weights needs weighting='separation', this one is {self.weighting!r}")
        gaps = torch.as_tensor(separations, dtype=torch.float64).reshape(-1).to(self.separation_ema.device)
        if gaps.shape != (len(self.windows),) or not torch.isfinite(gaps).all():
            raise ValueError(f"separations: expected {len(self.windows)} finite values, got {separations!r}")
        momentum = self.weight_momentum
        self.separation_ema.mul_(momentum).add_((1.0 - momentum) * gaps)
        self.separation_updates.add_(1.0)
        corrected = self.separation_ema / (1.0 - momentum ** float(self.separation_updates))
        self.level_weights.copy_(self._mix(corrected.float()))
        return self.current_weights()

    # ------------------------------------------------------------------ inference
    def _check_states(self, states: np.ndarray | torch.Tensor, name: str) -> torch.Tensor:
        x = as_state_tensor(states, name)
        if x.ndim != 3 or x.shape[1] < self.max_window:
            raise ValueError(
                f"{name}: expected shape (batch, {self.max_window}, 125) (at least max_window frames), "
                f"got {tuple(x.shape)}"
            )
        return x.to(self.device, torch.float32)

    def level_inputs(self, states: torch.Tensor) -> dict[str, torch.Tensor]:
        """Return every level's normalised input ``(B, w_i * F)`` for windows ``(B, >= max_window, 125)``."""
        x = self._check_states(states, "states")
        return {
            name: self.normalizers[name](window_features(x[:, x.shape[1] - w :]))
            for name, w in zip(self.level_names, self.windows)
        }

    def _outputs(self, logits: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        out: dict[str, torch.Tensor] = {}
        combined = 0.0
        weights = self.weights if self.weighting == "fixed" else self._weight_tensor().unbind(0)
        for name, lam in zip(self.level_names, weights):
            d_level = torch.sigmoid(logits[name])
            out[f"logits/{name}"] = logits[name]
            out[f"d/{name}"] = d_level
            combined = combined + lam * d_level
        out["d"] = combined
        return out

    def forward(self, states: np.ndarray | torch.Tensor) -> dict[str, torch.Tensor]:
        """Score windows whose LAST row is the frame being scored.

        :param states: ``(B, max_window, 125)`` state windows (longer windows are cut to
            their last ``max_window`` frames).
        :return: ``"logits/<name>"`` and ``"d/<name>"`` (``sigmoid``) per level, and ``"d"``,
            the combined ``sum_i lambda_i d_i``; each ``(B,)``.
        """
        inputs = self.level_inputs(states)
        # float32 logits: under bfloat16 autocast the sigmoid and the weighted sum keep full precision
        return self._outputs({name: self.nets[name](inputs[name]).float() for name in self.level_names})

    @torch.no_grad()
    def score(
        self, states: np.ndarray | torch.Tensor, batch_size: int = 4096, dtype: str = "float32"
    ) -> dict[str, np.ndarray]:
        """:meth:`forward` without gradients, in chunks of ``batch_size``; numpy float32 outputs.

        :param dtype: ``"float32"`` (exact) or ``"bfloat16"``: the MLPs run on bfloat16 copies
            of their weights (features, normalisation, sigmoid and the weighted sum stay
            float32), as ``torch.autocast`` would compute them. On CPUs with AMX/AVX-512
            BF16, and on GPUs, that is several times faster; D moves by about 1e-3. The
            copies are made again only after the weights change. ``"auto"``: bfloat16 where
            this device has it in hardware, else float32 (:func:`resolve_score_dtype`).
        """
        dtype = scoring_setup(batch_size, dtype, self.device)
        x = as_state_tensor(states)
        if x.shape[0] == 0:
            self._check_states(x, "states")
        chunks = (self.level_inputs(x[start : start + batch_size]) for start in range(0, x.shape[0], batch_size))
        return self._score_inputs(chunks, dtype)

    @torch.no_grad()
    def score_sequence(
        self,
        states: np.ndarray | torch.Tensor,
        ends: np.ndarray | Sequence[int],
        batch_size: int = 4096,
        dtype: str = "float32",
    ) -> dict[str, np.ndarray]:
        """Score the windows of one state sequence that end at frames ``ends``.

        The same as ``score(np.stack([states[e - max_window + 1 : e + 1] for e in ends]))``
        (to float rounding), but each frame's features are computed once
        (:class:`~sb3_tempo.features.SequenceFeatures`) rather than once per window it is in:
        how a rollout, which scores a window ending at every step, is scored.

        :param states: ``(T, 125)`` state rows in time order.
        :param ends: the scored frames, each in ``[max_window - 1, T - 1]``.
        :param batch_size: windows per network call.
        :param dtype: as :meth:`score`.
        """
        dtype = scoring_setup(batch_size, dtype, self.device)
        sequence, ends = sequence_to_score(states, ends, self.max_window, self.device)
        chunks = (
            {
                name: self.normalizers[name](sequence.windows(ends[start : start + batch_size], w))
                for name, w in zip(self.level_names, self.windows)
            }
            for start in range(0, len(ends), batch_size)
        )
        return self._score_inputs(chunks, dtype)

    def _score_inputs(self, chunks: Iterable[dict[str, torch.Tensor]], dtype: str) -> dict[str, np.ndarray]:
        """Outputs of normalised level inputs, chunk after chunk, concatenated as numpy float32."""
        nets, cast = scoring_nets(self, dtype)
        outputs = [
            self._outputs({name: nets[name](value.to(cast)).float() for name, value in inputs.items()})
            for inputs in chunks
        ]
        return concatenate_scores(outputs, self.level_names)

    def __getstate__(self) -> dict:
        return without_bfloat16_cache(super().__getstate__() if hasattr(super(), "__getstate__") else self.__dict__)

    @torch.no_grad()
    def update_normalizers(self, states: np.ndarray | torch.Tensor, *more_states: np.ndarray | torch.Tensor) -> None:
        """Fit every level's running mean/std on windows ``(B, >= max_window, 125)``.

        Pass reference and policy windows (as one batch or as separate arguments) so that
        the statistics cover both.
        """
        for batch in (states, *more_states):
            x = self._check_states(batch, "states")
            for name, w in zip(self.level_names, self.windows):
                self.normalizers[name].update(window_features(x[:, x.shape[1] - w :]))

    # ------------------------------------------------------------------ training
    def loss(
        self,
        ref_states: np.ndarray | torch.Tensor,
        policy_states: np.ndarray | torch.Tensor,
        update_weights: bool | None = None,
    ) -> tuple[torch.Tensor, dict[str, float]]:
        """Return the discriminator loss and statistics for one batch of each kind.

        BCE on the combined ``D``: ``-mean log D(ref) - mean log(1 - D(policy))``, computed
        exactly from the logits with ``log D = logsumexp_i(log lambda_i + logsigmoid(l_i))``
        and ``log(1 - D) = logsumexp_i(log lambda_i + logsigmoid(-l_i))`` (no clamping needed).

        :param ref_states: ``(B_ref, max_window, 125)`` reference windows (target 1).
        :param policy_states: ``(B_pol, max_window, 125)`` policy windows (target 0).
        :param update_weights: feed this batch's separations to the ``"separation"`` weights;
            default: when training (train mode and gradients enabled). The loss itself uses
            the weights from before the update.
        :return: the scalar loss (BCE plus the enabled regularisers) and floats: ``disc_loss``,
            ``bce``, ``d_ref``, ``d_policy``, ``d_<name>_ref``, ``d_<name>_policy``,
            ``weight_<name>`` (the level weights after this call), ``accuracy``, and
            ``grad_penalty`` / ``logit_reg`` / ``weight_decay`` when enabled.
        """
        ref = self._check_states(ref_states, "ref_states")
        pol = self._check_states(policy_states, "policy_states")
        # One pass over reference and policy together: half the matrix calls of two passes,
        # and no accumulation of two weight gradients.
        n_ref = ref.shape[0]
        inputs = self.level_inputs(torch.cat([ref, pol.to(ref.dtype)]))
        if self.grad_penalty > 0:
            inputs = {name: x.detach().requires_grad_(True) for name, x in inputs.items()}
        logits = {name: self.nets[name](inputs[name]) for name in self.level_names}
        ref_logits = {name: value[:n_ref] for name, value in logits.items()}
        pol_logits = {name: value[n_ref:] for name, value in logits.items()}

        log_d_ref = self._log_combined(ref_logits, sign=1.0)
        log_not_d_pol = self._log_combined(pol_logits, sign=-1.0)
        bce = -log_d_ref.mean() - log_not_d_pol.mean()
        total = bce
        stats: dict[str, float] = {}

        if self.grad_penalty > 0:
            grads = torch.autograd.grad(
                [ref_logits[name].sum() for name in self.level_names],
                [inputs[name] for name in self.level_names],
                create_graph=True,
            )  # rows are independent: the policy rows' gradients are zero and are left out
            penalty = sum(g[:n_ref].square().sum(dim=-1).mean() for g in grads)
            total = total + self.grad_penalty * penalty
            stats["grad_penalty"] = float(penalty.detach())
        total = total + regularisation(self.nets.values(), self.logit_reg, self.weight_decay, stats)
        with torch.no_grad():
            ref_out = self._outputs({k: v.detach() for k, v in ref_logits.items()})
            pol_out = self._outputs({k: v.detach() for k, v in pol_logits.items()})
        stats.update(batch_stats(ref_out, pol_out, self.level_names, total, bce))
        if update_weights is None:
            update_weights = self.training and torch.is_grad_enabled()
        if update_weights and self.weighting == "separation":
            self.update_level_weights([stats[f"d_{n}_ref"] - stats[f"d_{n}_policy"] for n in self.level_names])
        for name, lam in zip(self.level_names, self.current_weights()):
            stats[f"weight_{name}"] = lam
        return total, stats

    def _log_combined(self, logits: dict[str, torch.Tensor], sign: float) -> torch.Tensor:
        return log_combined(logits, self.level_names, self._log_weight_tensor(), sign)
