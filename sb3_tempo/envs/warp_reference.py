"""Reference clips on a torch device: batched clip-time lookups for the MuJoCo Warp vector env.

:class:`DeviceClips` holds every clip of a :class:`~sb3_tempo.motion.MotionLibrary` as padded
float64 tensors and evaluates ``qpos``/``qvel`` for a batch of (clip, time) pairs with the
semantics of :meth:`MotionClip.qpos_at` / :meth:`MotionClip.qvel_at` (linear interpolation,
slerp for the root, cyclic time with the cycle offset and, where the clip has one, the cycle
yaw for loops, held end frames otherwise).
:func:`to_episode_frame` turns them by each world's yaw and offset as
:class:`~sb3_tempo.envs.CMUHumanoidEnv` does for its episode. Nothing here touches the host
after construction.
"""

from __future__ import annotations

import math

import torch

from sb3_tempo.motion import MotionLibrary

_EPS = 1e-12


def quat_multiply_torch(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Return the Hamilton product ``a * b`` of ``(..., 4)`` quaternions ``w, x, y, z``."""
    aw, ax, ay, az = a.unbind(-1)
    bw, bx, by, bz = b.unbind(-1)
    return torch.stack(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ],
        dim=-1,
    )


def quat_normalize_torch(q: torch.Tensor) -> torch.Tensor:
    """Return ``(..., 4)`` quaternions scaled to unit norm."""
    return q / q.norm(dim=-1, keepdim=True).clamp_min(_EPS)


def quat_slerp_torch(a: torch.Tensor, b: torch.Tensor, alpha: torch.Tensor) -> torch.Tensor:
    """Shortest-arc slerp from ``a`` (alpha 0) to ``b`` (alpha 1), as :func:`sb3_tempo.rotations.quat_slerp`.

    :param a: ``(..., 4)`` quaternions.
    :param b: ``(..., 4)`` quaternions.
    :param alpha: ``(...)`` interpolation weights.
    """
    a, b = quat_normalize_torch(a), quat_normalize_torch(b)
    alpha = alpha.unsqueeze(-1)
    dot = (a * b).sum(-1, keepdim=True)
    b = torch.where(dot < 0.0, -b, b)
    theta = torch.arccos(dot.abs().clamp(-1.0, 1.0))
    sin_theta = torch.sin(theta)
    near = sin_theta < 1e-6
    safe = torch.where(near, torch.ones_like(sin_theta), sin_theta)
    wa = torch.where(near, 1.0 - alpha, torch.sin((1.0 - alpha) * theta) / safe)
    wb = torch.where(near, alpha, torch.sin(alpha * theta) / safe)
    return quat_normalize_torch(wa * a + wb * b)


def forward_yaw_torch(quat: torch.Tensor, forward_axis: int) -> torch.Tensor:
    """Return the yaw (rad) of the body axis ``forward_axis`` (0 x, 1 y, 2 z) rotated by ``(..., 4)`` quaternions."""
    w, x, y, z = quat.unbind(-1)
    # the first two rows of the rotation matrix, column ``forward_axis``
    if forward_axis == 0:
        fx, fy = 1 - 2 * (y * y + z * z), 2 * (x * y + w * z)
    elif forward_axis == 1:
        fx, fy = 2 * (x * y - w * z), 1 - 2 * (x * x + z * z)
    else:
        fx, fy = 2 * (x * z + w * y), 2 * (y * z - w * x)
    return torch.atan2(fy, fx)


class DeviceClips:
    """The clips of a library as padded tensors on ``device``, evaluated in batches.

    :param library: the clips (and their sampling weights).
    :param device: torch device of the tensors.
    """

    def __init__(self, library: MotionLibrary, device: torch.device | str) -> None:
        self.device = torch.device(device)
        clips = library.clips
        f64 = dict(dtype=torch.float64, device=self.device)
        frames = max(clip.num_frames for clip in clips)
        nq, nv = clips[0].qpos.shape[1], clips[0].qvel.shape[1]
        self.qpos = torch.zeros((len(clips), frames, nq), **f64)
        self.qvel = torch.zeros((len(clips), frames, nv), **f64)
        for index, clip in enumerate(clips):
            self.qpos[index, : clip.num_frames] = torch.as_tensor(clip.qpos.copy(), **f64)
            self.qvel[index, : clip.num_frames] = torch.as_tensor(clip.qvel.copy(), **f64)
        self.num_frames = torch.tensor([clip.num_frames for clip in clips], dtype=torch.int64, device=self.device)
        self.fps = torch.tensor([clip.fps for clip in clips], **f64)
        self.duration = torch.tensor([clip.duration for clip in clips], **f64)
        self.loop = torch.tensor([clip.loop for clip in clips], dtype=torch.bool, device=self.device)
        self.cycle_offset = torch.stack([torch.as_tensor(clip.cycle_offset.copy(), **f64) for clip in clips])
        # only the turn modulo a full circle moves frames; clips without cycle_yaw do not turn
        psi = [math.remainder(float(getattr(clip, "cycle_yaw", 0.0)), 2.0 * math.pi) if clip.loop else 0.0 for clip in clips]
        self.cycle_yaw = torch.tensor(psi, **f64)
        self.origin_xy = torch.stack([torch.as_tensor(clip.qpos[0, :2].copy(), **f64) for clip in clips])
        self.weights = torch.as_tensor(library.weights, **f64)

    def __len__(self) -> int:
        return int(self.num_frames.shape[0])

    def _locate(self, clip: torch.Tensor, t: torch.Tensor) -> tuple[torch.Tensor, ...]:
        """Return (cycles, i0, i1, alpha, wrapped) for clip indices and times of the same shape."""
        frames = self.num_frames[clip]
        frames_f = frames.to(torch.float64)
        duration, fps, loop = self.duration[clip], self.fps[clip], self.loop[clip]
        cycles = torch.where(loop, torch.floor(t / duration), torch.zeros_like(t))
        local = torch.where(
            loop,
            torch.minimum(((t - cycles * duration) * fps).clamp_min(0.0), frames_f),
            torch.minimum((t * fps).clamp_min(0.0), frames_f - 1.0),
        )
        i0 = torch.minimum(torch.floor(local).to(torch.int64), frames - 1)
        alpha = local - i0.to(torch.float64)
        i1 = torch.where(loop, i0 + 1, torch.minimum(i0 + 1, frames - 1))
        wrapped = i1 >= frames
        i1 = torch.where(wrapped, torch.zeros_like(i1), i1)
        return cycles, i0, i1, alpha, wrapped

    def qpos_qvel_at(self, clip: torch.Tensor, t: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Return clip-frame ``qpos`` ``(..., nq)`` and ``qvel`` ``(..., nv)`` (float64).

        :param clip: int64 clip indices, any shape.
        :param t: float64 clip times (s), the same shape.
        """
        cycles, i0, i1, alpha, wrapped = self._locate(clip, t)
        q0 = self.qpos[clip, i0]
        q1 = self.advance(self.qpos[clip, i1], wrapped.to(torch.float64), clip)
        a = alpha.unsqueeze(-1)
        qpos = (1.0 - a) * q0 + a * q1
        qpos[..., 3:7] = quat_slerp_torch(q0[..., 3:7], q1[..., 3:7], alpha)
        qpos = self.advance(qpos, cycles, clip)
        psi = self.cycle_yaw[clip]
        qvel = (1.0 - a) * self.qvel[clip, i0] + a * _turn_velocity(self.qvel[clip, i1], wrapped * psi)
        return qpos, _turn_velocity(qvel, cycles * psi)

    def advance(self, qpos: torch.Tensor, cycles: torch.Tensor, clip: torch.Tensor) -> torch.Tensor:
        """Return ``qpos`` frames moved on by whole ``cycles`` of their clip's loop
        (:func:`sb3_tempo.motion.clip.advance_cycles` where it exists: offset, then turn about frame 0's root).

        :param qpos: ``(..., nq)``; :param cycles: ``(...)`` float64; :param clip: ``(...)`` int64.
        """
        out = qpos.clone()
        k = torch.where(self.loop[clip], cycles, torch.zeros_like(cycles))
        offset, psi, origin = self.cycle_offset[clip], self.cycle_yaw[clip], self.origin_xy[clip]
        turning = psi.abs() >= 1e-12
        straight_xy = out[..., :2] + k.unsqueeze(-1) * offset[..., :2]
        turn = k * psi
        c, s = torch.cos(turn), torch.sin(turn)
        half = torch.where(turning, torch.sin(0.5 * psi), torch.ones_like(psi))
        gain = torch.sin(0.5 * turn) / half  # sum_{j<k} R(j psi) d = R((k - 1) psi / 2) d sin(k psi / 2) / sin(psi / 2)
        mid = 0.5 * (k - 1.0) * psi
        cm, sm = torch.cos(mid), torch.sin(mid)
        rx, ry = out[..., 0] - origin[..., 0], out[..., 1] - origin[..., 1]
        x = origin[..., 0] + c * rx - s * ry + gain * (cm * offset[..., 0] - sm * offset[..., 1])
        y = origin[..., 1] + s * rx + c * ry + gain * (sm * offset[..., 0] + cm * offset[..., 1])
        out[..., :2] = torch.where(turning.unsqueeze(-1), torch.stack([x, y], dim=-1), straight_xy)
        out[..., 2] += k * offset[..., 2]
        zero = torch.zeros_like(turn)
        frame = torch.stack([torch.cos(0.5 * turn), zero, zero, torch.sin(0.5 * turn)], dim=-1)
        turned = quat_normalize_torch(quat_multiply_torch(frame, out[..., 3:7]))
        out[..., 3:7] = torch.where(turning.unsqueeze(-1), turned, out[..., 3:7])
        return out


def _turn_velocity(qvel: torch.Tensor, yaw: torch.Tensor) -> torch.Tensor:
    """``qvel`` with its world-frame linear velocity turned by ``yaw`` (rad) about z."""
    c, s = torch.cos(yaw), torch.sin(yaw)
    out = qvel.clone()
    out[..., 0] = c * qvel[..., 0] - s * qvel[..., 1]
    out[..., 1] = s * qvel[..., 0] + c * qvel[..., 1]
    return out


def to_episode_frame(
    qpos: torch.Tensor, qvel: torch.Tensor, yaw: torch.Tensor, offset: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor]:
    """Turn clip-frame states by each episode's ``yaw`` about z and move them by ``offset`` (in place).

    :param qpos: ``(..., nq)``; :param qvel: ``(..., nv)``.
    :param yaw: ``(...)`` radians; broadcast against the leading shape.
    :param offset: ``(..., 3)`` metres.
    """
    c, s = torch.cos(yaw), torch.sin(yaw)
    x, y = qpos[..., 0].clone(), qpos[..., 1].clone()
    qpos[..., 0] = c * x - s * y + offset[..., 0]
    qpos[..., 1] = s * x + c * y + offset[..., 1]
    qpos[..., 2] += offset[..., 2]
    half = 0.5 * yaw
    frame = torch.stack([torch.cos(half), torch.zeros_like(half), torch.zeros_like(half), torch.sin(half)], dim=-1)
    qpos[..., 3:7] = quat_multiply_torch(frame.expand_as(qpos[..., 3:7]), qpos[..., 3:7])
    vx, vy = qvel[..., 0].clone(), qvel[..., 1].clone()
    qvel[..., 0] = c * vx - s * vy
    qvel[..., 1] = s * vx + c * vy
    # qvel[3:6] is the body-frame angular velocity: a change of world frame leaves it as it is.
    return qpos, qvel


__all__ = ["DeviceClips", "forward_yaw_torch", "quat_multiply_torch", "quat_slerp_torch", "to_episode_frame"]
