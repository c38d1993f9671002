"""The C MuJoCo batch behind :class:`~sb3_tempo.envs.CMUHumanoidVecEnv`: one ``MjData`` per env,
stepped by a pool of threads (MuJoCo releases the GIL while it steps), and the batch's state
gathered into float64 arrays that torch tensors share, the interface of
:class:`~sb3_tempo.envs.warp_simulation.WarpSimulation` on the CPU.

Each env's control step is CMUHumanoidEnv's: ``mj_step2``, ``substeps - 1`` full ``mj_step``,
``mj_step1``, on the same model with the same float64 controls, so an env of the batch follows
the same trajectory as a :class:`~sb3_tempo.envs.CMUHumanoidEnv` from the same state and actions.
"""

from __future__ import annotations

import os
from concurrent.futures import ThreadPoolExecutor
from typing import Sequence

import mujoco
import numpy as np
import torch


def available_cores() -> int:
    """The CPU cores this process may run on."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        return os.cpu_count() or 1


class ThreadedSimulation:
    """``n_worlds`` copies of ``model`` (C MuJoCo), stepped by ``n_threads`` threads.

    :param model: the host model (servos already scaled).
    :param n_worlds: number of envs.
    :param substeps: MuJoCo steps per control step.
    :param n_threads: threads stepping the envs (each steps a fixed, contiguous share; 1: in the
        calling thread, no pool).
    """

    def __init__(self, model: mujoco.MjModel, n_worlds: int, substeps: int, n_threads: int = 1) -> None:
        if isinstance(n_threads, bool) or int(n_threads) != n_threads or n_threads < 1:
            raise ValueError(f"n_threads: expected a positive int, got {n_threads!r}")
        self.model, self.substeps = model, int(substeps)
        self.n_threads = min(int(n_threads), n_worlds)
        self.datas = [mujoco.MjData(model) for _ in range(n_worlds)]
        self.torch_device = torch.device("cpu")
        n, nbody = n_worlds, model.nbody
        self._qpos = np.zeros((n, model.nq))
        self._qvel = np.zeros((n, model.nv))
        self._ctrl = np.zeros((n, model.nu))
        self._xpos = np.zeros((n, nbody, 3))
        self._xmat = np.zeros((n, nbody, 9))
        self._contacts: list[np.ndarray] = [np.zeros((0, 2), dtype=np.int32)] * n
        self._contact_cache: tuple[torch.Tensor, torch.Tensor, torch.Tensor] | None = None
        # torch views of the batch arrays (same memory)
        self.qpos, self.qvel = torch.from_numpy(self._qpos), torch.from_numpy(self._qvel)
        #: ``(n_worlds, nu)`` float64 controls the next :meth:`physics` applies.
        self.ctrl = torch.from_numpy(self._ctrl)
        self._act = np.zeros((n, model.na)) if model.na else None
        #: ``(n_worlds, na)`` float64 servo activations now (``None`` for a model without them;
        #: read only: :meth:`reset_worlds` sets them on the envs).
        self.act = torch.from_numpy(self._act) if model.na else None
        self.xpos = torch.from_numpy(self._xpos)
        #: ``(n_worlds, nbody, 3, 3)`` body-to-world rotations.
        self.xmat = torch.from_numpy(self._xmat).view(n, nbody, 3, 3)
        self._shares = [list(share) for share in np.array_split(np.arange(n), self.n_threads) if len(share)]
        self._pool = ThreadPoolExecutor(self.n_threads, thread_name_prefix="sb3-tempo-physics") if self.n_threads > 1 else None
        for index in range(n):
            mujoco.mj_forward(model, self.datas[index])
            self._gather(index)

    # ------------------------------------------------------------------ batch views
    def states(self) -> torch.Tensor:
        """``(n_worlds, nq + nv)`` float32 ``qpos ++ qvel`` of every env now."""
        return torch.cat([self.qpos, self.qvel], dim=1).to(torch.float32)

    def _contacts_now(self) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        if self._contact_cache is None:
            geoms = np.concatenate(self._contacts) if self._contacts else np.zeros((0, 2), dtype=np.int32)
            worlds = np.repeat(np.arange(len(self._contacts)), [len(c) for c in self._contacts])
            self._contact_cache = (torch.from_numpy(geoms), torch.from_numpy(worlds), torch.tensor([len(geoms)]))
        return self._contact_cache

    @property
    def contact_geom(self) -> torch.Tensor:
        """``(ncon, 2)`` geom pairs of every env's contacts now, envs one after another."""
        return self._contacts_now()[0]

    @property
    def contact_world(self) -> torch.Tensor:
        """``(ncon,)`` the env of each contact."""
        return self._contacts_now()[1]

    @property
    def nacon(self) -> torch.Tensor:
        """``(1,)`` number of contacts of all envs together."""
        return self._contacts_now()[2]

    # ------------------------------------------------------------------ stepping
    def _gather(self, index: int) -> None:
        data = self.datas[index]
        self._qpos[index] = data.qpos
        self._qvel[index] = data.qvel
        if self._act is not None:
            self._act[index] = data.act
        self._xpos[index] = data.xpos
        self._xmat[index] = data.xmat
        self._contacts[index] = data.contact.geom.copy() if data.ncon else np.zeros((0, 2), dtype=np.int32)

    def _step_share(self, share: Sequence[int]) -> None:
        model, substeps = self.model, self.substeps
        for index in share:
            data = self.datas[index]
            data.ctrl[:] = self._ctrl[index]  # MuJoCo clamps ctrl to the ctrlrange [-1, 1]
            # ``substeps`` full steps, split so that the state ends with mj_step1 done (as CMUHumanoidEnv)
            mujoco.mj_step2(model, data)
            if substeps > 1:
                mujoco.mj_step(model, data, substeps - 1)
            mujoco.mj_step1(model, data)
            self._gather(index)

    def physics(self) -> None:
        """Run one control step of physics in every env (with the controls in :attr:`ctrl`)."""
        self._contact_cache = None
        if self._pool is None:
            self._step_share(self._shares[0])
            return
        for future in [self._pool.submit(self._step_share, share) for share in self._shares]:
            future.result()

    def reset_worlds(self, worlds: torch.Tensor, qpos: torch.Tensor, qvel: torch.Tensor, ctrl: torch.Tensor) -> None:
        """``mj_resetData`` for ``worlds``, then their state set, the servos settled on it and
        ``mj_forward`` (as :meth:`CMUHumanoidEnv.reset`).

        :param worlds: int64 env indices ``(k,)``.
        :param qpos: ``(k, nq)``; :param qvel: ``(k, nv)`` the new states.
        :param ctrl: ``(k, nu)`` controls (and servo activations) holding the new pose.
        """
        self._contact_cache = None
        qpos_host, qvel_host = qpos.to(torch.float64).numpy(), qvel.to(torch.float64).numpy()
        ctrl_host = ctrl.to(torch.float64).numpy()
        for row, index in enumerate(worlds.tolist()):
            data = self.datas[index]
            mujoco.mj_resetData(self.model, data)
            data.qpos[:] = qpos_host[row]
            data.qvel[:] = qvel_host[row]
            data.ctrl[:] = ctrl_host[row]
            if self.model.na:
                data.act[:] = ctrl_host[row]
            self._ctrl[index] = ctrl_host[row]
            mujoco.mj_forward(self.model, data)
            self._gather(index)

    def close(self) -> None:
        """Stop the thread pool."""
        if self._pool is not None:
            self._pool.shutdown(wait=True)
            self._pool = None


__all__ = ["ThreadedSimulation", "available_cores"]
