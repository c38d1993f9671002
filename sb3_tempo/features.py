"""Motion features: the one function that turns windows of humanoid states into what the
discriminators see.

A *state* row is ``qpos (63) ++ qvel (62)`` (see :mod:`sb3_tempo.humanoid`). The paper's
frame feature is ``m_t = [root pos, root rot, joint angles, root lin vel, root ang vel,
joint vels]``; :func:`window_features` expresses it so that it does not depend on where the
humanoid stands or which way it faces: every frame of a window is written in the *heading
frame* (a yaw-only rotation about world z) of the window's FIRST frame, with root positions
relative to that frame's root ``x, y`` (the height ``z`` stays absolute, since it matters).

The heading is the yaw of the root body's local +z axis (the CMU root faces +z) projected
on the ground. A root whose +z points straight up or down has no heading; ``atan2(0, 0) = 0``
then picks yaw 0, so the features stay finite.

Layout of one frame's :data:`FRAME_FEATURE_SIZE` = 127 features (:data:`FRAME_FEATURE_SLICES`):

==================  =====  ======================================================================
name                size   meaning (all vectors in the first frame's heading frame)
==================  =====  ======================================================================
``root_pos``        3      root ``x, y`` minus the first frame's root ``x, y``, then absolute ``z``
``root_rot``        6      root orientation as AMP's tangent/normal: rotation-matrix columns 0, 2
``joint_pos``       56     hinge angles (rad), :data:`sb3_tempo.humanoid.HINGE_NAMES` order
``root_lin_vel``    3      root linear velocity (m/s)
``root_ang_vel``    3      root angular velocity (rad/s), converted body -> world -> heading frame
``joint_vel``       56     hinge velocities (rad/s)
==================  =====  ======================================================================

A window of ``w`` frames gives ``w * 127`` features, frame after frame (frame 0 first). For
``w = 1`` this is the local frame feature ``m_t`` in its own heading frame (``x = y = 0``).
"""

from __future__ import annotations

from typing import Sequence

import numpy as np
import torch

from sb3_tempo.humanoid import NQ, NUM_HINGES, STATE_SIZE

FRAME_FEATURE_SLICES: dict[str, slice] = {
    "root_pos": slice(0, 3),
    "root_rot": slice(3, 9),
    "joint_pos": slice(9, 9 + NUM_HINGES),
    "root_lin_vel": slice(65, 68),
    "root_ang_vel": slice(68, 71),
    "joint_vel": slice(71, 71 + NUM_HINGES),
}
FRAME_FEATURE_SIZE: int = 3 + 6 + NUM_HINGES + 3 + 3 + NUM_HINGES  # 127

# The (x, y, z) vectors of a frame's features: root_pos, root_rot's two columns; root_lin_vel, root_ang_vel.
_VECTOR_BLOCKS = (slice(0, 9), slice(65, 71))

# Column ranges of a state row (qpos ++ qvel).
_ROOT_POS = slice(0, 3)
_ROOT_QUAT = slice(3, 7)
_HINGE_POS = slice(7, NQ)
_ROOT_LIN_VEL = slice(NQ, NQ + 3)
_ROOT_ANG_VEL = slice(NQ + 3, NQ + 6)
_HINGE_VEL = slice(NQ + 6, STATE_SIZE)


def pack_states(qpos: np.ndarray, qvel: np.ndarray) -> np.ndarray:
    """Return state rows ``qpos ++ qvel`` as float32, shape ``(..., 125)``.

    :param qpos: ``(..., 63)`` generalized positions.
    :param qvel: ``(..., 62)`` generalized velocities, same leading shape.
    """
    qpos = np.asarray(qpos)
    qvel = np.asarray(qvel)
    if qpos.shape[-1:] != (NQ,):
        raise ValueError(f"qpos: expected shape (..., {NQ}), got {qpos.shape}")
    if qvel.shape != qpos.shape[:-1] + (STATE_SIZE - NQ,):
        raise ValueError(f"qvel: expected shape {qpos.shape[:-1] + (STATE_SIZE - NQ,)}, got {qvel.shape}")
    return np.concatenate([qpos, qvel], axis=-1).astype(np.float32, copy=False)


def as_state_tensor(states: np.ndarray | torch.Tensor, name: str = "states") -> torch.Tensor:
    """Return ``states`` as a floating torch tensor (numpy becomes float32) and check the last axis.

    :param states: ``(..., 125)`` state rows.
    :param name: the argument name used in error messages.
    """
    if isinstance(states, torch.Tensor):
        tensor = states if states.is_floating_point() else states.float()
    else:
        tensor = torch.as_tensor(np.asarray(states, dtype=np.float32))
    if tensor.ndim < 2 or tensor.shape[-1] != STATE_SIZE:
        raise ValueError(f"{name}: expected shape (..., window, {STATE_SIZE}), got {tuple(tensor.shape)}")
    return tensor


def window_features(states: np.ndarray | torch.Tensor) -> torch.Tensor:
    """Return the heading-invariant features of windows of states.

    :param states: ``(..., w, 125)`` windows of state rows (torch or numpy; numpy becomes
        float32). Frame 0 of each window defines the heading frame and the ``x, y`` origin.
    :return: ``(..., w * FRAME_FEATURE_SIZE)`` features, frame after frame, each frame laid
        out as in :data:`FRAME_FEATURE_SLICES` (see the module docstring).
    """
    features, yaw = _world_frame_features(as_state_tensor(states))
    _into_heading_frame_(features, features[..., :1, 0:2].clone(), yaw[..., 0])
    return features.flatten(-2)


class SequenceFeatures:
    """The features of any window of one state sequence, each frame's rotation computed once.

    A rollout scores a window ending at every frame, so each frame is in ``w`` windows;
    :func:`window_features` on the gathered windows would convert its quaternion ``w``
    times. ``SequenceFeatures(states).windows(ends, w)`` equals
    ``window_features(states[e - w + 1 : e + 1])`` for every ``e`` in ``ends``.

    :param states: ``(T, 125)`` state rows in time order (torch or numpy; numpy becomes float32).
    """

    def __init__(self, states: np.ndarray | torch.Tensor) -> None:
        x = as_state_tensor(states)
        if x.ndim != 2:
            raise ValueError(f"states: expected one sequence of shape (T, {STATE_SIZE}), got {tuple(x.shape)}")
        with torch.no_grad():
            self._frames, self._yaw = _world_frame_features(x)
        #: Number of frames ``T``.
        self.length: int = x.shape[0]

    def windows(self, ends: np.ndarray | Sequence[int], window: int) -> torch.Tensor:
        """Return the ``(len(ends), window * FRAME_FEATURE_SIZE)`` features of the windows of
        ``window`` frames ending at frames ``ends`` (each window in the heading frame of its first frame).

        :param ends: indices of the windows' last frames, each in ``[window - 1, T - 1]``.
        :param window: frames per window (at least 1).
        """
        ends = np.asarray(ends)
        if ends.ndim != 1 or not np.issubdtype(ends.dtype, np.integer):
            raise ValueError(f"ends: expected a 1-D array of frame indices, got shape {ends.shape} of {ends.dtype}")
        if int(window) != window or window < 1:
            raise ValueError(f"window: expected a positive number of frames, got {window!r}")
        if ends.size and (ends.min() < window - 1 or ends.max() >= self.length):
            raise ValueError(
                f"ends: a window of {window} frames needs ends in [{window - 1}, {self.length - 1}], "
                f"got [{ends.min()}, {ends.max()}]"
            )
        starts = ends.astype(np.int64) - (window - 1)
        rows = starts[:, None] + np.arange(window)
        if self._frames.device.type == "cpu":
            # numpy gathers whole rows several times faster than torch's advanced indexing on CPU
            gathered = torch.from_numpy(self._frames.numpy()[rows])
        else:
            gathered = self._frames[torch.as_tensor(rows, device=self._frames.device)]
        first = torch.as_tensor(starts, device=self._frames.device)
        _into_heading_frame_(gathered, self._frames[first, None, 0:2], self._yaw[first])
        return gathered.flatten(-2)


def _world_frame_features(x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Frame features ``(..., F)`` with the five vectors still in world axes (root ``x, y``
    absolute), and each frame's heading yaw ``(...)``."""
    quat = x[..., _ROOT_QUAT]
    quat = quat / quat.norm(dim=-1, keepdim=True).clamp_min(1e-8)
    rot = _quat_to_matrix(quat)  # (..., 3, 3): body -> world
    # Heading: yaw of the root's local +z (matrix column 2) on the ground.
    yaw = torch.atan2(rot[..., 1, 2], rot[..., 0, 2])
    features = x.new_empty(x.shape[:-1] + (FRAME_FEATURE_SIZE,))
    features[..., 0:3] = x[..., _ROOT_POS]
    features[..., 3:6] = rot[..., :, 0]
    features[..., 6:9] = rot[..., :, 2]
    features[..., FRAME_FEATURE_SLICES["joint_pos"]] = x[..., _HINGE_POS]
    features[..., FRAME_FEATURE_SLICES["root_lin_vel"]] = x[..., _ROOT_LIN_VEL]
    features[..., FRAME_FEATURE_SLICES["root_ang_vel"]] = (rot @ x[..., _ROOT_ANG_VEL, None]).squeeze(-1)
    features[..., FRAME_FEATURE_SLICES["joint_vel"]] = x[..., _HINGE_VEL]
    return features, yaw


def _into_heading_frame_(features: torch.Tensor, origin_xy: torch.Tensor, yaw: torch.Tensor) -> None:
    """In place: root ``x, y`` minus ``origin_xy`` ``(..., 1, 2)``, then the ``x, y`` of all
    five vectors rotated by ``-yaw`` ``(...)``, for windows of world-frame features ``(..., w, F)``."""
    features[..., 0:2] -= origin_xy
    cos = torch.cos(yaw)[..., None, None]  # (..., 1, 1): broadcasts over frames and vectors
    sin = torch.sin(yaw)[..., None, None]
    for block in _VECTOR_BLOCKS:
        vectors = features[..., block].unflatten(-1, (-1, 3))  # a view: (..., w, vectors, xyz)
        vx = vectors[..., 0].clone()
        vy = vectors[..., 1]
        vectors[..., 0] = cos * vx + sin * vy
        vy.mul_(cos).sub_(sin * vx)


def _quat_to_matrix(q: torch.Tensor) -> torch.Tensor:
    """Return ``(..., 3, 3)`` rotation matrices of unit quaternions ``(..., 4)`` (w, x, y, z)."""
    w, x, y, z = q.unbind(-1)
    xx, yy, zz = x * x, y * y, z * z
    xy, xz, yz = x * y, x * z, y * z
    wx, wy, wz = w * x, w * y, w * z
    rows = (
        torch.stack([1 - 2 * (yy + zz), 2 * (xy - wz), 2 * (xz + wy)], dim=-1),
        torch.stack([2 * (xy + wz), 1 - 2 * (xx + zz), 2 * (yz - wx)], dim=-1),
        torch.stack([2 * (xz - wy), 2 * (yz + wx), 1 - 2 * (xx + yy)], dim=-1),
    )
    return torch.stack(rows, dim=-2)
