"""Solved frames to a clip at the control rate: resampling (:func:`resample_qpos`) and velocities."""

from __future__ import annotations

import mujoco
import numpy as np

from sb3_tempo.motion.clip import advance_cycles
from sb3_tempo.rotations import quat_slerp

#: The asked rate is kept exactly when it misses the source's length by less than this share:
#: DeepMimic writes 1/30 s as 0.033332, so its 30 fps clips are 0.004 % short of whole frames.
RATE_TOLERANCE = 1e-4
#: Largest clip ``resample_qpos`` makes (an hour at 120 fps); more would only fill memory.
MAX_OUTPUT_FRAMES = 432_000


def output_timing(length: float, fps: float, loop: bool) -> tuple[int, float]:
    """Return (frames, rate) of a clip of ``length`` s at about ``fps`` that spans the length exactly.

    A loop gets ``round(length * fps)`` frames (at least 2) per cycle, a clip that plays once
    ``round(length * fps) + 1`` frames from its start to its end, and the rate follows: the
    frames span the source's length exactly (a 1.6834 s loop at 30 fps: 51 frames at
    30.296 fps). Where the asked rate already fits within :data:`RATE_TOLERANCE` it is kept.

    :param length: cycle (loop) or duration (otherwise) in seconds.
    :param fps: the asked rate.
    :param loop: whether the clip is a loop.
    :raises ValueError: a clip of more than :data:`MAX_OUTPUT_FRAMES` frames.
    """
    intervals = max(1 if not loop else 2, int(round(length * fps)))
    frames = intervals if loop else intervals + 1
    if frames > MAX_OUTPUT_FRAMES:
        raise ValueError(
            f"fps: {fps:g} fps over {length:.6g} s would be {frames} frames, more than {MAX_OUTPUT_FRAMES}; "
            "ask for a lower rate"
        )
    rate = intervals / length
    if abs(rate - fps) <= RATE_TOLERANCE * fps:
        rate = float(fps)
    return frames, rate


def resample_qpos(
    qpos: np.ndarray,
    times: np.ndarray,
    cycle: float,
    fps: float,
    loop: bool,
    cycle_offset: np.ndarray,
    cycle_yaw: float = 0.0,
) -> tuple[np.ndarray, float]:
    """Resample solved frames at ``times`` to about ``fps`` (linear, slerp for the root quaternion).

    For a loop ``qpos`` holds one cycle without its closing frame (the frame after the last
    is frame 0 moved on by ``cycle_offset`` and ``cycle_yaw``); otherwise ``qpos`` runs from
    ``times[0] = 0`` to ``times[-1]``. The output spans the source exactly at the rate of
    :func:`output_timing`.

    :return: the resampled frames and their rate (frames per second).
    """
    length = cycle if loop else float(times[-1])
    count, rate = output_timing(length, fps, loop)
    if loop:
        out_times = np.arange(count) * (cycle / count)
        src_times = np.concatenate([times[: len(qpos)], [cycle]])
        closing = advance_cycles(qpos[0], 1, cycle_offset, cycle_yaw, qpos[0, :2])
        src = np.concatenate([qpos, closing[None]], axis=0)
    else:
        out_times = np.linspace(0.0, length, count)
        src_times, src = times, qpos
    index = np.clip(np.searchsorted(src_times, out_times, side="right") - 1, 0, len(src) - 2)
    alpha = np.clip((out_times - src_times[index]) / (src_times[index + 1] - src_times[index]), 0.0, 1.0)
    out = (1.0 - alpha[:, None]) * src[index] + alpha[:, None] * src[index + 1]
    out[:, 3:7] = quat_slerp(src[index, 3:7], src[index + 1, 3:7], alpha)
    return out, rate


def finite_difference_velocities(
    model: mujoco.MjModel,
    qpos: np.ndarray,
    fps: float,
    loop: bool,
    cycle_offset: np.ndarray,
    cycle_yaw: float = 0.0,
) -> np.ndarray:
    """Central-difference ``qvel`` of ``qpos`` with ``mj_differentiatePos``.

    Loops are periodic (the neighbour past either end is the frame across the seam, moved
    by one cycle: ``cycle_offset`` and ``cycle_yaw``); other clips use one-sided differences
    at the ends.
    """
    count = len(qpos)
    dt = 1.0 / fps
    if loop:
        after = advance_cycles(qpos[0], 1, cycle_offset, cycle_yaw, qpos[0, :2])
        before = advance_cycles(qpos[-1], -1, cycle_offset, cycle_yaw, qpos[0, :2])
        padded = np.concatenate([before[None], qpos, after[None]], axis=0)
    else:
        padded = np.concatenate([qpos[:1], qpos, qpos[-1:]], axis=0)
    qvel = np.empty((count, model.nv))
    for frame in range(count):
        span = 2.0 * dt
        if not loop and frame in (0, count - 1):
            span = dt
        mujoco.mj_differentiatePos(model, qvel[frame], span, padded[frame], padded[frame + 2])
    return qvel
