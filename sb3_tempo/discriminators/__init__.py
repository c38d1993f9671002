"""Tempo-Match discriminators: one interface (:class:`Discriminator`), one hierarchy implementation
(:class:`TempoDiscriminator`; :class:`MultiClipDiscriminator` is its many-window form) and the
builder that turns a :class:`~sb3_tempo.configs.TempoConfig` into one."""

from sb3_tempo.configs import ADAPTIVE_WINDOWS as WINDOWS_BY_MOTION
from sb3_tempo.configs import LEVEL_WEIGHTINGS, SCORE_DTYPES, window_for_motion
from sb3_tempo.discriminators.base import Discriminator
from sb3_tempo.discriminators.builder import (
    build_discriminator,
    canonical_discriminator_config,
    clip_windows,
    discriminator_from_config,
    level_windows,
)
from sb3_tempo.discriminators.heads import Head
from sb3_tempo.discriminators.hierarchy import TempoDiscriminator
from sb3_tempo.discriminators.multiclip import MultiClipDiscriminator
from sb3_tempo.discriminators.nets import GlobalDiscriminator, LocalDiscriminator, MLPDiscriminator, RunningNormalizer
from sb3_tempo.discriminators.objectives import BCEObjective, LSGANObjective, Objective
from sb3_tempo.discriminators.precision import has_native_bfloat16, resolve_score_dtype
from sb3_tempo.discriminators.weighting import LevelWeights
from sb3_tempo.rewards import style_reward

__all__ = [
    "BCEObjective",
    "Discriminator",
    "GlobalDiscriminator",
    "Head",
    "LEVEL_WEIGHTINGS",
    "LSGANObjective",
    "LevelWeights",
    "LocalDiscriminator",
    "MLPDiscriminator",
    "MultiClipDiscriminator",
    "Objective",
    "RunningNormalizer",
    "SCORE_DTYPES",
    "TempoDiscriminator",
    "WINDOWS_BY_MOTION",
    "build_discriminator",
    "canonical_discriminator_config",
    "clip_windows",
    "discriminator_from_config",
    "has_native_bfloat16",
    "level_windows",
    "resolve_score_dtype",
    "style_reward",
    "window_for_motion",
]
