"""What a trainer learns from the envs it trains on: their wrappers' specs, checked and resolved.

:func:`resolve_setup` reads every env's :meth:`~sb3_tempo.wrapper.TempoRewardWrapper.tempo_spec`,
picks the configuration and the reference library, and :func:`build_for_setup` builds the
discriminator and checks that the envs record the history its windows need.
"""

from __future__ import annotations

import dataclasses
import os
from typing import Sequence

import gymnasium as gym
from stable_baselines3.common.vec_env import VecEnv

from sb3_tempo.character import CharacterSpec, get_character
from sb3_tempo.configs import TempoConfig, get_config
from sb3_tempo.discriminators import Discriminator, build_discriminator
from sb3_tempo.motion import MotionClip, MotionLibrary, load_motion
from sb3_tempo.wrapper import check_window_fits, tempo_specs

#: Config fields both reward paths combine rewards with; the trainer's must equal the wrappers'.
REWARD_FIELDS = ("task_weight", "style_weight", "reward_transform")


@dataclasses.dataclass(frozen=True)
class TrainingSetup:
    """The envs' shared facts and the trainer's choices.

    :param config: the trainer's configuration.
    :param motion_type: the envs' (first clip's) motion type.
    :param control_dt: seconds between frames.
    :param n_envs: number of envs.
    :param character: the envs' character.
    :param env_max_window: rows of history the envs' wrappers record.
    :param env_clips: the clips the envs draw their episodes from (library order).
    :param library: the reference clips the discriminator is trained on.
    """

    config: TempoConfig
    motion_type: str
    control_dt: float
    n_envs: int
    character: CharacterSpec
    env_max_window: int
    env_clips: list[MotionClip]
    library: MotionLibrary


def resolve_setup(
    env: gym.Env | VecEnv,
    config: TempoConfig | str | None = None,
    motions: Sequence[str | os.PathLike | MotionClip] | None = None,
) -> TrainingSetup:
    """Read and check the envs' specs; choose the configuration and the reference library.

    :param env: a TempoRewardWrapper-wrapped env or a VecEnv of them.
    :param config: the trainer's configuration (default: the wrappers', which must then agree).
    :param motions: reference clips (default: the envs' own); envs with several clips always use their own.
    """
    specs = tempo_specs(env)
    spec = specs[0]
    wrapper_config = TempoConfig.from_dict(spec["config"])
    chosen = wrapper_config if config is None else get_config(config)
    for field in REWARD_FIELDS:
        if getattr(chosen, field) != getattr(wrapper_config, field):
            raise ValueError(
                f"config: {field}={getattr(chosen, field)!r} but the env's TempoRewardWrapper uses "
                f"{getattr(wrapper_config, field)!r}; both reward paths must combine rewards alike"
            )
    env_clips = list(spec["library_clips"])
    if len(env_clips) > 1:
        if motions is not None:
            raise ValueError(
                "motions: the envs draw their episodes from several clips, and each window is judged against "
                "its episode's clip: the reference library is the envs' own; pass motions=None"
            )
        library = MotionLibrary(env_clips, spec["library_weights"])
    else:
        library = reference_library(motions, spec["clip"], spec["motion_type"])
    return TrainingSetup(
        config=chosen,
        motion_type=spec["motion_type"],
        control_dt=float(spec["control_dt"]),
        n_envs=len(specs),
        character=get_character(spec.get("character")),
        env_max_window=int(spec["max_window"]),
        env_clips=env_clips,
        library=library,
    )


def build_for_setup(setup: TrainingSetup) -> Discriminator:
    """Build the setup's discriminator (for the envs' clips) and check that its windows fit
    the envs' recorded history and the reference clips."""
    discriminator = build_discriminator(setup.config, setup.env_clips, 1.0 / setup.control_dt, setup.character)
    if discriminator.max_window > setup.env_max_window:
        raise ValueError(
            f"config: {setup.config.name} needs windows of {discriminator.max_window} frames but the env's "
            f"TempoRewardWrapper records {setup.env_max_window}; wrap the env with the same config"
        )
    for index, clip in enumerate(setup.library.clips):
        check_window_fits(clip, discriminator.window_for_clip(index), setup.control_dt)
    return discriminator


def reference_library(
    motions: Sequence[str | os.PathLike | MotionClip] | None, env_clip: MotionClip, motion_type: str
) -> MotionLibrary:
    """The envs' clip, or the given clips (which must include the envs' motion type)."""
    if motions is None:
        return MotionLibrary([env_clip])
    clips = [load_motion(motion) for motion in motions]
    types = sorted({clip.motion_type for clip in clips})
    if motion_type not in types:
        raise ValueError(
            f"motions: the reference library has motion types {types} but the env follows {motion_type!r}; "
            f"add a {motion_type!r} clip"
        )
    return MotionLibrary(clips)
