"""Motion features: the one function that turns windows of humanoid states into what the
discriminators see.

A *state* row is ``qpos ++ qvel`` of a character (:class:`~sb3_tempo.character.CharacterSpec`;
the CMU humanoid's is ``63 + 62 = 125``). Every function takes the ``character`` (default:
:data:`~sb3_tempo.character.CMU_HUMANOID`). The paper's
frame feature is ``m_t = [root pos, root rot, joint angles, root lin vel, root ang vel,
joint vels]``; :func:`window_features` expresses it so that it does not depend on where the
humanoid stands or which way it faces: every frame of a window is written in the *heading
frame* (a yaw-only rotation about world z) of the window's FIRST frame, with root positions
relative to that frame's root ``x, y`` (the height ``z`` stays absolute, since it matters).

The heading is the yaw of the root body's forward axis (``character.forward_axis``; the CMU
root faces its local +z) projected on the ground. A root whose forward axis points straight up
or down has no heading; ``atan2(0, 0) = 0`` then picks yaw 0, so the features stay finite.

Layout of one frame's ``character.frame_feature_size`` features (127 for the CMU humanoid,
``character.frame_feature_slices``; :data:`FRAME_FEATURE_SLICES` is the CMU humanoid's):

==================  ======  ======================================================================
name                size    meaning (all vectors in the first frame's heading frame)
==================  ======  ======================================================================
``root_pos``        3       root ``x, y`` minus the first frame's root ``x, y``, then absolute ``z``
``root_rot``        6       root orientation as AMP's tangent/normal: rotation-matrix columns 0, 2
                            (``character.rotation_columns``)
``joint_pos``       hinges  hinge angles (rad), ``character.hinge_names`` order
``root_lin_vel``    3       root linear velocity (m/s)
``root_ang_vel``    3       root angular velocity (rad/s), converted body -> world -> heading frame
``joint_vel``       hinges  hinge velocities (rad/s)
==================  ======  ======================================================================

A window of ``w`` frames gives ``w * frame_feature_size`` features, frame after frame (frame 0 first). For
``w = 1`` this is the local frame feature ``m_t`` in its own heading frame (``x = y = 0``).
"""

from __future__ import annotations

from typing import Sequence

import numpy as np
import torch

from sb3_tempo.rotations import quat_to_matrix_torch

from sb3_tempo.character import CMU_HUMANOID, CharacterSpec

#: The CMU humanoid's frame feature layout (``CMU_HUMANOID.frame_feature_slices``).
FRAME_FEATURE_SLICES: dict[str, slice] = CMU_HUMANOID.frame_feature_slices
#: The CMU humanoid's features per frame (127).
FRAME_FEATURE_SIZE: int = CMU_HUMANOID.frame_feature_size


def pack_states(qpos: np.ndarray, qvel: np.ndarray, character: CharacterSpec = CMU_HUMANOID) -> np.ndarray:
    """Return state rows ``qpos ++ qvel`` as float32, shape ``(..., state_size)``.

    :param qpos: ``(..., nq)`` generalized positions.
    :param qvel: ``(..., nv)`` generalized velocities, same leading shape.
    :param character: whose state layout.
    """
    qpos = np.asarray(qpos)
    qvel = np.asarray(qvel)
    if qpos.shape[-1:] != (character.nq,):
        raise ValueError(f"qpos: expected shape (..., {character.nq}), got {qpos.shape}")
    if qvel.shape != qpos.shape[:-1] + (character.nv,):
        raise ValueError(f"qvel: expected shape {qpos.shape[:-1] + (character.nv,)}, got {qvel.shape}")
    return np.concatenate([qpos, qvel], axis=-1).astype(np.float32, copy=False)


def as_state_tensor(
    states: np.ndarray | torch.Tensor, name: str = "states", character: CharacterSpec = CMU_HUMANOID
) -> torch.Tensor:
    """Return ``states`` as a floating torch tensor (numpy becomes float32) and check the last axis.

    :param states: ``(..., state_size)`` state rows.
    :param name: the argument name used in error messages.
    :param character: whose state layout.
    """
    if isinstance(states, torch.Tensor):
        tensor = states if states.is_floating_point() else states.float()
    else:
        tensor = torch.as_tensor(np.asarray(states, dtype=np.float32))
    if tensor.ndim < 2 or tensor.shape[-1] != character.state_size:
        raise ValueError(f"{name}: expected shape (..., window, {character.state_size}), got {tuple(tensor.shape)}")
    return tensor


def window_features(states: np.ndarray | torch.Tensor, character: CharacterSpec = CMU_HUMANOID) -> torch.Tensor:
    """Return the heading-invariant features of windows of states.

    :param states: ``(..., w, state_size)`` windows of state rows (torch or numpy; numpy becomes
        float32). Frame 0 of each window defines the heading frame and the ``x, y`` origin.
    :param character: whose state layout.
    :return: ``(..., w * frame_feature_size)`` features, frame after frame, each frame laid
        out as in ``character.frame_feature_slices`` (see the module docstring).
    """
    features, yaw = _world_frame_features(as_state_tensor(states, character=character), character)
    _into_heading_frame_(features, features[..., :1, 0:2].clone(), yaw[..., 0], character)
    return features.flatten(-2)


class SequenceFeatures:
    """The features of any window of one state sequence, each frame's rotation computed once.

    A rollout scores a window ending at every frame, so each frame is in ``w`` windows;
    :func:`window_features` on the gathered windows would convert its quaternion ``w``
    times. ``SequenceFeatures(states).windows(ends, w)`` equals
    ``window_features(states[e - w + 1 : e + 1])`` for every ``e`` in ``ends``.

    :param states: ``(T, state_size)`` state rows in time order (torch or numpy; numpy becomes float32).
    :param character: whose state layout.
    """

    def __init__(self, states: np.ndarray | torch.Tensor, character: CharacterSpec = CMU_HUMANOID) -> None:
        x = as_state_tensor(states, character=character)
        if x.ndim != 2:
            raise ValueError(f"states: expected one sequence of shape (T, {character.state_size}), got {tuple(x.shape)}")
        self.character = character
        with torch.no_grad():
            self._frames, self._yaw = _world_frame_features(x, character)
        #: Number of frames ``T``.
        self.length: int = x.shape[0]

    def windows(self, ends: np.ndarray | Sequence[int], window: int) -> torch.Tensor:
        """Return the ``(len(ends), window * frame_feature_size)`` features of the windows of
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
        _into_heading_frame_(gathered, self._frames[first, None, 0:2], self._yaw[first], self.character)
        return gathered.flatten(-2)


def _world_frame_features(x: torch.Tensor, character: CharacterSpec) -> tuple[torch.Tensor, torch.Tensor]:
    """Frame features ``(..., F)`` with the five vectors still in world axes (root ``x, y``
    absolute), and each frame's heading yaw ``(...)``."""
    state = character.state_slices()
    frame = character.frame_feature_slices
    quat = x[..., state["root_quat"]]
    quat = quat / quat.norm(dim=-1, keepdim=True).clamp_min(1e-8)
    rot = quat_to_matrix_torch(quat)  # (..., 3, 3): body -> world
    forward = character.forward_axis
    # Heading: yaw of the root's forward axis (a matrix column) on the ground.
    yaw = torch.atan2(rot[..., 1, forward], rot[..., 0, forward])
    first, second = character.rotation_columns
    features = x.new_empty(x.shape[:-1] + (character.frame_feature_size,))
    features[..., 0:3] = x[..., state["root_pos"]]
    features[..., 3:6] = rot[..., :, first]
    features[..., 6:9] = rot[..., :, second]
    features[..., frame["joint_pos"]] = x[..., state["hinge_pos"]]
    features[..., frame["root_lin_vel"]] = x[..., state["root_lin_vel"]]
    features[..., frame["root_ang_vel"]] = (rot @ x[..., state["root_ang_vel"], None]).squeeze(-1)
    features[..., frame["joint_vel"]] = x[..., state["hinge_vel"]]
    return features, yaw


def _into_heading_frame_(
    features: torch.Tensor, origin_xy: torch.Tensor, yaw: torch.Tensor, character: CharacterSpec
) -> None:
    """In place: root ``x, y`` minus ``origin_xy`` ``(..., 1, 2)``, then the ``x, y`` of all
    five vectors rotated by ``-yaw`` ``(...)``, for windows of world-frame features ``(..., w, F)``."""
    features[..., 0:2] -= origin_xy
    cos = torch.cos(yaw)[..., None, None]  # (..., 1, 1): broadcasts over frames and vectors
    sin = torch.sin(yaw)[..., None, None]
    frame = character.frame_feature_slices
    # The (x, y, z) vectors of a frame: root_pos and root_rot's two columns; root_lin_vel and root_ang_vel.
    for block in (slice(0, 9), slice(frame["root_lin_vel"].start, frame["root_ang_vel"].stop)):
        vectors = features[..., block].unflatten(-1, (-1, 3))  # a view: (..., w, vectors, xyz)
        vx = vectors[..., 0].clone()
        vy = vectors[..., 1]
        vectors[..., 0] = cos * vx + sin * vy
        vy.mul_(cos).sub_(sin * vx)
