"""The retargeting pipeline: :func:`retarget_deepmimic` and :func:`retarget_to_file`."""

from __future__ import annotations

import math
import os
import time
import warnings
from pathlib import Path

import mujoco
import numpy as np

from sb3_tempo.humanoid import make_model
from sb3_tempo.motion.clip import MotionClip
from sb3_tempo.motion.deepmimic import DEFAULT_CHARACTER, DeepMimicCharacter, load_character, load_motion_file
from sb3_tempo.motion.retarget.contacts import (
    contact_phases,
    floating_contacts,
    floor_contact_feet,
    ground_contacts,
    lock_contact_feet,
    source_foot_contacts,
)
from sb3_tempo.motion.retarget.fidelity import measure_fidelity
from sb3_tempo.motion.retarget.ik import KeypointIKSolver, refine_frames, solve_frames
from sb3_tempo.motion.retarget.loop import STRAIGHTEN_TURN, close_solution_loop, close_source_loop
from sb3_tempo.motion.retarget.report import RetargetReport, build_report, measure_source_seam_gap
from sb3_tempo.motion.retarget.resample import finite_difference_velocities, resample_qpos
from sb3_tempo.motion.retarget.skeleton import CMUSkeleton
from sb3_tempo.motion.retarget.targets import KeypointTargets, build_targets


#: Output rates accepted (frames per second).
FPS_RANGE = (1.0, 1000.0)
#: Solves, at most, that lower floating feet onto the floor after the pins (:func:`floor_contact_feet`) ...
FLOOR_PASSES = 2
#: m: ... stopping once no foot target moves more than this.
_FLOOR_SETTLED = 3e-3


def retarget_deepmimic(
    source_path: str | os.PathLike,
    fps: float = 30.0,
    motion_type: str | None = None,
    character_path: str | os.PathLike | None = None,
    root_scale: float | None = None,
    lock_feet: bool = True,
    straighten_turn: float = STRAIGHTEN_TURN,
) -> tuple[MotionClip, RetargetReport]:
    """Retarget a DeepMimic humanoid3d motion onto the CMU humanoid.

    The clip spans the source exactly: its rate is ``fps`` moved as little as needed for a
    whole number of frames to fill the cycle (:func:`~.resample.output_timing`); the report's
    :attr:`~RetargetReport.fidelity` measures it against the source's own kinematics, and
    each bound it misses is also raised as a :class:`UserWarning`.

    :param source_path: DeepMimic motion file, e.g. ``motions/humanoid3d_walk.txt``.
    :param fps: control rate asked for the output clip (frames per second, 1 to 1000).
    :param motion_type: clip label; default from the file name (``humanoid3d_walk.txt`` -> ``"walk"``).
    :param character_path: DeepMimic character file; default the packaged ``humanoid3d``
        (:data:`~sb3_tempo.motion.deepmimic.DEFAULT_CHARACTER`).
    :param root_scale: factor for the root trajectory; default the CMU/DeepMimic leg length
        ratio, which keeps stance feet still (1.0 keeps DeepMimic's distance per cycle).
    :param lock_feet: lower each foot onto the floor wherever the source's is on its own
        (:func:`floor_contact_feet`), pin each foot's contact phases to one spot
        (:func:`lock_contact_feet`) and solve again, removing the floating feet and the foot
        skating the source and the retargeting leave.
    :param straighten_turn: loops turning less than this (rad) per cycle are straightened;
        others keep their turn as the clip's ``cycle_yaw`` (see :func:`close_source_loop`).
    :return: the clip and its quality report.
    """
    source_path = Path(source_path)
    check_fps(fps)
    raw_motion = load_motion_file(source_path)  # first: a mistyped clip path names the clip
    character = load_character(DEFAULT_CHARACTER if character_path is None else character_path)
    motion = close_source_loop(raw_motion, straighten_turn)
    if motion_type is None:
        motion_type = default_motion_type(source_path)

    model = make_model()
    skeleton = CMUSkeleton.from_model(model)
    if root_scale is None:
        root_scale = skeleton.leg_length / _deepmimic_leg_length(character)
    if not (root_scale > 0 and np.isfinite(root_scale)):
        raise ValueError(f"root_scale: expected a positive factor, got {root_scale!r}")
    targets = build_targets(character, motion, skeleton, root_scale)
    solver = KeypointIKSolver(model)

    started = time.perf_counter()
    qpos = solve_frames(solver, targets)
    if motion.is_loop:
        qpos = close_solution_loop(qpos, targets)
    lock_shift = 0.0
    if lock_feet:
        # Pins where the feet touch as solved; floating feet lowered where the source's are down.
        contact = contact_phases(model, qpos, targets, motion.is_loop)
        feet_down = source_foot_contacts(character, motion)
        floating = floating_contacts(model, qpos, targets, feet_down, motion.is_loop)
        targets, _ = floor_contact_feet(model, qpos, targets, floating, skeleton, motion.is_loop)
        targets, lock_shift = lock_contact_feet(targets, contact, skeleton, motion.is_loop)
        qpos = refine_frames(solver, targets, qpos)
        if motion.is_loop:
            qpos = close_solution_loop(qpos, targets)
        again = floating_contacts(model, qpos, targets, feet_down, motion.is_loop)  # the pins move feet too
        floating = {side: floating[side] | again[side] for side in floating}
        qpos, targets = _lower_feet(model, solver, skeleton, qpos, targets, floating, motion.is_loop)
    solve_seconds = time.perf_counter() - started
    qpos, heights = ground_contacts(model, qpos, targets, motion.is_loop)
    report_positions = {k: v + heights[:, None] * [0.0, 0.0, 1.0] for k, v in targets.positions.items()}

    loop = motion.is_loop
    source_qpos = qpos[:-1] if loop else qpos
    offset = targets.cycle_offset if loop else np.zeros(3)
    yaw = targets.cycle_yaw if loop else 0.0
    clip_qpos, rate = resample_qpos(source_qpos, targets.times, motion.cycle_duration, fps, loop, offset, yaw)
    clip = MotionClip(
        qpos=clip_qpos,
        qvel=finite_difference_velocities(model, clip_qpos, rate, loop, offset, yaw),
        fps=rate,
        loop=loop,
        cycle_offset=offset,
        cycle_yaw=yaw,
        motion_type=motion_type,
        source=source_path.name,
        source_sha256=raw_motion.sha256,
    )
    report = build_report(
        model, solver, qpos, report_positions, clip, solve_seconds, root_scale,
        measure_source_seam_gap(character, raw_motion), lock_shift,
        measure_fidelity(model, character, raw_motion, clip), fps,
    )  # fmt: skip
    if report.problems:
        warnings.warn(f"{source_path}: retargeted clip is off its source: " + "; ".join(report.problems), stacklevel=2)
    return clip, report


def _lower_feet(
    model: mujoco.MjModel,
    solver: KeypointIKSolver,
    skeleton: CMUSkeleton,
    qpos: np.ndarray,
    targets: KeypointTargets,
    floating: dict[str, np.ndarray],
    loop: bool,
) -> tuple[np.ndarray, KeypointTargets]:
    """Lower floating feet onto the floor (:func:`floor_contact_feet`) and solve again the frames
    whose targets moved, up to :data:`FLOOR_PASSES` times; return the new frames and targets."""
    if not any(mask.any() for mask in floating.values()):
        return qpos, targets
    for _ in range(FLOOR_PASSES):
        lowered, drop = floor_contact_feet(model, qpos, targets, floating, skeleton, loop)
        if drop <= _FLOOR_SETTLED:
            break
        moved = np.flatnonzero(
            np.any([lowered.positions[k] != targets.positions[k] for k in targets.positions], axis=(0, 2))
        )
        targets = lowered
        qpos = refine_frames(solver, targets, qpos, frames=moved)
        if loop:
            qpos = close_solution_loop(qpos, targets)
    return qpos, targets


def check_fps(fps: float) -> float:
    """Return ``fps`` as a float, or raise a ValueError naming it (finite, within :data:`FPS_RANGE`)."""
    low, high = FPS_RANGE
    try:
        value = float(fps)
    except (TypeError, ValueError):
        raise ValueError(f"fps: expected a frame rate between {low:g} and {high:g}, got {fps!r}") from None
    if not (math.isfinite(value) and low <= value <= high):
        raise ValueError(f"fps: expected a frame rate between {low:g} and {high:g}, got {fps!r}")
    return value


def check_output(output: str | os.PathLike) -> Path:
    """Return ``output`` as a Path, or raise a ValueError naming it: a folder, or inside a file."""
    text = os.fspath(output)
    path = Path(text)
    if text.endswith((os.sep, "/")) or path.is_dir():
        raise ValueError(f"{text}: output is a folder; give a file name such as {path / 'clip.npz'}")
    for parent in path.parents:
        if parent.exists() and not parent.is_dir():
            raise ValueError(f"{text}: output folder {parent} is a file")
    return path


def default_motion_type(source_path: str | os.PathLike) -> str:
    """``humanoid3d_walk.txt`` -> ``"walk"`` (the file stem without its ``humanoid3d_`` prefix)."""
    stem = Path(source_path).stem
    return stem.split("humanoid3d_", 1)[1] if stem.startswith("humanoid3d_") else stem


def _deepmimic_leg_length(character: DeepMimicCharacter) -> float:
    knee = character.joints[character.index("right_knee")]
    ankle = character.joints[character.index("right_ankle")]
    return float(np.linalg.norm(knee.offset) + np.linalg.norm(ankle.offset))


def retarget_to_file(
    source: str | os.PathLike,
    output: str | os.PathLike,
    fps: float = 30.0,
    motion_type: str | None = None,
    character: str | os.PathLike | None = None,
    straighten_turn: float = STRAIGHTEN_TURN,
) -> tuple[MotionClip, RetargetReport]:
    """Retarget a DeepMimic motion file (:func:`retarget_deepmimic`) and save the clip to ``output``.

    :param source: DeepMimic motion file, e.g. ``motions/humanoid3d_walk.txt``.
    :param output: the ``.npz`` clip to write (atomically: a temporary file beside it, then renamed; folders created).
    :param fps: control rate of the clip (frames per second).
    :param motion_type: clip label; default from the file name.
    :param character: DeepMimic character file; default the packaged ``humanoid3d``.
    :param straighten_turn: see :func:`retarget_deepmimic`.
    :return: the clip written and its quality report.
    """
    check_fps(fps)
    output = check_output(output)  # before the work: a bad output path fails at once
    clip, report = retarget_deepmimic(
        source, fps=fps, motion_type=motion_type, character_path=character, straighten_turn=straighten_turn
    )
    clip.save(output)
    return clip, report
