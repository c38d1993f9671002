"""``CMUHumanoidVecEnv``: many CMU humanoids in one process, as an SB3 ``VecEnv``, on the CPU.

    from sb3_tempo.envs import CMUHumanoidVecEnv, TempoWarpRecorder
    venv = TempoWarpRecorder(CMUHumanoidVecEnv("walk", n_envs=8, seed=0, infos="minimal"), config="run4")
    model = TempoPPO("MlpPolicy", venv)
    model.learn(10**6, callback=TempoCallback(venv))

The physics of all envs is C MuJoCo stepped by a pool of threads; observations, rewards, falls,
resets and the pose error are computed for all envs at once by the batched core that the
MuJoCo Warp env shares (:class:`~sb3_tempo.envs.batched_core.BatchedHumanoidVecEnv`), and
Tempo-Match records the states in batch (:class:`~sb3_tempo.envs.TempoWarpRecorder`), with no
per-env Python in the step loop beyond handing each env its controls.
"""

from __future__ import annotations

import os
from typing import Any, Sequence

import torch

from sb3_tempo.envs.batched_core import BatchedHumanoidVecEnv, check_no_rendering
from sb3_tempo.envs.cmu_humanoid import HumanoidEnv
from sb3_tempo.envs.cpu_simulation import ThreadedSimulation, available_cores
from sb3_tempo.motion import MotionClip, MotionLibrary


class CMUHumanoidVecEnv(BatchedHumanoidVecEnv):
    """``n_envs`` characters (the CMU humanoid unless ``character=`` says otherwise) following
    reference clips in one process, stepped by threads.

    Each env behaves as one :class:`~sb3_tempo.envs.HumanoidEnv` with the same options and
    simulator: from the same state and actions it follows the same trajectory, falls and is
    truncated at the same steps. The VecEnv auto-resets as SB3's ``DummyVecEnv`` does; infos,
    batched views and seeding are :class:`~sb3_tempo.envs.batched_core.BatchedHumanoidVecEnv`'s
    (one torch generator: the same seed and actions give the same episodes, not the same draws
    as ``CMUHumanoidEnv``'s ``np_random``).

    :param motion: as :class:`CMUHumanoidEnv` (a name, path, clip, list or MotionLibrary).
    :param n_envs: number of envs.
    :param seed: seed of the reset draws (default: random).
    :param n_threads: threads stepping the physics (default: the cores this process may use, at most ``n_envs``).
    :param infos: ``"full"`` (``qpos``, ``qvel``, pose errors, ``ref_time``, ``clip_index``) or
        ``"minimal"`` (``pose_error``, ``clip_index``).
    :param env_kwargs: the :class:`HumanoidEnv` options (rendering is not supported), ``character``
        included (e.g. ``character="humanoid3d"``).
    """

    def __init__(
        self,
        motion: str | os.PathLike | MotionClip | MotionLibrary | Sequence[str | os.PathLike | MotionClip] = "walk",
        n_envs: int = 8,
        seed: int | None = None,
        n_threads: int | None = None,
        infos: str = "full",
        **env_kwargs: Any,
    ) -> None:
        template = HumanoidEnv(motion=motion, **check_no_rendering(env_kwargs, type(self).__name__))
        threads = available_cores() if n_threads is None else n_threads

        def simulation(env: HumanoidEnv, n: int) -> ThreadedSimulation:
            return ThreadedSimulation(env.model, n, env.physics_substeps, threads)

        super().__init__(template, simulation, torch.device("cpu"), n_envs, seed, infos)

    @property
    def n_threads(self) -> int:
        """Threads stepping the physics."""
        return self.sim.n_threads


__all__ = ["CMUHumanoidVecEnv"]
