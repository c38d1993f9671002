"""Closing loops: the source motion's seam (:func:`close_source_loop`) and the solution's (:func:`close_solution_loop`).

Both spread the residual between the last frame and the first (moved by the cycle offset)
over the frames near the seam with :func:`seam_blend`, leaving the middle of the cycle alone.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from sb3_tempo.humanoid import ROOT_QPOS
from sb3_tempo.motion.deepmimic import DeepMimicMotion
from sb3_tempo.motion.retarget.targets import KeypointTargets
from sb3_tempo.rotations import (
    heading_angle_y_up,
    quat_conjugate,
    quat_from_axis_angle,
    quat_from_rotation_vector,
    quat_multiply,
    quat_normalize,
    quat_to_rotation_vector,
)


def seam_blend(times: np.ndarray, window: float = 0.25) -> np.ndarray:
    """Return the (N,) share of the seam residual to remove from each frame of a loop.

    ``times`` run from 0 to the cycle length (the last frame sits at the seam). The share is
    ``-1/2`` at the start and ``+1/2`` at the end, tapering (cosine) to 0 within
    ``window`` of a cycle from the seam, so subtracting ``share * (last - first)`` makes the
    last frame equal the first while the middle of the cycle is left untouched.

    :param times: frame times in seconds, first 0, last the cycle length.
    :param window: fraction of the cycle on each side of the seam that absorbs the residual.
    """
    phase = times / times[-1]
    start = np.clip(phase / window, 0.0, 1.0)
    end = np.clip((1.0 - phase) / window, 0.0, 1.0)
    return -0.25 * (1.0 + np.cos(np.pi * start)) + 0.25 * (1.0 + np.cos(np.pi * end))


def close_source_loop(motion: DeepMimicMotion) -> DeepMimicMotion:
    """Make the last frame of a ``wrap`` motion exactly its first one moved by the cycle offset.

    Heading drift (a steady turn) is removed by a linear ramp over the whole cycle, centred
    so that the mean heading of the cycle is kept; the
    remaining seam residual of the root orientation, root height and every joint rotation
    is absorbed near the seam by :func:`seam_blend`, so a stray last frame does not bend
    the middle of the cycle.
    """
    if not motion.is_loop:
        return motion
    ramp = (motion.times / motion.cycle_duration - 0.5)[:, None]  # centred: keeps the mean heading
    blend = seam_blend(motion.times)[:, None]

    def close(q: np.ndarray) -> np.ndarray:  # world/parent-frame residual of last vs first
        residual = quat_to_rotation_vector(quat_multiply(q[-1], quat_conjugate(q[0])))
        return quat_normalize(quat_multiply(quat_from_rotation_vector(-blend * residual), q))

    up = np.array([0.0, 1.0, 0.0])  # DeepMimic's vertical
    heading = heading_angle_y_up(motion.root_rotation)
    drift = np.angle(np.exp(1j * (heading[-1] - heading[0])))
    root_rotation = quat_multiply(quat_from_axis_angle(up, -ramp[:, 0] * drift), motion.root_rotation)
    root = motion.root_position.copy()
    root[:, 1] -= blend[:, 0] * (root[-1, 1] - root[0, 1])
    return dataclasses.replace(
        motion,
        root_position=root,
        root_rotation=close(root_rotation),
        joint_rotations={name: close(q) for name, q in motion.joint_rotations.items()},
    )


def close_solution_loop(qpos: np.ndarray, targets: KeypointTargets) -> np.ndarray:
    """Make the last solved frame exactly frame 0 moved by the cycle offset.

    What the source closure leaves (IK warm-start differences, limits) is absorbed near the
    seam with :func:`seam_blend`: hinges, root position and root orientation.
    """
    blend = seam_blend(targets.times)[:, None]
    out = qpos.copy()
    out[:, ROOT_QPOS:] -= blend * (qpos[-1, ROOT_QPOS:] - qpos[0, ROOT_QPOS:])
    out[:, :3] -= blend * (qpos[-1, :3] - qpos[0, :3] - targets.cycle_offset)
    residual = quat_to_rotation_vector(quat_multiply(qpos[-1, 3:7], quat_conjugate(qpos[0, 3:7])))
    out[:, 3:7] = quat_normalize(quat_multiply(quat_from_rotation_vector(-blend * residual), qpos[:, 3:7]))
    return out
