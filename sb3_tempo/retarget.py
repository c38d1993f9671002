"""Retarget DeepMimic humanoid3d clips onto the CMU humanoid by keypoint inverse kinematics.

Pipeline (:func:`retarget_deepmimic`):

1. read the DeepMimic motion and character (:mod:`sb3_tempo.deepmimic`) and close the
   source loop (:func:`close_source_loop`): the last frame of a ``wrap`` clip becomes the
   first one moved by the cycle's root translation (heading drift by a centred ramp over
   the cycle, the rest of the residual near the seam);
2. build CMU keypoint targets (:func:`build_targets`): DeepMimic's bone directions with the
   CMU humanoid's own bone lengths, chained from the root (root trajectory scaled by the
   leg-length ratio), plus orientation targets for the root, thorax and head, converted
   from DeepMimic's y-up/+x-facing world to the CMU world (z up, facing +x). The torso
   heading of loops is low-passed (:func:`smooth_yaw`): the mirrored half-cycles of the
   DeepMimic clips restart their heading with a one-frame jump;
3. solve every source frame by damped least squares with MuJoCo Jacobians
   (:class:`KeypointIKSolver`), warm-started from the previous frame, hinges kept within
   their ranges;
4. close the loop on the solution, pin heels and toes during their contact phases
   (:func:`lock_contact_feet`) and solve again, ground the feet (:func:`ground_feet`),
   resample to the control rate (slerp for the root) and derive velocities with
   ``mj_differentiatePos`` (:func:`finite_difference_velocities`).

The CMU ankle has no roll hinge, so the feet get position targets (ankle, toes), not an
orientation target. The CMU shoulders cannot reach DeepMimic's jog/run arm swing within
their ranges: the solver respects the limits and :class:`RetargetReport` states the
residual per keypoint.
"""

from __future__ import annotations

import argparse
import dataclasses
import datetime
import json
import os
import time
from pathlib import Path

import mujoco
import numpy as np

from sb3_tempo import deepmimic
from sb3_tempo.humanoid import HINGE_NAMES, NQ, NV, ROOT_QPOS, hinge_limits, make_model, mj_name
from sb3_tempo.motion import MotionClip
from sb3_tempo.rotations import (
    quat_conjugate,
    quat_from_axis_angle,
    quat_multiply,
    quat_normalize,
    quat_rotate,
    quat_slerp,
)

#: DeepMimic world (y up, +z right) -> CMU world (z up, +y left): a +90 deg turn about x.
DM_TO_CMU = np.array([np.sqrt(0.5), np.sqrt(0.5), 0.0, 0.0])
#: Orientation of an upright CMU body facing +x (body y up, z forward, x left).
CMU_UPRIGHT = np.array([0.5, 0.5, 0.5, 0.5])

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

_POSITION_WEIGHTS = {
    "root": 4.0, "neck": 4.0, "head": 1.0,
    "lhip": 2.0, "rhip": 2.0, "lknee": 2.0, "rknee": 2.0, "lankle": 4.0, "rankle": 4.0, "ltoe": 2.0, "rtoe": 2.0,
    "lshoulder": 2.0, "rshoulder": 2.0, "lelbow": 0.5, "relbow": 0.5, "lhand": 0.3, "rhand": 0.3,
}  # fmt: skip
_ORIENTATION_WEIGHTS = {"root": 1.0, "thorax": 0.5, "head": 0.2}
#: Harmonics of the cycle kept in the root/chest/neck heading of loops (see :func:`smooth_yaw`).
TORSO_YAW_HARMONICS = 3
_FOOT_PART_GEOMS = {
    "lheel": ("lfoot", "lfoot_ch"), "ltoes": ("ltoes0", "ltoes1", "ltoes2"),
    "rheel": ("rfoot", "rfoot_ch"), "rtoes": ("rtoes0", "rtoes1", "rtoes2"),
}  # fmt: skip
_PART_KEYPOINTS = {"lheel": "lankle", "ltoes": "ltoe", "rheel": "rankle", "rtoes": "rtoe"}
_FOOT_GEOMS = {
    "left": ("lfoot", "lfoot_ch", "ltoes0", "ltoes1", "ltoes2"),
    "right": ("rfoot", "rfoot_ch", "rtoes0", "rtoes1", "rtoes2"),
}


# ---------------------------------------------------------------------------- geometry
def _to_cmu_vectors(v: np.ndarray) -> np.ndarray:
    """DeepMimic world vectors -> CMU world vectors (x, y, z) -> (x, -z, y)."""
    v = np.asarray(v, dtype=np.float64)
    return np.stack([v[..., 0], -v[..., 2], v[..., 1]], axis=-1)


def _to_cmu_rotations(q: np.ndarray) -> np.ndarray:
    """DeepMimic world rotations -> the same rotations seen in the CMU world (A q A^-1)."""
    a = np.broadcast_to(DM_TO_CMU, np.shape(q))
    return quat_normalize(quat_multiply(quat_multiply(a, q), quat_conjugate(a)))


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.maximum(np.linalg.norm(v, axis=-1, keepdims=True), 1e-12)


def _quat_log(q: np.ndarray) -> np.ndarray:
    """Rotation vectors (axis * angle, shortest arc) of unit quaternions."""
    q = np.where(q[..., :1] < 0, -q, q)
    sin_half = np.linalg.norm(q[..., 1:], axis=-1, keepdims=True)
    angle = 2.0 * np.arctan2(sin_half, q[..., :1])
    scale = np.where(sin_half > 1e-12, angle / np.maximum(sin_half, 1e-12), 2.0)
    return q[..., 1:] * scale


def _quat_exp(r: np.ndarray) -> np.ndarray:
    """Unit quaternions of rotation vectors."""
    angle = np.linalg.norm(r, axis=-1)
    return quat_from_axis_angle(np.where(angle[..., None] > 1e-12, r, [1.0, 0.0, 0.0]), angle)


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
            return data.xpos[_body_id(model, name)].copy()

        def body_pos(name: str) -> np.ndarray:
            return model.body_pos[_body_id(model, name)].copy()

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
            foot_quat = model.body_quat[_body_id(model, f"{s}foot")].copy()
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
        quat = model.body_quat[_body_id(model, f"{side}femur")]
        roll = 2.0 * np.arctan2(quat[3], quat[0])  # the body rotation is about z only
        hinges[HINGE_NAMES.index(f"{side}femurrz")] = -roll
    return hinges


def _body_id(model: mujoco.MjModel, name: str) -> int:
    body = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, mj_name(name))
    if body < 0:
        raise RuntimeError(f"CMU humanoid has no body {mj_name(name)!r}")
    return body


# ---------------------------------------------------------------------------- targets
@dataclasses.dataclass(frozen=True)
class KeypointTargets:
    """Per-frame IK targets in the CMU world.

    :param positions: keypoint name -> (N, 3) target positions.
    :param orientations: CMU body name -> (N, 4) target orientations.
    :param cycle_offset: (3,) root translation per cycle in the CMU world (z = 0).
    :param times: (N,) source frame times (s).
    """

    positions: dict[str, np.ndarray]
    orientations: dict[str, np.ndarray]
    cycle_offset: np.ndarray
    times: np.ndarray

    @property
    def num_frames(self) -> int:
        """Number of frames ``N``."""
        return int(self.times.shape[0])


def build_targets(
    character: deepmimic.DeepMimicCharacter,
    motion: deepmimic.DeepMimicMotion,
    skeleton: CMUSkeleton,
    root_scale: float,
    torso_yaw_harmonics: int = TORSO_YAW_HARMONICS,
) -> KeypointTargets:
    """Build CMU keypoint targets keeping DeepMimic's bone directions and the CMU bone lengths.

    :param character: the DeepMimic skeleton.
    :param motion: the (loop-closed) DeepMimic motion.
    :param skeleton: the CMU bone lengths and rest offsets.
    :param root_scale: factor applied to the root trajectory (CMU/DeepMimic leg length keeps
        the stance feet from sliding).
    :param torso_yaw_harmonics: for loops, keep only this many harmonics of the world yaw of
        the root, chest and neck (see :func:`smooth_yaw`); 0 keeps the source's yaw.
    """
    positions_dm, rotations_dm = deepmimic.forward_kinematics(character, motion)
    joint = {name: k for k, name in enumerate(character.names)}
    if motion.is_loop and torso_yaw_harmonics > 0:
        rotations_dm = rotations_dm.copy()
        for name in ("root", "chest", "neck"):
            rotations_dm[:, joint[name]] = smooth_yaw(rotations_dm[:, joint[name]], motion.times, torso_yaw_harmonics)

    def p(name: str) -> np.ndarray:
        return _to_cmu_vectors(positions_dm[:, joint[name]])

    def r(name: str) -> np.ndarray:
        return _to_cmu_rotations(rotations_dm[:, joint[name]])

    length = skeleton.lengths
    offset = skeleton.offsets
    targets: dict[str, np.ndarray] = {"root": p("root") * root_scale}
    targets["neck"] = targets["root"] + length["spine"] * _unit(p("neck") - p("root"))
    targets["head"] = targets["neck"] + quat_rotate(r("neck"), offset["head"])
    for side, s in (("left", "l"), ("right", "r")):
        hip = targets["root"] + quat_rotate(r("root"), offset[f"{side}_hip"])
        knee = hip + length["thigh"] * _unit(p(f"{side}_knee") - p(f"{side}_hip"))
        ankle = knee + length["shin"] * _unit(p(f"{side}_ankle") - p(f"{side}_knee"))
        toe = ankle + quat_rotate(r(f"{side}_ankle"), offset[f"{side}_toe"])
        shoulder = targets["neck"] + quat_rotate(r("chest"), offset[f"{side}_shoulder"])
        elbow = shoulder + length["upper_arm"] * _unit(p(f"{side}_elbow") - p(f"{side}_shoulder"))
        hand = elbow + length["forearm"] * _unit(p(f"{side}_wrist") - p(f"{side}_elbow"))
        targets.update(
            {f"{s}hip": hip, f"{s}knee": knee, f"{s}ankle": ankle, f"{s}toe": toe,
             f"{s}shoulder": shoulder, f"{s}elbow": elbow, f"{s}hand": hand}
        )  # fmt: skip
    upright = np.broadcast_to(CMU_UPRIGHT, (motion.num_frames, 4))
    orientations = {
        body: quat_multiply(r(source), upright) for body, source in ORIENTATION_BODIES.items()
    }
    cycle_offset = _to_cmu_vectors(motion.cycle_offset) * root_scale
    cycle_offset[2] = 0.0
    return KeypointTargets(
        positions={name: targets[name] for name in KEYPOINTS},
        orientations=orientations,
        cycle_offset=cycle_offset,
        times=motion.times,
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


def smooth_yaw(rotations: np.ndarray, times: np.ndarray, harmonics: int) -> np.ndarray:
    """Low-pass the heading (yaw about DeepMimic's vertical) of one cycle of world rotations.

    The DeepMimic walk and run cycles are built from two mirrored halves whose root and
    chest headings restart at the half-cycle: a 4-14 degree yaw jump in one frame that the
    legs hide but a physical character cannot make (jog drifts 8 degrees and jumps back at
    the seam). A periodic least-squares Fourier fit
    with ``harmonics`` harmonics keeps the pelvis and chest swing and removes the jumps;
    only yaw changes, tilt is kept.

    :param rotations: (N, 4) world rotations; the last frame closes the loop (same phase as frame 0).
    :param times: (N,) frame times, the last one the cycle length.
    :param harmonics: how many harmonics of the cycle frequency to keep.
    """
    up = np.array([0.0, 1.0, 0.0])
    heading = np.unwrap(_heading_about(rotations, up))
    phase = 2.0 * np.pi * times / times[-1]
    orders = np.arange(1, harmonics + 1)
    basis = np.concatenate(
        [np.ones((len(times), 1)), np.cos(phase[:, None] * orders), np.sin(phase[:, None] * orders)], axis=1
    )
    coefficients, *_ = np.linalg.lstsq(basis[:-1], heading[:-1], rcond=None)
    change = basis @ coefficients - heading
    return quat_normalize(quat_multiply(quat_from_axis_angle(up, change), rotations))


def close_source_loop(motion: deepmimic.DeepMimicMotion) -> deepmimic.DeepMimicMotion:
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
        residual = _quat_log(quat_multiply(q[-1], quat_conjugate(q[0])))
        return quat_normalize(quat_multiply(_quat_exp(-blend * residual), q))

    up = np.array([0.0, 1.0, 0.0])  # DeepMimic's vertical
    heading = _heading_about(motion.root_rotation, up)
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


def _heading_about(q: np.ndarray, up: np.ndarray) -> np.ndarray:
    """Heading angle (rad) about ``up`` of DeepMimic orientations (forward is +x)."""
    forward = quat_rotate(q, np.broadcast_to([1.0, 0.0, 0.0], q.shape[:-1] + (3,)))
    # DeepMimic y up: a turn by +a about y moves +x toward -z.
    return np.arctan2(-forward[..., 2], forward[..., 0])


# ---------------------------------------------------------------------------- solver
class KeypointIKSolver:
    """Damped least squares IK over the CMU humanoid's root and (most) hinges.

    Minimises weighted keypoint position and body orientation errors per frame, Jacobians
    from ``mujoco.mj_jacBody``; hinges are clipped to their ranges after every step, and a
    hinge resting on a limit that the step would push past leaves the step (an active set).

    :param model: the CMU humanoid model.
    :param damping: Levenberg-Marquardt damping added to the normal equations.
    :param posture_weight: pull of the hinges toward the neutral pose (resolves redundancy,
        e.g. along the spine).
    :param smoothness_weight: pull of the hinges toward the previous frame's solution; arms
        get ten times more, since their unreachable targets leave a flat, twist-prone optimum.
    """

    def __init__(
        self,
        model: mujoco.MjModel,
        damping: float = 1e-3,
        posture_weight: float = 2e-4,
        smoothness_weight: float = 2e-3,
    ) -> None:
        self.model = model
        self.data = mujoco.MjData(model)
        self.damping = damping
        self.posture_weight = posture_weight
        self.position_names = KEYPOINTS
        self.position_bodies = np.array([_body_id(model, KEYPOINT_BODIES[k]) for k in KEYPOINTS])
        self.orientation_names = tuple(ORIENTATION_BODIES)
        self.orientation_bodies = np.array([_body_id(model, b) for b in self.orientation_names])
        self.position_weights = np.sqrt(np.repeat([_POSITION_WEIGHTS[k] for k in KEYPOINTS], 3))
        self.orientation_weights = np.sqrt(np.repeat([_ORIENTATION_WEIGHTS[b] for b in self.orientation_names], 3))
        fixed = [i for i, name in enumerate(HINGE_NAMES) if name.startswith(FIXED_HINGE_PREFIXES)]
        active = np.ones(NV, dtype=bool)
        active[6 + np.array(fixed, dtype=int)] = False
        self.active_dofs = np.flatnonzero(active)
        self.limits = hinge_limits(model)
        self._jacp = np.zeros((3, NV))
        self._jacr = np.zeros((3, NV))
        rows = 3 * (len(self.position_bodies) + len(self.orientation_bodies))
        self._jac = np.zeros((rows, NV))
        self._posture = np.zeros(NV)
        self._posture[6:] = posture_weight
        self._posture[6 + np.array(fixed, dtype=int)] = 0.0
        self.neutral = neutral_hinges(model)
        self._smoothness = np.zeros(NV)
        self._smoothness[6:] = smoothness_weight
        arm = [i for i, name in enumerate(HINGE_NAMES) if name[1:].startswith(("clavicle", "humerus", "radius"))]
        self._smoothness[6 + np.array(arm)] = 10.0 * smoothness_weight
        self._smoothness[6 + np.array(fixed, dtype=int)] = 0.0

    def solve(
        self,
        qpos: np.ndarray,
        positions: np.ndarray,
        orientations: np.ndarray,
        max_iterations: int,
        tolerance: float = 1e-5,
        smooth: bool = True,
    ) -> tuple[np.ndarray, int]:
        """Iterate from ``qpos`` toward one frame's targets.

        :param qpos: (63,) start pose (a warm start: the previous frame's solution).
        :param positions: (K, 3) keypoint targets in :data:`KEYPOINTS` order.
        :param orientations: (B, 4) orientation targets in :data:`ORIENTATION_BODIES` order.
        :param max_iterations: iteration cap.
        :param tolerance: stop when the step's norm falls below this.
        :param smooth: pull the hinges toward ``qpos`` (off for a cold start).
        :return: the solved qpos and the number of iterations used.
        """
        model, data = self.model, self.data
        q = np.array(qpos, dtype=np.float64)
        start = np.zeros(NV)
        start[6:] = q[ROOT_QPOS:]
        smoothness = self._smoothness if smooth else np.zeros(NV)
        regulariser = self._posture + smoothness
        active = self.active_dofs
        step = np.zeros(NV)
        iteration = 0
        for iteration in range(1, max_iterations + 1):
            error, jac = self._linearise(q, positions, orientations)
            hessian_full = jac.T @ jac
            hinges = np.zeros(NV)
            hinges[6:] = q[ROOT_QPOS:]
            gradient_full = jac.T @ error - self._posture * self._hinge_offsets(q) - smoothness * (hinges - start)
            free = active
            for _ in range(3):  # drop hinges pinned at a limit that the step pushes outward
                hessian = hessian_full[np.ix_(free, free)]
                hessian.flat[:: len(free) + 1] += self.damping + regulariser[free]
                step[:] = 0.0
                step[free] = np.linalg.solve(hessian, gradient_full[free])
                pinned = self._pinned(q, step)
                if not pinned.any():
                    break
                free = free[~pinned[free]]
            mujoco.mj_integratePos(model, q, step, 1.0)
            np.clip(q[ROOT_QPOS:], self.limits[:, 0], self.limits[:, 1], out=q[ROOT_QPOS:])
            if np.linalg.norm(step) < tolerance:
                break
        data.qpos[:] = q
        return q, iteration

    def keypoint_positions(self, qpos: np.ndarray) -> np.ndarray:
        """Return (K, 3) keypoint positions of ``qpos`` in :data:`KEYPOINTS` order."""
        self.data.qpos[:] = qpos
        mujoco.mj_kinematics(self.model, self.data)
        return self.data.xpos[self.position_bodies].copy()

    def _pinned(self, q: np.ndarray, step: np.ndarray) -> np.ndarray:
        """(62,) mask of hinge dofs at a limit whose step would push further out of range."""
        hinges = q[ROOT_QPOS:]
        low = (hinges <= self.limits[:, 0] + 1e-9) & (step[6:] < 0)
        high = (hinges >= self.limits[:, 1] - 1e-9) & (step[6:] > 0)
        out = np.zeros(NV, dtype=bool)
        out[6:] = low | high
        return out

    def _hinge_offsets(self, q: np.ndarray) -> np.ndarray:
        out = np.zeros(NV)
        out[6:] = q[ROOT_QPOS:] - self.neutral
        return out

    def _linearise(
        self, q: np.ndarray, positions: np.ndarray, orientations: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        model, data = self.model, self.data
        data.qpos[:] = q
        mujoco.mj_kinematics(model, data)
        mujoco.mj_comPos(model, data)
        jac = self._jac
        count = len(self.position_bodies)
        for k, body in enumerate(self.position_bodies):
            mujoco.mj_jacBody(model, data, self._jacp, None, body)
            jac[3 * k : 3 * k + 3] = self._jacp
        for k, body in enumerate(self.orientation_bodies):
            mujoco.mj_jacBody(model, data, None, self._jacr, body)
            jac[3 * (count + k) : 3 * (count + k) + 3] = self._jacr
        position_error = (positions - data.xpos[self.position_bodies]).reshape(-1)
        current = data.xquat[self.orientation_bodies]
        orientation_error = _quat_log(quat_multiply(orientations, quat_conjugate(current))).reshape(-1)
        weights = np.concatenate([self.position_weights, self.orientation_weights])
        error = np.concatenate([position_error, orientation_error]) * weights
        return error, jac * weights[:, None]


# ---------------------------------------------------------------------------- report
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

    def summary(self) -> str:
        """One line per group for the command line."""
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


# ---------------------------------------------------------------------------- pipeline
def retarget_deepmimic(
    source_path: str | os.PathLike,
    fps: float = 30.0,
    motion_type: str | None = None,
    character_path: str | os.PathLike | None = None,
    root_scale: float | None = None,
    lock_feet: bool = True,
) -> tuple[MotionClip, RetargetReport]:
    """Retarget a DeepMimic humanoid3d motion onto the CMU humanoid.

    :param source_path: DeepMimic motion file, e.g. ``motions/humanoid3d_walk.txt``.
    :param fps: control rate of the output clip (frames per second).
    :param motion_type: clip label; default from the file name (``humanoid3d_walk.txt`` -> ``"walk"``).
    :param character_path: DeepMimic character file; default ``<motions dir>/../characters/humanoid3d.txt``.
    :param root_scale: factor for the root trajectory; default the CMU/DeepMimic leg length
        ratio, which keeps stance feet still (1.0 keeps DeepMimic's distance per cycle).
    :param lock_feet: pin each foot's contact phases to one spot (:func:`lock_contact_feet`)
        and solve again, removing the foot skating the source and the retargeting leave.
    :return: the clip and its quality report.
    """
    source_path = Path(source_path)
    if not fps > 0:
        raise ValueError(f"fps: expected a positive frame rate, got {fps!r}")
    if character_path is None:
        character_path = source_path.resolve().parent.parent / "characters" / "humanoid3d.txt"
    character = deepmimic.load_character(character_path)
    raw_motion = deepmimic.load_motion_file(source_path)
    motion = close_source_loop(raw_motion)
    if motion_type is None:
        motion_type = default_motion_type(source_path)

    model = make_model()
    skeleton = CMUSkeleton.from_model(model)
    if root_scale is None:
        root_scale = skeleton.leg_length / _deepmimic_leg_length(character)
    if not root_scale > 0:
        raise ValueError(f"root_scale: expected a positive factor, got {root_scale!r}")
    targets = build_targets(character, motion, skeleton, root_scale)
    solver = KeypointIKSolver(model)

    started = time.perf_counter()
    qpos = solve_frames(solver, targets)
    if motion.is_loop:
        qpos = close_solution_loop(qpos, targets)
    lock_shift = 0.0
    if lock_feet:
        contact = contact_phases(model, qpos, targets, motion.is_loop)
        targets, lock_shift = lock_contact_feet(targets, contact, skeleton, motion.is_loop)
        qpos = refine_frames(solver, targets, qpos)
        if motion.is_loop:
            qpos = close_solution_loop(qpos, targets)
    solve_seconds = time.perf_counter() - started
    qpos, heights = ground_feet(model, qpos, targets, motion.is_loop)
    report_positions = {k: v + heights[:, None] * [0.0, 0.0, 1.0] for k, v in targets.positions.items()}

    loop = motion.is_loop
    source_qpos = qpos[:-1] if loop else qpos
    clip_qpos = resample_qpos(source_qpos, targets.times, motion.cycle_duration, fps, loop, targets.cycle_offset)
    clip = MotionClip(
        qpos=clip_qpos,
        qvel=finite_difference_velocities(model, clip_qpos, fps, loop, targets.cycle_offset),
        fps=fps,
        loop=loop,
        cycle_offset=targets.cycle_offset if loop else np.zeros(3),
        motion_type=motion_type,
        source=source_path.name,
        source_sha256=raw_motion.sha256,
    )
    report = _measure(
        model, solver, qpos, report_positions, clip, solve_seconds, root_scale,
        _source_seam_gap(character, raw_motion), lock_shift,
    )  # fmt: skip
    return clip, report


def default_motion_type(source_path: str | os.PathLike) -> str:
    """``humanoid3d_walk.txt`` -> ``"walk"`` (the file stem without its ``humanoid3d_`` prefix)."""
    stem = Path(source_path).stem
    return stem.split("humanoid3d_", 1)[1] if stem.startswith("humanoid3d_") else stem


def _deepmimic_leg_length(character: deepmimic.DeepMimicCharacter) -> float:
    knee = character.joints[character.index("right_knee")]
    ankle = character.joints[character.index("right_ankle")]
    return float(np.linalg.norm(knee.offset) + np.linalg.norm(ankle.offset))


def solve_frames(
    solver: KeypointIKSolver,
    targets: KeypointTargets,
    first_iterations: int = 300,
    warm_iterations: int = 12,
) -> np.ndarray:
    """Solve every target frame, warm-starting each from the previous solution.

    :param solver: the IK solver.
    :param targets: per-frame targets.
    :param first_iterations: iteration cap for the first frame (starts from the zero pose).
    :param warm_iterations: iteration cap for the following frames.
    :return: (N, 63) solved qpos.
    """
    count = targets.num_frames
    positions = np.stack([targets.positions[k] for k in solver.position_names], axis=1)
    orientations = np.stack([targets.orientations[b] for b in solver.orientation_names], axis=1)
    q = np.zeros(NQ)
    q[ROOT_QPOS:] = solver.neutral
    q[:3] = targets.positions["root"][0]
    q[3:7] = targets.orientations["root"][0]
    out = np.empty((count, NQ))
    for frame in range(count):
        cold = frame == 0
        iterations = first_iterations if cold else warm_iterations
        q, _ = solver.solve(q, positions[frame], orientations[frame], iterations, smooth=not cold)
        out[frame] = q
    return out


def refine_frames(
    solver: KeypointIKSolver, targets: KeypointTargets, qpos: np.ndarray, iterations: int = 12
) -> np.ndarray:
    """Solve every frame again from its previous solution (after the targets moved a little).

    :param solver: the IK solver.
    :param targets: the new targets.
    :param qpos: (N, 63) earlier solutions, one warm start per frame.
    :param iterations: iteration cap per frame.
    """
    positions = np.stack([targets.positions[k] for k in solver.position_names], axis=1)
    orientations = np.stack([targets.orientations[b] for b in solver.orientation_names], axis=1)
    out = np.empty_like(qpos)
    for frame in range(targets.num_frames):
        out[frame], _ = solver.solve(qpos[frame], positions[frame], orientations[frame], iterations)
    return out


def contact_phases(
    model: mujoco.MjModel, qpos: np.ndarray, targets: KeypointTargets, loop: bool
) -> dict[str, np.ndarray]:
    """Return ``"lheel"``, ``"ltoes"``, ``"rheel"``, ``"rtoes"`` -> (N,) masks of floor contact.

    A heel or toe touches the floor in a frame when, once the clip is grounded, it is within
    1.5 cm of the floor and its keypoint target (ankle, toe) moves slower than 1 m/s: a
    swinging foot may skim the floor, but fast.
    """
    grounded, _ = ground_feet(model, qpos, targets, loop)
    heights = foot_heights(model, grounded, _FOOT_PART_GEOMS)
    return {
        part: (h < _LOCK_CONTACT_HEIGHT) & (_target_speed(targets, _PART_KEYPOINTS[part], loop) < _LOCK_SPEED)
        for part, h in heights.items()
    }


def lock_contact_feet(
    targets: KeypointTargets,
    contact: dict[str, np.ndarray],
    skeleton: CMUSkeleton,
    loop: bool,
    blend_frames: int = 2,
) -> tuple[KeypointTargets, float]:
    """Pin heels and toes to one horizontal spot during each of their contact phases.

    While a heel touches the floor its ankle target moves horizontally to the phase's mean
    ankle position; while the toes touch, the toe target likewise (a rolling foot pivots on
    the part that is down). Pins fade in and out over ``blend_frames`` frames; the knee
    target is recomputed from hip, ankle and the CMU bone lengths, in the source's knee plane.

    :param targets: the targets to adjust.
    :param contact: ``"lheel"``, ``"ltoes"``, ``"rheel"``, ``"rtoes"`` -> (N,) contact masks.
    :param skeleton: CMU bone lengths.
    :param loop: the frames are one closed cycle (the last repeats the first, one offset on).
    :param blend_frames: frames over which a pin fades in before and out after a phase.
    :return: the new targets and the largest horizontal move (m) made.
    """
    positions = {key: value.copy() for key, value in targets.positions.items()}
    largest = 0.0
    for part, keypoint in _PART_KEYPOINTS.items():
        shift = _pin_shift(positions[keypoint][:, :2], contact[part], targets.cycle_offset[:2], loop, blend_frames)
        positions[keypoint][:, :2] += shift
        largest = max(largest, float(np.linalg.norm(shift, axis=1).max()))
    for s in "lr":
        positions[f"{s}knee"] = _knee_between(
            positions[f"{s}hip"], positions[f"{s}ankle"], positions[f"{s}knee"],
            skeleton.lengths["thigh"], skeleton.lengths["shin"],
        )  # fmt: skip
    return dataclasses.replace(targets, positions=positions), largest


def _target_speed(targets: KeypointTargets, keypoint: str, loop: bool) -> np.ndarray:
    """(N,) horizontal speed (m/s) of a keypoint target, central differences (cyclic for loops)."""
    xy = targets.positions[keypoint][:, :2]
    times = targets.times
    if loop and len(xy) > 2:
        cycle = times[-1]
        padded = np.concatenate([[xy[-2] - targets.cycle_offset[:2]], xy, [xy[1] + targets.cycle_offset[:2]]])
        padded_t = np.concatenate([[times[-2] - cycle], times, [cycle + times[1]]])
    else:
        padded = np.concatenate([xy[:1], xy, xy[-1:]])
        padded_t = np.concatenate([times[:1], times, times[-1:]])
    span = np.maximum(padded_t[2:] - padded_t[:-2], 1e-9)
    return np.linalg.norm(padded[2:] - padded[:-2], axis=1) / span


def _pin_shift(
    xy: np.ndarray, contact: np.ndarray, cycle_offset: np.ndarray, loop: bool, blend_frames: int
) -> np.ndarray:
    """(N, 2) horizontal moves that hold ``xy`` at its phase mean during each contact phase."""
    count = len(xy)
    unique = count - 1 if loop else count
    mask = np.asarray(contact[:unique], dtype=bool)
    if not mask.any() or mask.all():
        return np.zeros((count, 2))
    # Walk the cycle from a free frame so that no contact phase wraps around the seam.
    start = int(np.flatnonzero(~mask)[0]) if loop else 0
    order = (np.arange(unique) + start) % unique
    later = (order < start)[:, None]  # frames past the seam: one cycle further on
    walked = xy[order] + later * cycle_offset
    in_contact = mask[order]
    shift = np.zeros((unique, 2))
    edges = np.flatnonzero(np.diff(np.concatenate([[0], in_contact.astype(int), [0]])))
    for first, end in zip(edges[::2], edges[1::2]):
        shift[first:end] = walked[first:end].mean(axis=0) - walked[first:end]
        for k in range(1, blend_frames + 1):
            fade = 1.0 - k / (blend_frames + 1)
            before, after = first - k, end - 1 + k
            if loop:  # fades may cross the ends of the walk, never the phase itself
                before, after = before % unique, after % unique
            if 0 <= before < unique and not in_contact[before]:
                shift[before] += fade * shift[first]
            if 0 <= after < unique and not in_contact[after]:
                shift[after] += fade * shift[end - 1]
    out = np.zeros((unique, 2))
    out[order] = shift
    return np.concatenate([out, out[:1]]) if loop else out


def _knee_between(hip: np.ndarray, ankle: np.ndarray, knee: np.ndarray, thigh: float, shin: float) -> np.ndarray:
    """Knee positions joining ``hip`` and ``ankle`` with the given bone lengths, in the plane
    of the old ``knee`` (two-bone IK; out-of-reach ankles get a straight leg toward them)."""
    reach = ankle - hip
    distance = np.linalg.norm(reach, axis=-1, keepdims=True)
    along = reach / np.maximum(distance, 1e-9)
    distance = np.clip(distance, abs(thigh - shin) + 1e-6, thigh + shin - 1e-9)
    a = (thigh**2 - shin**2 + distance**2) / (2.0 * distance)
    b = np.sqrt(np.maximum(thigh**2 - a**2, 0.0))
    bend = knee - hip
    bend = bend - np.sum(bend * along, axis=-1, keepdims=True) * along
    bend = bend / np.maximum(np.linalg.norm(bend, axis=-1, keepdims=True), 1e-9)
    return hip + a * along + b * bend


def close_solution_loop(qpos: np.ndarray, targets: KeypointTargets) -> np.ndarray:
    """Make the last solved frame exactly frame 0 moved by the cycle offset.

    What the source closure leaves (IK warm-start differences, limits) is absorbed near the
    seam with :func:`seam_blend`: hinges, root position and root orientation.
    """
    blend = seam_blend(targets.times)[:, None]
    out = qpos.copy()
    out[:, ROOT_QPOS:] -= blend * (qpos[-1, ROOT_QPOS:] - qpos[0, ROOT_QPOS:])
    out[:, :3] -= blend * (qpos[-1, :3] - qpos[0, :3] - targets.cycle_offset)
    residual = _quat_log(quat_multiply(qpos[-1, 3:7], quat_conjugate(qpos[0, 3:7])))
    out[:, 3:7] = quat_normalize(quat_multiply(_quat_exp(-blend * residual), qpos[:, 3:7]))
    return out


_PLANTED_SPEED = 0.5  # m/s: a foot moving slower than this near the floor is in stance
_PLANTED_HEIGHT = 0.05  # m
_CONTACT_HEIGHT = 0.01  # m: a foot this close to the floor touches it
_LOCK_CONTACT_HEIGHT = 0.015  # m: contact phases pinned by lock_contact_feet ...
_LOCK_SPEED = 1.0  # m/s: ... are low and slow (a swinging foot may skim the floor fast)


def foot_heights(
    model: mujoco.MjModel, qpos: np.ndarray, groups: dict[str, tuple[str, ...]] | None = None
) -> dict[str, np.ndarray]:
    """Return side -> (N,) lowest point (m) of each foot's geoms (capsules and spheres) per frame.

    :param groups: name -> geom names to measure instead of whole feet (e.g. heels, toes).
    """
    data = mujoco.MjData(model)
    geoms = {
        side: [mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, mj_name(g)) for g in names]
        for side, names in (groups or _FOOT_GEOMS).items()
    }
    out = {side: np.empty(len(qpos)) for side in geoms}
    for frame, q in enumerate(qpos):
        data.qpos[:] = q
        mujoco.mj_kinematics(model, data)
        for side, ids in geoms.items():
            lowest = np.inf
            for g in ids:
                radius = model.geom_size[g, 0]
                z = data.geom_xpos[g, 2] - radius
                if model.geom_type[g] == mujoco.mjtGeom.mjGEOM_CAPSULE:
                    z -= model.geom_size[g, 1] * abs(data.geom_xmat[g, 8])
                lowest = min(lowest, z)
            out[side][frame] = lowest
    return out


def ground_feet(
    model: mujoco.MjModel,
    qpos: np.ndarray,
    targets: KeypointTargets,
    loop: bool,
    height_band: float = 0.05,
) -> tuple[np.ndarray, np.ndarray]:
    """Shift the root height per frame so planted feet touch the floor without penetrating it.

    A foot is planted in a frame when it moves slower than 0.5 m/s horizontally and is
    within ``height_band`` of the lowest height it reaches over the clip. Frames with a
    planted foot get the lowest planted point on the floor; the other frames (swing,
    flight) take the shift interpolated between them (periodically for loops), raised
    where needed so that no foot goes below the floor.

    :param loop: interpolate the shift periodically (the frames are one closed cycle).
    :param height_band: how far above its lowest height (m) a slow foot still counts as planted.
    :return: the grounded qpos and the (N,) vertical shift applied.
    """
    heights = foot_heights(model, qpos)
    lowest = np.minimum(heights["left"], heights["right"])
    times = targets.times
    planted_height = np.full(len(qpos), np.inf)
    for side, body in (("left", "lfoot"), ("right", "rfoot")):
        speed = _track_speed(model, qpos, times, _body_id(model, body), loop, targets.cycle_offset)
        h = heights[side]
        planted = (speed < _PLANTED_SPEED) & (h <= h.min() + height_band)
        if not planted.any():  # e.g. a clip too short to measure speed: the lowest frames
            planted = h <= h.min() + 0.02
        planted_height = np.where(planted, np.minimum(planted_height, h), planted_height)
    stance = np.isfinite(planted_height)
    period = times[-1] if loop else None  # the last frame of a closed loop repeats the first
    shift = np.interp(times, times[stance], -planted_height[stance], period=period)
    shift = np.maximum(shift, -lowest)
    out = qpos.copy()
    out[:, 2] += shift
    return out, shift


def _track_speed(
    model: mujoco.MjModel, qpos: np.ndarray, times: np.ndarray, body: int, loop: bool, cycle_offset: np.ndarray
) -> np.ndarray:
    """(N,) horizontal speed (m/s) of a body's origin over frames at ``times`` (central differences).

    For a loop the frames are one closed cycle (the last repeats the first, one offset on).
    """
    data = mujoco.MjData(model)
    xy = np.empty((len(qpos), 2))
    for frame, q in enumerate(qpos):
        data.qpos[:] = q
        mujoco.mj_kinematics(model, data)
        xy[frame] = data.xpos[body, :2]
    if loop and len(qpos) > 2:
        cycle = times[-1]
        xy_before = xy[-2] - cycle_offset[:2]
        xy_after = xy[1] + cycle_offset[:2]
        padded_xy = np.concatenate([xy_before[None], xy, xy_after[None]])
        padded_t = np.concatenate([[times[-2] - cycle], times, [cycle + times[1]]])
    else:
        padded_xy = np.concatenate([xy[:1], xy, xy[-1:]])
        padded_t = np.concatenate([times[:1], times, times[-1:]])
    span = np.maximum(padded_t[2:] - padded_t[:-2], 1e-9)
    return np.linalg.norm(padded_xy[2:] - padded_xy[:-2], axis=1) / span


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


def _source_seam_gap(character: deepmimic.DeepMimicCharacter, motion: deepmimic.DeepMimicMotion) -> float:
    positions, _ = deepmimic.forward_kinematics(character, motion)
    relative = positions - positions[:, :1]
    return float(np.max(np.linalg.norm(relative[-1] - relative[0], axis=-1)))


def _horizontal_speed(model: mujoco.MjModel, clip: MotionClip, body: int) -> np.ndarray:
    """(T,) horizontal speed (m/s) of a body's origin over a clip's frames (cyclic for loops)."""
    qpos, times = clip.qpos, np.arange(clip.num_frames) / clip.fps
    if clip.loop:  # append the closing frame: _track_speed expects one closed cycle
        closing = clip.qpos[:1].copy()
        closing[0, :3] += clip.cycle_offset
        qpos = np.concatenate([qpos, closing])
        times = np.arange(clip.num_frames + 1) / clip.fps
    speed = _track_speed(model, qpos, times, body, clip.loop, clip.cycle_offset)
    return speed[: clip.num_frames]


def _contact_slide_speeds(model: mujoco.MjModel, clip: MotionClip) -> np.ndarray:
    """Horizontal speeds (m/s) of every foot shape (heel capsules, toe spheres) while it touches
    the floor (its lowest point within 1 cm), central differences, cyclic for loops."""
    data = mujoco.MjData(model)
    ids = [mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, mj_name(g)) for names in _FOOT_GEOMS.values() for g in names]
    centres = np.empty((clip.num_frames, len(ids), 3))
    lowest = np.empty((clip.num_frames, len(ids)))
    for frame, q in enumerate(clip.qpos):
        data.qpos[:] = q
        mujoco.mj_kinematics(model, data)
        for k, g in enumerate(ids):
            centres[frame, k] = data.geom_xpos[g]
            z = data.geom_xpos[g, 2] - model.geom_size[g, 0]
            if model.geom_type[g] == mujoco.mjtGeom.mjGEOM_CAPSULE:
                z -= model.geom_size[g, 1] * abs(data.geom_xmat[g, 8])
            lowest[frame, k] = z
    xy = centres[..., :2]
    if clip.loop:
        before, after = xy[-1:] - clip.cycle_offset[:2], xy[:1] + clip.cycle_offset[:2]
    else:
        before, after = xy[:1], xy[-1:]
    padded = np.concatenate([before, xy, after])
    speed = np.linalg.norm(padded[2:] - padded[:-2], axis=-1) * clip.fps / 2.0
    return speed[lowest < _CONTACT_HEIGHT]


def _measure(
    model: mujoco.MjModel,
    solver: KeypointIKSolver,
    qpos: np.ndarray,
    target_positions: dict[str, np.ndarray],
    clip: MotionClip,
    solve_seconds: float,
    root_scale: float,
    source_seam_gap: float,
    lock_shift: float,
) -> RetargetReport:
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
        speed = _horizontal_speed(model, clip, _body_id(model, body))
        planted = (speed < _PLANTED_SPEED) & (heights[side] < _PLANTED_HEIGHT)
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
    )


# ---------------------------------------------------------------------------- command line
def cli_retarget(args: argparse.Namespace) -> int:
    """``sb3-tempo retarget SOURCE -o OUT.npz [--fps] [--motion-type] [--character]``."""
    clip, report = retarget_deepmimic(
        args.source, fps=args.fps, motion_type=args.motion_type, character_path=args.character
    )
    clip.save(args.output)
    print(
        f"{args.output}: {clip.motion_type}, {clip.num_frames} frames at {clip.fps:g} fps, "
        f"{clip.duration:.3f} s per cycle, {np.linalg.norm(clip.cycle_offset):.3f} m per cycle"
    )
    print(report.summary())
    return 0


# ---------------------------------------------------------------------------- reference clips
#: The packaged clips: output name -> DeepMimic motion file (relative to the DeepMimic folder).
REFERENCE_SOURCES = {
    "walk": "motions/humanoid3d_walk.txt",
    "jog": "motions/humanoid3d_jog.txt",
    "run": "motions/humanoid3d_run.txt",
}


def write_reference_motions(
    deepmimic_dir: str | os.PathLike, out_dir: str | os.PathLike, fps: float = 30.0
) -> dict:
    """Regenerate ``walk/jog/run.npz`` and ``MANIFEST.json`` in ``out_dir`` with ``sb3-tempo retarget``.

    Each clip is made by the command line itself (the command is recorded verbatim in the
    manifest), so the files are reproducible from the shared DeepMimic data.

    :param deepmimic_dir: the DeepMimic folder (``characters/``, ``motions/``, ``LICENSE``).
    :param out_dir: where the clips and the manifest go.
    :param fps: control rate of the clips.
    :return: the manifest written.
    """
    from sb3_tempo import __version__
    from sb3_tempo.cli import main

    deepmimic_dir = Path(deepmimic_dir)
    out_dir = Path(out_dir)
    licence = _licence_line(deepmimic_dir / "LICENSE")
    clips = []
    for name, relative in REFERENCE_SOURCES.items():
        source = deepmimic_dir / relative
        output = out_dir / f"{name}.npz"
        argv = ["retarget", _display_path(source), "-o", _display_path(output), "--fps", f"{fps:g}"]
        status = main(argv)
        if status != 0:
            raise RuntimeError(f"sb3-tempo {' '.join(argv)} failed with status {status}")
        clip = MotionClip.load(output)
        clips.append(
            {
                "file": output.name,
                "motion_type": clip.motion_type,
                "source": f"{deepmimic_dir.name}/{relative}",
                "source_sha256": clip.source_sha256,
                "licence": licence,
                "command": "sb3-tempo " + " ".join(argv),
                "frames": clip.num_frames,
                "fps": clip.fps,
                "cycle_seconds": clip.duration,
                "cycle_offset_m": [round(float(v), 6) for v in clip.cycle_offset],
            }
        )
    manifest = {
        "generator": f"sb3-tempo {__version__}",
        "sb3_tempo_version": __version__,
        "date": datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ"),
        "regenerate": "python benchmarks/retarget_quality.py --write-reference",
        "clips": clips,
    }
    (out_dir / "MANIFEST.json").write_text(json.dumps(manifest, indent=2) + "\n")
    return manifest


def _licence_line(path: Path) -> str:
    copyright_line = ""
    if path.is_file():
        for line in path.read_text().splitlines():
            if line.strip().lower().startswith("copyright"):
                copyright_line = line.strip()
                break
    text = "MIT, DeepMimic, see ../shared/deepmimic/LICENSE"
    return f"{text} ({copyright_line})" if copyright_line else text


def _display_path(path: Path) -> str:
    """``path`` relative to the working directory when it is below it or a sibling, else absolute."""
    try:
        return os.path.relpath(path)
    except ValueError:
        return str(path)
