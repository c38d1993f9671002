"""Read DeepMimic ``humanoid3d`` motion and character files and run their forward kinematics.

DeepMimic's world is y up; its humanoid faces +x and +z is its right. A motion file is
JSON with ``Loop`` (``"wrap"``, ``"none"``...) and ``Frames``; each frame is::

    duration, root position (3), root quaternion w x y z (4),
    chest (4), neck (4), right hip (4), right knee (1), right ankle (4),
    right shoulder (4), right elbow (1), left hip (4), left knee (1), left ankle (4),
    left shoulder (4), left elbow (1)                                   = 44 numbers

Spherical joints are quaternions local to the parent, revolute joints (knees, elbows) an
angle about the joint's local z. The root quaternion is in the world frame. The last
frame's duration is 0; the cycle lasts the sum of the durations.

Forward kinematics follows the character file: ``world = parent * translate(offset) *
rotate(local)``; nothing about the skeleton is hard-coded except the frame layout above.
The character's collision shapes (``BodyDefs``: spheres, capsules, boxes) give each body's
lowest point (:func:`body_lowest_points`), which is how the source's own floor contacts are
measured.

Sane limits (each refused with the file, the frame and the field named): a frame lasts at
most :data:`MAX_FRAME_DURATION` s, a motion at most :data:`MAX_MOTION_DURATION` s, a root
coordinate stays within :data:`MAX_COORDINATE` m.

DeepMimic's ``humanoid3d`` character and five of its clips ship with the package (MIT,
``data/deepmimic/LICENSE``): :func:`packaged_deepmimic_dir`, :data:`DEFAULT_CHARACTER`.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import os
from pathlib import Path

import numpy as np

from sb3_tempo.rotations import quat_multiply, quat_normalize, quat_rotate

#: Per-frame layout of a humanoid3d motion after duration, root position and root rotation.
FRAME_JOINTS: tuple[tuple[str, int], ...] = (
    ("chest", 4),
    ("neck", 4),
    ("right_hip", 4),
    ("right_knee", 1),
    ("right_ankle", 4),
    ("right_shoulder", 4),
    ("right_elbow", 1),
    ("left_hip", 4),
    ("left_knee", 1),
    ("left_ankle", 4),
    ("left_shoulder", 4),
    ("left_elbow", 1),
)
FRAME_SIZE = 1 + 3 + 4 + sum(size for _, size in FRAME_JOINTS)  # 44

_JOINT_TYPES = {"none": 0, "spherical": 4, "revolute": 1, "fixed": 0}
_SHAPES = ("sphere", "capsule", "box")

#: Longest frame (s) a motion file may hold; DeepMimic's clips use 1/60 to 1/24 s.
MAX_FRAME_DURATION = 10.0
#: Longest motion (s): one hour.
MAX_MOTION_DURATION = 3600.0
#: Largest root coordinate (m) a motion may reach.
MAX_COORDINATE = 1.0e4


def packaged_deepmimic_dir() -> Path:
    """Return the packaged DeepMimic folder (``characters/``, ``motions/``, ``LICENSE``, ``MANIFEST.json``)."""
    return Path(__file__).resolve().parent / "data" / "deepmimic"


#: The packaged ``humanoid3d`` character: the retargeter's default.
DEFAULT_CHARACTER = packaged_deepmimic_dir() / "characters" / "humanoid3d.txt"


class DeepMimicFormatError(ValueError):
    """A DeepMimic motion or character file that cannot be used; the message names file and field."""


# ---------------------------------------------------------------------------- character
@dataclasses.dataclass(frozen=True)
class DeepMimicJoint:
    """One joint of a DeepMimic character.

    :param name: joint name, e.g. ``"right_knee"``.
    :param joint_type: ``"none"`` (the root), ``"spherical"``, ``"revolute"`` or ``"fixed"``.
    :param parent: index of the parent joint, ``-1`` for the root.
    :param offset: (3,) position in the parent's frame (``AttachX/Y/Z``), metres.
    """

    name: str
    joint_type: str
    parent: int
    offset: np.ndarray


@dataclasses.dataclass(frozen=True)
class DeepMimicBody:
    """One collision shape of a DeepMimic character (``BodyDefs``), attached to the joint of the same index.

    :param name: body name, e.g. ``"right_ankle"``.
    :param shape: ``"sphere"``, ``"capsule"`` (along the joint's local y) or ``"box"``.
    :param offset: (3,) centre in the joint's frame (``AttachX/Y/Z``), metres.
    :param size: (3,) ``Param0..2``: diameter (sphere); diameter, cylinder length (capsule); box extents.
    """

    name: str
    shape: str
    offset: np.ndarray
    size: np.ndarray


@dataclasses.dataclass(frozen=True)
class DeepMimicCharacter:
    """A DeepMimic skeleton (``Skeleton.Joints`` of a character file) and its shapes (``BodyDefs``).

    :param joints: the joints; a parent always comes before its children.
    :param path: the file it was read from.
    :param bodies: one shape per joint (same order), or empty if the file has no ``BodyDefs``.
    """

    joints: tuple[DeepMimicJoint, ...]
    path: str = ""
    bodies: tuple[DeepMimicBody, ...] = ()

    @property
    def names(self) -> tuple[str, ...]:
        """Joint names in file order."""
        return tuple(joint.name for joint in self.joints)

    def index(self, name: str) -> int:
        """Return the index of joint ``name`` (a :class:`DeepMimicFormatError` if absent)."""
        try:
            return self.names.index(name)
        except ValueError:
            raise DeepMimicFormatError(f"{self.path}: character has no joint {name!r}") from None


def load_character(path: str | os.PathLike) -> DeepMimicCharacter:
    """Read a DeepMimic character file (e.g. ``characters/humanoid3d.txt``).

    :param path: the character file.
    :raises DeepMimicFormatError: unreadable JSON, missing fields or bad values (named).
    """
    path = Path(path)
    data = _read_json(path)
    try:
        joints_data = data["Skeleton"]["Joints"]
    except (KeyError, TypeError):
        raise DeepMimicFormatError(f"{path}: missing Skeleton.Joints") from None
    if not isinstance(joints_data, list) or not joints_data:
        raise DeepMimicFormatError(f"{path}: Skeleton.Joints must be a non-empty list")
    joints: list[DeepMimicJoint] = []
    for index, item in enumerate(joints_data):
        where = f"{path}: Skeleton.Joints[{index}]"
        if not isinstance(item, dict):
            raise DeepMimicFormatError(f"{where}: expected an object, got {type(item).__name__}")
        for key in ("Name", "Type", "Parent", "AttachX", "AttachY", "AttachZ"):
            if key not in item:
                raise DeepMimicFormatError(f"{where}: missing field {key!r}")
        name = item["Name"]
        joint_type = item["Type"]
        if joint_type not in _JOINT_TYPES:
            raise DeepMimicFormatError(
                f"{where} ({name}): Type must be one of {sorted(_JOINT_TYPES)}, got {joint_type!r}"
            )
        parent = item["Parent"]
        if not isinstance(parent, int) or not -1 <= parent < index or (parent == -1) != (index == 0):
            raise DeepMimicFormatError(
                f"{where} ({name}): Parent must be an earlier joint's index (-1 only for the first), "
                f"got {parent!r}"
            )
        offset = _finite_numbers([item["AttachX"], item["AttachY"], item["AttachZ"]], f"{where} ({name}): Attach")
        theta = [item.get(f"AttachTheta{axis}", 0.0) for axis in "XYZ"]
        theta = _finite_numbers(theta, f"{where} ({name}): AttachTheta")
        if np.any(np.abs(theta) > 1e-9):
            raise DeepMimicFormatError(
                f"{where} ({name}): non-zero AttachTheta {theta.tolist()} is not supported"
            )
        joints.append(DeepMimicJoint(name=str(name), joint_type=joint_type, parent=parent, offset=offset))
    return DeepMimicCharacter(joints=tuple(joints), path=str(path), bodies=_read_bodies(data, path, len(joints)))


def _read_bodies(data: dict, path: Path, count: int) -> tuple[DeepMimicBody, ...]:
    """The ``BodyDefs`` shapes, one per joint, or () when absent or not one per joint."""
    items = data.get("BodyDefs")
    if not isinstance(items, list) or len(items) != count:
        return ()
    bodies = []
    for index, item in enumerate(items):
        where = f"{path}: BodyDefs[{index}]"
        if not isinstance(item, dict) or item.get("Shape") not in _SHAPES:
            return ()  # an unknown shape: contacts fall back to joint positions
        offset = _finite_numbers([item.get(f"Attach{a}", 0.0) for a in "XYZ"], f"{where}: Attach")
        size = _finite_numbers([item.get(f"Param{k}", 0.0) for k in range(3)], f"{where}: Param")
        theta = _finite_numbers([item.get(f"AttachTheta{a}", 0.0) for a in "XYZ"], f"{where}: AttachTheta")
        if np.any(np.abs(theta) > 1e-9):
            return ()
        bodies.append(DeepMimicBody(name=str(item.get("Name", index)), shape=item["Shape"], offset=offset, size=size))
    return tuple(bodies)


# ---------------------------------------------------------------------------- motion
@dataclasses.dataclass(frozen=True)
class DeepMimicMotion:
    """A parsed DeepMimic humanoid3d motion.

    :param durations: (N,) seconds from each frame to the next (the last is 0).
    :param root_position: (N, 3) root position, DeepMimic world (y up).
    :param root_rotation: (N, 4) unit root quaternions (w, x, y, z), world frame.
    :param joint_rotations: joint name -> (N, 4) unit quaternions local to the parent
        (revolute joints are converted to a rotation about local z).
    :param loop: the file's ``Loop`` value, e.g. ``"wrap"``.
    :param path: the file it was read from.
    :param sha256: sha256 of the file's bytes.
    :param cycle_yaw: heading change (rad about +y) from the first frame to the last that a
        loop closes up to; 0 as read, set by the retargeter's loop closure for turning loops.
    """

    durations: np.ndarray
    root_position: np.ndarray
    root_rotation: np.ndarray
    joint_rotations: dict[str, np.ndarray]
    loop: str
    path: str = ""
    sha256: str = ""
    cycle_yaw: float = 0.0

    @property
    def num_frames(self) -> int:
        """Number of frames ``N``."""
        return int(self.durations.shape[0])

    @property
    def times(self) -> np.ndarray:
        """(N,) time of each frame in seconds (frame 0 at 0)."""
        return np.concatenate([[0.0], np.cumsum(self.durations[:-1])])

    @property
    def cycle_duration(self) -> float:
        """Length of the motion in seconds: the sum of the frame durations."""
        return float(np.sum(self.durations))

    @property
    def is_loop(self) -> bool:
        """Whether the motion is cyclic (``Loop`` is ``"wrap"``)."""
        return self.loop == "wrap"

    @property
    def cycle_offset(self) -> np.ndarray:
        """(3,) root translation per cycle in DeepMimic's world: last - first, vertical (y) zeroed."""
        delta = self.root_position[-1] - self.root_position[0]
        delta[1] = 0.0
        return delta


def load_motion_file(path: str | os.PathLike) -> DeepMimicMotion:
    """Read a DeepMimic humanoid3d motion file (e.g. ``motions/humanoid3d_walk.txt``).

    :param path: the motion file.
    :raises DeepMimicFormatError: not JSON, missing ``Loop``/``Frames``, a frame of the wrong
        length, NaN/inf values, zero-norm quaternions or non-positive durations; the message
        names the file, the frame and the field.
    """
    path = Path(path)
    raw = path.read_bytes() if path.is_file() else None
    if raw is None:
        raise FileNotFoundError(f"{path}: no such DeepMimic motion file")
    data = _parse_json(raw, path)
    if not isinstance(data, dict):
        raise DeepMimicFormatError(f"{path}: expected a JSON object with Loop and Frames")
    for key in ("Loop", "Frames"):
        if key not in data:
            raise DeepMimicFormatError(f"{path}: missing key {key!r}")
    loop = data["Loop"]
    if not isinstance(loop, str):
        raise DeepMimicFormatError(f"{path}: Loop must be a string such as \"wrap\", got {loop!r}")
    frames = data["Frames"]
    if not isinstance(frames, list) or len(frames) < 2:
        raise DeepMimicFormatError(f"{path}: Frames must be a list of at least 2 frames")
    values = np.empty((len(frames), FRAME_SIZE))
    for index, frame in enumerate(frames):
        where = f"{path}: frame {index}"
        if not isinstance(frame, list) or len(frame) != FRAME_SIZE:
            got = len(frame) if isinstance(frame, list) else type(frame).__name__
            raise DeepMimicFormatError(f"{where}: expected {FRAME_SIZE} numbers, got {got}")
        values[index] = _finite_numbers(frame, where, names=_FIELD_NAMES)
    durations = values[:, 0].copy()
    for index, duration in enumerate(durations[:-1]):
        if not 0 < duration <= MAX_FRAME_DURATION:
            raise DeepMimicFormatError(
                f"{path}: frame {index} (duration): expected a positive duration of at most "
                f"{MAX_FRAME_DURATION:g} s, got {duration:g}"
            )
    if not 0 <= durations[-1] <= MAX_FRAME_DURATION:
        raise DeepMimicFormatError(
            f"{path}: frame {len(durations) - 1} (duration): expected 0 to {MAX_FRAME_DURATION:g} s, got {durations[-1]:g}"
        )
    durations[-1] = 0.0
    total = float(durations.sum())
    if total > MAX_MOTION_DURATION:
        raise DeepMimicFormatError(
            f"{path}: Frames (duration): the motion lasts {total:.6g} s, more than the {MAX_MOTION_DURATION:g} s allowed"
        )
    far = np.argwhere(np.abs(values[:, 1:4]) > MAX_COORDINATE)
    if far.size:
        frame, axis = far[0]
        raise DeepMimicFormatError(
            f"{path}: frame {frame} (root position {'xyz'[axis]}): expected |value| <= {MAX_COORDINATE:g} m, "
            f"got {values[frame, 1 + axis]:g}"
        )
    root_rotation = _unit_quaternions(values[:, 4:8], path, "root rotation")
    joint_rotations: dict[str, np.ndarray] = {}
    column = 8
    for name, size in FRAME_JOINTS:
        block = values[:, column : column + size]
        if size == 4:
            joint_rotations[name] = _unit_quaternions(block, path, name)
        else:
            half = 0.5 * block[:, 0]
            zeros = np.zeros_like(half)
            joint_rotations[name] = np.stack([np.cos(half), zeros, zeros, np.sin(half)], axis=-1)
        column += size
    return DeepMimicMotion(
        durations=durations,
        root_position=values[:, 1:4].copy(),
        root_rotation=root_rotation,
        joint_rotations=joint_rotations,
        loop=loop,
        path=str(path),
        sha256=hashlib.sha256(raw).hexdigest(),
    )


def forward_kinematics(
    character: DeepMimicCharacter, motion: DeepMimicMotion
) -> tuple[np.ndarray, np.ndarray]:
    """Return world positions ``(N, J, 3)`` and orientations ``(N, J, 4)`` of every joint.

    ``world = parent * translate(offset) * rotate(local)``, all frames at once; the root
    uses the motion's root position and rotation, fixed joints the identity.

    :param character: the skeleton.
    :param motion: the motion (its joint names must be in the character).
    """
    count = motion.num_frames
    positions = np.zeros((count, len(character.joints), 3))
    rotations = np.zeros((count, len(character.joints), 4))
    identity = np.tile([1.0, 0.0, 0.0, 0.0], (count, 1))
    for index, joint in enumerate(character.joints):
        if joint.parent < 0:
            positions[:, index] = motion.root_position
            rotations[:, index] = motion.root_rotation
            continue
        local = identity
        if joint.joint_type in ("spherical", "revolute"):
            if joint.name not in motion.joint_rotations:
                raise DeepMimicFormatError(
                    f"{character.path}: joint {joint.name!r} has no values in motion {motion.path}"
                )
            local = motion.joint_rotations[joint.name]
        parent_rotation = rotations[:, joint.parent]
        positions[:, index] = positions[:, joint.parent] + quat_rotate(parent_rotation, joint.offset)
        rotations[:, index] = quat_normalize(quat_multiply(parent_rotation, local))
    missing = set(motion.joint_rotations) - set(character.names)
    if missing:
        raise DeepMimicFormatError(
            f"{character.path}: character lacks joint(s) {sorted(missing)} used by {motion.path}"
        )
    return positions, rotations


def body_lowest_points(
    character: DeepMimicCharacter, positions: np.ndarray, rotations: np.ndarray
) -> np.ndarray:
    """Return ``(N, J)`` heights (DeepMimic's y, m) of each body's lowest point, from :func:`forward_kinematics`.

    Spheres and capsules (along the joint's local y) by their radius, boxes by their
    rotated half extents; a character without ``BodyDefs`` gives the joint heights.

    :param character: the skeleton and its shapes.
    :param positions: ``(N, J, 3)`` joint positions.
    :param rotations: ``(N, J, 4)`` joint orientations.
    """
    if not character.bodies:
        return positions[..., 1].copy()
    out = np.empty(positions.shape[:2])
    for index, body in enumerate(character.bodies):
        rotation = rotations[:, index]
        centre = positions[:, index] + quat_rotate(rotation, body.offset)
        if body.shape == "box":
            axes = np.stack([quat_rotate(rotation, np.eye(3)[k]) for k in range(3)], axis=1)  # (N, 3, 3)
            out[:, index] = centre[:, 1] - np.abs(axes[..., 1]) @ (0.5 * body.size)
            continue
        radius = 0.5 * body.size[0]
        out[:, index] = centre[:, 1] - radius
        if body.shape == "capsule":
            axis = quat_rotate(rotation, np.array([0.0, 1.0, 0.0]))
            out[:, index] -= 0.5 * body.size[1] * np.abs(axis[:, 1])
    return out


# ---------------------------------------------------------------------------- helpers
def _field_names() -> tuple[str, ...]:
    names = ["duration", "root position x", "root position y", "root position z"]
    names += [f"root rotation {c}" for c in "wxyz"]
    for joint, size in FRAME_JOINTS:
        names += [f"{joint} {c}" for c in "wxyz"] if size == 4 else [f"{joint} angle"]
    return tuple(names)


_FIELD_NAMES = _field_names()


def _read_json(path: Path) -> object:
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such DeepMimic file")
    return _parse_json(path.read_bytes(), path)


def _parse_json(raw: bytes, path: Path) -> object:
    try:
        return json.loads(raw.decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise DeepMimicFormatError(f"{path}: not valid JSON ({exc})") from exc


def _finite_numbers(items: list, where: str, names: tuple[str, ...] | None = None) -> np.ndarray:
    out = np.empty(len(items))
    for k, item in enumerate(items):
        label = names[k] if names is not None else str(k)
        if isinstance(item, bool) or not isinstance(item, (int, float)):
            raise DeepMimicFormatError(f"{where} ({label}): expected a number, got {item!r}")
        if not math.isfinite(item):
            raise DeepMimicFormatError(f"{where} ({label}): expected a finite number, got {item!r}")
        out[k] = item
    return out


def _unit_quaternions(block: np.ndarray, path: Path, field: str) -> np.ndarray:
    norms = np.linalg.norm(block, axis=1)
    bad = np.flatnonzero(norms < 1e-6)
    if bad.size:
        raise DeepMimicFormatError(f"{path}: frame {bad[0]} ({field}): zero-norm quaternion")
    return block / norms[:, None]
