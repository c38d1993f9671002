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

Beyond the paper (:data:`BEYOND_PAPER_CONFIGS`; :func:`get_config` knows them too):

=========================  ===========================================================  ==================
name                       discriminator                                                weights
=========================  ===========================================================  ==================
``run5_auto``              local + global, the window spans one cycle measured from     0.5 / 0.5
                           the clip (:func:`sb3_tempo.periodicity.auto_window`)
``run6_multiscale``        four levels over 1, 15, 30, 60 frames                        0.25 each, fixed
``run7_adaptive_weights``  run6's four levels, weights following each level's           ``"separation"``
                           separation of reference and policy
=========================  ===========================================================  ==================
"""

from __future__ import annotations

import dataclasses
from typing import TYPE_CHECKING, Any, Literal, Sequence, Union

from sb3_tempo.discriminators import (
    LEVEL_WEIGHTINGS,
    SCORE_DTYPES,
    STYLE_REWARD_TRANSFORMS,
    WINDOWS_BY_MOTION,
    TempoDiscriminator,
    window_for_motion,
)
from sb3_tempo.motion import MotionClip

if TYPE_CHECKING:
    from sb3_tempo.multiclip import MultiClipDiscriminator

#: Adaptive global windows (frames at the control rate) by motion type: 60 walk, 45 jog, 30 run.
ADAPTIVE_WINDOWS: dict[str, int] = WINDOWS_BY_MOTION

REWARD_TRANSFORMS: tuple[str, ...] = STYLE_REWARD_TRANSFORMS

WindowSpec = Union[int, Literal["adaptive", "auto"], None]


@dataclasses.dataclass(frozen=True)
class TempoConfig:
    """One Tempo-Match (or baseline AMP) configuration.

    :param name: a label, e.g. ``"run4"``.
    :param window: global window in frames: an int, ``"adaptive"`` (by motion type, see
        :data:`ADAPTIVE_WINDOWS`), ``"auto"`` (``auto_cycles`` motion cycles measured from
        the clip, :func:`sb3_tempo.periodicity.auto_window`), or ``None`` for the baseline AMP
        discriminator.
    :param weights: (local, global) weights of the combined ``D = w_L·D_L + w_G·D_G``, summing
        to 1 (unused by baseline AMP); with ``windows``, one weight per level.
    :param windows: every level's window (e.g. ``(1, 15, 30, 60)``) for a deeper hierarchy,
        or ``None`` for the local/global pair of ``window``; ``window`` must then be the largest.
    :param weighting: level weights ``"fixed"``, ``"separation"`` or ``"learned"`` (see
        :class:`~sb3_tempo.discriminators.TempoDiscriminator`).
    :param weight_temperature: softmax temperature of the adaptive weightings.
    :param weight_floor: least weight of any level under an adaptive weighting.
    :param weight_momentum: EMA momentum of the ``"separation"`` weighting.
    :param auto_cycles: cycles spanned by a ``window="auto"`` global window.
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
    :param score_dtype: precision of the batched rollout scoring: ``"auto"`` (default:
        bfloat16 where the scoring device multiplies bfloat16 in hardware, CPUs with
        AMX/AVX-512 BF16 and GPUs, else float32; see
        :func:`~sb3_tempo.discriminators.resolve_score_dtype`), ``"float32"`` (exact, for
        bit-reproducible rewards across machines) or ``"bfloat16"`` (matrix products on
        bfloat16 copies of the nets; D within ~1e-3 of float32). Training always runs in
        float32, and the per-step path always scores in float32: at batch 1 bfloat16 is
        no faster.
    """

    name: str
    window: WindowSpec = "adaptive"
    weights: tuple[float, ...] = (0.5, 0.5)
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
    score_dtype: str = "auto"
    windows: tuple[int, ...] | None = None
    weighting: str = "fixed"
    weight_temperature: float = 0.25
    weight_floor: float = 0.05
    weight_momentum: float = 0.9
    auto_cycles: float = 1.0

    def __post_init__(self) -> None:
        if self.baseline_amp != (self.window is None):
            raise ValueError(
                f"{self.name}: window must be None exactly when baseline_amp is True "
                f"(got window={self.window!r}, baseline_amp={self.baseline_amp})"
            )
        if self.window is not None and self.window not in ("adaptive", "auto"):
            if isinstance(self.window, bool) or not isinstance(self.window, int) or self.window < 1:
                raise ValueError(
                    f"{self.name}: window: expected a positive int, 'adaptive' or None, or 'auto' (a measured cycle), "
                    f"got {self.window!r}"
                )
        weights = tuple(float(w) for w in self.weights)
        if self.windows is not None:
            windows = tuple(int(w) for w in self.windows)
            if self.baseline_amp or not windows or min(windows) < 1 or len(set(windows)) != len(windows):
                raise ValueError(
                    f"{self.name}: windows: expected different positive windows for a Tempo hierarchy, got {self.windows!r}"
                )
            if self.window != max(windows):
                raise ValueError(
                    f"{self.name}: window: with windows={windows} the global window is {max(windows)}, got {self.window!r}"
                )
            object.__setattr__(self, "windows", windows)
        levels = 2 if self.windows is None else len(self.windows)
        if len(weights) != levels or min(weights) < 0 or abs(sum(weights) - 1.0) > 1e-6:
            raise ValueError(
                f"{self.name}: weights: expected {levels} non-negative level weights summing to 1, got {self.weights!r}"
            )
        object.__setattr__(self, "weights", weights)
        if self.weighting not in LEVEL_WEIGHTINGS:
            raise ValueError(f"{self.name}: weighting: expected one of {', '.join(LEVEL_WEIGHTINGS)}, got {self.weighting!r}")
        if not self.auto_cycles > 0:
            raise ValueError(f"{self.name}: auto_cycles: expected a positive number of cycles, got {self.auto_cycles!r}")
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

    def window_for(
        self, motion_type: str, clip: MotionClip | None = None, control_freq: float = 30.0
    ) -> int | None:
        """Return the global window (frames) for ``motion_type``, or ``None`` for baseline AMP.

        :param motion_type: selects the ``"adaptive"`` window.
        :param clip: the reference clip, needed by ``window="auto"`` (its cycle is measured).
        :param control_freq: the rate the discriminator sees frames at (``"auto"`` only).
        """
        if self.window is None:
            return None
        if self.window == "auto":
            if clip is None:
                raise ValueError(f"{self.name} (window='auto'): clip: the reference clip is needed to measure its cycle")
            from sb3_tempo.periodicity import auto_window

            return auto_window(clip, control_freq=control_freq, cycles=self.auto_cycles)
        if self.window == "adaptive":
            try:
                return window_for_motion(motion_type)
            except ValueError as exc:
                raise ValueError(f"{self.name} (window='adaptive'): {exc}") from None
        return int(self.window)

    def build_discriminator(
        self, motion_type: str, clip: MotionClip | None = None, control_freq: float = 30.0
    ) -> TempoDiscriminator:
        """Return a fresh (untrained) discriminator for ``motion_type`` (``clip``: see :meth:`window_for`)."""
        common: dict[str, Any] = dict(
            hidden_sizes=self.hidden_sizes,
            grad_penalty=self.grad_penalty,
            logit_reg=self.logit_reg,
            weight_decay=self.weight_decay,
        )
        if self.baseline_amp:
            return TempoDiscriminator.amp(**common)
        common.update(
            weighting=self.weighting,
            weight_temperature=self.weight_temperature,
            weight_floor=self.weight_floor,
            weight_momentum=self.weight_momentum,
        )
        if self.windows is not None:
            return TempoDiscriminator(windows=self.windows, weights=self.weights, **common)
        return TempoDiscriminator.tempo(self.window_for(motion_type, clip, control_freq), self.weights, **common)

    def clip_windows(self, clips: Sequence[MotionClip], control_freq: float = 30.0) -> list[int | None]:
        """Return the global window of each clip (by its motion type, its measured cycle or the fixed int)."""
        return [self.window_for(clip.motion_type, clip, control_freq) for clip in clips]

    def build_library_discriminator(
        self, clips: Sequence[MotionClip], control_freq: float = 30.0
    ) -> "TempoDiscriminator | MultiClipDiscriminator":
        """Return a fresh discriminator for a library of ``clips`` (library order).

        When every clip gets the same windows (one clip, a fixed window, a ``windows``
        hierarchy or baseline AMP) this is :meth:`build_discriminator` for the first clip: one
        set of levels judges every clip. When the windows differ (``"adaptive"``/``"auto"``
        over different motions) it is a
        :class:`~sb3_tempo.multiclip.MultiClipDiscriminator`: a shared local net and one
        global net per distinct window, each clip judged by its own window's net.
        """
        clips = list(clips)
        if not clips:
            raise ValueError(f"{self.name}: clips: expected at least one clip")
        windows = self.clip_windows(clips, control_freq)
        if self.windows is not None or len(set(windows)) == 1:
            return self.build_discriminator(clips[0].motion_type, clips[0], control_freq)
        if self.weighting != "fixed":
            raise ValueError(
                f"{self.name}: weighting: clips with different windows ({windows}) support only weighting='fixed', "
                f"got {self.weighting!r}"
            )
        from sb3_tempo.multiclip import MultiClipDiscriminator

        return MultiClipDiscriminator(
            clip_windows=windows,
            weights=self.weights,
            hidden_sizes=self.hidden_sizes,
            grad_penalty=self.grad_penalty,
            logit_reg=self.logit_reg,
            weight_decay=self.weight_decay,
        )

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
        for key in ("weights", "hidden_sizes", "windows"):
            if values.get(key) is not None:
                values[key] = tuple(values[key])
        return cls(**values)


CONFIGS: dict[str, TempoConfig] = {
    "run0": TempoConfig(name="run0", window=None, baseline_amp=True),
    "run1": TempoConfig(name="run1", window=30, weights=(0.5, 0.5)),
    "run2": TempoConfig(name="run2", window=30, weights=(0.7, 0.3)),
    "run3": TempoConfig(name="run3", window=60, weights=(0.5, 0.5)),
    "run4": TempoConfig(name="run4", window="adaptive", weights=(0.5, 0.5)),
}

#: Configurations beyond the paper: measured windows, a deeper hierarchy, motion-aware weights.
BEYOND_PAPER_CONFIGS: dict[str, TempoConfig] = {
    "run5_auto": TempoConfig(name="run5_auto", window="auto", weights=(0.5, 0.5)),
    "run6_multiscale": TempoConfig(
        name="run6_multiscale", window=60, windows=(1, 15, 30, 60), weights=(0.25, 0.25, 0.25, 0.25)
    ),
    "run7_adaptive_weights": TempoConfig(
        name="run7_adaptive_weights",
        window=60,
        windows=(1, 15, 30, 60),
        weights=(0.25, 0.25, 0.25, 0.25),
        weighting="separation",
    ),
}

#: The paper's five and the ones beyond it.
ALL_CONFIGS: dict[str, TempoConfig] = {**CONFIGS, **BEYOND_PAPER_CONFIGS}


def get_config(config: str | TempoConfig) -> TempoConfig:
    """Return the configuration named ``config`` (:data:`ALL_CONFIGS`: ``"run0"`` ... ``"run7_adaptive_weights"``); a config passes through."""
    if isinstance(config, TempoConfig):
        return config
    if config not in ALL_CONFIGS:
        raise ValueError(
            f"config: unknown Tempo-Match configuration {config!r}; expected one of {', '.join(ALL_CONFIGS)}"
        )
    return ALL_CONFIGS[config]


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
