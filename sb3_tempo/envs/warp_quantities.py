"""What :class:`~sb3_tempo.envs.warp_humanoid.CMUHumanoidWarpVecEnv` computes from its worlds'
state each step, batched in torch on the simulator's memory: observations, pose errors, falls
and the native reward, with the formulas of :class:`~sb3_tempo.envs.CMUHumanoidEnv` (see its
module docstring)."""

from __future__ import annotations

import torch

from sb3_tempo.envs.reference import POSE_ERROR_WEIGHTS
from sb3_tempo.envs.warp_reference import forward_yaw_torch


def observations(
    qpos: torch.Tensor,
    qvel: torch.Tensor,
    xpos: torch.Tensor,
    xmat: torch.Tensor,
    root_body: int,
    end_effectors: torch.Tensor,
    phase: torch.Tensor | None = None,
    forward_axis: int = 2,
) -> torch.Tensor:
    """Return ``(w, obs_size)`` observations: root height, gravity in the root frame, root
    linear and angular velocity and end effectors in the heading frame, hinge angles and velocities.

    :param qpos: ``(w, nq)``; :param qvel: ``(w, nv)``.
    :param xpos: ``(w, nbody, 3)`` body positions; :param xmat: ``(w, nbody, 3, 3)`` body-to-world rotations.
    :param root_body: the root body's index.
    :param end_effectors: int64 body indices of the end effectors, in observation order.
    :param phase: ``(w,)`` cycle phases in [0, 1) to append as sin, cos (``None``: not observed).
    :param forward_axis: the root body's local axis the character faces (the CMU humanoid's +z: 2).
    """
    rot = xmat[:, root_body]
    fx, fy = rot[:, 0, forward_axis], rot[:, 1, forward_axis]  # the root's forward axis in world x, y
    norm = torch.hypot(fx, fy)
    ok = norm > 1e-9
    safe = torch.where(ok, norm, torch.ones_like(norm))
    c = torch.where(ok, fx / safe, torch.ones_like(norm))
    s = torch.where(ok, fy / safe, torch.zeros_like(norm))

    def heading(v: torch.Tensor) -> torch.Tensor:  # (..., 3) world vectors -> heading frame
        cc, ss = c.reshape(c.shape + (1,) * (v.dim() - 2)), s.reshape(s.shape + (1,) * (v.dim() - 2))
        return torch.stack([cc * v[..., 0] + ss * v[..., 1], -ss * v[..., 0] + cc * v[..., 1], v[..., 2]], dim=-1)

    angular = torch.einsum("wij,wj->wi", rot, qvel[:, 3:6])  # body-frame angular velocity to world
    relative = xpos[:, end_effectors] - xpos[:, root_body].unsqueeze(1)
    parts = [
        qpos[:, 2:3],
        -rot[:, 2, :],  # world gravity direction (0, 0, -1) in the root frame
        heading(qvel[:, 0:3]),
        heading(angular),
        qpos[:, 7:],
        qvel[:, 6:],
        heading(relative).reshape(len(qpos), -1),
    ]
    if phase is not None:
        angle = 2.0 * torch.pi * phase
        parts.append(torch.stack([torch.sin(angle), torch.cos(angle)], dim=1).to(qpos.dtype))
    return torch.cat(parts, dim=1)


def pose_errors(qpos: torch.Tensor, ref_qpos: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """Return ``pose_error`` and its root position (m), root rotation (rad) and joint (rad) parts, each ``(w,)`` float64.

    :param qpos: ``(w, nq)`` the worlds' states; :param ref_qpos: ``(w, nq)`` their references.
    """
    qpos, ref_qpos = qpos.to(torch.float64), ref_qpos.to(torch.float64)
    root_pos = (qpos[:, :3] - ref_qpos[:, :3]).norm(dim=1)
    q, r = qpos[:, 3:7], ref_qpos[:, 3:7]
    sign = torch.where((q * r).sum(1) >= 0.0, 1.0, -1.0).unsqueeze(1)
    chord = (q - sign * r).norm(dim=1)  # |q - r| = 2 sin(angle / 4), sign of r matched
    root_rot = 4.0 * torch.asin((0.5 * chord).clamp(max=1.0))
    joints = (qpos[:, 7:] - ref_qpos[:, 7:]).abs().mean(dim=1)
    w_pos, w_rot, w_joints = POSE_ERROR_WEIGHTS
    return w_pos * root_pos + w_rot * root_rot + w_joints * joints, root_pos, root_rot, joints


def fallen(
    obs: torch.Tensor,
    head_z_index: int,
    min_head_height: float | None,
    contacts: tuple[torch.Tensor, torch.Tensor, torch.Tensor] | None,
    fall_pairs: torch.Tensor,
) -> torch.Tensor:
    """Return ``(w,)`` whether each world has fallen: non-finite state, head too low, or a
    contact of a geom pair in ``fall_pairs``.

    :param obs: ``(w, obs_size)`` this step's observations.
    :param head_z_index: the observation index of the head's height above the root.
    :param min_head_height: metres (``None``: no head check).
    :param contacts: MuJoCo Warp's ``(contact.geom (naconmax, 2), contact.worldid (naconmax,), nacon (1,))``
        (``None``: no contact check); entries past ``nacon`` are ignored.
    :param fall_pairs: ``(ngeom, ngeom)`` bool, the pairs whose contact counts as a fall.
    """
    result = ~torch.isfinite(obs[:, :10].sum(dim=1))
    if min_head_height is not None:
        result |= obs[:, 0] + obs[:, head_z_index] < min_head_height
    if contacts is not None:
        geom, world, count = contacts
        ngeom, n_worlds = fall_pairs.shape[0], len(obs)
        geom = geom.to(torch.int64).clamp(0, ngeom - 1)
        valid = torch.arange(len(geom), device=geom.device) < count[0]
        falls = (fall_pairs[geom[:, 0], geom[:, 1]] & valid).to(torch.int64)
        world = world.to(torch.int64).clamp(0, n_worlds - 1)
        result |= torch.zeros(n_worlds, dtype=torch.int64, device=obs.device).scatter_add_(0, world, falls) > 0
    return result


def velocity_reward(
    obs: torch.Tensor, ref_qpos: torch.Tensor, ref_qvel: torch.Tensor, forward_axis: int, alive_bonus: float, velocity_scale: float,
    velocity_weight: float = 1.0,
) -> torch.Tensor:
    """Return ``alive_bonus + velocity_weight * exp(-|v - v_ref|^2 / velocity_scale^2)`` ``(w,)`` float32, ``v`` and
    ``v_ref`` the horizontal root velocities in their own heading frames.

    :param obs: ``(w, obs_size)`` (``obs[:, 4:6]``: the root's heading-frame velocity).
    :param ref_qpos: ``(w, nq)`` and :param ref_qvel: ``(w, nv)`` the references now.
    :param forward_axis: the root body's facing axis (0, 1, 2).
    """
    yaw = forward_yaw_torch(ref_qpos[:, 3:7], forward_axis)
    c, s = torch.cos(yaw), torch.sin(yaw)
    ref_vx = c * ref_qvel[:, 0] + s * ref_qvel[:, 1]
    ref_vy = -s * ref_qvel[:, 0] + c * ref_qvel[:, 1]
    error_sq = (obs[:, 4].double() - ref_vx) ** 2 + (obs[:, 5].double() - ref_vy) ** 2
    return (alive_bonus + velocity_weight * torch.exp(-error_sq / velocity_scale**2)).to(torch.float32)


__all__ = ["fallen", "observations", "pose_errors", "velocity_reward"]


def servo_controls(hinges: torch.Tensor, actuator_hinge: torch.Tensor, ctrl_scale: torch.Tensor, ctrl_shift: torch.Tensor) -> torch.Tensor:
    """Servo controls (float32, clipped to [-1, 1]) targeting ``(k, num_hinges)`` hinge angles.

    :param hinges: target angles (rad); :param actuator_hinge: int64 hinge of each actuator.
    :param ctrl_scale: ``(nu,)`` float64; :param ctrl_shift: ``(nu,)`` float64 (see :class:`~sb3_tempo.envs.servos.ServoMap`).
    """
    ctrl = hinges[:, actuator_hinge] * ctrl_scale + ctrl_shift
    return ctrl.clamp(-1.0, 1.0).to(torch.float32)
