"""The paper's five Tempo-Match configurations and its PPO settings, as data.

=========  ===================================================================  ==============
name       discriminator                                                        weights (L, G)
=========  ===================================================================  ==============
``run0``   baseline AMP (one discriminator, no hierarchy)                       --
``run1``   Tempo-Match, fixed 30-frame global window                            0.5 / 0.5
``run2``   Tempo-Match, fixed 30-frame global window, changed weights           0.7 / 0.3
``run3``   Tempo-Match, fixed 60-frame global window                            0.5 / 0.5
``run4``   Tempo-Match, adaptive window by motion type (60 walk/45 jog/30 run)  0.5 / 0.5
=========  ===================================================================  ==============

``run2``: the paper's Run 2 is the 30-frame hierarchy of Run 1 with the level weights
changed; it is stored here as a fixed 30-frame window with local 0.7 / global 0.3.
"""

from __future__ import annotations

import dataclasses
from typing import Any, Literal, Union

from sb3_tempo.discriminators import (
    SCORE_DTYPES,
    STYLE_REWARD_TRANSFORMS,
    WINDOWS_BY_MOTION,
    TempoDiscriminator,
    window_for_motion,
)

#: Adaptive global windows (frames at the control rate) by motion type: 60 walk, 45 jog, 30 run.
ADAPTIVE_WINDOWS: dict[str, int] = WINDOWS_BY_MOTION

REWARD_TRANSFORMS: tuple[str, ...] = STYLE_REWARD_TRANSFORMS

WindowSpec = Union[int, Literal["adaptive"], None]


@dataclasses.dataclass(frozen=True)
class TempoConfig:
    """One Tempo-Match (or baseline AMP) configuration.

    :param name: a label, e.g. ``"run4"``.
    :param window: global window in frames: an int, ``"adaptive"`` (by motion type, see
        :data:`ADAPTIVE_WINDOWS`), or ``None`` for the baseline AMP discriminator.
    :param weights: (local, global) weights of the combined ``D = w_L·D_L + w_G·D_G``, summing
        to 1 (unused by baseline AMP).
    :param baseline_amp: use one AMP discriminator instead of the local/global hierarchy.
    :param hidden_sizes: hidden layer sizes of each discriminator MLP.
    :param disc_lr: discriminator Adam learning rate.
    :param disc_batch_size: reference and policy windows per discriminator update (each).
    :param disc_updates: discriminator updates after each rollout (on-policy) or per
        ``disc_train_freq`` steps (off-policy). The paper gives no count; 10 keeps the
        discriminator's cost below the rollout's at ``n_steps >= 1024`` on a CPU.
    :param replay_capacity: policy frames kept in the replay buffer.
    :param warm_start: policy frames needed before the discriminator trains.
    :param reward_transform: how a D probability becomes a reward: ``"d"`` (the paper: the
        reward is D itself), ``"neg_log"`` (``-log(1 - D)``) or ``"lsgan"``.
    :param task_weight: weight of the environment's own reward.
    :param style_weight: weight of the style reward.
    :param grad_penalty: gradient penalty on reference samples (0 = off, as in the paper).
    :param logit_reg: logit regularisation of the output layers (0 = off).
    :param weight_decay: discriminator weight decay (0 = off).
    :param score_dtype: precision of the batched rollout scoring: ``"float32"`` (exact) or
        ``"bfloat16"`` (matrix products under ``torch.autocast``; several times faster on
        CPUs with AMX/AVX-512 BF16 and on GPUs, D within ~1e-3). The per-step path always
        scores in float32: at batch 1 autocast only adds casts.
    """

    name: str
    window: WindowSpec = "adaptive"
    weights: tuple[float, float] = (0.5, 0.5)
    baseline_amp: bool = False
    hidden_sizes: tuple[int, ...] = (1024, 1024)
    disc_lr: float = 1e-3
    disc_batch_size: int = 32
    disc_updates: int = 10
    replay_capacity: int = 100_000
    warm_start: int = 300
    reward_transform: str = "d"
    task_weight: float = 0.0
    style_weight: float = 1.0
    grad_penalty: float = 0.0
    logit_reg: float = 0.0
    weight_decay: float = 0.0
    score_dtype: str = "float32"

    def __post_init__(self) -> None:
        if self.baseline_amp != (self.window is None):
            raise ValueError(
                f"{self.name}: window must be None exactly when baseline_amp is True "
                f"(got window={self.window!r}, baseline_amp={self.baseline_amp})"
            )
        if self.window is not None and self.window != "adaptive":
            if isinstance(self.window, bool) or not isinstance(self.window, int) or self.window < 1:
                raise ValueError(f"{self.name}: window: expected a positive int, 'adaptive' or None, got {self.window!r}")
        weights = tuple(float(w) for w in self.weights)
        if len(weights) != 2 or min(weights) < 0 or abs(sum(weights) - 1.0) > 1e-6:
            raise ValueError(
                f"{self.name}: weights: expected two non-negative (local, global) weights summing to 1, got {self.weights!r}"
            )
        object.__setattr__(self, "weights", weights)
        object.__setattr__(self, "hidden_sizes", tuple(int(h) for h in self.hidden_sizes))
        if self.reward_transform not in REWARD_TRANSFORMS:
            raise ValueError(
                f"{self.name}: reward_transform: expected one of {', '.join(REWARD_TRANSFORMS)}, got {self.reward_transform!r}"
            )
        if self.score_dtype not in SCORE_DTYPES:
            raise ValueError(
                f"{self.name}: score_dtype: expected one of {', '.join(SCORE_DTYPES)}, got {self.score_dtype!r}"
            )
        for field in ("disc_batch_size", "replay_capacity"):
            if int(getattr(self, field)) < 1:
                raise ValueError(f"{self.name}: {field}: expected a positive int, got {getattr(self, field)!r}")
        for field in ("disc_updates", "warm_start"):
            if int(getattr(self, field)) < 0:
                raise ValueError(f"{self.name}: {field}: expected a non-negative int, got {getattr(self, field)!r}")

    def window_for(self, motion_type: str) -> int | None:
        """Return the global window (frames) for ``motion_type``, or ``None`` for baseline AMP."""
        if self.window is None:
            return None
        if self.window == "adaptive":
            try:
                return window_for_motion(motion_type)
            except ValueError as exc:
                raise ValueError(f"{self.name} (window='adaptive'): {exc}") from None
        return int(self.window)

    def build_discriminator(self, motion_type: str) -> TempoDiscriminator:
        """Return a fresh (untrained) discriminator for ``motion_type``."""
        common: dict[str, Any] = dict(
            hidden_sizes=self.hidden_sizes,
            grad_penalty=self.grad_penalty,
            logit_reg=self.logit_reg,
            weight_decay=self.weight_decay,
        )
        if self.baseline_amp:
            return TempoDiscriminator.amp(**common)
        return TempoDiscriminator.tempo(self.window_for(motion_type), self.weights, **common)

    def replace(self, **changes: Any) -> "TempoConfig":
        """Return a copy with ``changes`` applied (e.g. smaller ``hidden_sizes`` for tests)."""
        return dataclasses.replace(self, **changes)

    def to_dict(self) -> dict[str, Any]:
        """Return the fields as plain Python values (for checkpoints and logs)."""
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> "TempoConfig":
        """Inverse of :meth:`to_dict`; unknown fields raise a ``ValueError`` naming them."""
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(data) - known)
        if unknown:
            raise ValueError(f"TempoConfig: unknown field(s) {', '.join(unknown)}")
        values = dict(data)
        for key in ("weights", "hidden_sizes"):
            if key in values:
                values[key] = tuple(values[key])
        return cls(**values)


CONFIGS: dict[str, TempoConfig] = {
    "run0": TempoConfig(name="run0", window=None, baseline_amp=True),
    "run1": TempoConfig(name="run1", window=30, weights=(0.5, 0.5)),
    "run2": TempoConfig(name="run2", window=30, weights=(0.7, 0.3)),
    "run3": TempoConfig(name="run3", window=60, weights=(0.5, 0.5)),
    "run4": TempoConfig(name="run4", window="adaptive", weights=(0.5, 0.5)),
}


def get_config(config: str | TempoConfig) -> TempoConfig:
    """Return the configuration named ``config`` (``"run0"`` ... ``"run4"``); a config passes through."""
    if isinstance(config, TempoConfig):
        return config
    if config not in CONFIGS:
        raise ValueError(f"config: unknown Tempo-Match configuration {config!r}; expected one of {', '.join(CONFIGS)}")
    return CONFIGS[config]


@dataclasses.dataclass(frozen=True)
class PaperPPOSettings:
    """The paper's PPO settings, shared by the five configurations.

    :param clip_range: PPO clip range.
    :param actor_lr: actor (policy) learning rate.
    :param critic_lr: critic (value) learning rate.
    :param batch_size: PPO minibatch size.
    :param total_timesteps: environment steps per configuration.
    :param log_interval: metrics are recorded every this many environment steps.
    """

    clip_range: float = 0.2
    actor_lr: float = 2e-4
    critic_lr: float = 1e-3
    batch_size: int = 32
    total_timesteps: int = 10_000
    log_interval: int = 100

    def ppo_kwargs(self) -> dict[str, Any]:
        """Keyword arguments for :class:`sb3_tempo.ppo.TempoPPO`."""
        return dict(
            clip_range=self.clip_range,
            actor_lr=self.actor_lr,
            critic_lr=self.critic_lr,
            batch_size=self.batch_size,
        )


PAPER_PPO = PaperPPOSettings()
