"""The paper's five Tempo-Match configurations and its PPO settings, as data.

This module imports nothing from the package: :func:`sb3_tempo.discriminators.build_discriminator`
turns a :class:`TempoConfig`, clips and a control rate into a discriminator.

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

Beyond the paper (:data:`BEYOND_PAPER_CONFIGS`; :func:`get_config` knows them too):

=========================  ===========================================================  ==================
name                       discriminator                                                weights
=========================  ===========================================================  ==================
``run5_auto``              local + global, the window spans one cycle measured from     0.5 / 0.5
                           the clip (:func:`sb3_tempo.motion.periodicity.auto_window`)
``run6_multiscale``        four levels over 1, 15, 30, 60 frames                        0.25 each, fixed
``run7_adaptive_weights``  run6's four levels, weights following each level's           ``"separation"``
                           separation of reference and policy
=========================  ===========================================================  ==================
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any, Literal, Sequence, Union

#: Adaptive global windows (frames at the control rate) by motion type: 60 walk, 45 jog, 30 run.
ADAPTIVE_WINDOWS: dict[str, int] = {"walk": 60, "jog": 45, "run": 30}
#: How a discriminator sets its level weights (see :class:`~sb3_tempo.discriminators.TempoDiscriminator`).
LEVEL_WEIGHTINGS: tuple[str, ...] = ("fixed", "separation", "learned")
#: Precisions the batched rollout scoring can run in (``"auto"``: bfloat16 where the hardware has it).
SCORE_DTYPES: tuple[str, ...] = ("auto", "float32", "bfloat16")
#: Discriminator objectives: ``"bce"`` (the paper; D is a probability) or ``"lsgan"`` (AMP's
#: least squares on the raw output towards +1 reference / -1 policy).
OBJECTIVES: tuple[str, ...] = ("bce", "lsgan")
#: Style rewards: ``"d"`` (the paper: D), ``"neg_log"`` (-log(max(1 - D, 1e-4))), ``"quadratic"``
#: (1 - (1 - D)^2, called "lsgan" before 0.2) for the BCE objective; ``"lsgan"`` (AMP's
#: max(0, 1 - 0.25 (d - 1)^2) on the raw output) for the LSGAN objective.
REWARD_TRANSFORMS: tuple[str, ...] = ("d", "neg_log", "quadratic", "lsgan")
#: Symbolic windows resolved per clip by the builder: by motion type, or one measured cycle.
SYMBOLIC_WINDOWS: tuple[str, ...] = ("adaptive", "auto")

WindowSpec = Union[int, Literal["adaptive", "auto"]]


def window_for_motion(motion_type: str) -> int:
    """Return Tempo-Match's adaptive global window (frames) for a motion type: 60 walk, 45 jog, 30 run.

    :param motion_type: one of :data:`ADAPTIVE_WINDOWS`' keys.
    """
    try:
        return ADAPTIVE_WINDOWS[motion_type]
    except KeyError:
        known = ", ".join(f"{name!r}" for name in ADAPTIVE_WINDOWS)
        raise ValueError(
            f"motion_type: no adaptive window for motion type {motion_type!r}; known: {known}. Set the clip's "
            "motion type (`sb3-tempo retarget --motion-type walk|jog|run`, or MotionClip.motion_type), "
            "or use window='auto' (one measured cycle) or a number of frames"
        ) from None


@dataclasses.dataclass(frozen=True)
class LevelSpec:
    """One level of a discriminator hierarchy: the frames it judges and its weight in ``D``.

    :param window: frames judged (the last ``window`` frames ending at the scored one): an int
        (1 is the local level), ``"adaptive"`` (by the clip's motion type, :data:`ADAPTIVE_WINDOWS`)
        or ``"auto"`` (cycles measured from the clip, ``TempoConfig.auto_cycles``).
    :param weight: the level's weight ``lambda`` in ``D = sum lambda_i D_i`` (the prior of an
        adaptive weighting).
    """

    window: WindowSpec
    weight: float

    def __post_init__(self) -> None:
        window = self.window
        if isinstance(window, str):
            if window not in SYMBOLIC_WINDOWS:
                raise ValueError(f"window: expected a positive int, 'adaptive' or 'auto', got {window!r}")
        elif isinstance(window, bool) or int(window) != window or window < 1:
            raise ValueError(f"window: expected a positive int, 'adaptive' or 'auto', got {window!r}")
        else:
            object.__setattr__(self, "window", int(window))
        weight = float(self.weight)
        if not (math.isfinite(weight) and weight >= 0):
            raise ValueError(f"weight: expected a non-negative number, got {self.weight!r}")
        object.__setattr__(self, "weight", weight)


def _levels(windows: Sequence[WindowSpec], weights: Sequence[float]) -> tuple[LevelSpec, ...]:
    if len(windows) != len(weights):
        raise ValueError(f"weights: expected one weight per level ({len(windows)}), got {tuple(weights)!r}")
    return tuple(LevelSpec(w, lam) for w, lam in zip(windows, weights))


@dataclasses.dataclass(frozen=True)
class TempoConfig:
    """One Tempo-Match (or baseline AMP) configuration: plain data, turned into objects by
    :func:`sb3_tempo.discriminators.build_discriminator`.

    Build one with :meth:`hierarchy` (local + global), :meth:`amp` (baseline AMP),
    :meth:`multiscale` (any levels) or ``levels=`` directly; :func:`get_config` returns the
    named ones.

    :param name: a label, e.g. ``"run4"``.
    :param levels: the hierarchy's levels (:class:`LevelSpec`), windows increasing; a symbolic
        window (``"adaptive"``/``"auto"``) only on the last. One level of window 2 is AMP's
        transition discriminator.
    :param objective: ``"bce"`` (the paper) or ``"lsgan"`` (AMP's least squares; needs
        ``reward_transform="lsgan"``), see :data:`OBJECTIVES`.
    :param weighting: level weights ``"fixed"``, ``"separation"`` or ``"learned"``.
    :param weight_temperature: softmax temperature of the adaptive weightings.
    :param weight_floor: least weight of any level under an adaptive weighting.
    :param weight_momentum: EMA momentum of the ``"separation"`` weighting.
    :param auto_cycles: cycles spanned by an ``"auto"`` window.
    :param hidden_sizes: hidden layer sizes of each discriminator MLP.
    :param disc_lr: discriminator Adam learning rate.
    :param disc_batch_size: reference and policy windows per discriminator update (each).
    :param disc_updates: discriminator updates after each rollout (on-policy) or per
        ``disc_train_freq`` steps (off-policy).
    :param replay_capacity: policy frames kept in the replay buffer.
    :param warm_start: policy frames needed before the discriminator trains.
    :param reward_transform: how D becomes a style reward, see :data:`REWARD_TRANSFORMS`.
    :param task_weight: weight of the environment's own reward.
    :param style_weight: weight (scale) of the style reward.
    :param grad_penalty: gradient penalty on reference samples (0 = off, as in the paper).
    :param grad_penalty_every: compute the gradient penalty on every k-th update only, weighted
        by k (lazy regularisation: the same penalty on average at about 1/k of its cost).
    :param logit_reg: logit regularisation of the output layers (0 = off).
    :param weight_decay: discriminator weight decay (0 = off).
    :param score_dtype: precision of the batched rollout scoring (:data:`SCORE_DTYPES`):
        ``"auto"`` (bfloat16 where the scoring device multiplies it in hardware, else
        float32), ``"float32"`` (bit-reproducible) or ``"bfloat16"``. Per-step scoring always
        runs in float32.
    :param disc_train_dtype: precision of the discriminator's updates (:data:`SCORE_DTYPES`):
        ``"float32"``, ``"bfloat16"`` (``torch.autocast``: matrix products in bfloat16, weights,
        optimiser and normalisers in float32) or ``"auto"`` (bfloat16 where the device
        multiplies it in hardware).
    """

    name: str = "custom"
    levels: tuple[LevelSpec, ...] = (LevelSpec(1, 0.5), LevelSpec("adaptive", 0.5))
    objective: str = "bce"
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
    grad_penalty_every: int = 1
    logit_reg: float = 0.0
    weight_decay: float = 0.0
    score_dtype: str = "auto"
    disc_train_dtype: str = "float32"
    weighting: str = "fixed"
    weight_temperature: float = 0.25
    weight_floor: float = 0.05
    weight_momentum: float = 0.9
    auto_cycles: float = 1.0

    def __post_init__(self) -> None:
        levels = tuple(level if isinstance(level, LevelSpec) else LevelSpec(*level) for level in self.levels)
        object.__setattr__(self, "levels", levels)
        self._check_levels()
        object.__setattr__(self, "hidden_sizes", tuple(int(h) for h in self.hidden_sizes))
        if not self.hidden_sizes or min(self.hidden_sizes) < 1:
            raise ValueError(f"{self.name}: hidden_sizes: expected positive layer widths, got {self.hidden_sizes!r}")
        for field, allowed in (
            ("objective", OBJECTIVES),
            ("reward_transform", REWARD_TRANSFORMS),
            ("score_dtype", SCORE_DTYPES),
            ("disc_train_dtype", SCORE_DTYPES),
            ("weighting", LEVEL_WEIGHTINGS),
        ):
            if getattr(self, field) not in allowed:
                raise ValueError(f"{self.name}: {field}: expected one of {', '.join(allowed)}, got {getattr(self, field)!r}")
        if (self.objective == "lsgan") != (self.reward_transform == "lsgan"):
            raise ValueError(
                f"{self.name}: reward_transform: the 'lsgan' reward reads the raw output of the 'lsgan' objective; "
                f"got objective={self.objective!r} with reward_transform={self.reward_transform!r}"
            )
        if self.objective == "lsgan" and self.weighting != "fixed":
            raise ValueError(f"{self.name}: weighting: the 'lsgan' objective supports only 'fixed', got {self.weighting!r}")
        for field in ("disc_lr", "weight_temperature", "auto_cycles"):
            value = getattr(self, field)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise ValueError(f"{self.name}: {field}: expected a positive number, got {value!r}")
        for field in ("task_weight", "style_weight", "grad_penalty", "logit_reg", "weight_decay", "weight_floor"):
            value = getattr(self, field)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value >= 0):
                raise ValueError(f"{self.name}: {field}: expected a finite number >= 0, got {value!r}")
        if not 0 <= self.weight_momentum < 1:
            raise ValueError(f"{self.name}: weight_momentum: expected a value in [0, 1), got {self.weight_momentum!r}")
        for field in ("disc_batch_size", "replay_capacity", "grad_penalty_every"):
            if int(getattr(self, field)) != getattr(self, field) or getattr(self, field) < 1:
                raise ValueError(f"{self.name}: {field}: expected a positive int, got {getattr(self, field)!r}")
        for field in ("disc_updates", "warm_start"):
            if int(getattr(self, field)) != getattr(self, field) or getattr(self, field) < 0:
                raise ValueError(f"{self.name}: {field}: expected a non-negative int, got {getattr(self, field)!r}")

    def _check_levels(self) -> None:
        levels = self.levels
        if not levels:
            raise ValueError(f"{self.name}: levels: expected at least one level")
        weights = [level.weight for level in levels]
        if abs(sum(weights) - 1.0) > 1e-6:
            raise ValueError(f"{self.name}: levels: expected level weights summing to 1, got {tuple(weights)!r}")
        symbolic = [i for i, level in enumerate(levels) if isinstance(level.window, str)]
        if symbolic and symbolic != [len(levels) - 1]:
            raise ValueError(f"{self.name}: levels: an 'adaptive'/'auto' window may only be the last (largest) level")
        fixed = [level.window for level in levels if not isinstance(level.window, str)]
        if any(b <= a for a, b in zip(fixed, fixed[1:])):
            raise ValueError(f"{self.name}: levels: expected strictly increasing windows, got {self.windows!r}")

    # ------------------------------------------------------------------ constructors
    @classmethod
    def hierarchy(cls, name: str, window: WindowSpec = "adaptive", weights: Sequence[float] = (0.5, 0.5), **fields: Any) -> "TempoConfig":
        """Tempo-Match's pair: a local level (1 frame) and a global level of ``window`` frames.

        :param name: the label.
        :param window: the global window (int, ``"adaptive"`` or ``"auto"``).
        :param weights: ``(w_L, w_G)``.
        :param fields: any other :class:`TempoConfig` field.
        """
        return cls(name=name, levels=_levels((1, window), weights), **fields)

    @classmethod
    def amp(cls, name: str = "amp", **fields: Any) -> "TempoConfig":
        """Baseline AMP: one discriminator on the transition ``(m_t-1, m_t)`` (one level of window 2)."""
        return cls(name=name, levels=(LevelSpec(2, 1.0),), **fields)

    @classmethod
    def multiscale(cls, name: str, windows: Sequence[WindowSpec], weights: Sequence[float], **fields: Any) -> "TempoConfig":
        """Any number of levels, e.g. ``windows=(1, 15, 30, 60)``, one weight each."""
        return cls(name=name, levels=_levels(tuple(windows), weights), **fields)

    # ------------------------------------------------------------------ views
    @property
    def windows(self) -> tuple[WindowSpec, ...]:
        """Every level's window spec, in level order."""
        return tuple(level.window for level in self.levels)

    @property
    def weights(self) -> tuple[float, ...]:
        """Every level's weight, in level order."""
        return tuple(level.weight for level in self.levels)

    @property
    def window(self) -> WindowSpec | None:
        """The global (last) level's window spec; ``None`` for baseline AMP."""
        return None if self.baseline_amp else self.levels[-1].window

    @property
    def baseline_amp(self) -> bool:
        """Whether this is baseline AMP (one level over the transition)."""
        return len(self.levels) == 1 and self.levels[0].window == 2

    def replace(self, **changes: Any) -> "TempoConfig":
        """Return a copy with ``changes`` applied (e.g. smaller ``hidden_sizes`` for tests).

        Besides the fields, ``window=`` (the global window), ``windows=`` and ``weights=``
        rebuild :attr:`levels`.
        """
        legacy = {key: changes.pop(key) for key in ("window", "windows", "weights") if key in changes}
        if legacy:
            windows = list(legacy.get("windows", self.windows))
            if "window" in legacy:
                windows[-1] = legacy["window"]
            changes["levels"] = _levels(windows, legacy.get("weights", self.weights))
        return dataclasses.replace(self, **changes)

    def to_dict(self) -> dict[str, Any]:
        """Return the fields as plain Python values (for checkpoints and logs)."""
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> "TempoConfig":
        """Inverse of :meth:`to_dict`; also reads the files of sb3-tempo 0.1 (``window``,
        ``windows``, ``weights``, ``baseline_amp``; its ``"lsgan"`` reward is ``"quadratic"``).
        Unknown fields raise a ``ValueError`` naming them."""
        values = dict(data)
        if "levels" not in values and any(key in values for key in ("window", "weights", "baseline_amp", "windows")):
            values = _from_version_1(values)
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(values) - known)
        if unknown:
            raise ValueError(f"TempoConfig: unknown field(s) {', '.join(unknown)}")
        if "levels" in values:
            values["levels"] = tuple(
                level if isinstance(level, LevelSpec) else LevelSpec(**level) if isinstance(level, dict) else LevelSpec(*level)
                for level in values["levels"]
            )
        if values.get("hidden_sizes") is not None:
            values["hidden_sizes"] = tuple(values["hidden_sizes"])
        return cls(**values)


def _from_version_1(values: dict[str, Any]) -> dict[str, Any]:
    """Convert a 0.1 config dict (window/windows/weights/baseline_amp) to ``levels``."""
    window = values.pop("window", "adaptive")
    windows = values.pop("windows", None)
    weights = values.pop("weights", (0.5, 0.5))
    if values.pop("baseline_amp", False) or window is None:
        values["levels"] = (LevelSpec(2, 1.0),)
    else:
        values["levels"] = _levels(tuple(windows) if windows is not None else (1, window), tuple(weights))
    if values.get("reward_transform") == "lsgan" and "objective" not in values:
        values["reward_transform"] = "quadratic"  # 0.1's "lsgan" was 1 - (1 - D)^2 on a BCE D
    return values


CONFIGS: dict[str, TempoConfig] = {
    "run0": TempoConfig.amp("run0"),
    "run1": TempoConfig.hierarchy("run1", 30, (0.5, 0.5)),
    "run2": TempoConfig.hierarchy("run2", 30, (0.7, 0.3)),
    "run3": TempoConfig.hierarchy("run3", 60, (0.5, 0.5)),
    "run4": TempoConfig.hierarchy("run4", "adaptive", (0.5, 0.5)),
}

#: Configurations beyond the paper: measured windows, a deeper hierarchy, motion-aware weights.
BEYOND_PAPER_CONFIGS: dict[str, TempoConfig] = {
    "run5_auto": TempoConfig.hierarchy("run5_auto", "auto", (0.5, 0.5)),
    "run6_multiscale": TempoConfig.multiscale("run6_multiscale", (1, 15, 30, 60), (0.25, 0.25, 0.25, 0.25)),
    "run7_adaptive_weights": TempoConfig.multiscale(
        "run7_adaptive_weights", (1, 15, 30, 60), (0.25, 0.25, 0.25, 0.25), weighting="separation"
    ),
}

#: The paper's five and the ones beyond it.
ALL_CONFIGS: dict[str, TempoConfig] = {**CONFIGS, **BEYOND_PAPER_CONFIGS}


def get_config(config: str | TempoConfig) -> TempoConfig:
    """Return the configuration named ``config`` (:data:`ALL_CONFIGS`: ``"run0"`` ... ``"run7_adaptive_weights"``,
    case-insensitive); a config passes through."""
    if isinstance(config, TempoConfig):
        return config
    key = str(config).lower() if isinstance(config, str) else config
    if key not in ALL_CONFIGS:
        raise ValueError(
            f"config: unknown Tempo-Match configuration {config!r}; expected one of {', '.join(ALL_CONFIGS)}"
        )
    return ALL_CONFIGS[key]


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
