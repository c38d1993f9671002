"""A character's position servos: which hinge each actuator drives, the affine map between
hinge target angles and actuator controls (:class:`ServoMap`), and the servo options
(stiffness, damping, force limit) applied to a model (:func:`scale_servos`).

Each actuator is a position servo whose target angle is ``(gain * ctrl + bias0) / kp``, so
``ctrl = target * kp / gain - bias0 / gain``. An action is a control relative to the map's
``ctrl_center``: ``ctrl = action + ctrl_center``, clamped to the ctrlrange [-1, 1]. With the
default centre 0 an action is the control itself (action 0 targets the middle of every servo's
range); :meth:`ServoMap.centred_on` moves action 0 onto a pose, and the action bounds
``[-1 - ctrl_center, 1 - ctrl_center]`` still reach every servo's whole range.
"""

from __future__ import annotations

import dataclasses

import mujoco
import numpy as np

from sb3_tempo.character import CharacterSpec


@dataclasses.dataclass(frozen=True, eq=False)
class ServoMap:
    """The actuators of a model as servos on the character's hinges.

    :param actuator_hinge: ``(nu,)`` hinge index (``hinge_names`` order) driven by each actuator.
    :param ctrl_scale: ``(nu,)`` ``kp / gain``; :param ctrl_shift: ``(nu,)`` ``-bias0 / gain``.
    :param actuator_names: actuator names without the character's prefix, in action order.
    :param num_hinges: number of hinges of the character.
    :param ctrl_center: ``(nu,)`` control that action 0 stands for (``None``: zeros).
    """

    actuator_hinge: np.ndarray
    ctrl_scale: np.ndarray
    ctrl_shift: np.ndarray
    actuator_names: tuple[str, ...]
    num_hinges: int
    ctrl_center: np.ndarray | None = None

    def __post_init__(self) -> None:
        center = np.zeros(len(self.actuator_hinge)) if self.ctrl_center is None else np.asarray(self.ctrl_center, dtype=np.float64)
        if center.shape != (len(self.actuator_hinge),):
            raise ValueError(f"ctrl_center: expected {len(self.actuator_hinge)} controls, got shape {center.shape}")
        if not np.all(np.abs(center) <= 1.0):
            raise ValueError(f"ctrl_center: expected controls in [-1, 1], got {float(center[~(np.abs(center) <= 1.0)][0])}")
        object.__setattr__(self, "ctrl_center", center)

    @classmethod
    def from_model(cls, model: mujoco.MjModel, character: CharacterSpec) -> ServoMap:
        """Read the servo map of ``model`` (after :func:`scale_servos`, which keeps it).

        :param model: a model whose every actuator is a position servo on one hinge.
        :param character: the character (root joint size, name prefix, hinge count).
        """
        joint_ids = model.actuator_trnid[:, 0]
        if np.any(model.jnt_type[joint_ids] != mujoco.mjtJoint.mjJNT_HINGE):
            raise RuntimeError(f"{character.name}: every actuator should drive one hinge")
        gain = model.actuator_gainprm[:, 0].copy()
        kp = -model.actuator_biasprm[:, 1].copy()
        bias0 = model.actuator_biasprm[:, 0].copy()
        if np.any(gain <= 0) or np.any(kp <= 0):
            raise RuntimeError(f"{character.name}: the actuators are not position servos with positive gains")
        names = tuple(mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_ACTUATOR, i)[len(character.body_prefix) :] for i in range(model.nu))
        return cls(model.jnt_qposadr[joint_ids] - character.root_qpos, kp / gain, -bias0 / gain, names, character.num_hinges)

    @property
    def nu(self) -> int:
        """Number of actuators (the action size)."""
        return len(self.actuator_hinge)

    @property
    def action_low(self) -> np.ndarray:
        """``(nu,)`` float32 lowest action (control -1)."""
        return (-1.0 - self.ctrl_center).astype(np.float32)

    @property
    def action_high(self) -> np.ndarray:
        """``(nu,)`` float32 highest action (control 1)."""
        return (1.0 - self.ctrl_center).astype(np.float32)

    def centred_on(self, hinge_angles: np.ndarray | None) -> ServoMap:
        """Return this map with action 0 targeting ``hinge_angles`` (``None``: control 0, the ranges' middles).

        :param hinge_angles: ``(num_hinges,)`` angles in rad, hinge order; clipped into the servos' ranges.
        """
        center = None if hinge_angles is None else self.hinge_pose_to_ctrl(hinge_angles).astype(np.float64)
        return dataclasses.replace(self, ctrl_center=center)

    def hinge_pose_to_ctrl(self, hinge_angles: np.ndarray) -> np.ndarray:
        """Return the servo controls (float32, clipped to [-1, 1]) targeting ``hinge_angles``.

        :param hinge_angles: ``(..., num_hinges)`` target angles in rad, hinge order.
        """
        angles = np.asarray(hinge_angles, dtype=np.float64)
        if angles.shape[-1:] != (self.num_hinges,):
            raise ValueError(f"hinge_angles: expected shape (..., {self.num_hinges}), got {angles.shape}")
        ctrl = angles[..., self.actuator_hinge] * self.ctrl_scale + self.ctrl_shift
        return np.clip(ctrl, -1.0, 1.0).astype(np.float32)

    def hinge_pose_to_action(self, hinge_angles: np.ndarray) -> np.ndarray:
        """Return the action (float32, within the action bounds) whose servo targets are ``hinge_angles``.

        :param hinge_angles: ``(..., num_hinges)`` target angles in rad, hinge order.
        """
        ctrl = self.hinge_pose_to_ctrl(hinge_angles)
        if not self.ctrl_center.any():
            return ctrl
        return (ctrl - self.ctrl_center).astype(np.float32)

    def action_to_ctrl(self, action: np.ndarray) -> np.ndarray:
        """Return the float64 controls (clamped to [-1, 1]) that ``action`` applies.

        :param action: ``(..., nu)`` actions.
        """
        action = np.asarray(action, dtype=np.float64)
        if action.shape[-1:] != (self.nu,):
            raise ValueError(f"action: expected shape (..., {self.nu}), got {action.shape}")
        return np.clip(action + self.ctrl_center, -1.0, 1.0)

    def action_to_hinge_pose(self, action: np.ndarray) -> np.ndarray:
        """Return the ``(..., num_hinges)`` servo target angles (rad, hinge order) of ``action``.

        :param action: ``(..., nu)`` actions; controls outside [-1, 1] are clipped first.
        """
        ctrl = self.action_to_ctrl(action)
        angles = np.empty_like(ctrl)
        angles[..., self.actuator_hinge] = (ctrl - self.ctrl_shift) / self.ctrl_scale
        return angles


def scale_servos(model: mujoco.MjModel, stiffness: float, damping_ratio: float | None, force: float) -> None:
    """Scale the position servos of ``model`` in place; the ctrl -> target angle map stays the same.

    :param stiffness: factor on every servo's ``kp`` (and its gain and offset).
    :param damping_ratio: ``None`` keeps the model's damping; ``r`` sets the velocity bias to ``-r * kp``.
    :param force: factor on the force limits.
    """
    if stiffness != 1.0:  # target = (gain * ctrl + bias0) / kp: scale all three together
        model.actuator_gainprm[:, 0] *= stiffness
        model.actuator_biasprm[:, :2] *= stiffness
    if damping_ratio is not None:
        model.actuator_biasprm[:, 2] = damping_ratio * model.actuator_biasprm[:, 1]  # -ratio * kp
    if force != 1.0:
        model.actuator_forcerange[:] *= force


__all__ = ["ServoMap", "scale_servos"]
