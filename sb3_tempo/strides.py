"""Strides timed from the feet: the gait period of a walk whose steps are irregular.

The joint angles' autocorrelation (:func:`sb3_tempo.evaluation.gait_cycle`) finds a period only
where the whole pose repeats; a character that steps in an uneven rhythm, or swings its arms
out of time, shows none there. Its feet still come down: a *touchdown* is a foot coming down
below its flat height plus :data:`STANCE_M` after it rose above it plus :data:`SWING_M`, and a
*stride* is the time from one touchdown of a foot to its next. The median stride is the gait
period; a clip's strides last its cycle.

The feet are the character's left and right foot end effectors (``end_effectors[2:4]``), and
their flat height is the clip's own (:func:`flat_foot_heights`), so the policy and its clip are
measured alike.
"""

from __future__ import annotations

from typing import Any, Sequence

import numpy as np

#: A foot is down below its flat height plus this (m) ...
STANCE_M = 0.03
#: ... and in the air above its flat height plus this (m); in between it keeps its last state.
SWING_M = 0.08
#: Clip cycles played to find the clip's flat-foot heights.
CLIP_CYCLES = 3


def foot_heights(model: Any, character: Any, qpos: np.ndarray) -> np.ndarray:
    """``(T, 2)`` heights (m) of the left and right foot bodies at each ``qpos`` row.

    :param model: the character's ``mujoco.MjModel``.
    :param character: its :class:`~sb3_tempo.character.CharacterSpec`.
    :param qpos: ``(T, nq)`` positions.
    """
    import mujoco

    data = mujoco.MjData(model)
    feet = [mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, character.mj_name(name)) for name in character.end_effectors[2:4]]
    heights = np.empty((len(qpos), len(feet)))
    for row, state in enumerate(np.asarray(qpos)):
        data.qpos[:] = state
        mujoco.mj_kinematics(model, data)
        heights[row] = data.xpos[feet, character.up_axis]
    return heights


def clip_qpos(clip: Any, control_dt: float, cycles: float = CLIP_CYCLES) -> np.ndarray:
    """``clip``'s positions (a :class:`~sb3_tempo.motion.MotionClip`) every ``control_dt`` over ``cycles`` cycles from its start."""
    times = np.arange(0.0, cycles * float(clip.duration), control_dt)
    return np.asarray([np.asarray(clip.qpos_at(t)) for t in times])


def clip_foot_heights(model: Any, character: Any, clip: Any, control_dt: float) -> np.ndarray:
    """The feet's heights over :data:`CLIP_CYCLES` cycles of ``clip`` (:func:`clip_qpos`)."""
    return foot_heights(model, character, clip_qpos(clip, control_dt))


def flat_foot_heights(heights: np.ndarray) -> np.ndarray:
    """Each foot's flat height: the 5th percentile of its heights (``(T, feet)``, e.g. the clip's)."""
    return np.percentile(heights, 5, axis=0)


def touchdown_step(height: Any, ground: Any, airborne: Any, stance: float = STANCE_M, swing: float = SWING_M) -> tuple[Any, Any]:
    """One control step of the touchdown rule, for any number of feet at once.

    Written with comparisons and logical operators only, so that numpy arrays (the offline
    measure, :func:`touchdowns`) and torch tensors (the envs' stride pay,
    :class:`~sb3_tempo.envs.stride_pay.StridePay`) run the same rule.

    :param height: the feet's heights (m) now.
    :param ground: their flat heights (:func:`flat_foot_heights`), broadcast against ``height``.
    :param airborne: bool, whether each foot has risen above ``ground + swing`` since it was last down.
    :return: ``(touched, airborne)``: which feet come down this step, and the new airborne state.
    """
    up = height > ground + swing
    touched = airborne & ~up & (height < ground + stance)
    return touched, up | (airborne & ~touched)


def touchdowns(height: np.ndarray, ground: float, stance: float = STANCE_M, swing: float = SWING_M) -> np.ndarray:
    """Indices where one foot's ``height`` comes down below ``ground + stance`` after rising above ``ground + swing``."""
    events, airborne = [], np.False_
    for index, value in enumerate(np.asarray(height, dtype=float)):
        touched, airborne = touchdown_step(value, ground, airborne, stance, swing)
        if touched:
            events.append(index)
    return np.asarray(events, dtype=int)


def stride_times(heights: np.ndarray, ground: Sequence[float], control_freq: float) -> list[float]:
    """Every stride (s) of every foot: touchdown to the next touchdown of the same foot.

    :param heights: ``(T, feet)`` foot heights at ``control_freq``.
    :param ground: each foot's flat height (:func:`flat_foot_heights`).
    :param control_freq: rows per second.
    """
    return [float(gap) / control_freq for foot in range(heights.shape[1]) for gap in np.diff(touchdowns(heights[:, foot], float(ground[foot])))]


def stride_period(strides: Sequence[float]) -> float | None:
    """The gait period from strides: their median, ``None`` without one."""
    return float(np.median(strides)) if len(strides) else None


def clip_gait(model: Any, character: Any, clip: Any, control_dt: float) -> tuple[np.ndarray, float | None]:
    """``clip``'s flat-foot heights ``(feet,)`` and its gait period (s; ``None`` where its feet show no stride).

    :param model: the character's ``mujoco.MjModel``; :param character: its spec.
    :param clip: a :class:`~sb3_tempo.motion.MotionClip`; :param control_dt: seconds between samples.
    """
    heights = clip_foot_heights(model, character, clip, control_dt)
    ground = flat_foot_heights(heights)
    return ground, stride_period(stride_times(heights, ground, 1.0 / control_dt))


__all__ = [
    "CLIP_CYCLES",
    "STANCE_M",
    "SWING_M",
    "clip_foot_heights",
    "clip_gait",
    "clip_qpos",
    "flat_foot_heights",
    "foot_heights",
    "stride_period",
    "stride_times",
    "touchdown_step",
    "touchdowns",
]
