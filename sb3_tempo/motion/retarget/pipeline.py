"""The retargeting pipeline: :func:`retarget_deepmimic` and :func:`retarget_to_file`."""

from __future__ import annotations

import os
import time
from pathlib import Path

import numpy as np

from sb3_tempo.humanoid import make_model
from sb3_tempo.motion.clip import MotionClip
from sb3_tempo.motion.deepmimic import DeepMimicCharacter, load_character, load_motion_file
from sb3_tempo.motion.retarget.contacts import contact_phases, ground_feet, lock_contact_feet
from sb3_tempo.motion.retarget.ik import KeypointIKSolver, refine_frames, solve_frames
from sb3_tempo.motion.retarget.loop import close_solution_loop, close_source_loop
from sb3_tempo.motion.retarget.report import RetargetReport, build_report, measure_source_seam_gap
from sb3_tempo.motion.retarget.resample import finite_difference_velocities, resample_qpos
from sb3_tempo.motion.retarget.skeleton import CMUSkeleton
from sb3_tempo.motion.retarget.targets import build_targets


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
    character = load_character(character_path)
    raw_motion = load_motion_file(source_path)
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
    report = build_report(
        model, solver, qpos, report_positions, clip, solve_seconds, root_scale,
        measure_source_seam_gap(character, raw_motion), lock_shift,
    )  # fmt: skip
    return clip, report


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
) -> tuple[MotionClip, RetargetReport]:
    """Retarget a DeepMimic motion file (:func:`retarget_deepmimic`) and save the clip to ``output``.

    :param source: DeepMimic motion file, e.g. ``motions/humanoid3d_walk.txt``.
    :param output: the ``.npz`` clip to write (written atomically, folders created).
    :param fps: control rate of the clip (frames per second).
    :param motion_type: clip label; default from the file name.
    :param character: DeepMimic character file; default ``humanoid3d.txt`` beside the motions folder.
    :return: the clip written and its quality report.
    """
    clip, report = retarget_deepmimic(source, fps=fps, motion_type=motion_type, character_path=character)
    clip.save(output)
    return clip, report
