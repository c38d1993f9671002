"""DeepMimic clips on a character built from the same DeepMimic character file, without retargeting.

:func:`map_deepmimic_motion` turns a DeepMimic motion file into a :class:`MotionClip` of a
DeepMimic-built character (:mod:`sb3_tempo.characters.deepmimic_builder`):

* the root as is, seen in the model's z-up world (DeepMimic ``(x, y, z)`` -> ``(x, -z, y)``);
* each spherical joint's local quaternion decomposed into its three hinge angles, exactly:
  ``rotation = Rx(a) Ry(b) Rz(c)`` about DeepMimic's local axes (``b`` in [-pi/2, pi/2]), each
  angle unwrapped over time; where a frame's angles leave the hinges' limits, the angles within
  the limits whose rotation is closest to the source's (a revolute joint's angle: clipped);
* a loop (``Loop: "wrap"``) keeps DeepMimic's own wrap rule: one cycle of the first ``N - 1``
  frames, the frame after the last being the first moved by the root's horizontal travel
  (``cycle_offset``, no turn); velocities are central differences.

:func:`mapping_fidelity` measures the clip against the source's own forward kinematics
(:func:`~sb3_tempo.motion.deepmimic.forward_kinematics`): every joint's position through
MuJoCo's kinematics of the clip at the source's frame times.
"""

from __future__ import annotations

import dataclasses
import functools
import os
from pathlib import Path

import mujoco
import numpy as np

from sb3_tempo.character import HUMANOID3D, CharacterSpec, get_character
from sb3_tempo.characters.deepmimic_builder import DeepMimicModel, humanoid3d_model
from sb3_tempo.motion.clip import MotionClip
from sb3_tempo.motion.deepmimic import DeepMimicMotion, forward_kinematics, load_motion_file, packaged_deepmimic_dir
from sb3_tempo.motion.retarget.pipeline import default_motion_type
from sb3_tempo.motion.retarget.resample import finite_difference_velocities, resample_qpos
from sb3_tempo.motion.retarget.skeleton import deepmimic_to_cmu_rotations, deepmimic_to_cmu_vectors
from sb3_tempo.rotations import quat_to_matrix

#: Frame durations may differ by this share of their mean and still count as one rate.
UNIFORM_TOLERANCE = 1e-3


@dataclasses.dataclass(frozen=True)
class MappingFidelity:
    """Joint positions of a mapped clip against the source's forward kinematics.

    :param mean_error: mean distance (m) over the compared frames and joints.
    :param max_error: largest distance (m).
    :param joint_mean_error: joint name -> its mean distance (m).
    :param clipped_share: share of hinge values the limits clipped (0 to 1).
    :param frames: number of source frames compared (a loop's closing frame is left out: it is
        the first frame moved by DeepMimic's wrap rule, where the source does not close its loop).
    """

    mean_error: float
    max_error: float
    joint_mean_error: dict[str, float]
    clipped_share: float
    frames: int

    def to_dict(self) -> dict[str, object]:
        """The figures as plain JSON values (metres)."""
        return dataclasses.asdict(self)


def hinge_angles(motion: DeepMimicMotion, model: DeepMimicModel) -> np.ndarray:
    """Return the ``(N, hinges)`` hinge angles (rad) of every frame, unwrapped over time, not clipped.

    :param motion: the DeepMimic motion.
    :param model: the DeepMimic-built model (its hinges: joint, axis).
    """
    out = np.empty((motion.num_frames, len(model.hinges)))
    euler: dict[int, np.ndarray] = {}
    for column, hinge in enumerate(model.hinges):
        joint = model.character.joints[hinge.joint]
        if joint.name not in motion.joint_rotations:
            raise ValueError(f"{motion.path}: the motion has no values for joint {joint.name!r} of {model.character.path}")
        q = motion.joint_rotations[joint.name]
        if joint.joint_type == "revolute":  # stored as a turn about local z
            out[:, column] = 2.0 * np.arctan2(q[:, 3], q[:, 0])
            continue
        if hinge.joint not in euler:
            euler[hinge.joint] = _intrinsic_xyz(q)
        out[:, column] = euler[hinge.joint][:, "xyz".index(hinge.axis)]
    return np.unwrap(out, axis=0)


def map_deepmimic_motion(
    source: str | os.PathLike,
    character: str | CharacterSpec = HUMANOID3D,
    model: DeepMimicModel | None = None,
    motion_type: str | None = None,
) -> MotionClip:
    """Return the DeepMimic motion file ``source`` as a clip of ``character`` (see the module docstring).

    :param source: a DeepMimic motion file, e.g. ``motions/humanoid3d_walk.txt``.
    :param character: the DeepMimic-built character (default ``humanoid3d``).
    :param model: what the character's model is built from (default: the packaged humanoid3d's).
    :param motion_type: the clip's label; default from the file name (``humanoid3d_walk.txt`` -> ``"walk"``).
    """
    spec = get_character(character)
    model = humanoid3d_model() if model is None else model
    if model.hinge_names != spec.hinge_names:
        raise ValueError(f"character: {spec.name}'s hinges are not those of {model.character.path}")
    motion = load_motion_file(source)
    qpos, _ = _mapped_qpos(motion, model)
    loop = motion.is_loop
    offset = deepmimic_to_cmu_vectors(motion.cycle_offset) if loop else np.zeros(3)
    durations = motion.durations[:-1]
    frames = qpos[:-1] if loop else qpos
    if np.ptp(durations) <= UNIFORM_TOLERANCE * durations.mean():
        fps = len(durations) / motion.cycle_duration
    else:  # uneven frames: resample at the mean rate
        frames, fps = resample_qpos(frames, motion.times, motion.cycle_duration, len(durations) / motion.cycle_duration, loop, offset)
    qvel = finite_difference_velocities(spec.make_model(), frames, fps, loop, offset)
    return MotionClip(
        qpos=frames,
        qvel=qvel,
        fps=fps,
        loop=loop,
        cycle_offset=offset,
        motion_type=motion_type or default_motion_type(source),
        source=Path(source).name,
        source_sha256=motion.sha256,
        character=spec,
    )


@functools.lru_cache(maxsize=8)
def load_humanoid3d_motion(name: str) -> MotionClip:
    """Return the packaged DeepMimic clip ``motions/humanoid3d_<name>.txt`` on humanoid3d (its ``motion_loader``).

    :param name: ``"walk"``, ``"jog"`` or ``"run"``.
    """
    return map_deepmimic_motion(packaged_deepmimic_dir() / "motions" / f"humanoid3d_{name}.txt", HUMANOID3D, motion_type=name)


def mapping_fidelity(
    clip: MotionClip, source: str | os.PathLike, model: DeepMimicModel | None = None
) -> MappingFidelity:
    """Measure ``clip`` against the forward kinematics of its DeepMimic ``source`` (see :class:`MappingFidelity`).

    :param clip: a clip of a DeepMimic-built character (from :func:`map_deepmimic_motion`).
    :param source: the DeepMimic motion file it came from.
    :param model: what the character's model is built from (default: the packaged humanoid3d's).
    """
    model = humanoid3d_model() if model is None else model
    motion = load_motion_file(source)
    positions, _ = forward_kinematics(model.character, motion)
    frames = motion.num_frames - 1 if motion.is_loop else motion.num_frames
    expected = deepmimic_to_cmu_vectors(positions[:frames])
    mj_model = clip.character.make_model()
    data = mujoco.MjData(mj_model)
    bodies = [mujoco.mj_name2id(mj_model, mujoco.mjtObj.mjOBJ_BODY, clip.character.mj_name(name)) for name in model.character.names]
    actual = np.empty_like(expected)
    for frame, pose in enumerate(clip.qpos_at(motion.times[:frames])):
        data.qpos[:] = pose
        mujoco.mj_kinematics(mj_model, data)
        actual[frame] = data.xpos[bodies]
    error = np.linalg.norm(actual - expected, axis=-1)
    _, clipped = _mapped_qpos(motion, model)
    return MappingFidelity(
        mean_error=float(error.mean()),
        max_error=float(error.max()),
        joint_mean_error={name: float(error[:, j].mean()) for j, name in enumerate(model.character.names)},
        clipped_share=float(clipped[:frames].mean()),
        frames=frames,
    )


def _mapped_qpos(motion: DeepMimicMotion, model: DeepMimicModel) -> tuple[np.ndarray, np.ndarray]:
    """Every frame's qpos (root in the z-up world, hinges clipped) and which hinge values were clipped."""
    angles = hinge_angles(motion, model)
    low = np.array([hinge.low for hinge in model.hinges])
    high = np.array([hinge.high for hinge in model.hinges])
    clipped = np.clip(angles, low, high)
    outside = clipped != angles
    # a spherical joint beyond its limits: the reachable rotation closest to the source's, not
    # each angle clipped on its own (that leaves the other two where the unreachable one put them)
    columns: dict[int, list[int]] = {}
    for column, hinge in enumerate(model.hinges):
        columns.setdefault(hinge.joint, []).append(column)
    for joint, cols in columns.items():
        if len(cols) != 3:
            continue
        target = quat_to_matrix(motion.joint_rotations[model.character.joints[joint].name])
        for frame in np.flatnonzero(outside[:, cols].any(axis=1)):
            clipped[frame, cols] = _closest_rotation_angles(target[frame], clipped[frame, cols], low[cols], high[cols])
    qpos = np.concatenate(
        [deepmimic_to_cmu_vectors(motion.root_position), deepmimic_to_cmu_rotations(motion.root_rotation), clipped], axis=1
    )
    return qpos, outside


def _xyz_matrix(angles: np.ndarray) -> np.ndarray:
    """``Rx(a) Ry(b) Rz(c)`` of ``angles = (a, b, c)``."""
    (ca, cb, cc), (sa, sb, sc) = np.cos(angles), np.sin(angles)
    rx = np.array([[1.0, 0.0, 0.0], [0.0, ca, -sa], [0.0, sa, ca]])
    ry = np.array([[cb, 0.0, sb], [0.0, 1.0, 0.0], [-sb, 0.0, cb]])
    rz = np.array([[cc, -sc, 0.0], [sc, cc, 0.0], [0.0, 0.0, 1.0]])
    return rx @ ry @ rz


def _closest_rotation_angles(target: np.ndarray, start: np.ndarray, low: np.ndarray, high: np.ndarray, iterations: int = 60) -> np.ndarray:
    """The angles within ``[low, high]`` whose ``Rx Ry Rz`` is closest to ``target`` (Frobenius
    norm), by projected damped Gauss-Newton from ``start`` (already within the limits)."""
    x = np.clip(np.asarray(start, dtype=np.float64), low, high)
    residual = (_xyz_matrix(x) - target).ravel()
    cost, damping, eps = residual @ residual, 1e-3, 1e-7
    for _ in range(iterations):
        jacobian = np.stack([((_xyz_matrix(x + eps * np.eye(3)[k]) - target).ravel() - residual) / eps for k in range(3)], axis=1)
        step = np.linalg.solve(jacobian.T @ jacobian + damping * np.eye(3), -jacobian.T @ residual)
        trial = np.clip(x + step, low, high)
        trial_residual = (_xyz_matrix(trial) - target).ravel()
        trial_cost = trial_residual @ trial_residual
        if trial_cost < cost:
            x, residual, cost, damping = trial, trial_residual, trial_cost, max(damping * 0.3, 1e-9)
        else:
            damping *= 10.0
        if np.abs(step).max() < 1e-10:
            break
    return x


def _intrinsic_xyz(q: np.ndarray) -> np.ndarray:
    """``(N, 3)`` angles ``a, b, c`` with ``R(q) = Rx(a) Ry(b) Rz(c)``, ``b`` in [-pi/2, pi/2]."""
    r = quat_to_matrix(q)
    a = np.arctan2(-r[:, 1, 2], r[:, 2, 2])
    b = np.arcsin(np.clip(r[:, 0, 2], -1.0, 1.0))
    c = np.arctan2(-r[:, 0, 1], r[:, 0, 0])
    return np.stack([a, b, c], axis=1)


__all__ = ["MappingFidelity", "hinge_angles", "load_humanoid3d_motion", "map_deepmimic_motion", "mapping_fidelity"]
