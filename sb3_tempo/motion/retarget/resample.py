"""Solved frames to a clip at the control rate: resampling (:func:`resample_qpos`) and velocities."""

from __future__ import annotations

import mujoco
import numpy as np

from sb3_tempo.humanoid import NV
from sb3_tempo.rotations import quat_slerp


def resample_qpos(
    qpos: np.ndarray,
    times: np.ndarray,
    cycle: float,
    fps: float,
    loop: bool,
    cycle_offset: np.ndarray,
) -> np.ndarray:
    """Resample solved frames at ``times`` to ``fps`` (linear, slerp for the root quaternion).

    For a loop ``qpos`` holds one cycle without its closing frame; the output has
    ``round(cycle * fps)`` frames spread evenly over exactly one cycle.
    """
    if loop:
        count = max(2, int(round(cycle * fps)))
        out_times = np.arange(count) * (cycle / count)
        src_times = np.concatenate([times[: len(qpos)], [cycle]])
        closing = qpos[0].copy()
        closing[:3] += cycle_offset
        src = np.concatenate([qpos, closing[None]], axis=0)
    else:
        count = int(np.floor(times[-1] * fps + 1e-9)) + 1
        out_times = np.arange(count) / fps
        src_times, src = times, qpos
    index = np.clip(np.searchsorted(src_times, out_times, side="right") - 1, 0, len(src) - 2)
    alpha = np.clip((out_times - src_times[index]) / (src_times[index + 1] - src_times[index]), 0.0, 1.0)
    out = (1.0 - alpha[:, None]) * src[index] + alpha[:, None] * src[index + 1]
    out[:, 3:7] = quat_slerp(src[index, 3:7], src[index + 1, 3:7], alpha)
    return out


def finite_difference_velocities(
    model: mujoco.MjModel, qpos: np.ndarray, fps: float, loop: bool, cycle_offset: np.ndarray
) -> np.ndarray:
    """Central-difference ``qvel`` of ``qpos`` with ``mj_differentiatePos``.

    Loops are periodic (the neighbour past either end is the frame across the seam, moved
    by ``cycle_offset``); other clips use one-sided differences at the ends.
    """
    count = len(qpos)
    dt = 1.0 / fps
    if loop:
        after = qpos[0].copy()
        after[:3] += cycle_offset
        before = qpos[-1].copy()
        before[:3] -= cycle_offset
        padded = np.concatenate([before[None], qpos, after[None]], axis=0)
    else:
        padded = np.concatenate([qpos[:1], qpos, qpos[-1:]], axis=0)
    qvel = np.empty((count, NV))
    for frame in range(count):
        span = 2.0 * dt
        if not loop and frame in (0, count - 1):
            span = dt
        mujoco.mj_differentiatePos(model, qvel[frame], span, padded[frame], padded[frame + 2])
    return qvel
