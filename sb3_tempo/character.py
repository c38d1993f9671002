"""The character as data: one spec holding a robot's facts, passed to features, discriminators,
replay buffers, wrappers and envs instead of import-time constants.

A *state* row of a character is ``qpos ++ qvel``: a free root joint (position, unit quaternion
``w, x, y, z``; linear velocity in world axes, angular velocity in body axes, MuJoCo's
free-joint convention) followed by one angle per hinge. The motion features of one frame
(:mod:`sb3_tempo.features`) are root position (3), root rotation as two columns of its
rotation matrix (6), hinge angles, root linear and angular velocity (3 + 3) and hinge
velocities, all in the heading frame.

Adding a character means one :class:`CharacterSpec`: its model factory, its packaged clips and
the names the env reads (root, end effectors, head, contact presets) are data on the spec, and
:class:`~sb3_tempo.envs.HumanoidEnv` runs any spec; nothing in the core changes.
"""

from __future__ import annotations

import dataclasses
import importlib
from typing import Any, Callable

#: The CMU humanoid's ``allowed_contacts`` presets: the bodies that may touch the floor.
_CMU_FEET = ("lfoot", "rfoot", "ltoes", "rtoes")
_CMU_HANDS = ("lwrist", "rwrist", "lhand", "rhand", "lfingers", "rfingers", "lthumb", "rthumb")
CMU_CONTACT_PRESETS: tuple[tuple[str, tuple[str, ...] | None], ...] = (
    ("feet", _CMU_FEET),
    ("feet+hands", _CMU_FEET + _CMU_HANDS),
    ("limbs", _CMU_FEET + _CMU_HANDS + ("ltibia", "rtibia", "lradius", "rradius")),  # + shins/knees, forearms/elbows
    ("all", None),  # every body: only the head height (or a non-finite state) ends the episode
)


@dataclasses.dataclass(frozen=True)
class CharacterSpec:
    """The facts about one articulated character that the Tempo-Match core needs.

    :param name: a short identifier, stored in checkpoints (e.g. ``"cmu_humanoid"``).
    :param hinge_names: the hinges in ``qpos`` order after the free root joint.
    :param body_prefix: prefix of the character's element names in its MuJoCo model.
    :param forward_axis: the root body's local axis (0 x, 1 y, 2 z) that points where the
        character faces; its ground projection defines the heading.
    :param rotation_columns: the two columns of the root rotation matrix used as the 6-D
        rotation feature.
    :param up_axis: the world's vertical axis (0, 1 or 2); the heading is a yaw about it.
    :param model_factory: ``"module:function"`` of the function ``(timestep: float | None) ->
        mujoco.MjModel`` that builds the character on a floor geom named ``"groundplane"``
        (see :meth:`make_model`).
    :param motion_loader: ``"module:function"`` of the function ``(name: str) -> MotionClip``
        that loads one of :attr:`packaged_motions`.
    :param packaged_motions: the clip names :func:`sb3_tempo.motion.load_motion` knows for this character.
    :param root_body: the root body's name (without :attr:`body_prefix`).
    :param end_effectors: the bodies whose positions relative to the root the env observes, in
        observation order (left hand, right hand, left foot, right foot, head).
    :param head_body: the body whose height the env's ``min_head_height`` fall rule reads (one of
        :attr:`end_effectors`).
    :param contact_presets: ``(name, bodies)`` pairs: the env's ``allowed_contacts`` presets, the
        bodies that may touch the floor (``None``: every body).
    :param control_freq: the character's control rate (Hz), the env's default.
    :param env_name: the middle of the character's gymnasium ids, ``sb3_tempo/<env_name>-<Motion>-v0``
        for each of :attr:`packaged_motions` (see :attr:`env_ids`).
    :param env_class: ``"module:Class"`` the ids make (with ``motion`` and ``character`` keywords).
    """

    name: str
    hinge_names: tuple[str, ...]
    body_prefix: str = ""
    forward_axis: int = 2
    rotation_columns: tuple[int, int] = (0, 2)
    up_axis: int = 2
    model_factory: str = "sb3_tempo.humanoid:make_model"
    motion_loader: str = "sb3_tempo.motion.clip:load_reference_motion"
    packaged_motions: tuple[str, ...] = ("walk", "jog", "run")
    root_body: str = "root"
    end_effectors: tuple[str, ...] = ("lhand", "rhand", "lfoot", "rfoot", "head")
    head_body: str = "head"
    contact_presets: tuple[tuple[str, tuple[str, ...] | None], ...] = CMU_CONTACT_PRESETS
    control_freq: float = 30.0
    env_name: str = "CMUHumanoid"
    env_class: str = "sb3_tempo.envs.cmu_humanoid:HumanoidEnv"

    def __post_init__(self) -> None:
        if not self.hinge_names or len(set(self.hinge_names)) != len(self.hinge_names):
            raise ValueError(f"{self.name}: hinge_names: expected distinct hinge names, got {self.hinge_names!r}")
        for field in ("forward_axis", "up_axis"):
            if getattr(self, field) not in (0, 1, 2):
                raise ValueError(f"{self.name}: {field}: expected 0, 1 or 2, got {getattr(self, field)!r}")
        if len(self.rotation_columns) != 2 or len(set(self.rotation_columns)) != 2 or not set(self.rotation_columns) <= {0, 1, 2}:
            raise ValueError(f"{self.name}: rotation_columns: expected two different axes of 0, 1, 2, got {self.rotation_columns!r}")
        if self.up_axis != 2:
            raise ValueError(f"{self.name}: up_axis: only z-up worlds (2) are supported, got {self.up_axis!r}")
        for field in ("model_factory", "motion_loader", "env_class"):
            module, _, attribute = getattr(self, field).partition(":")
            if not module or not attribute:
                raise ValueError(f"{self.name}: {field}: expected 'module:function', got {getattr(self, field)!r}")
        if self.head_body not in self.end_effectors:
            raise ValueError(f"{self.name}: head_body: expected one of end_effectors {self.end_effectors}, got {self.head_body!r}")
        if not self.contact_presets or len({name for name, _ in self.contact_presets}) != len(self.contact_presets):
            raise ValueError(f"{self.name}: contact_presets: expected (name, bodies) pairs with distinct names")
        if not self.control_freq > 0:
            raise ValueError(f"{self.name}: control_freq: expected a positive rate in Hz, got {self.control_freq!r}")
        if not self.env_name or not self.env_name.replace("_", "").isalnum():
            raise ValueError(f"{self.name}: env_name: expected letters, digits or '_' (an id part), got {self.env_name!r}")

    # The free root joint's layout is fixed by MuJoCo.
    root_qpos: int = dataclasses.field(default=7, init=False)
    root_qvel: int = dataclasses.field(default=6, init=False)

    @property
    def num_hinges(self) -> int:
        """Number of hinge joints."""
        return len(self.hinge_names)

    @property
    def nq(self) -> int:
        """Size of ``qpos``: the free root (7) and one angle per hinge."""
        return self.root_qpos + self.num_hinges

    @property
    def nv(self) -> int:
        """Size of ``qvel``: the free root (6) and one velocity per hinge."""
        return self.root_qvel + self.num_hinges

    @property
    def state_size(self) -> int:
        """Floats per state row (``qpos ++ qvel``)."""
        return self.nq + self.nv

    @property
    def frame_feature_slices(self) -> dict[str, slice]:
        """Where each block of one frame's motion features lies (see :mod:`sb3_tempo.features`)."""
        h = self.num_hinges
        return {
            "root_pos": slice(0, 3),
            "root_rot": slice(3, 9),
            "joint_pos": slice(9, 9 + h),
            "root_lin_vel": slice(9 + h, 12 + h),
            "root_ang_vel": slice(12 + h, 15 + h),
            "joint_vel": slice(15 + h, 15 + 2 * h),
        }

    @property
    def frame_feature_size(self) -> int:
        """Motion features per frame: ``3 + 6 + hinges + 3 + 3 + hinges``."""
        return 15 + 2 * self.num_hinges

    def state_slices(self) -> dict[str, slice]:
        """Where each part of a state row lies: root position/quaternion, hinges, and their velocities."""
        nq = self.nq
        return {
            "root_pos": slice(0, 3),
            "root_quat": slice(3, 7),
            "hinge_pos": slice(7, nq),
            "root_lin_vel": slice(nq, nq + 3),
            "root_ang_vel": slice(nq + 3, nq + 6),
            "hinge_vel": slice(nq + 6, nq + self.nv),
        }

    def mj_name(self, name: str) -> str:
        """Return the full MuJoCo name of one of the character's elements (with :attr:`body_prefix`)."""
        return name if name.startswith(self.body_prefix) else self.body_prefix + name

    @property
    def env_ids(self) -> dict[str, str]:
        """Packaged motion -> its gymnasium id, e.g. ``{"walk": "sb3_tempo/CMUHumanoid-Walk-v0", ...}``."""
        return {motion: f"sb3_tempo/{self.env_name}-{motion.capitalize()}-v0" for motion in self.packaged_motions}

    @property
    def contact_preset_map(self) -> dict[str, tuple[str, ...] | None]:
        """:attr:`contact_presets` as a dict, preset name -> bodies (``None``: every body)."""
        return dict(self.contact_presets)

    def make_model(self, timestep: float | None = None) -> Any:
        """Build a fresh ``mujoco.MjModel`` of the character with :attr:`model_factory` and check
        that its hinges are :attr:`hinge_names` after one free root joint.

        :param timestep: physics timestep in seconds; ``None`` keeps the model's.
        """
        model = _entry_point(self.model_factory, "model_factory", self.name)(timestep)
        check_model_layout(model, self)
        return model

    def load_packaged_motion(self, name: str) -> Any:
        """Return the packaged clip ``name`` (one of :attr:`packaged_motions`) with :attr:`motion_loader`."""
        if name not in self.packaged_motions:
            raise ValueError(f"motion: {self.name} has no packaged motion {name!r}; expected one of {', '.join(self.packaged_motions)}")
        return _entry_point(self.motion_loader, "motion_loader", self.name)(name)


def check_model_layout(model: Any, character: CharacterSpec) -> None:
    """Raise a RuntimeError unless ``model`` is one free root joint and ``character.hinge_names``.

    :param model: a ``mujoco.MjModel``.
    :param character: the spec it should match.
    """
    import mujoco

    if model.nq != character.nq or model.nv != character.nv or model.njnt != character.num_hinges + 1:
        raise RuntimeError(
            f"{character.name}: the model has nq={model.nq}, nv={model.nv}, {model.njnt} joints; expected "
            f"nq={character.nq}, nv={character.nv}: one free joint and {character.num_hinges} hinges"
        )
    if model.jnt_type[0] != mujoco.mjtJoint.mjJNT_FREE or any(model.jnt_type[1:] != mujoco.mjtJoint.mjJNT_HINGE):
        raise RuntimeError(f"{character.name}: the model's first joint should be free and the others hinges")
    prefix = len(character.body_prefix)
    names = tuple(mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_JOINT, j)[prefix:] for j in range(1, model.njnt))
    if names != character.hinge_names:
        raise RuntimeError(f"{character.name}: the model's hinge order {names} differs from hinge_names")


def _entry_point(text: str, field: str, name: str) -> Callable[..., Any]:
    """The function ``"module:function"`` names (imported on first use, so specs stay data)."""
    module, _, attribute = text.partition(":")
    try:
        return getattr(importlib.import_module(module), attribute)
    except (ImportError, AttributeError) as exc:
        raise ValueError(f"{name}: {field}: cannot load {text!r} ({exc})") from exc


CMU_HUMANOID = CharacterSpec(
    name="cmu_humanoid",
    hinge_names=(
        "lfemurrz", "lfemurry", "lfemurrx", "ltibiarx", "lfootrz", "lfootrx", "ltoesrx",
        "rfemurrz", "rfemurry", "rfemurrx", "rtibiarx", "rfootrz", "rfootrx", "rtoesrx",
        "lowerbackrz", "lowerbackry", "lowerbackrx", "upperbackrz", "upperbackry", "upperbackrx",
        "thoraxrz", "thoraxry", "thoraxrx", "lowerneckrz", "lowerneckry", "lowerneckrx",
        "upperneckrz", "upperneckry", "upperneckrx", "headrz", "headry", "headrx",
        "lclaviclerz", "lclaviclery", "lhumerusrz", "lhumerusry", "lhumerusrx", "lradiusrx",
        "lwristry", "lhandrz", "lhandrx", "lfingersrx", "lthumbrz", "lthumbrx",
        "rclaviclerz", "rclaviclery", "rhumerusrz", "rhumerusry", "rhumerusrx", "rradiusrx",
        "rwristry", "rhandrz", "rhandrx", "rfingersrx", "rthumbrz", "rthumbrx",
    ),  # fmt: skip
    body_prefix="walker/",
    forward_axis=2,  # the CMU root body faces its local +z
    rotation_columns=(0, 2),
    env_class="sb3_tempo.envs.cmu_humanoid:CMUHumanoidEnv",
)
"""dm_control's CMU humanoid (the 2020 position-controlled walker): 56 hinges, state rows of 125."""

HUMANOID3D = CharacterSpec(
    name="humanoid3d",
    hinge_names=(
        "chest_x", "chest_y", "chest_z", "neck_x", "neck_y", "neck_z",
        "right_shoulder_x", "right_shoulder_y", "right_shoulder_z", "right_elbow",
        "left_shoulder_x", "left_shoulder_y", "left_shoulder_z", "left_elbow",
        "right_hip_x", "right_hip_y", "right_hip_z", "right_knee", "right_ankle_x", "right_ankle_y", "right_ankle_z",
        "left_hip_x", "left_hip_y", "left_hip_z", "left_knee", "left_ankle_x", "left_ankle_y", "left_ankle_z",
    ),  # fmt: skip
    forward_axis=0,  # built z up: an identity root faces +x
    rotation_columns=(0, 2),  # forward and up, AMP's tangent and normal
    model_factory="sb3_tempo.characters.deepmimic_builder:make_humanoid3d_model",
    motion_loader="sb3_tempo.characters.deepmimic_clips:load_humanoid3d_motion",
    packaged_motions=("walk", "jog", "run"),
    end_effectors=("left_wrist", "right_wrist", "left_ankle", "right_ankle", "neck"),
    head_body="neck",  # the neck body carries the head's sphere
    contact_presets=(
        ("feet", ("left_ankle", "right_ankle")),
        ("feet+hands", ("left_ankle", "right_ankle", "left_wrist", "right_wrist")),
        ("limbs", ("left_ankle", "right_ankle", "left_wrist", "right_wrist", "left_knee", "right_knee", "left_elbow", "right_elbow")),
        ("all", None),
    ),
    control_freq=30.0,  # the controller file's UpdateRate
    env_name="Humanoid3D",
)
"""DeepMimic's humanoid3d (the AMP paper's humanoid), built at run time from its character and
controller files (:mod:`sb3_tempo.characters.deepmimic_builder`): 28 hinges (each spherical joint
as x, y, z hinges), 45 kg, PD servos Kp 100-1000 with Kd = Kp / 10; state rows of 69."""

#: Characters known by name (checkpoints store the name).
CHARACTERS: dict[str, CharacterSpec] = {CMU_HUMANOID.name: CMU_HUMANOID, HUMANOID3D.name: HUMANOID3D}


def register_character(spec: CharacterSpec) -> CharacterSpec:
    """Make ``spec`` known by its name (:data:`CHARACTERS`), so that files naming it (clips,
    ``tempo.pt``, ``run.json``) load; registering the same spec again does nothing. Its gymnasium
    ids are :func:`sb3_tempo.envs.register_envs`'s.

    :param spec: the character.
    :raises ValueError: another spec already has that name.
    """
    if not isinstance(spec, CharacterSpec):
        raise ValueError(f"spec: expected a CharacterSpec, got {type(spec).__name__}")
    known = CHARACTERS.get(spec.name)
    if known is not None and known != spec:
        raise ValueError(f"spec: a different character is already named {spec.name!r}; choose another name")
    CHARACTERS[spec.name] = spec
    return spec


def get_character(character: str | CharacterSpec | None = None) -> CharacterSpec:
    """Return the spec named ``character`` (:data:`CHARACTERS`); a spec passes through, ``None`` is the CMU humanoid.

    :param character: a name, a spec or ``None``.
    """
    if character is None:
        return CMU_HUMANOID
    if isinstance(character, CharacterSpec):
        return character
    if character not in CHARACTERS:
        raise ValueError(f"character: unknown character {character!r}; expected one of {', '.join(CHARACTERS)}")
    return CHARACTERS[character]
