"""Gymnasium environments of sb3-tempo; importing this module registers their ids.

====================================  =============================  ==============================
id                                    character                      motion
====================================  =============================  ==============================
``sb3_tempo/CMUHumanoid-Walk-v0``     ``cmu_humanoid``               ``reference_motions/walk.npz``
``sb3_tempo/CMUHumanoid-Jog-v0``      ``cmu_humanoid``               ``reference_motions/jog.npz``
``sb3_tempo/CMUHumanoid-Run-v0``      ``cmu_humanoid``               ``reference_motions/run.npz``
``sb3_tempo/Humanoid3D-Walk-v0``      ``humanoid3d``                 ``humanoid3d_walk.txt``
``sb3_tempo/Humanoid3D-Jog-v0``       ``humanoid3d``                 ``humanoid3d_jog.txt``
``sb3_tempo/Humanoid3D-Run-v0``       ``humanoid3d``                 ``humanoid3d_run.txt``
====================================  =============================  ==============================

Every character of :data:`~sb3_tempo.character.CHARACTERS` registers one id per packaged
motion (:attr:`~sb3_tempo.character.CharacterSpec.env_ids`): its ``env_class``
(:class:`CMUHumanoidEnv`, :class:`HumanoidEnv`) with that ``character`` and ``motion``; :data:`ENV_IDS` are the CMU humanoid's, :data:`CHARACTER_ENV_IDS`
all of them by character name. ``gym.make("sb3_tempo/CMUHumanoid-Run-v0", control_freq=60)``
passes keyword arguments on to the env. The environment ends its own episodes at ``time_limit``
(10 s), so the ids register no extra ``TimeLimit`` wrapper.

:class:`CMUHumanoidVecEnv` runs many humanoids in one process as an SB3 VecEnv (C MuJoCo
stepped by a pool of threads, everything else computed for all envs at once). With the ``gpu`` extra (``pip install -e ".[gpu]"``, MuJoCo Warp), :class:`CMUHumanoidWarpVecEnv`
runs many humanoids in one batch as an SB3 VecEnv and :class:`TempoWarpRecorder` records them for
Tempo-Match; both load lazily, so importing this package never imports warp.
"""

from __future__ import annotations

import gymnasium as gym

from sb3_tempo.character import CHARACTERS, CMU_HUMANOID, CharacterSpec, get_character

#: Character name -> (packaged motion -> gymnasium id).
CHARACTER_ENV_IDS: dict[str, dict[str, str]] = {name: spec.env_ids for name, spec in CHARACTERS.items()}
#: The CMU humanoid's ids by motion (``"walk"`` -> ``"sb3_tempo/CMUHumanoid-Walk-v0"``).
ENV_IDS: dict[str, str] = CHARACTER_ENV_IDS[CMU_HUMANOID.name]


def register_envs(character: str | CharacterSpec) -> dict[str, str]:
    """Register the gymnasium ids of ``character``'s packaged motions (ids already there stay) and
    return them by motion: ``sb3_tempo/<env_name>-<Motion>-v0``, its ``env_class`` with that
    ``motion`` and ``character``. A spec passed here should also be
    :func:`~sb3_tempo.character.register_character`'ed so that the ids can name it.

    :param character: a name of :data:`~sb3_tempo.character.CHARACTERS` or a spec.
    """
    spec = get_character(character)
    for motion, env_id in spec.env_ids.items():
        if env_id not in gym.registry:
            gym.register(id=env_id, entry_point=spec.env_class, kwargs={"motion": motion, "character": spec.name})
    CHARACTER_ENV_IDS[spec.name] = spec.env_ids
    return spec.env_ids


for _name in list(CHARACTERS):
    register_envs(_name)
del _name

# Loaded on first use, so that registering the ids (``import sb3_tempo``) does not import MuJoCo.
_LAZY = {
    "CMUHumanoidEnv": "sb3_tempo.envs.cmu_humanoid",
    "HumanoidEnv": "sb3_tempo.envs.cmu_humanoid",
    "CMUHumanoidVecEnv": "sb3_tempo.envs.cmu_humanoid_vec",
    "CMUHumanoidWarpVecEnv": "sb3_tempo.envs.warp_humanoid",
    "TempoWarpRecorder": "sb3_tempo.envs.warp_tempo",
}


def __getattr__(name: str) -> object:
    if name in _LAZY:
        import importlib

        value = getattr(importlib.import_module(_LAZY[name]), name)
        if name in ("CMUHumanoidEnv", "HumanoidEnv"):
            globals()[name] = value
        return value
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


__all__ = [
    "CHARACTER_ENV_IDS",
    "CMUHumanoidEnv",
    "CMUHumanoidVecEnv",
    "CMUHumanoidWarpVecEnv",
    "ENV_IDS",
    "HumanoidEnv",
    "TempoWarpRecorder",
    "register_envs",
]
