"""Closing loops: the source motion's seam (:func:`close_source_loop`) and the solution's (:func:`close_solution_loop`).

Both spread the residual between the last frame and the first (moved by the cycle offset)
over the frames near the seam with :func:`seam_blend`, leaving the middle of the cycle alone.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from sb3_tempo.humanoid import ROOT_QPOS
from sb3_tempo.motion.clip import advance_cycles
from sb3_tempo.motion.deepmimic import DeepMimicMotion
from sb3_tempo.motion.retarget.targets import KeypointTargets
from sb3_tempo.rotations import (
    quat_conjugate,
    quat_from_axis_angle,
    quat_from_rotation_vector,
    quat_multiply,
    quat_normalize,
    quat_to_rotation_vector,
    robust_heading,
    unwrap_steps,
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


#: Loops turning less than this (rad) per cycle are straightened (a seam artifact, e.g. jog's 8 degrees).
STRAIGHTEN_TURN = np.radians(20.0)
#: DeepMimic root axes: +x forward, +z right; y is up.
DM_FORWARD, DM_UP, DM_RIGHT = np.eye(3)


def source_turn(motion: DeepMimicMotion) -> tuple[float, float]:
    """Return the root's heading change over a loop: (turn modulo a full circle in (-pi, pi], total turn).

    The first is the yaw of the last frame's root relative to the first's (exact, whatever
    the pose); the second adds the whole turns counted along the clip with
    :func:`~sb3_tempo.rotations.robust_heading` (a spin's 360 degrees, which the seam alone cannot tell from 0).
    """
    relative = quat_multiply(motion.root_rotation[-1], quat_conjugate(motion.root_rotation[0]))
    twist = quat_normalize(np.array([relative[0], 0.0, relative[2], 0.0]))  # its part about +y
    if not np.all(np.isfinite(twist)) or np.linalg.norm(relative[[0, 2]]) < 1e-6:
        twist = np.array([1.0, 0.0, 0.0, 0.0])  # a half turn about a horizontal axis: no yaw to tell
    modulo = float(np.angle(np.exp(1j * 2.0 * np.arctan2(twist[2], twist[0]))))
    heading, _ = robust_heading(motion.root_rotation, DM_FORWARD, DM_RIGHT, DM_UP)
    along = float(unwrap_steps(heading)[-1] - heading[0])
    turns = round((along - modulo) / (2.0 * np.pi))
    return modulo, modulo + 2.0 * np.pi * turns


def close_source_loop(motion: DeepMimicMotion, straighten_turn: float = STRAIGHTEN_TURN) -> DeepMimicMotion:
    """Make the last frame of a ``wrap`` motion exactly its first one turned and moved by one cycle.

    A loop whose root turns by less than ``straighten_turn`` over the cycle (no whole turns)
    is straightened: the drift is removed by a linear ramp over the whole cycle, centred so
    that the mean heading of the cycle is kept, and the loop closes with no turn. A loop that
    turns more keeps its turn: :attr:`~DeepMimicMotion.cycle_yaw` records it and the last frame
    closes up to the first one turned by it. The remaining seam residual of the root
    orientation, root height and every joint rotation is absorbed near the seam by
    :func:`seam_blend`, so a stray last frame does not bend the middle of the cycle.

    :param motion: the motion (returned as it is unless it loops).
    :param straighten_turn: turns per cycle (rad) below which the loop is straightened; 0 keeps every turn.
    """
    if not motion.is_loop:
        return motion
    blend = seam_blend(motion.times)[:, None]

    def close(q: np.ndarray, end: np.ndarray) -> np.ndarray:  # world/parent-frame residual of last vs end
        residual = quat_to_rotation_vector(quat_multiply(q[-1], quat_conjugate(end)))
        return quat_normalize(quat_multiply(quat_from_rotation_vector(-blend * residual), q))

    modulo, total = source_turn(motion)
    root_rotation = motion.root_rotation
    cycle_yaw = total
    if abs(total) < straighten_turn:
        ramp = motion.times / motion.cycle_duration - 0.5  # centred: keeps the mean heading
        root_rotation = quat_multiply(quat_from_axis_angle(DM_UP, -ramp * modulo), root_rotation)
        cycle_yaw = 0.0
    root = motion.root_position.copy()
    root[:, 1] -= blend[:, 0] * (root[-1, 1] - root[0, 1])
    closing = quat_multiply(quat_from_axis_angle(DM_UP, cycle_yaw), root_rotation[0])
    return dataclasses.replace(
        motion,
        root_position=root,
        root_rotation=close(root_rotation, closing),
        joint_rotations={name: close(q, q[0]) for name, q in motion.joint_rotations.items()},
        cycle_yaw=float(cycle_yaw),
    )


def close_solution_loop(qpos: np.ndarray, targets: KeypointTargets) -> np.ndarray:
    """Make the last solved frame exactly frame 0 moved on by one cycle (offset and yaw).

    What the source closure leaves (IK warm-start differences, limits) is absorbed near the
    seam with :func:`seam_blend`: hinges, root position and root orientation.
    """
    blend = seam_blend(targets.times)[:, None]
    closing = advance_cycles(qpos[0], 1, targets.cycle_offset, targets.cycle_yaw, qpos[0, :2])
    out = qpos.copy()
    out[:, ROOT_QPOS:] -= blend * (qpos[-1, ROOT_QPOS:] - qpos[0, ROOT_QPOS:])
    out[:, :3] -= blend * (qpos[-1, :3] - closing[:3])
    residual = quat_to_rotation_vector(quat_multiply(qpos[-1, 3:7], quat_conjugate(closing[3:7])))
    out[:, 3:7] = quat_normalize(quat_multiply(quat_from_rotation_vector(-blend * residual), qpos[:, 3:7]))
    return out
