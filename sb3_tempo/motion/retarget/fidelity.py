"""How faithful a retargeted clip is to its SOURCE: :func:`measure_fidelity` and :class:`SourceFidelity`.

Everything here is measured against DeepMimic's own forward kinematics of the file as
read (:func:`~sb3_tempo.motion.deepmimic.forward_kinematics`, before any loop closure or
smoothing), never against the retargeter's targets, and on the finished clip played at the
source's frame times (:meth:`~sb3_tempo.motion.MotionClip.qpos_at`), so that timing errors
show too:

* **bone directions**: the angle between each CMU bone (hip to knee, knee to ankle,
  shoulder to elbow, elbow to wrist, pelvis to neck) and the source's matching bone;
* **heading**: the root's :func:`~sb3_tempo.rotations.robust_heading` against the source
  root's, where both are well defined;
* **floor contact**: wherever a source foot is on the source's floor (its lowest point within
  2 cm of the local floor level, :func:`~sb3_tempo.motion.retarget.contacts.rolling_min` of the
  lowest point of the body), the CMU foot's distance to the floor; wherever any source body
  touches, whether the CMU body hovers; and the deepest CMU point under the floor;
* **timing**: the clip's length against the source's.

:data:`LIMITS` are the bounds a clip should meet; :attr:`SourceFidelity.problems` lists
each one missed, and the retargeter warns with them.
"""

from __future__ import annotations

import dataclasses

import mujoco
import numpy as np

from sb3_tempo.motion.clip import MotionClip
from sb3_tempo.motion.deepmimic import DeepMimicCharacter, DeepMimicMotion, forward_kinematics
from sb3_tempo.motion.retarget.contacts import (
    FOOT_GEOMS,
    SOURCE_CONTACT_HEIGHT,
    geom_tracks,
    source_contacts,
    walker_geoms,
)
from sb3_tempo.motion.retarget.skeleton import body_id, deepmimic_to_cmu_vectors
from sb3_tempo.rotations import robust_heading
from sb3_tempo.humanoid import mj_name

#: (DeepMimic joint, joint) -> (CMU body, body) of each compared bone, by group.
BONES = {
    "legs": (
        (("left_hip", "left_knee"), ("lfemur", "ltibia")), (("left_knee", "left_ankle"), ("ltibia", "lfoot")),
        (("right_hip", "right_knee"), ("rfemur", "rtibia")), (("right_knee", "right_ankle"), ("rtibia", "rfoot")),
    ),
    "arms": (
        (("left_shoulder", "left_elbow"), ("lhumerus", "lradius")), (("left_elbow", "left_wrist"), ("lradius", "lwrist")),
        (("right_shoulder", "right_elbow"), ("rhumerus", "rradius")), (("right_elbow", "right_wrist"), ("rradius", "rwrist")),
    ),
    "spine": ((("root", "neck"), ("root", "lowerneck")),),
}  # fmt: skip
#: Bounds a faithful clip meets (degrees, metres, share of the source's length).
LIMITS = {
    "leg_direction_median_deg": 3.0,
    "leg_direction_p95_deg": 15.0,
    "heading_p95_deg": 10.0,
    "foot_contact_p95_m": 0.02,
    "hover_share": 0.05,
    "penetration_m": 0.01,
    "duration_error": 1e-3,
}
CONTACT_HEIGHT = SOURCE_CONTACT_HEIGHT  # m: a source foot this close to its floor is on it
_MIN_HEADING_CONFIDENCE = 0.5


@dataclasses.dataclass
class SourceFidelity:
    """A retargeted clip measured against its source's own kinematics (angles in degrees, lengths in metres).

    :param leg_direction_median_deg: median angle between CMU and source leg bones (thighs, shins).
    :param leg_direction_p95_deg: its 95th percentile.
    :param leg_direction_max_deg: its largest value.
    :param arm_direction_median_deg: median for the arm bones (upper arms, forearms).
    :param arm_direction_p95_deg: 95th percentile for the arm bones.
    :param spine_direction_p95_deg: 95th percentile for the pelvis-to-neck direction.
    :param heading_median_deg: median root heading error.
    :param heading_p95_deg: its 95th percentile.
    :param heading_max_deg: its largest value.
    :param heading_frames: share of the frames where both headings are well defined.
    :param foot_contact_frames: (frame, foot) pairs where the source foot is on the floor.
    :param foot_contact_p95_m: 95th percentile of the CMU foot's distance to the floor there.
    :param foot_contact_max_m: largest such distance.
    :param hover_share: share of the frames where the source touches the floor (any body) but
        no CMU body is within 2 cm of it.
    :param penetration_m: depth of the lowest CMU point below the floor (>= 0).
    :param source_duration: the source's length (s): its cycle for a loop.
    :param clip_duration: the clip's length (s).
    :param duration_error: ``|clip - source| / source``.
    :param problems: one line per bound of :data:`LIMITS` missed (empty: the clip is faithful).
    """

    leg_direction_median_deg: float
    leg_direction_p95_deg: float
    leg_direction_max_deg: float
    arm_direction_median_deg: float
    arm_direction_p95_deg: float
    spine_direction_p95_deg: float
    heading_median_deg: float
    heading_p95_deg: float
    heading_max_deg: float
    heading_frames: float
    foot_contact_frames: int
    foot_contact_p95_m: float
    foot_contact_max_m: float
    hover_share: float
    penetration_m: float
    source_duration: float
    clip_duration: float
    duration_error: float
    problems: list[str] = dataclasses.field(default_factory=list)

    def summary(self) -> str:
        """Two lines for the command line."""
        return (
            f"vs source: leg bones {self.leg_direction_median_deg:.1f} deg median, {self.leg_direction_p95_deg:.1f} p95; "
            f"arms {self.arm_direction_median_deg:.1f}/{self.arm_direction_p95_deg:.1f}; heading p95 "
            f"{self.heading_p95_deg:.1f} deg\n"
            f"vs source: feet on the floor where the source's are: p95 {100 * self.foot_contact_p95_m:.1f} cm, "
            f"max {100 * self.foot_contact_max_m:.1f} cm ({self.foot_contact_frames} foot-frames); hovering "
            f"{100 * self.hover_share:.0f} % of contact frames; length {self.clip_duration:.4f} s vs "
            f"{self.source_duration:.4f} s ({100 * self.duration_error:.3f} %)"
        )


def measure_fidelity(
    model: mujoco.MjModel, character: DeepMimicCharacter, source: DeepMimicMotion, clip: MotionClip
) -> SourceFidelity:
    """Measure ``clip`` against the forward kinematics of ``source`` (see the module docstring).

    :param model: the CMU humanoid model.
    :param character: the DeepMimic skeleton (with its ``BodyDefs`` shapes for contacts).
    :param source: the DeepMimic motion as read from its file.
    :param clip: the retargeted clip.
    """
    positions, rotations = forward_kinematics(character, source)
    times = source.times
    qpos = clip.qpos_at(times)
    data = mujoco.MjData(model)
    xpos = np.empty((len(times), model.nbody, 3))
    for frame, q in enumerate(qpos):
        data.qpos[:] = q
        mujoco.mj_kinematics(model, data)
        xpos[frame] = data.xpos
    angles = {group: _bone_angles(character, positions, xpos, model, bones) for group, bones in BONES.items()}
    heading = _heading_errors(source.root_rotation, qpos[:, 3:7])

    feet_down, touching = source_contacts(character, positions, rotations, times, source.is_loop, CONTACT_HEIGHT)
    lowest, _ = geom_tracks(model, qpos, walker_geoms(model))
    feet = np.concatenate(
        [np.abs(_group_lowest(model, qpos, FOOT_GEOMS[side])[down]) for side, down in feet_down.items()]
    )
    hover = lowest.min(axis=1)[touching] > CONTACT_HEIGHT
    clip_lowest = _group_lowest(model, clip.qpos, None)

    length = source.cycle_duration
    result = SourceFidelity(
        leg_direction_median_deg=_stat(angles["legs"], 50),
        leg_direction_p95_deg=_stat(angles["legs"], 95),
        leg_direction_max_deg=_stat(angles["legs"], 100),
        arm_direction_median_deg=_stat(angles["arms"], 50),
        arm_direction_p95_deg=_stat(angles["arms"], 95),
        spine_direction_p95_deg=_stat(angles["spine"], 95),
        heading_median_deg=_stat(heading, 50),
        heading_p95_deg=_stat(heading, 95),
        heading_max_deg=_stat(heading, 100),
        heading_frames=float(heading.size / len(times)),
        foot_contact_frames=int(feet.size),
        foot_contact_p95_m=float(np.percentile(feet, 95)) if feet.size else 0.0,
        foot_contact_max_m=float(feet.max()) if feet.size else 0.0,
        hover_share=float(hover.mean()) if hover.size else 0.0,
        penetration_m=float(max(0.0, -clip_lowest.min())),
        source_duration=length,
        clip_duration=clip.duration,
        duration_error=abs(clip.duration - length) / max(length, 1e-12),
    )
    result.problems = _problems(result)
    return result


def _problems(result: SourceFidelity) -> list[str]:
    checks = (
        ("leg_direction_median_deg", "leg bones median {:.1f} deg off the source's (limit {:g})"),
        ("leg_direction_p95_deg", "leg bones p95 {:.1f} deg off the source's (limit {:g})"),
        ("heading_p95_deg", "heading p95 {:.1f} deg off the source's (limit {:g})"),
        ("foot_contact_p95_m", "feet p95 {:.3f} m off the floor where the source's are on it (limit {:g})"),
        ("hover_share", "the body hovers in {:.0%} of the source's contact frames (limit {:g})"),
        ("penetration_m", "the body goes {:.3f} m into the floor (limit {:g})"),
        ("duration_error", "the clip lasts {:.3%} more or less than the source (limit {:g})"),
    )
    return [text.format(getattr(result, key), LIMITS[key]) for key, text in checks if getattr(result, key) > LIMITS[key]]


def _bone_angles(
    character: DeepMimicCharacter, positions: np.ndarray, xpos: np.ndarray, model: mujoco.MjModel, bones: tuple
) -> np.ndarray:
    out = []
    for (dm_from, dm_to), (cmu_from, cmu_to) in bones:
        source = deepmimic_to_cmu_vectors(positions[:, character.index(dm_to)] - positions[:, character.index(dm_from)])
        cmu = xpos[:, body_id(model, cmu_to)] - xpos[:, body_id(model, cmu_from)]
        cosine = np.sum(source * cmu, axis=1) / np.maximum(
            np.linalg.norm(source, axis=1) * np.linalg.norm(cmu, axis=1), 1e-12
        )
        out.append(np.degrees(np.arccos(np.clip(cosine, -1.0, 1.0))))
    return np.concatenate(out)


def _heading_errors(source_rotation: np.ndarray, cmu_rotation: np.ndarray) -> np.ndarray:
    """Degrees between the source's and the CMU root's headings, where both are well defined."""
    source, source_confidence = robust_heading(source_rotation, np.eye(3)[0], np.eye(3)[2], np.eye(3)[1])
    # The CMU root faces its local +z, its local +x is its left; the CMU world's +y is DeepMimic's -z.
    cmu, cmu_confidence = robust_heading(cmu_rotation, np.eye(3)[2], -np.eye(3)[0])
    both = (source_confidence >= _MIN_HEADING_CONFIDENCE) & (cmu_confidence >= _MIN_HEADING_CONFIDENCE)
    return np.degrees(np.abs(np.angle(np.exp(1j * (cmu - source)))))[both]


def _group_lowest(model: mujoco.MjModel, qpos: np.ndarray, names: tuple[str, ...] | None) -> np.ndarray:
    """(N,) lowest point of the named geoms (all colliding walker geoms for ``None``)."""
    if names is None:
        geoms = walker_geoms(model)
    else:
        geoms = np.array([mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, mj_name(g)) for g in names])
    lowest, _ = geom_tracks(model, qpos, geoms)
    return lowest.min(axis=1)


def _stat(values: np.ndarray, percentile: float) -> float:
    return float(np.percentile(values, percentile)) if values.size else 0.0
