"""Retarget DeepMimic humanoid3d clips onto the CMU humanoid by keypoint inverse kinematics.

Pipeline (:func:`retarget_deepmimic`):

1. read the DeepMimic motion and character (default: the packaged ``humanoid3d``) and close
   the source loop (:func:`close_source_loop`): the last frame of a ``wrap`` clip becomes the
   first one moved on by a cycle: the root translation and, for a loop that turns, its turn
   (``cycle_yaw``; a small drift is straightened by a centred ramp), the rest of the
   residual near the seam;
2. build CMU keypoint targets (:func:`build_targets`): DeepMimic's bone directions with the
   CMU humanoid's own bone lengths, chained from the root (root trajectory scaled by the
   leg-length ratio), plus orientation targets for the root, thorax and head, converted
   from DeepMimic's y-up/+x-facing world to the CMU world (z up, facing +x). The torso
   heading of loops is low-passed on top of the loop's turn (:func:`smooth_yaw`): the
   mirrored half-cycles of the DeepMimic clips restart their heading with a one-frame jump;
   the heading is the pitch-proof :func:`~sb3_tempo.rotations.robust_heading`, and the
   smoothing stands aside where it is ill-defined or would move a frame by more than 25 deg;
3. solve every source frame by damped least squares with MuJoCo Jacobians
   (:class:`KeypointIKSolver`), warm-started from the previous frame, hinges kept within
   their ranges;
4. close the loop on the solution, pin heels and toes during their contact phases
   (:func:`lock_contact_feet`), lower a foot that floats where the source's is on its floor
   (:func:`floating_contacts`, :func:`floor_contact_feet`: one root height cannot put down
   both feet of a source that stands them at different levels, so the legs bend instead)
   and solve again, ground whatever touches the floor (feet, hands, knees, back) on a
   floor level measured per frame (:func:`ground_contacts`),
   resample to a rate whose whole frames span the cycle exactly (:func:`output_timing`,
   slerp for the root) and derive velocities with ``mj_differentiatePos``
   (:func:`finite_difference_velocities`);
5. measure the clip against the source's own kinematics (:func:`measure_fidelity`) and warn
   about every bound of :data:`FIDELITY_LIMITS` it misses.

The CMU ankle has no roll hinge, so the feet get position targets (ankle, toes), not an
orientation target. The CMU shoulders cannot reach DeepMimic's jog/run arm swing within
their ranges: the solver respects the limits and :class:`RetargetReport` states the
residual per keypoint.

Modules, one step each: :mod:`~.skeleton` (keypoints, world frames, CMU bone measures),
:mod:`~.targets` (IK targets), :mod:`~.loop` (loop closure), :mod:`~.ik` (the solver),
:mod:`~.contacts` (foot heights, grounding, contact pins), :mod:`~.resample` (control rate
and velocities), :mod:`~.fidelity` (the clip against its source), :mod:`~.report` (quality
numbers) and :mod:`~.pipeline` (the whole run).
"""

from sb3_tempo.motion.retarget.contacts import (
    contact_phases,
    floating_contacts,
    floor_contact_feet,
    floor_contacts,
    foot_heights,
    ground_contacts,
    ground_feet,
    lock_contact_feet,
    source_contacts,
    source_foot_contacts,
)
from sb3_tempo.motion.retarget.fidelity import LIMITS as FIDELITY_LIMITS
from sb3_tempo.motion.retarget.fidelity import SourceFidelity, measure_fidelity
from sb3_tempo.motion.retarget.ik import KeypointIKSolver, refine_frames, solve_frames
from sb3_tempo.motion.retarget.loop import STRAIGHTEN_TURN, close_solution_loop, close_source_loop, seam_blend, source_turn
from sb3_tempo.motion.retarget.pipeline import (
    FPS_RANGE,
    check_fps,
    check_output,
    default_motion_type,
    retarget_deepmimic,
    retarget_to_file,
)
from sb3_tempo.motion.retarget.report import RetargetReport
from sb3_tempo.motion.retarget.resample import finite_difference_velocities, output_timing, resample_qpos
from sb3_tempo.motion.retarget.skeleton import (
    ARM_KEYPOINTS,
    CMU_UPRIGHT,
    DM_TO_CMU,
    FIXED_HINGE_PREFIXES,
    KEYPOINT_BODIES,
    KEYPOINTS,
    LEG_KEYPOINTS,
    ORIENTATION_BODIES,
    TORSO_KEYPOINTS,
    CMUSkeleton,
    neutral_hinges,
)
from sb3_tempo.motion.retarget.targets import TORSO_YAW_HARMONICS, KeypointTargets, build_targets, smooth_yaw

__all__ = [
    "ARM_KEYPOINTS",
    "FIDELITY_LIMITS",
    "FPS_RANGE",
    "STRAIGHTEN_TURN",
    "SourceFidelity",
    "check_fps",
    "check_output",
    "floating_contacts",
    "floor_contact_feet",
    "floor_contacts",
    "ground_contacts",
    "measure_fidelity",
    "output_timing",
    "source_turn",
    "CMU_UPRIGHT",
    "DM_TO_CMU",
    "FIXED_HINGE_PREFIXES",
    "KEYPOINT_BODIES",
    "KEYPOINTS",
    "LEG_KEYPOINTS",
    "ORIENTATION_BODIES",
    "TORSO_KEYPOINTS",
    "TORSO_YAW_HARMONICS",
    "CMUSkeleton",
    "KeypointIKSolver",
    "KeypointTargets",
    "RetargetReport",
    "build_targets",
    "close_solution_loop",
    "close_source_loop",
    "contact_phases",
    "default_motion_type",
    "finite_difference_velocities",
    "foot_heights",
    "ground_feet",
    "lock_contact_feet",
    "neutral_hinges",
    "refine_frames",
    "resample_qpos",
    "retarget_deepmimic",
    "retarget_to_file",
    "seam_blend",
    "smooth_yaw",
    "solve_frames",
    "source_contacts",
    "source_foot_contacts",
]
