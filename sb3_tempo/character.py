"""The character as data: one spec holding a robot's facts, passed to features, discriminators,
replay buffers, wrappers and envs instead of import-time constants.

A *state* row of a character is ``qpos ++ qvel``: a free root joint (position, unit quaternion
``w, x, y, z``; linear velocity in world axes, angular velocity in body axes, MuJoCo's
free-joint convention) followed by one angle per hinge. The motion features of one frame
(:mod:`sb3_tempo.features`) are root position (3), root rotation as two columns of its
rotation matrix (6), hinge angles, root linear and angular velocity (3 + 3) and hinge
velocities, all in the heading frame.

Adding a character means one :class:`CharacterSpec` (and its env); nothing in the core changes.
"""

from __future__ import annotations

import dataclasses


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
    """

    name: str
    hinge_names: tuple[str, ...]
    body_prefix: str = ""
    forward_axis: int = 2
    rotation_columns: tuple[int, int] = (0, 2)
    up_axis: int = 2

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
)
"""dm_control's CMU humanoid (the 2020 position-controlled walker): 56 hinges, state rows of 125."""

#: Characters known by name (checkpoints store the name).
CHARACTERS: dict[str, CharacterSpec] = {CMU_HUMANOID.name: CMU_HUMANOID}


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
