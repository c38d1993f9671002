"""sb3-tempo: Tempo-Match hierarchical adversarial motion priors for Stable-Baselines3.

Importing the package registers the gymnasium ids (``sb3_tempo/CMUHumanoid-{Walk,Jog,Run}-v0``);
the public names below load their modules on first use, so ``import sb3_tempo`` stays light.
"""

from __future__ import annotations

import importlib
from typing import Any

import sb3_tempo.envs  # noqa: F401  (registers the gymnasium ids)
from sb3_tempo.character import CMU_HUMANOID, HUMANOID3D, CharacterSpec, get_character, register_character
from sb3_tempo.configs import CONFIGS, PAPER_PPO, LevelSpec, TempoConfig, get_config

__version__ = "0.2.0.dev0"

#: Public name -> the module that defines it.
_LAZY: dict[str, str] = {
    "MotionClip": "sb3_tempo.motion",
    "MotionLibrary": "sb3_tempo.motion",
    "load_motion": "sb3_tempo.motion",
    "map_deepmimic_motion": "sb3_tempo.characters.deepmimic_clips",
    "mapping_fidelity": "sb3_tempo.characters.deepmimic_clips",
    "CMUHumanoidEnv": "sb3_tempo.envs",
    "HumanoidEnv": "sb3_tempo.envs",
    "window_features": "sb3_tempo.features",
    "Discriminator": "sb3_tempo.discriminators",
    "TempoDiscriminator": "sb3_tempo.discriminators",
    "MultiClipDiscriminator": "sb3_tempo.discriminators",
    "build_discriminator": "sb3_tempo.discriminators",
    "resolve_score_dtype": "sb3_tempo.discriminators",
    "style_reward": "sb3_tempo.rewards",
    "PolicyReplayBuffer": "sb3_tempo.training",
    "TempoPPO": "sb3_tempo.ppo",
    "TempoRewardWrapper": "sb3_tempo.wrapper",
    "TempoVecRewardWrapper": "sb3_tempo.wrapper",
    "StepScorer": "sb3_tempo.wrapper",
    "TempoCallback": "sb3_tempo.training",
    "TempoCheckpointCallback": "sb3_tempo.training",
    "TempoReplayBuffer": "sb3_tempo.training",
    "DiscriminatorTrainer": "sb3_tempo.training",
    "TempoMetrics": "sb3_tempo.training",
    "load_discriminator": "sb3_tempo.training",
    "load_tempo_file": "sb3_tempo.training",
    "export_inference_file": "sb3_tempo.training",
    "latest_checkpoint": "sb3_tempo.training",
    "resume_training": "sb3_tempo.training",
    "Recipe": "sb3_tempo.recipes",
    "RECIPES": "sb3_tempo.recipes",
    "get_recipe": "sb3_tempo.recipes",
    "evaluate_policy": "sb3_tempo.evaluation",
    "TempoEvalCallback": "sb3_tempo.eval_callback",
    "save_run": "sb3_tempo.runs",
    "load_run": "sb3_tempo.runs",
}

__all__ = [
    "CMU_HUMANOID",
    "HUMANOID3D",
    "CONFIGS",
    "CharacterSpec",
    "LevelSpec",
    "PAPER_PPO",
    "TempoConfig",
    "get_character",
    "get_config",
    "register_character",
    *_LAZY,
    "__version__",
]


def __getattr__(name: str) -> Any:
    module = _LAZY.get(name)
    if module is None:
        raise AttributeError(f"module 'sb3_tempo' has no attribute {name!r}")
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_LAZY))
