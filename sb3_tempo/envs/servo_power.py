"""The servos' mechanical power, which ``energy_weight`` charges for: :class:`ServoPower`.

At the end of each control step the env charges ``energy_weight * P / 1000`` (``P`` in watts, so
the weight is a cost per kilowatt and step), with ``P = sum_a |f_a * v_a|`` over the actuators:
``f_a`` the force MuJoCo's actuator model gives in that state (``gain * drive + bias0 + bias1 *
length + bias2 * velocity``, clamped to the force range) and ``v_a`` the actuator's velocity. The
drive is the servo's activation where its control is filtered (the CMU humanoid: a first-order
filter of one control step) and the control itself otherwise (humanoid3d). Positive and negative
work both cost, as in the energy terms of legged-locomotion work: a policy that pushes its
joints back and forth at full force pays for every swing.

Everything reads the hinges' angles and velocities, which every observation holds, and the drive,
which :meth:`ServoPower.drive_after_step` replays from the controls: so a replay buffer's
transitions can be charged after the fact (``benchmarks/relabel_stride_pay.py --energy-weight``)
exactly as the env charged them. The arithmetic works on numpy arrays and torch tensors alike, for
the CPU env, the batched envs and the relabel.
"""

from __future__ import annotations

from typing import Any

import mujoco
import numpy as np

from sb3_tempo.character import CharacterSpec
from sb3_tempo.envs.layout import ROOT_OBSERVATION_SIZE

#: Watts per kilowatt: ``energy_weight`` is a cost per kilowatt of servo power and step.
WATTS_PER_KW = 1000.0


class ServoPower:
    """The mechanical power of a character's servos, from hinge states and servo drives.

    :param model: the character's model (after :func:`~sb3_tempo.envs.servos.scale_servos`); every
        actuator drives one hinge.
    :param character: the character (its root's qpos and dof sizes).
    :param substeps: MuJoCo steps per control step (for the filter's replay).
    """

    def __init__(self, model: mujoco.MjModel, character: CharacterSpec, substeps: int) -> None:
        joints = model.actuator_trnid[:, 0]
        if np.any(model.jnt_type[joints] != mujoco.mjtJoint.mjJNT_HINGE):
            raise RuntimeError(f"{character.name}: every actuator should drive one hinge")
        if np.any(model.actuator_gaintype != int(mujoco.mjtGain.mjGAIN_FIXED)) or np.any(model.actuator_biastype > int(mujoco.mjtBias.mjBIAS_AFFINE)):
            raise RuntimeError(f"{character.name}: the servo power needs fixed gains and affine biases")
        dyntypes = set(model.actuator_dyntype.tolist())
        if not (dyntypes <= {int(mujoco.mjtDyn.mjDYN_NONE)} or dyntypes == {int(mujoco.mjtDyn.mjDYN_FILTER)}):
            raise RuntimeError(f"{character.name}: the servo power needs unfiltered controls or first-order filters on every servo")
        if model.na and np.any(model.actuator_actearly):
            raise RuntimeError(f"{character.name}: the servo power does not model actearly servos")
        #: Whether the gain multiplies a filtered activation (else the control).
        self.filtered = bool(model.na)
        #: ``(nu,)`` index of each actuator's hinge in the hinge arrays (qpos after the root; the
        #: same index in qvel after the root's dofs).
        self.hinge = (model.jnt_qposadr[joints] - character.root_qpos).astype(np.int64)
        self.gear = model.actuator_gear[:, 0].copy()
        self.gain = model.actuator_gainprm[:, 0].copy()
        self.bias = model.actuator_biasprm[:, :3].T.copy()  # (3, nu)
        limited = model.actuator_forcelimited.astype(bool)
        self.force_low = np.where(limited, model.actuator_forcerange[:, 0], -np.inf)
        self.force_high = np.where(limited, model.actuator_forcerange[:, 1], np.inf)
        self.ctrl_low = np.where(model.actuator_ctrllimited.astype(bool), model.actuator_ctrlrange[:, 0], -np.inf)
        self.ctrl_high = np.where(model.actuator_ctrllimited.astype(bool), model.actuator_ctrlrange[:, 1], np.inf)
        #: Per MuJoCo step, the share of the gap to the control the filter closes (Euler: ``dt / tau``).
        self.filter_rate = model.opt.timestep / np.maximum(model.actuator_dynprm[:, 0], mujoco.mjMINVAL) if self.filtered else None
        self.substeps = int(substeps)

    def _like(self, values: np.ndarray, reference: Any) -> Any:
        if isinstance(reference, np.ndarray):
            return values
        import torch

        return torch.as_tensor(values, dtype=reference.dtype, device=reference.device)

    def power(self, drive: Any, hinge_qpos: Any, hinge_qvel: Any) -> Any:
        """Return the servos' mechanical power ``(..., )`` in watts.

        :param drive: ``(..., nu)`` what each servo's gain multiplies: its activation where the
            servos filter their controls (``data.act``), else its control (``data.ctrl``; clamped here).
        :param hinge_qpos: ``(..., num_hinges)`` hinge angles (qpos after the root).
        :param hinge_qvel: ``(..., num_hinges)`` hinge velocities (qvel after the root's dofs).
        """
        like = lambda values: self._like(values, hinge_qpos)  # noqa: E731
        if not self.filtered:
            drive = self.clamped_ctrl(drive)
        gear, hinge = like(self.gear), self.hinge if isinstance(hinge_qpos, np.ndarray) else self._hinge_index(hinge_qpos)
        length, velocity = gear * hinge_qpos[..., hinge], gear * hinge_qvel[..., hinge]
        bias = like(self.bias)
        force = like(self.gain) * drive + bias[0] + bias[1] * length + bias[2] * velocity
        low, high = like(self.force_low), like(self.force_high)
        force = np.clip(force, low, high) if isinstance(force, np.ndarray) else force.clamp(low, high)
        return abs(force * velocity).sum(-1)

    def _hinge_index(self, reference: Any) -> Any:
        import torch

        return torch.as_tensor(self.hinge, device=reference.device)

    def clamped_ctrl(self, ctrl: Any) -> Any:
        """``ctrl`` clamped to the actuators' control range, as MuJoCo applies it."""
        low, high = self._like(self.ctrl_low, ctrl), self._like(self.ctrl_high, ctrl)
        return np.clip(ctrl, low, high) if isinstance(ctrl, np.ndarray) else ctrl.clamp(low, high)

    def drive_after_step(self, drive: Any, ctrl: Any) -> Any:
        """Return the drive at the end of a control step that held ``ctrl``.

        :param drive: ``(..., nu)`` the drive at the step's start (ignored for unfiltered servos).
        :param ctrl: ``(..., nu)`` the step's controls (``action + ctrl_center``), clamped here.
        """
        ctrl = self.clamped_ctrl(ctrl)
        if not self.filtered:
            return ctrl
        rate = self._like(self.filter_rate, ctrl)
        for _ in range(self.substeps):  # MuJoCo's Euler step of act_dot = (ctrl - act) / tau
            drive = drive + rate * (ctrl - drive)
        return drive


def hinge_states_from_observations(observations: np.ndarray, character: CharacterSpec) -> tuple[np.ndarray, np.ndarray]:
    """The hinge angles and velocities an env's observations hold, float64 ``(..., num_hinges)`` each.

    :param observations: ``(..., obs_size)`` observations of a :class:`~sb3_tempo.envs.HumanoidEnv` of ``character``.
    :param character: the env's character (its hinge count).
    """
    start, n = ROOT_OBSERVATION_SIZE, character.num_hinges
    values = np.asarray(observations, dtype=np.float64)
    return values[..., start : start + n], values[..., start + n : start + 2 * n]


__all__ = ["ServoPower", "WATTS_PER_KW", "hinge_states_from_observations"]
