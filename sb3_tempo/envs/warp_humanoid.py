"""``CMUHumanoidWarpVecEnv``: many CMU humanoids in one MuJoCo Warp batch, as an SB3 ``VecEnv``.

The semantics are :class:`~sb3_tempo.envs.CMUHumanoidEnv`'s (observations, actions and the
servo mapping, control and physics rates, reference state initialisation with random heading,
falls, time limit, pose error, native reward, ``info`` keys); the simulator is
``mujoco_warp`` (``pip install -e ".[gpu]"``) on one warp device, and everything per step
(observations, reference states, pose errors, falls, rewards, auto-resets) is computed there
with torch on the same memory. The host receives one packed array per step (plus the reset
observations on steps where an episode ended) and builds SB3's list of info dicts from it.

MuJoCo Warp computes in float32 (C MuJoCo in float64), so trajectories from the same state and
actions agree closely for tens of steps and then drift apart as any chaotic simulation does;
``tests/envs/test_warp_env.py`` states the tolerance.
"""

from __future__ import annotations

import os
from typing import Any, Sequence

import torch

from sb3_tempo.envs.batched_core import BatchedHumanoidVecEnv, check_no_rendering
from sb3_tempo.envs.cmu_humanoid import CMUHumanoidEnv
from sb3_tempo.envs.warp_host import FULL_INFO_KEYS, MINIMAL_INFO_KEYS
from sb3_tempo.envs.warp_simulation import WarpSimulation
from sb3_tempo.motion import MotionClip, MotionLibrary

#: What ``pip`` installs for this env.
WARP_REQUIREMENT = 'mujoco-warp>=4.0 (pip install -e ".[gpu]")'


def import_warp() -> tuple[Any, Any]:
    """Return the ``(warp, mujoco_warp)`` modules, or raise an ImportError naming the extra to install."""
    try:
        import mujoco_warp
        import warp
    except ImportError as exc:
        raise ImportError(f"CMUHumanoidWarpVecEnv needs {WARP_REQUIREMENT}: {exc}") from exc
    return warp, mujoco_warp


def default_device() -> str:
    """``"cuda:0"`` where warp sees a GPU, else ``"cpu"``."""
    wp, _ = import_warp()
    return "cuda:0" if wp.is_cuda_available() else "cpu"


class CMUHumanoidWarpVecEnv(BatchedHumanoidVecEnv):
    """``n_envs`` CMU humanoids following reference clips, simulated together by MuJoCo Warp.

    :class:`~sb3_tempo.envs.batched_core.BatchedHumanoidVecEnv` (the semantics, infos, batched
    views and seeding shared with :class:`~sb3_tempo.envs.CMUHumanoidVecEnv`) on
    ``mujoco_warp`` (``pip install -e ".[gpu]"``): the worlds' physics, and with it every
    per-step quantity, stay on one warp device; the host receives one packed array per step.

    :param motion: as :class:`CMUHumanoidEnv` (a name, path, clip, list or MotionLibrary).
    :param n_envs: number of worlds.
    :param device: warp device (``"cpu"``, ``"cuda:0"``, ...); default: the GPU if there is one.
    :param seed: seed of the reset draws (default: random).
    :param infos: ``"full"`` or ``"minimal"``.
    :param nconmax: contacts allocated per world (default: mujoco_warp's for the model).
    :param njmax: constraint rows allocated per world (default: mujoco_warp's for the model).
    :param cuda_graph: on CUDA, replay one control step's physics as a captured CUDA graph.
    :param env_kwargs: the :class:`CMUHumanoidEnv` options ``control_freq``, ``physics_timestep``,
        ``time_limit``, ``random_start``, ``randomize_heading``, ``position_noise``,
        ``observe_phase``, ``observe_stride_clock``, ``min_head_height``, ``terminate_on_contact``, ``alive_bonus``,
        ``velocity_scale``, ``velocity_weight``, ``stride_weight``, ``stride_scale``, ``energy_weight``, ``motion_weights``, ``servo_stiffness_scale``,
        ``servo_damping_ratio``, ``force_limit_scale``, ``action_center`` (rendering is not supported).
    """

    def __init__(
        self,
        motion: str | os.PathLike | MotionClip | MotionLibrary | Sequence[str | os.PathLike | MotionClip] = "walk",
        n_envs: int = 16,
        device: str | None = None,
        seed: int | None = None,
        infos: str = "full",
        nconmax: int | None = None,
        njmax: int | None = None,
        cuda_graph: bool = True,
        **env_kwargs: Any,
    ) -> None:
        wp, mjw = import_warp()
        template = CMUHumanoidEnv(motion=motion, **check_no_rendering(env_kwargs, type(self).__name__))
        self.device = str(wp.get_device(device if device is not None else default_device()))
        torch_device = torch.device(wp.device_to_torch(self.device))

        def simulation(env: CMUHumanoidEnv, n: int) -> WarpSimulation:
            return WarpSimulation(wp, mjw, env.model, n, self.device, torch_device, env.physics_substeps, nconmax, njmax, cuda_graph)

        super().__init__(template, simulation, torch_device, n_envs, seed, infos)

    mjw_model = property(lambda self: self.sim.mjw_model, doc="The MuJoCo Warp model.")
    mjw_data = property(lambda self: self.sim.mjw_data, doc="The MuJoCo Warp data of all worlds.")


__all__ = ["CMUHumanoidWarpVecEnv", "FULL_INFO_KEYS", "MINIMAL_INFO_KEYS", "WARP_REQUIREMENT", "default_device", "import_warp"]
