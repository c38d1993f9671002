"""How well a retargeted clip follows its targets and its source: :class:`RetargetReport` and :func:`build_report`.

The keypoint numbers measure the solver against the retargeter's own targets; the
:attr:`RetargetReport.fidelity` numbers (:mod:`~.fidelity`) measure the clip against the
source's kinematics, and are what :attr:`RetargetReport.problems` and the warnings use.
"""

from __future__ import annotations

import dataclasses

import mujoco
import numpy as np

from sb3_tempo.humanoid import ROOT_QPOS, mj_name
from sb3_tempo.motion.clip import MotionClip
from sb3_tempo.motion.deepmimic import DeepMimicCharacter, DeepMimicMotion, forward_kinematics
from sb3_tempo.motion.retarget.contacts import (
    FOOT_GEOMS,
    PLANTED_SPEED,
    advance_xy,
    body_track_speed,
    foot_heights,
    geom_lowest_point,
    track_speeds,
)
from sb3_tempo.motion.retarget.fidelity import SourceFidelity
from sb3_tempo.motion.retarget.ik import KeypointIKSolver
from sb3_tempo.motion.retarget.skeleton import ARM_KEYPOINTS, KEYPOINTS, LEG_KEYPOINTS, body_id

_PLANTED_HEIGHT = 0.05  # m: a slow foot this close to the floor is planted
_CONTACT_HEIGHT = 0.01  # m: a foot this close to the floor touches it


@dataclasses.dataclass
class RetargetReport:
    """How well a retargeted clip follows its targets (lengths in metres).

    :param keypoint_error_mean: keypoint -> mean distance to its target over the frames.
    :param keypoint_error_max: keypoint -> largest distance.
    :param leg_error_mean: mean over frames and leg keypoints (hips, knees, ankles, toes).
    :param leg_error_max: largest leg keypoint distance.
    :param arm_error_mean: mean over frames and arm keypoints (shoulders, elbows, hands).
    :param arm_error_max: largest arm keypoint distance.
    :param penetration: deepest foot point below the floor over the clip (>= 0).
    :param stance_float: mean height above the floor of the lowest point of planted feet
        (moving under 0.5 m/s horizontally, within 5 cm of the floor).
    :param contact_foot_speed: mean horizontal speed (m/s) of the foot shapes (heel capsules,
        toe spheres) that touch the floor (within 1 cm): foot skating.
    :param seam_step: largest hinge change (rad) across the loop seam (last -> first frame).
    :param max_step: largest hinge change (rad) between consecutive frames inside the clip.
    :param source_seam_gap: largest root-relative keypoint gap (m) between the source's last
        frame and its first before the loop was closed.
    :param frames_per_second: IK frames solved per second of wall time.
    :param num_source_frames: frames solved (the source's).
    :param root_scale: factor applied to the source root trajectory.
    :param foot_lock_shift: largest horizontal move (m) of a foot target made to pin its
        contact phases; keypoint errors are measured against the moved targets.
    :param fidelity: the clip measured against the source's own kinematics (:mod:`~.fidelity`).
    :param fps_asked: the rate asked for; ``clip.fps`` may differ so that whole frames span the cycle.
    """

    keypoint_error_mean: dict[str, float]
    keypoint_error_max: dict[str, float]
    leg_error_mean: float
    leg_error_max: float
    arm_error_mean: float
    arm_error_max: float
    penetration: float
    stance_float: float
    contact_foot_speed: float
    seam_step: float
    max_step: float
    source_seam_gap: float
    frames_per_second: float
    num_source_frames: int
    root_scale: float
    foot_lock_shift: float = 0.0
    fidelity: SourceFidelity | None = None
    fps_asked: float = 0.0

    @property
    def problems(self) -> list[str]:
        """Each bound of :data:`~.fidelity.LIMITS` the clip misses against its source (empty: none)."""
        return list(self.fidelity.problems) if self.fidelity is not None else []

    def summary(self) -> str:
        """A few lines for the command line; a ``WARNING`` line per problem."""
        lines = self._target_summary()
        if self.fidelity is not None:
            lines += "\n" + self.fidelity.summary()
        for problem in self.problems:
            lines += f"\nWARNING: {problem}"
        return lines

    def _target_summary(self) -> str:
        return (
            f"legs: mean {100 * self.leg_error_mean:.2f} cm, max {100 * self.leg_error_max:.2f} cm; "
            f"arms: mean {100 * self.arm_error_mean:.2f} cm, max {100 * self.arm_error_max:.2f} cm\n"
            f"feet: penetration {100 * self.penetration:.2f} cm, stance float {100 * self.stance_float:.2f} cm, "
            f"contact speed {self.contact_foot_speed:.2f} m/s; "
            f"seam step {self.seam_step:.3f} rad (largest frame step {self.max_step:.3f} rad)\n"
            f"solved {self.num_source_frames} frames at {self.frames_per_second:.0f} frames/s"
        )

    def to_dict(self) -> dict:
        """A JSON-ready dict."""
        return dataclasses.asdict(self)


def build_report(
    model: mujoco.MjModel,
    solver: KeypointIKSolver,
    qpos: np.ndarray,
    target_positions: dict[str, np.ndarray],
    clip: MotionClip,
    solve_seconds: float,
    root_scale: float,
    source_seam_gap: float,
    lock_shift: float,
    fidelity: SourceFidelity | None = None,
    fps_asked: float = 0.0,
) -> RetargetReport:
    """Measure a retargeted clip against its targets (see :class:`RetargetReport` for each number).

    :param model: the CMU humanoid model.
    :param solver: the solver that made ``qpos`` (its keypoint bodies are measured).
    :param qpos: (N, 63) solved source frames, grounded.
    :param target_positions: keypoint -> (N, 3) targets, moved like the grounded frames.
    :param clip: the resampled clip (feet, seam and steps are measured on it).
    :param solve_seconds: wall time the IK took.
    :param root_scale: factor applied to the source root trajectory.
    :param source_seam_gap: :func:`measure_source_seam_gap` of the unclosed source.
    :param lock_shift: largest foot target move made by :func:`lock_contact_feet`.
    :param fidelity: :func:`~.fidelity.measure_fidelity` of the clip.
    :param fps_asked: the rate asked for.
    """
    errors = np.empty((len(qpos), len(KEYPOINTS)))
    for frame, q in enumerate(qpos):
        reached = solver.keypoint_positions(q)
        wanted = np.stack([target_positions[k][frame] for k in KEYPOINTS])
        errors[frame] = np.linalg.norm(reached - wanted, axis=1)
    column = {k: i for i, k in enumerate(KEYPOINTS)}
    legs = errors[:, [column[k] for k in LEG_KEYPOINTS]]
    arms = errors[:, [column[k] for k in ARM_KEYPOINTS]]

    heights = foot_heights(model, clip.qpos)
    lowest = np.minimum(heights["left"], heights["right"])
    floats = []
    for side, body in (("left", "lfoot"), ("right", "rfoot")):
        speed = _horizontal_speed(model, clip, body_id(model, body))
        planted = (speed < PLANTED_SPEED) & (heights[side] < _PLANTED_HEIGHT)
        floats.append(np.maximum(heights[side][planted], 0.0))
    floats = np.concatenate(floats)
    slides = _contact_slide_speeds(model, clip)
    hinges = clip.qpos[:, ROOT_QPOS:]
    steps = np.abs(np.diff(hinges, axis=0))
    seam = np.abs(hinges[0] - hinges[-1]) if clip.loop else np.zeros(1)
    return RetargetReport(
        keypoint_error_mean={k: float(errors[:, i].mean()) for k, i in column.items()},
        keypoint_error_max={k: float(errors[:, i].max()) for k, i in column.items()},
        leg_error_mean=float(legs.mean()),
        leg_error_max=float(legs.max()),
        arm_error_mean=float(arms.mean()),
        arm_error_max=float(arms.max()),
        penetration=float(max(0.0, -lowest.min())),
        stance_float=float(floats.mean()) if floats.size else 0.0,
        contact_foot_speed=float(slides.mean()) if slides.size else 0.0,
        seam_step=float(seam.max()),
        max_step=float(steps.max()),
        source_seam_gap=source_seam_gap,
        frames_per_second=len(qpos) / max(solve_seconds, 1e-9),
        num_source_frames=len(qpos),
        root_scale=float(root_scale),
        foot_lock_shift=float(lock_shift),
        fidelity=fidelity,
        fps_asked=float(fps_asked),
    )


def measure_source_seam_gap(character: DeepMimicCharacter, motion: DeepMimicMotion) -> float:
    """Return the largest root-relative joint gap (m) between a DeepMimic motion's last frame and its first."""
    positions, _ = forward_kinematics(character, motion)
    relative = positions - positions[:, :1]
    return float(np.max(np.linalg.norm(relative[-1] - relative[0], axis=-1)))


def _horizontal_speed(model: mujoco.MjModel, clip: MotionClip, body: int) -> np.ndarray:
    """(T,) horizontal speed (m/s) of a body's origin over a clip's frames (cyclic for loops)."""
    qpos, times = clip.qpos, np.arange(clip.num_frames) / clip.fps
    if clip.loop:  # append the closing frame: body_track_speed expects one closed cycle
        qpos = np.concatenate([qpos, clip.advance(clip.qpos[:1], 1)])
        times = np.arange(clip.num_frames + 1) / clip.fps
    speed = body_track_speed(model, qpos, times, body, clip.loop, clip.cycle_offset, clip.cycle_yaw)
    return speed[: clip.num_frames]


def _contact_slide_speeds(model: mujoco.MjModel, clip: MotionClip) -> np.ndarray:
    """Horizontal speeds (m/s) of every foot shape (heel capsules, toe spheres) while it touches
    the floor (its lowest point within 1 cm), central differences, cyclic for loops."""
    data = mujoco.MjData(model)
    ids = [mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, mj_name(g)) for names in FOOT_GEOMS.values() for g in names]
    centres = np.empty((clip.num_frames, len(ids), 3))
    lowest = np.empty((clip.num_frames, len(ids)))
    for frame, q in enumerate(clip.qpos):
        data.qpos[:] = q
        mujoco.mj_kinematics(model, data)
        for k, g in enumerate(ids):
            centres[frame, k] = data.geom_xpos[g]
            lowest[frame, k] = geom_lowest_point(model, data, g)
    xy = centres[..., :2]
    times = np.arange(clip.num_frames + 1) / clip.fps
    if clip.loop:  # close the cycle, as track_speeds expects
        closing = advance_xy(xy[0], 1, clip.cycle_offset, clip.cycle_yaw, clip.qpos[0, :2])
        xy = np.concatenate([xy, closing[None]])
    else:
        times = times[:-1]
    speed = track_speeds(xy, times, clip.loop, clip.cycle_offset, clip.cycle_yaw, clip.qpos[0, :2])[: clip.num_frames]
    return speed[lowest < _CONTACT_HEIGHT]
