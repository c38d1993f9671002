"""Vectorised quaternion helpers (numpy, ``w, x, y, z`` order, z-up heading).

Every function broadcasts over leading dimensions: ``q`` has shape ``(..., 4)`` and
vectors ``(..., 3)``. This is the one home for rotation maths in the package (the torch
feature code in :mod:`sb3_tempo.features` aside); :func:`heading_angle_y_up` serves
y-up worlds such as DeepMimic's.
"""

from __future__ import annotations

import numpy as np

_EPS = 1e-12


def quat_normalize(q: np.ndarray) -> np.ndarray:
    """Return ``q`` scaled to unit norm."""
    q = np.asarray(q, dtype=np.float64)
    return q / np.maximum(np.linalg.norm(q, axis=-1, keepdims=True), _EPS)


def quat_conjugate(q: np.ndarray) -> np.ndarray:
    """Return the conjugate (the inverse, for unit quaternions)."""
    q = np.asarray(q, dtype=np.float64)
    return np.concatenate([q[..., :1], -q[..., 1:]], axis=-1)


def quat_multiply(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Return the Hamilton product ``a * b`` (apply ``b`` first, then ``a``)."""
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    aw, ax, ay, az = np.moveaxis(a, -1, 0)
    bw, bx, by, bz = np.moveaxis(b, -1, 0)
    return np.stack(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ],
        axis=-1,
    )


def quat_rotate(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Rotate vectors ``v`` by unit quaternions ``q``."""
    q = np.asarray(q, dtype=np.float64)
    v = np.asarray(v, dtype=np.float64)
    w = q[..., :1]
    u = q[..., 1:]
    t = 2.0 * np.cross(u, v)
    return v + w * t + np.cross(u, t)


def quat_rotate_inverse(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Rotate vectors ``v`` by the inverse of unit quaternions ``q``."""
    return quat_rotate(quat_conjugate(q), v)


def quat_to_matrix(q: np.ndarray) -> np.ndarray:
    """Return ``(..., 3, 3)`` rotation matrices of unit quaternions."""
    q = quat_normalize(q)
    w, x, y, z = np.moveaxis(q, -1, 0)
    return np.stack(
        [
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
            np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
            np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
        ],
        axis=-2,
    )


def quat_from_axis_angle(axis: np.ndarray, angle: np.ndarray) -> np.ndarray:
    """Return unit quaternions rotating by ``angle`` (rad) about ``axis``."""
    axis = np.asarray(axis, dtype=np.float64)
    axis = axis / np.maximum(np.linalg.norm(axis, axis=-1, keepdims=True), _EPS)
    half = 0.5 * np.asarray(angle, dtype=np.float64)[..., None]
    return np.concatenate([np.cos(half), np.sin(half) * axis], axis=-1)


def quat_from_yaw(yaw: np.ndarray) -> np.ndarray:
    """Return quaternions of a rotation by ``yaw`` (rad) about world z."""
    yaw = np.asarray(yaw, dtype=np.float64)
    zeros = np.zeros_like(yaw)
    return np.stack([np.cos(0.5 * yaw), zeros, zeros, np.sin(0.5 * yaw)], axis=-1)


def quat_angle(q: np.ndarray) -> np.ndarray:
    """Return the rotation angle in ``[0, pi]`` rad of unit quaternions."""
    q = quat_normalize(q)
    return 2.0 * np.arctan2(np.linalg.norm(q[..., 1:], axis=-1), np.abs(q[..., 0]))


def quat_distance(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Return the geodesic angle in ``[0, pi]`` rad between orientations ``a`` and ``b``."""
    return quat_angle(quat_multiply(quat_conjugate(a), b))


def quat_slerp(a: np.ndarray, b: np.ndarray, alpha: np.ndarray) -> np.ndarray:
    """Spherical linear interpolation from ``a`` (alpha 0) to ``b`` (alpha 1), shortest arc."""
    a = quat_normalize(a)
    b = quat_normalize(b)
    alpha = np.asarray(alpha, dtype=np.float64)[..., None]
    dot = np.sum(a * b, axis=-1, keepdims=True)
    b = np.where(dot < 0.0, -b, b)
    dot = np.abs(dot)
    theta = np.arccos(np.clip(dot, -1.0, 1.0))
    sin_theta = np.sin(theta)
    near = sin_theta < 1e-6
    safe = np.where(near, 1.0, sin_theta)
    wa = np.where(near, 1.0 - alpha, np.sin((1.0 - alpha) * theta) / safe)
    wb = np.where(near, alpha, np.sin(alpha * theta) / safe)
    return quat_normalize(wa * a + wb * b)


def heading_angle(q: np.ndarray, forward: np.ndarray = np.array([1.0, 0.0, 0.0])) -> np.ndarray:
    """Return the yaw (rad, about world z) of the body axis ``forward`` rotated by ``q``.

    :param forward: the body-frame axis that counts as "facing"; for the CMU humanoid's
        root body that is its local +z (see :mod:`sb3_tempo.humanoid`).
    """
    f = quat_rotate(q, np.broadcast_to(forward, np.shape(q)[:-1] + (3,)))
    return np.arctan2(f[..., 1], f[..., 0])


def heading_quat(q: np.ndarray, forward: np.ndarray = np.array([1.0, 0.0, 0.0])) -> np.ndarray:
    """Return the pure-yaw quaternion of the heading of ``q`` (see :func:`heading_angle`)."""
    return quat_from_yaw(heading_angle(q, forward))


def quat_to_tangent_normal(q: np.ndarray) -> np.ndarray:
    """Return AMP's 6-D rotation encoding: the first and third matrix columns, ``(..., 6)``.

    Continuous everywhere, unlike a quaternion's sign ambiguity.
    """
    m = quat_to_matrix(q)
    return np.concatenate([m[..., :, 0], m[..., :, 2]], axis=-1)


def quat_to_rotation_vector(q: np.ndarray) -> np.ndarray:
    """Return rotation vectors (axis times angle in rad, shortest arc) of unit quaternions.

    The logarithm map: ``q`` and ``-q`` give the same vector, of norm at most ``pi``.

    :param q: ``(..., 4)`` unit quaternions.
    :return: ``(..., 3)`` rotation vectors.
    """
    q = np.asarray(q, dtype=np.float64)
    q = np.where(q[..., :1] < 0, -q, q)
    sin_half = np.linalg.norm(q[..., 1:], axis=-1, keepdims=True)
    angle = 2.0 * np.arctan2(sin_half, q[..., :1])
    scale = np.where(sin_half > _EPS, angle / np.maximum(sin_half, _EPS), 2.0)
    return q[..., 1:] * scale


def quat_from_rotation_vector(rotation_vector: np.ndarray) -> np.ndarray:
    """Return unit quaternions of rotation vectors (the inverse of :func:`quat_to_rotation_vector`).

    :param rotation_vector: ``(..., 3)`` axis times angle in rad; a zero vector gives the identity.
    :return: ``(..., 4)`` unit quaternions.
    """
    rotation_vector = np.asarray(rotation_vector, dtype=np.float64)
    angle = np.linalg.norm(rotation_vector, axis=-1)
    axis = np.where(angle[..., None] > _EPS, rotation_vector, [1.0, 0.0, 0.0])
    return quat_from_axis_angle(axis, angle)


def z_rotation_angle(q: np.ndarray) -> np.ndarray:
    """Return the signed angle (rad) of rotations about z: ``2 atan2(z, w)``.

    Exact for rotations about z only (a revolute joint's quaternion, a pure yaw); for other
    rotations it is the angle of their twist about z.

    :param q: ``(..., 4)`` unit quaternions.
    :return: ``(...)`` angles in ``(-2 pi, 2 pi]``.
    """
    q = np.asarray(q, dtype=np.float64)
    return 2.0 * np.arctan2(q[..., 3], q[..., 0])


def heading_angle_y_up(q: np.ndarray) -> np.ndarray:
    """Return the heading (rad, about +y) of the body axis +x rotated by ``q``, for a y-up world.

    DeepMimic's convention: y is up and its characters face +x, so a turn by ``+a`` about y
    moves +x toward -z and has heading ``a``.

    :param q: ``(..., 4)`` unit quaternions.
    :return: ``(...)`` heading angles in ``(-pi, pi]``.
    """
    q = np.asarray(q, dtype=np.float64)
    forward = quat_rotate(q, np.broadcast_to([1.0, 0.0, 0.0], q.shape[:-1] + (3,)))
    return np.arctan2(-forward[..., 2], forward[..., 0])


def robust_heading(
    q: np.ndarray,
    forward: np.ndarray,
    right: np.ndarray,
    up: np.ndarray = np.array([0.0, 0.0, 1.0]),
    min_confidence: float = 0.25,
) -> tuple[np.ndarray, np.ndarray]:
    """Return the heading (rad) of bodies that may lean, lie or turn upside down, and how well it is defined.

    The heading is the horizontal direction at right angles to the body's ``right`` axis
    (``up x right``): it follows pitch all the way round (a crawl, a backflip, a forward
    roll keep a steady heading) where the ``forward`` axis's projection would shrink to
    nothing and flip. Where the right axis itself is near vertical (lying on a side, a
    cartwheel) the forward axis's projection is used instead. Angles are measured from world
    +x toward ``up x (+x)``: for z up that is :func:`heading_angle` of an upright body, for y up
    :func:`heading_angle_y_up`.

    :param q: ``(..., 4)`` unit quaternions (body to world).
    :param forward: the body axis that faces forward.
    :param right: the body axis that points to the body's right.
    :param up: the world's vertical.
    :param min_confidence: below this horizontal length of the right axis, use ``forward``.
    :return: angles ``(...)`` in ``(-pi, pi]`` and confidences ``(...)`` in [0, 1]: the horizontal
        length of the axis used (scaled by ``min_confidence`` for the forward-axis fallback, so
        such frames always rank below well-defined ones).
    """
    q = np.asarray(q, dtype=np.float64)
    shape = q.shape[:-1] + (3,)
    up = np.asarray(up, dtype=np.float64)
    e1 = np.array([1.0, 0.0, 0.0]) - up * up[0]
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(up, e1)
    side = quat_rotate(q, np.broadcast_to(right, shape))
    lateral = np.cross(np.broadcast_to(up, shape), side)  # horizontal by construction
    face = quat_rotate(q, np.broadcast_to(forward, shape))
    face = face - (face @ up)[..., None] * up
    lateral_size = np.linalg.norm(lateral, axis=-1)
    use_lateral = lateral_size >= min_confidence
    vector = np.where(use_lateral[..., None], lateral, face)
    confidence = np.where(use_lateral, lateral_size, min_confidence * np.linalg.norm(face, axis=-1))
    return np.arctan2(vector @ e2, vector @ e1), np.clip(confidence, 0.0, 1.0)


def unwrap_steps(angles: np.ndarray) -> np.ndarray:
    """Return ``angles`` (rad, along the first axis) made continuous: each step wrapped to ``(-pi, pi]``."""
    angles = np.asarray(angles, dtype=np.float64)
    steps = np.angle(np.exp(1j * np.diff(angles, axis=0)))
    return np.concatenate([angles[:1], angles[:1] + np.cumsum(steps, axis=0)], axis=0)


def quat_to_matrix_torch(q: "torch.Tensor") -> "torch.Tensor":
    """Return ``(..., 3, 3)`` rotation matrices of unit quaternions ``(..., 4)`` (torch, ``w, x, y, z``).

    The torch twin of :func:`quat_to_matrix`, used by the motion features (differentiable).

    :param q: ``(..., 4)`` unit quaternions.
    """
    import torch  # only the feature code needs torch here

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
