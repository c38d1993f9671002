"""A MuJoCo model of a DeepMimic character, built at run time from its character and controller files.

The model (:func:`build_deepmimic_mjcf`) follows the files and nothing else:

* **world**: z up (DeepMimic's y-up world turned by +90 degrees about x: DeepMimic ``(x, y, z)``
  is MuJoCo ``(x, -z, y)``), a floor geom named ``"groundplane"``; every body frame is its
  DeepMimic frame turned the same way, so an identity root quaternion stands upright facing +x;
* **joints**: a free root; each spherical joint as three hinges ``<joint>_x``, ``<joint>_y``,
  ``<joint>_z`` about DeepMimic's local x (forward), y (along the bone: twist) and z (right)
  axes, composed in that order (intrinsic: ``rotation = Rx(a) Ry(b) Rz(c)``, as IsaacGym's AMP
  humanoid composes its x, y, z hinges), with ranges ``LimLow0/LimHigh0`` (x), ``1`` (y), ``2``
  (z); each revolute joint as one hinge ``<joint>`` about local z with ``LimLow0/LimHigh0``;
  fixed joints (the wrists) as bodies welded to their parent; every hinge has an armature of
  :data:`HINGE_ARMATURE` (three hinges share one body, so the twist hinge along a thin limb sees
  a tiny inertia: a 400 N m/rad servo on it diverges at 1/240 s without one);
* **bodies**: ``BodyDefs``' spheres (``Param0`` diameter), capsules (``Param0`` diameter,
  ``Param1`` cylinder length, along the joint's local y) and boxes (``Param0..2`` extents) at
  their ``Attach`` offsets, with their ``Mass`` (inertia from the shape); they touch the floor,
  not each other;
* **servos**: one position servo per hinge (``ctrl`` in [-1, 1] spans the hinge's range, the
  project's servo model: :class:`~sb3_tempo.envs.servos.ServoMap`) with the controller file's
  ``Kp`` and ``Kd`` (``PDControllers``), its force limited to the joint's ``TorqueLim``; the damping
  is integrated implicitly (``implicitfast``), as DeepMimic's stable PD controllers need;
* **control rate**: the controller file's ``UpdateRate`` (:attr:`DeepMimicModel.update_rate`).

Every field is checked: a bad file raises a :class:`~sb3_tempo.motion.deepmimic.DeepMimicFormatError`
naming the file and the field.
"""

from __future__ import annotations

import dataclasses
import functools
import json
import math
import os
from pathlib import Path
from xml.sax.saxutils import quoteattr

import mujoco
import numpy as np

from sb3_tempo.motion.deepmimic import DeepMimicCharacter, DeepMimicFormatError, load_character, packaged_deepmimic_dir

#: DeepMimic's local axes x, y, z as MuJoCo body axes (DeepMimic ``(x, y, z)`` -> MuJoCo ``(x, -z, y)``).
AXES_IN_MODEL = {"x": (1.0, 0.0, 0.0), "y": (0.0, 0.0, 1.0), "z": (0.0, -1.0, 0.0)}
#: Hinges per DeepMimic joint type, by DeepMimic axis (a revolute joint turns about its local z).
HINGE_AXES = {"spherical": ("x", "y", "z"), "revolute": ("z",), "fixed": (), "none": ()}
#: The packaged humanoid3d character and controller files.
HUMANOID3D_FILES = ("characters/humanoid3d.txt", "controllers/humanoid3d_ctrl.txt")
#: Rotor inertia (kg m^2) added to every hinge: keeps the stiff servos stable at a 1/240 s step.
HINGE_ARMATURE = 0.01
#: Height (m) of the root in the model's default pose: the legs straight, the feet just above the floor.
DEFAULT_ROOT_HEIGHT = 0.95
_SHAPES = ("sphere", "capsule", "box")


@dataclasses.dataclass(frozen=True)
class DeepMimicHinge:
    """One hinge of the model: a DeepMimic joint's rotation about one of its local axes.

    :param name: the hinge's name (``right_hip_x``; a revolute joint's own name, ``right_knee``).
    :param joint: index of the DeepMimic joint.
    :param axis: the DeepMimic local axis, ``"x"``, ``"y"`` or ``"z"``.
    :param low: lower limit (rad); :param high: upper limit (rad).
    :param torque_limit: the joint's ``TorqueLim`` (N m).
    :param kp: the servo's stiffness (N m / rad); :param kd: its damping (N m s / rad).
    """

    name: str
    joint: int
    axis: str
    low: float
    high: float
    torque_limit: float
    kp: float
    kd: float


@dataclasses.dataclass(frozen=True)
class DeepMimicModel:
    """What the model is built from: the skeleton and shapes, the masses, the hinges and the rate.

    :param character: the skeleton and shapes (:func:`~sb3_tempo.motion.deepmimic.load_character`).
    :param masses: one mass (kg) per body, joint order.
    :param hinges: the hinges in the model's ``qpos`` order (depth first, children in file order).
    :param update_rate: the controller's rate (Hz, ``UpdateRate``).
    """

    character: DeepMimicCharacter
    masses: tuple[float, ...]
    hinges: tuple[DeepMimicHinge, ...]
    update_rate: float

    @property
    def hinge_names(self) -> tuple[str, ...]:
        """The hinge names in ``qpos`` order."""
        return tuple(hinge.name for hinge in self.hinges)


def tree_order(character: DeepMimicCharacter) -> list[int]:
    """Return the joint indices depth first from the root, children in file order (MuJoCo's body order)."""
    children: dict[int, list[int]] = {index: [] for index in range(len(character.joints))}
    for index, joint in enumerate(character.joints):
        if joint.parent >= 0:
            children[joint.parent].append(index)
    order: list[int] = []
    stack = [0]
    while stack:
        index = stack.pop()
        order.append(index)
        stack.extend(reversed(children[index]))
    return order


def read_deepmimic_model(character_path: str | os.PathLike, controller_path: str | os.PathLike) -> DeepMimicModel:
    """Read and check a character file and its controller file.

    :param character_path: e.g. ``characters/humanoid3d.txt`` (``Skeleton.Joints``, ``BodyDefs``).
    :param controller_path: e.g. ``controllers/humanoid3d_ctrl.txt`` (``UpdateRate``, ``PDControllers``).
    :raises DeepMimicFormatError: a missing or bad field, named with its file.
    """
    character_path, controller_path = Path(character_path), Path(controller_path)
    character = load_character(character_path)
    raw = _json_object(character_path)
    joints_data = raw["Skeleton"]["Joints"]
    masses = _read_masses(raw, character, character_path)
    controller = _json_object(controller_path)
    update_rate = _number(controller, "UpdateRate", f"{controller_path}")
    if not update_rate > 0:
        raise DeepMimicFormatError(f"{controller_path}: UpdateRate: expected a positive rate (Hz), got {update_rate:g}")
    gains = _read_gains(controller, controller_path, character)
    hinges = []
    for index in tree_order(character):
        joint = character.joints[index]
        where = f"{character_path}: Skeleton.Joints[{index}] ({joint.name})"
        axes = HINGE_AXES[joint.joint_type]
        if not axes:
            continue
        torque = _number(joints_data[index], "TorqueLim", where)
        if not torque > 0:
            raise DeepMimicFormatError(f"{where}: TorqueLim: expected a positive torque (N m), got {torque:g}")
        kp, kd = gains[joint.name]
        for slot, axis in enumerate(axes):
            low = _number(joints_data[index], f"LimLow{slot}", where)
            high = _number(joints_data[index], f"LimHigh{slot}", where)
            if not low < high:
                raise DeepMimicFormatError(f"{where}: LimLow{slot}, LimHigh{slot}: expected low < high (rad), got {low:g}, {high:g}")
            name = f"{joint.name}_{axis}" if len(axes) > 1 else joint.name
            hinges.append(DeepMimicHinge(name, index, axis, low, high, torque, kp, kd))
    return DeepMimicModel(character, masses, tuple(hinges), update_rate)


def build_deepmimic_mjcf(model: DeepMimicModel, name: str = "deepmimic") -> str:
    """Return the MJCF XML of ``model`` on a floor (see the module docstring).

    :param model: what :func:`read_deepmimic_model` read.
    :param name: the MJCF model's name.
    """
    character = model.character
    by_joint: dict[int, list[DeepMimicHinge]] = {}
    for hinge in model.hinges:
        by_joint.setdefault(hinge.joint, []).append(hinge)
    children: dict[int, list[int]] = {index: [] for index in range(len(character.joints))}
    for index, joint in enumerate(character.joints):
        if joint.parent >= 0:
            children[joint.parent].append(index)

    def body(index: int, depth: int) -> list[str]:
        joint = character.joints[index]
        pad = "  " * depth
        pos = (0.0, 0.0, DEFAULT_ROOT_HEIGHT) if joint.parent < 0 else _to_model(joint.offset)
        lines = [f"{pad}<body name={quoteattr(joint.name)} pos=\"{_vec(pos)}\">"]
        if joint.parent < 0:
            lines.append(f"{pad}  <freejoint name={quoteattr(joint.name)}/>")
        for hinge in by_joint.get(index, []):
            lines.append(
                f"{pad}  <joint name={quoteattr(hinge.name)} type=\"hinge\" axis=\"{_vec(AXES_IN_MODEL[hinge.axis])}\" "
                f"range=\"{hinge.low:.9g} {hinge.high:.9g}\" armature=\"{HINGE_ARMATURE:g}\"/>"
            )
        lines.append(f"{pad}  {_geom(character, index, model.masses[index])}")
        for child in children[index]:
            lines.extend(body(child, depth + 1))
        lines.append(f"{pad}</body>")
        return lines

    actuators = []
    for hinge in model.hinges:
        mid, half = 0.5 * (hinge.high + hinge.low), 0.5 * (hinge.high - hinge.low)
        actuators.append(
            f"    <general name={quoteattr(hinge.name)} joint={quoteattr(hinge.name)} ctrlrange=\"-1 1\" "
            f"gainprm=\"{hinge.kp * half:.9g}\" biastype=\"affine\" biasprm=\"{hinge.kp * mid:.9g} {-hinge.kp:.9g} {-hinge.kd:.9g}\" "
            f"forcerange=\"{-hinge.torque_limit:.9g} {hinge.torque_limit:.9g}\"/>"
        )
    worldbody = "\n".join(body(0, 2))
    return f"""<mujoco model={quoteattr(name)}>
  <compiler angle="radian" autolimits="true"/>
  <option timestep="{1.0 / 240.0:.12g}" integrator="implicitfast" cone="elliptic"/>
  <visual>
    <global offwidth="640" offheight="480"/>
    <quality shadowsize="2048"/>
  </visual>
  <asset>
    <texture name="skybox" type="skybox" builtin="gradient" rgb1="0.4 0.6 0.8" rgb2="0 0 0" width="512" height="512"/>
    <texture name="grid" type="2d" builtin="checker" rgb1="0.1 0.2 0.3" rgb2="0.2 0.3 0.4" width="512" height="512" mark="edge" markrgb="0.8 0.8 0.8"/>
    <material name="grid" texture="grid" texrepeat="1 1" texuniform="true" reflectance="0.2"/>
    <material name="body" rgba="0.47 0.55 0.69 1"/>
  </asset>
  <worldbody>
    <light name="sun" pos="0 0 6" dir="0 0 -1" directional="true" castshadow="true"/>
    <geom name="groundplane" type="plane" size="0 0 0.05" material="grid"/>
{worldbody}
  </worldbody>
  <actuator>
{chr(10).join(actuators)}
  </actuator>
</mujoco>
"""


@functools.lru_cache(maxsize=8)
def deepmimic_mjcf(character_path: str, controller_path: str, name: str = "deepmimic") -> str:
    """Read the two files and return the model's XML, once per process for each pair of paths.

    :param character_path: the character file; :param controller_path: its controller file.
    :param name: the MJCF model's name.
    """
    return build_deepmimic_mjcf(read_deepmimic_model(character_path, controller_path), name)


def humanoid3d_files() -> tuple[Path, Path]:
    """Return the packaged humanoid3d character and controller files."""
    folder = packaged_deepmimic_dir()
    return folder / HUMANOID3D_FILES[0], folder / HUMANOID3D_FILES[1]


def humanoid3d_model() -> DeepMimicModel:
    """Return what the packaged humanoid3d model is built from (:func:`read_deepmimic_model`)."""
    return read_deepmimic_model(*humanoid3d_files())


def make_humanoid3d_model(timestep: float | None = None) -> mujoco.MjModel:
    """Return a fresh ``MjModel`` of DeepMimic's humanoid3d on a floor (the ``humanoid3d`` character's factory).

    :param timestep: physics timestep in seconds; ``None`` keeps the model's 1/240 s.
    """
    character, controller = humanoid3d_files()
    model = mujoco.MjModel.from_xml_string(deepmimic_mjcf(str(character), str(controller), "humanoid3d"))
    if timestep is not None:
        if not timestep > 0:
            raise ValueError(f"timestep must be positive seconds, got {timestep!r}")
        model.opt.timestep = timestep
    return model


# ---------------------------------------------------------------------------- helpers
def _to_model(vector: np.ndarray) -> tuple[float, float, float]:
    x, y, z = (float(v) for v in vector)
    return (x, -z, y)


def _vec(values: tuple[float, ...]) -> str:
    return " ".join(f"{v + 0.0:.9g}" for v in values)


def _geom(character: DeepMimicCharacter, index: int, mass: float) -> str:
    shape = character.bodies[index]
    pos = _vec(_to_model(shape.offset))
    common = f"name={quoteattr(shape.name)} pos=\"{pos}\" mass=\"{mass:.9g}\" material=\"body\" contype=\"1\" conaffinity=\"0\""
    if shape.shape == "sphere":
        return f"<geom type=\"sphere\" size=\"{0.5 * shape.size[0]:.9g}\" {common}/>"
    if shape.shape == "capsule":  # along the joint's local y: the model's z
        return f"<geom type=\"capsule\" size=\"{0.5 * shape.size[0]:.9g} {0.5 * shape.size[1]:.9g}\" {common}/>"
    x, y, z = 0.5 * shape.size  # extents along DeepMimic x, y, z: the model's x, z, y
    return f"<geom type=\"box\" size=\"{_vec((x, z, y))}\" {common}/>"


def _json_object(path: Path) -> dict:
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such DeepMimic file")
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise DeepMimicFormatError(f"{path}: not valid JSON ({exc})") from exc
    if not isinstance(data, dict):
        raise DeepMimicFormatError(f"{path}: expected a JSON object, got {type(data).__name__}")
    return data


def _number(item: dict, key: str, where: str) -> float:
    if key not in item:
        raise DeepMimicFormatError(f"{where}: missing field {key!r}")
    value = item[key]
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise DeepMimicFormatError(f"{where}: {key}: expected a finite number, got {value!r}")
    return float(value)


def _read_masses(raw: dict, character: DeepMimicCharacter, path: Path) -> tuple[float, ...]:
    """The ``BodyDefs`` masses, one per joint; the shapes checked as the builder needs them."""
    items = raw.get("BodyDefs")
    count = len(character.joints)
    if not isinstance(items, list) or len(items) != count:
        got = len(items) if isinstance(items, list) else type(items).__name__
        raise DeepMimicFormatError(f"{path}: BodyDefs: expected one body per joint ({count}), got {got}")
    masses = []
    for index, item in enumerate(items):
        where = f"{path}: BodyDefs[{index}]"
        if not isinstance(item, dict):
            raise DeepMimicFormatError(f"{where}: expected an object, got {type(item).__name__}")
        if item.get("Shape") not in _SHAPES:
            raise DeepMimicFormatError(f"{where}: Shape: expected one of {list(_SHAPES)}, got {item.get('Shape')!r}")
        for key in ("AttachThetaX", "AttachThetaY", "AttachThetaZ"):
            if abs(float(item.get(key, 0.0))) > 1e-9:
                raise DeepMimicFormatError(f"{where}: {key}: a turned body is not supported, got {item[key]!r}")
        mass = _number(item, "Mass", where)
        if not mass > 0:
            raise DeepMimicFormatError(f"{where}: Mass: expected a positive mass (kg), got {mass:g}")
        sizes = [_number(item, f"Param{k}", where) for k in range(3 if item["Shape"] == "box" else 2 if item["Shape"] == "capsule" else 1)]
        if min(sizes) <= 0:
            raise DeepMimicFormatError(f"{where}: Param0..: expected positive sizes (m), got {sizes}")
        masses.append(mass)
    if len(character.bodies) != count:
        raise DeepMimicFormatError(f"{path}: BodyDefs: the shapes could not be read")
    return tuple(masses)


def _read_gains(controller: dict, path: Path, character: DeepMimicCharacter) -> dict[str, tuple[float, float]]:
    """``PDControllers``' (Kp, Kd) by joint name, for every joint with hinges."""
    items = controller.get("PDControllers")
    if not isinstance(items, list):
        raise DeepMimicFormatError(f"{path}: PDControllers: expected a list of controllers, got {type(items).__name__}")
    gains: dict[str, tuple[float, float]] = {}
    for index, item in enumerate(items):
        where = f"{path}: PDControllers[{index}]"
        if not isinstance(item, dict) or not isinstance(item.get("Name"), str):
            raise DeepMimicFormatError(f"{where}: expected an object with a Name")
        gains[item["Name"]] = (_number(item, "Kp", where), _number(item, "Kd", where))
    for joint in character.joints:
        if not HINGE_AXES[joint.joint_type]:
            continue
        if joint.name not in gains:
            raise DeepMimicFormatError(f"{path}: PDControllers: no controller named {joint.name!r}")
        kp, kd = gains[joint.name]
        if not kp > 0 or kd < 0:
            raise DeepMimicFormatError(f"{path}: PDControllers ({joint.name}): expected Kp > 0 and Kd >= 0, got Kp={kp:g}, Kd={kd:g}")
    return gains


__all__ = [
    "AXES_IN_MODEL",
    "HINGE_ARMATURE",
    "DeepMimicHinge",
    "DeepMimicModel",
    "build_deepmimic_mjcf",
    "deepmimic_mjcf",
    "humanoid3d_files",
    "humanoid3d_model",
    "make_humanoid3d_model",
    "read_deepmimic_model",
    "tree_order",
]
