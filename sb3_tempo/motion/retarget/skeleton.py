"""The CMU humanoid side of retargeting: keypoint names, world-frame conversion, bone measures.

DeepMimic's world is y up with +z to the character's right; the CMU world is z up with +y
to the left. :func:`deepmimic_to_cmu_vectors` and :func:`deepmimic_to_cmu_rotations` turn
one into the other; :class:`CMUSkeleton` measures the CMU bones the targets are built with.
"""

from __future__ import annotations

import dataclasses

import mujoco
import numpy as np

from sb3_tempo.humanoid import HINGE_NAMES, ROOT_QPOS, mj_name
from sb3_tempo.rotations import (
    quat_conjugate,
    quat_from_axis_angle,
    quat_multiply,
    quat_normalize,
    quat_rotate,
    z_rotation_angle,
)

#: DeepMimic world (y up, +z right) -> CMU world (z up, +y left): a +90 deg turn about x.
DM_TO_CMU = np.array([np.sqrt(0.5), np.sqrt(0.5), 0.0, 0.0])
#: Orientation of an upright CMU body facing +x (body y up, z forward, x left).
CMU_UPRIGHT = np.array([0.5, 0.5, 0.5, 0.5])

#: Keypoints whose target positions the solver follows, by group (see :data:`KEYPOINTS`).
LEG_KEYPOINTS = ("lhip", "rhip", "lknee", "rknee", "lankle", "rankle", "ltoe", "rtoe")
ARM_KEYPOINTS = ("lshoulder", "rshoulder", "lelbow", "relbow", "lhand", "rhand")
TORSO_KEYPOINTS = ("root", "neck", "head")
KEYPOINTS = TORSO_KEYPOINTS + LEG_KEYPOINTS + ARM_KEYPOINTS
#: CMU body whose origin is each keypoint.
KEYPOINT_BODIES = {
    "root": "root", "neck": "lowerneck", "head": "head",
    "lhip": "lfemur", "rhip": "rfemur", "lknee": "ltibia", "rknee": "rtibia",
    "lankle": "lfoot", "rankle": "rfoot", "ltoe": "ltoes", "rtoe": "rtoes",
    "lshoulder": "lhumerus", "rshoulder": "rhumerus", "lelbow": "lradius", "relbow": "rradius",
    "lhand": "lwrist", "rhand": "rwrist",
}  # fmt: skip
#: Orientation targets: CMU body -> DeepMimic joint whose world rotation drives it.
ORIENTATION_BODIES = {"root": "root", "thorax": "chest", "head": "neck"}
#: Hinges the solver leaves at 0: DeepMimic has no toes, wrists, hands or fingers.
FIXED_HINGE_PREFIXES = ("ltoes", "rtoes", "lwrist", "rwrist", "lhand", "rhand", "lfingers", "rfingers", "lthumb", "rthumb")


def deepmimic_to_cmu_vectors(v: np.ndarray) -> np.ndarray:
    """DeepMimic world vectors -> CMU world vectors (x, y, z) -> (x, -z, y)."""
    v = np.asarray(v, dtype=np.float64)
    return np.stack([v[..., 0], -v[..., 2], v[..., 1]], axis=-1)


def deepmimic_to_cmu_rotations(q: np.ndarray) -> np.ndarray:
    """DeepMimic world rotations -> the same rotations seen in the CMU world (A q A^-1)."""
    a = np.broadcast_to(DM_TO_CMU, np.shape(q))
    return quat_normalize(quat_multiply(quat_multiply(a, q), quat_conjugate(a)))


@dataclasses.dataclass(frozen=True)
class CMUSkeleton:
    """The CMU humanoid's bone lengths and rigid offsets in an upright, facing +x rest frame.

    Rest vectors are what a segment looks like when DeepMimic's matching joint has the
    identity rotation: legs and arms straight down, feet flat, facing +x (CMU world).

    :param lengths: bone name -> length in metres (thigh, shin, upper_arm, forearm, spine).
    :param offsets: rest vector name -> (3,) CMU-world vector (hip, toe, head, shoulder).
    :param foot_pitch: how far (rad) the CMU foot points down at zero ankle angles; the
        toe rest vectors are turned up by it so that a flat DeepMimic foot gives a flat sole.
    """

    lengths: dict[str, float]
    offsets: dict[str, np.ndarray]
    foot_pitch: float

    @classmethod
    def from_model(cls, model: mujoco.MjModel) -> "CMUSkeleton":
        """Measure the skeleton from the model at its zero pose and its neutral pose."""
        data = mujoco.MjData(model)
        data.qpos[:] = 0.0
        data.qpos[3] = 1.0
        mujoco.mj_kinematics(model, data)

        def pos(name: str) -> np.ndarray:
            return data.xpos[body_id(model, name)].copy()

        def body_pos(name: str) -> np.ndarray:
            return model.body_pos[body_id(model, name)].copy()

        def to_rest(v: np.ndarray) -> np.ndarray:  # root-body frame -> upright CMU world
            return quat_rotate(CMU_UPRIGHT, v)

        lengths = {
            "thigh": float(np.linalg.norm(body_pos("ltibia"))),
            "shin": float(np.linalg.norm(body_pos("lfoot"))),
            "upper_arm": float(np.linalg.norm(body_pos("lradius"))),
            "forearm": float(np.linalg.norm(body_pos("lwrist"))),
            "spine": float(np.linalg.norm(pos("lowerneck") - pos("root"))),
        }
        offsets: dict[str, np.ndarray] = {"head": to_rest(pos("head") - pos("lowerneck"))}
        pitch = _foot_pitch(model)
        toe_up = quat_from_axis_angle(np.array([0.0, 1.0, 0.0]), -pitch)  # +y is the left: -pitch lifts +x
        for side, s in (("left", "l"), ("right", "r")):
            # In the rest frame the tibia is aligned with the root, so the foot body's own
            # rotation relative to the tibia places the toes.
            foot_quat = model.body_quat[body_id(model, f"{s}foot")].copy()
            offsets[f"{side}_hip"] = to_rest(body_pos(f"{s}femur"))
            toe = to_rest(quat_rotate(foot_quat, body_pos(f"{s}toes")))
            offsets[f"{side}_toe"] = quat_rotate(toe_up, toe)
            offsets[f"{side}_shoulder"] = to_rest(pos(f"{s}humerus") - pos("lowerneck"))
        return cls(lengths=lengths, offsets=offsets, foot_pitch=pitch)

    @property
    def leg_length(self) -> float:
        """Hip-to-ankle length of a straight leg (m)."""
        return self.lengths["thigh"] + self.lengths["shin"]


def _foot_pitch(model: mujoco.MjModel) -> float:
    """Angle (rad) by which the sole (heel end of the foot capsule to toe sphere) dips forward
    in the neutral pose, upright and facing +x."""
    data = mujoco.MjData(model)
    data.qpos[:] = 0.0
    data.qpos[3:7] = CMU_UPRIGHT
    data.qpos[ROOT_QPOS:] = neutral_hinges(model)
    mujoco.mj_kinematics(model, data)
    foot = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, mj_name("lfoot"))
    toe = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, mj_name("ltoes0"))
    axis = data.geom_xmat[foot].reshape(3, 3)[:, 2] * model.geom_size[foot, 1]
    ends = data.geom_xpos[foot] + np.stack([axis, -axis])
    heel = ends[np.argmin(ends[:, 0])]
    # Both shapes have the same radius, so their centres give the sole's slope.
    drop = (heel[2] - model.geom_size[foot, 0]) - (data.geom_xpos[toe, 2] - model.geom_size[toe, 0])
    return float(np.arctan2(drop, data.geom_xpos[toe, 0] - heel[0]))


def neutral_hinges(model: mujoco.MjModel) -> np.ndarray:
    """Return (56,) hinge angles of the CMU rest pose matching DeepMimic's identity pose.

    The CMU thighs are built splayed (a roll about the forward axis in the femur bodies);
    the femur ``rz`` hinges undo it so the legs hang straight down. Arms stay as built.
    """
    hinges = np.zeros(len(HINGE_NAMES))
    for side in "lr":
        quat = model.body_quat[body_id(model, f"{side}femur")]
        roll = z_rotation_angle(quat)  # the body rotation is about z only
        hinges[HINGE_NAMES.index(f"{side}femurrz")] = -roll
    return hinges


def body_id(model: mujoco.MjModel, name: str) -> int:
    """Return the id of the CMU body ``name`` (unprefixed, e.g. ``"lfoot"``); a RuntimeError if absent."""
    body = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, mj_name(name))
    if body < 0:
        raise RuntimeError(f"CMU humanoid has no body {mj_name(name)!r}")
    return body
