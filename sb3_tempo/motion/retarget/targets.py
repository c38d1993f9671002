"""Per-frame IK targets for the CMU humanoid built from a DeepMimic motion (:func:`build_targets`)."""

from __future__ import annotations

import dataclasses

import numpy as np

from sb3_tempo.motion.deepmimic import DeepMimicCharacter, DeepMimicMotion, forward_kinematics
from sb3_tempo.motion.retarget.skeleton import (
    CMU_UPRIGHT,
    KEYPOINTS,
    ORIENTATION_BODIES,
    CMUSkeleton,
    deepmimic_to_cmu_rotations,
    deepmimic_to_cmu_vectors,
)
from sb3_tempo.rotations import (
    quat_from_axis_angle,
    quat_multiply,
    quat_normalize,
    quat_rotate,
    robust_heading,
    unwrap_steps,
)

#: Harmonics of the cycle kept in the root/chest/neck heading of loops (see :func:`smooth_yaw`).
TORSO_YAW_HARMONICS = 3


@dataclasses.dataclass(frozen=True)
class KeypointTargets:
    """Per-frame IK targets in the CMU world.

    :param positions: keypoint name -> (N, 3) target positions.
    :param orientations: CMU body name -> (N, 4) target orientations.
    :param cycle_offset: (3,) root translation per cycle in the CMU world (z = 0).
    :param times: (N,) source frame times (s).
    :param cycle_yaw: heading change per cycle (rad about CMU z) the loop closes up to.
    """

    positions: dict[str, np.ndarray]
    orientations: dict[str, np.ndarray]
    cycle_offset: np.ndarray
    times: np.ndarray
    cycle_yaw: float = 0.0

    @property
    def num_frames(self) -> int:
        """Number of frames ``N``."""
        return int(self.times.shape[0])


def build_targets(
    character: DeepMimicCharacter,
    motion: DeepMimicMotion,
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
    positions_dm, rotations_dm = forward_kinematics(character, motion)
    joint = {name: k for k, name in enumerate(character.names)}
    if motion.is_loop and torso_yaw_harmonics > 0:
        rotations_dm = rotations_dm.copy()
        for name in ("root", "chest", "neck"):
            rotations_dm[:, joint[name]] = smooth_yaw(
                rotations_dm[:, joint[name]], motion.times, torso_yaw_harmonics, motion.cycle_yaw
            )

    def p(name: str) -> np.ndarray:
        return deepmimic_to_cmu_vectors(positions_dm[:, joint[name]])

    def r(name: str) -> np.ndarray:
        return deepmimic_to_cmu_rotations(rotations_dm[:, joint[name]])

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
    cycle_offset = deepmimic_to_cmu_vectors(motion.cycle_offset) * root_scale
    cycle_offset[2] = 0.0
    return KeypointTargets(
        positions={name: targets[name] for name in KEYPOINTS},
        orientations=orientations,
        cycle_offset=cycle_offset,
        times=motion.times,
        cycle_yaw=float(motion.cycle_yaw),
    )


#: Largest heading change (rad) :func:`smooth_yaw` makes; a fit that needs more does not describe the clip.
MAX_YAW_CORRECTION = np.radians(25.0)
#: Heading confidence (see :func:`~sb3_tempo.rotations.robust_heading`) below which frames get no correction.
_LOW_CONFIDENCE, _HIGH_CONFIDENCE = 0.3, 0.6


def smooth_yaw(
    rotations: np.ndarray,
    times: np.ndarray,
    harmonics: int,
    cycle_yaw: float = 0.0,
    max_correction: float = MAX_YAW_CORRECTION,
) -> np.ndarray:
    """Low-pass the heading (yaw about DeepMimic's vertical) of one cycle of world rotations.

    The DeepMimic walk and run cycles are built from two mirrored halves whose root and
    chest headings restart at the half-cycle: a 4-14 degree yaw jump in one frame that the
    legs hide but a physical character cannot make (jog drifts 8 degrees and jumps back at
    the seam). A periodic least-squares Fourier fit with ``harmonics`` harmonics, on top of
    the loop's steady turn (``cycle_yaw`` spread evenly over the cycle, so a spin keeps its
    360 degrees), keeps the pelvis and chest swing and removes the jumps; only yaw changes,
    tilt is kept.

    The heading is :func:`~sb3_tempo.rotations.robust_heading` (well defined for leaning,
    lying and inverted torsos). Frames where it is ill-defined (the right axis near vertical)
    are left out of the fit and get no correction (faded in between), and a clip whose fit
    would move any frame's heading by more than ``max_correction`` is returned unchanged:
    the smoothing only ever removes small jumps, it never snaps.

    :param rotations: (N, 4) world rotations; the last frame closes the loop (same phase as frame 0).
    :param times: (N,) frame times, the last one the cycle length.
    :param harmonics: how many harmonics of the cycle frequency to keep.
    :param cycle_yaw: the loop's heading change per cycle (rad about +y).
    :param max_correction: largest heading change (rad) allowed before giving up on smoothing.
    """
    up = np.array([0.0, 1.0, 0.0])
    heading, confidence = robust_heading(rotations, np.array([1.0, 0.0, 0.0]), np.array([0.0, 0.0, 1.0]), up)
    heading = unwrap_steps(heading)
    weight = np.clip((confidence - _LOW_CONFIDENCE) / (_HIGH_CONFIDENCE - _LOW_CONFIDENCE), 0.0, 1.0)
    if weight[:-1].sum() < 2 * harmonics + 2:
        return rotations
    ramp = cycle_yaw * times / times[-1]
    phase = 2.0 * np.pi * times / times[-1]
    orders = np.arange(1, harmonics + 1)
    basis = np.concatenate(
        [np.ones((len(times), 1)), np.cos(phase[:, None] * orders), np.sin(phase[:, None] * orders)], axis=1
    )
    rows = np.sqrt(weight[:-1])[:, None]
    coefficients, *_ = np.linalg.lstsq(basis[:-1] * rows, (heading[:-1] - ramp[:-1]) * rows[:, 0], rcond=None)
    change = np.angle(np.exp(1j * (basis @ coefficients + ramp - heading)))
    if np.max(np.abs(change[weight > 0])) > max_correction:
        return rotations
    return quat_normalize(quat_multiply(quat_from_axis_angle(up, weight * change), rotations))


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.maximum(np.linalg.norm(v, axis=-1, keepdims=True), 1e-12)
