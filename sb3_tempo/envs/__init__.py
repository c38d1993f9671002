"""Gymnasium environments of sb3-tempo; importing this module registers their ids.

====================================  =============================
id                                    motion
====================================  =============================
``sb3_tempo/CMUHumanoid-Walk-v0``     ``reference_motions/walk.npz``
``sb3_tempo/CMUHumanoid-Jog-v0``      ``reference_motions/jog.npz``
``sb3_tempo/CMUHumanoid-Run-v0``      ``reference_motions/run.npz``
====================================  =============================

``gym.make("sb3_tempo/CMUHumanoid-Run-v0", control_freq=60)`` passes keyword arguments
on to :class:`CMUHumanoidEnv`. The environment ends its own episodes at ``time_limit``
(10 s), so the ids register no extra ``TimeLimit`` wrapper.

:class:`CMUHumanoidVecEnv` runs many humanoids in one process as an SB3 VecEnv (C MuJoCo
stepped by a pool of threads, everything else computed for all envs at once). With the ``gpu`` extra (``pip install -e ".[gpu]"``, MuJoCo Warp), :class:`CMUHumanoidWarpVecEnv`
runs many humanoids in one batch as an SB3 VecEnv and :class:`TempoWarpRecorder` records them for
Tempo-Match; both load lazily, so importing this package never imports warp.
"""

from __future__ import annotations

import gymnasium as gym

ENV_IDS: dict[str, str] = {
    "walk": "sb3_tempo/CMUHumanoid-Walk-v0",
    "jog": "sb3_tempo/CMUHumanoid-Jog-v0",
    "run": "sb3_tempo/CMUHumanoid-Run-v0",
}


def _register() -> None:
    for motion, env_id in ENV_IDS.items():
        if env_id not in gym.registry:
            gym.register(
                id=env_id,
                entry_point="sb3_tempo.envs.cmu_humanoid:CMUHumanoidEnv",
                kwargs={"motion": motion},
            )


_register()

# Loaded on first use, so that registering the ids (``import sb3_tempo``) does not import MuJoCo.
_LAZY = {
    "CMUHumanoidEnv": "sb3_tempo.envs.cmu_humanoid",
    "CMUHumanoidVecEnv": "sb3_tempo.envs.cmu_humanoid_vec",
    "CMUHumanoidWarpVecEnv": "sb3_tempo.envs.warp_humanoid",
    "TempoWarpRecorder": "sb3_tempo.envs.warp_tempo",
}


def __getattr__(name: str) -> object:
    if name in _LAZY:
        import importlib

        value = getattr(importlib.import_module(_LAZY[name]), name)
        if name == "CMUHumanoidEnv":
            globals()[name] = value
        return value
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


__all__ = ["CMUHumanoidEnv", "CMUHumanoidVecEnv", "CMUHumanoidWarpVecEnv", "ENV_IDS", "TempoWarpRecorder"]
