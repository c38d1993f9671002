"""The MuJoCo Warp batch behind :class:`~sb3_tempo.envs.CMUHumanoidWarpVecEnv`: the device model
and data, torch views of their arrays (same memory), one control step of physics (replayed as a
captured CUDA graph where possible) and resets of chosen worlds to given states.

The warp modules come in as arguments (see :func:`~sb3_tempo.envs.warp_humanoid.import_warp`),
so importing this module never imports warp.
"""

from __future__ import annotations

import warnings
from typing import Any

import mujoco
import torch

from sb3_tempo.rotations import quat_to_matrix_torch


class WarpSimulation:
    """``n_worlds`` copies of ``model`` stepped together on one warp device.

    :param wp: the ``warp`` module; :param mjw: the ``mujoco_warp`` module.
    :param model: the host model (servos already scaled).
    :param n_worlds: number of worlds.
    :param device: warp device name; :param torch_device: the same device for torch.
    :param substeps: MuJoCo steps per control step.
    :param nconmax: contacts allocated per world (``None``: mujoco_warp's default).
    :param njmax: constraint rows allocated per world (``None``: mujoco_warp's default).
    :param cuda_graph: on CUDA, replay one control step's physics as a captured CUDA graph.
    """

    def __init__(
        self,
        wp: Any,
        mjw: Any,
        model: mujoco.MjModel,
        n_worlds: int,
        device: str,
        torch_device: torch.device,
        substeps: int,
        nconmax: int | None = None,
        njmax: int | None = None,
        cuda_graph: bool = True,
    ) -> None:
        self._wp, self._mjw = wp, mjw
        self.device, self.torch_device, self.substeps = device, torch_device, substeps
        with wp.ScopedDevice(device):
            self.mjw_model = mjw.put_model(model)
            self.mjw_data = mjw.make_data(model, nworld=n_worlds, nconmax=nconmax, njmax=njmax)
        data = self.mjw_data
        # torch views of the warp arrays (same memory)
        self.qpos, self.qvel = wp.to_torch(data.qpos), wp.to_torch(data.qvel)
        self.ctrl, self.act = wp.to_torch(data.ctrl), wp.to_torch(data.act) if model.na else None
        self.xpos = wp.to_torch(data.xpos)
        # mujoco-warp 4.1 keeps body rotations as quaternions only (no ``xmat``)
        self._xmat = wp.to_torch(data.xmat) if hasattr(data, "xmat") else None
        self._xquat = wp.to_torch(data.xquat)
        self.contact_geom = wp.to_torch(data.contact.geom)
        self.contact_world = wp.to_torch(data.contact.worldid)
        self.nacon = wp.to_torch(data.nacon)
        self._reset_mask = torch.zeros(n_worlds, dtype=torch.bool, device=torch_device)
        self._reset_mask_wp = wp.from_torch(self._reset_mask, dtype=wp.bool)
        self._stream = wp.stream_from_torch(torch.cuda.current_stream(torch_device)) if torch_device.type == "cuda" else None
        self._use_graph = bool(cuda_graph) and torch_device.type == "cuda"
        self._graph = None

    @property
    def xmat(self) -> torch.Tensor:
        """``(n_worlds, nbody, 3, 3)`` body-to-world rotations (from ``xquat`` where mujoco-warp has no ``xmat``)."""
        if self._xmat is not None:
            return self._xmat
        return quat_to_matrix_torch(self._xquat)

    def states(self) -> torch.Tensor:
        """``(n_worlds, nq + nv)`` float32 ``qpos ++ qvel`` of every world now."""
        return torch.cat([self.qpos, self.qvel], dim=1)

    def scope(self) -> Any:
        """Run warp on torch's current stream (CUDA) so that both see each other's writes in order."""
        wp = self._wp
        return wp.ScopedStream(self._stream) if self._stream is not None else wp.ScopedDevice(self.device)

    def _physics_body(self) -> None:
        # ``substeps`` full steps, split so that the state ends with step1 done (as CMUHumanoidEnv).
        mjw, model, data = self._mjw, self.mjw_model, self.mjw_data
        mjw.step2(model, data)
        for _ in range(self.substeps - 1):
            mjw.step(model, data)
        mjw.step1(model, data)

    def physics(self) -> None:
        """Run one control step of physics in every world (with the controls in :attr:`ctrl`)."""
        wp = self._wp
        with self.scope():
            if not self._use_graph:
                self._physics_body()
                return
            if self._graph is None:
                # This step runs plainly (and compiles the kernels); the capture only records
                # the launches for the next steps.
                self._physics_body()
                try:
                    with wp.ScopedCapture(device=self.device, stream=self._stream) as capture:
                        self._physics_body()
                    self._graph = capture.graph
                except Exception as exc:  # noqa: BLE001 - fall back to plain launches
                    warnings.warn(f"CMUHumanoidWarpVecEnv: CUDA graph capture failed ({exc}); stepping without it", stacklevel=3)
                    self._use_graph = False
                return
            wp.capture_launch(self._graph)

    def reset_worlds(self, worlds: torch.Tensor, qpos: torch.Tensor, qvel: torch.Tensor, ctrl: torch.Tensor) -> None:
        """``mj_resetData`` for ``worlds``, then their state set and the servos settled on it;
        positions, velocities and contacts are made current (what :meth:`physics` expects to start from).

        :param worlds: int64 world indices ``(k,)``.
        :param qpos: ``(k, nq)``; :param qvel: ``(k, nv)`` the new states.
        :param ctrl: ``(k, nu)`` float32 controls (and servo activations) holding the new pose.
        """
        self._reset_mask.zero_()
        self._reset_mask[worlds] = True
        with self.scope():
            self._mjw.reset_data(self.mjw_model, self.mjw_data, reset=self._reset_mask_wp)
        self.qpos[worlds] = qpos.to(torch.float32)
        self.qvel[worlds] = qvel.to(torch.float32)
        self.ctrl[worlds] = ctrl
        if self.act is not None:
            self.act[worlds] = ctrl
        with self.scope():
            self._mjw.step1(self.mjw_model, self.mjw_data)

    def close(self) -> None:
        """Release the captured graph."""
        self._graph = None


__all__ = ["WarpSimulation"]
