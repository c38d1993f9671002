"""Where :class:`~sb3_tempo.envs.CMUHumanoidEnv` finds things in the humanoid's MuJoCo model and
in its observation: the root body, the end effectors, the head height's observation index and
the contact pairs that count as a fall. :class:`BodyLayout` holds them once; the CPU env and
:class:`~sb3_tempo.envs.CMUHumanoidWarpVecEnv` both read it."""

from __future__ import annotations

import dataclasses
from typing import Callable

import mujoco
import numpy as np

from sb3_tempo.character import CharacterSpec

END_EFFECTORS = ("lhand", "rhand", "lfoot", "rfoot", "head")
FOOT_BODIES = ("lfoot", "rfoot", "ltoes", "rtoes")  # the bodies allowed to touch the floor
_HAND_BODIES = ("lwrist", "rwrist", "lhand", "rhand", "lfingers", "rfingers", "lthumb", "rthumb")
#: ``allowed_contacts`` presets: the bodies that may touch the floor without ending the episode.
CONTACT_PRESETS = {
    "feet": FOOT_BODIES,
    "feet+hands": FOOT_BODIES + _HAND_BODIES,
    "limbs": FOOT_BODIES + _HAND_BODIES + ("ltibia", "rtibia", "lradius", "rradius"),  # + shins/knees, forearms/elbows
    "all": None,  # every body: only the head height (or a non-finite state) ends the episode
}
FLOOR_GEOM = "groundplane"
#: Observation entries before the hinge angles: root height (1), gravity (3), linear and angular velocity (3 + 3).
ROOT_OBSERVATION_SIZE = 10


def observation_size(character: CharacterSpec, observe_phase: bool) -> int:
    """Return the length of the env's observation.

    :param character: the character (its hinge count).
    :param observe_phase: whether sin/cos of the clip phase are appended.
    """
    size = ROOT_OBSERVATION_SIZE + 2 * character.num_hinges + 3 * len(END_EFFECTORS)
    return size + (2 if observe_phase else 0)


@dataclasses.dataclass(frozen=True, eq=False)
class BodyLayout:
    """The model and observation indices the env reads each step.

    :param root_body: body id of the root.
    :param end_effector_bodies: body ids of :data:`END_EFFECTORS`, in observation order.
    :param head_z_index: observation index of the head's height relative to the root.
    :param ngeom: number of geoms in the model.
    :param fall_pairs: codes ``g1 * ngeom + g2`` (both orders) of the geom pairs whose contact is a fall.
    """

    root_body: int
    end_effector_bodies: tuple[int, ...]
    head_z_index: int
    ngeom: int
    fall_pairs: frozenset[int]

    @classmethod
    def from_model(cls, model: mujoco.MjModel, character: CharacterSpec, allowed_contacts: tuple[str, ...] | None) -> BodyLayout:
        """Look the layout up in ``model``.

        :param model: the humanoid's model (with a floor geom named :data:`FLOOR_GEOM`).
        :param character: the character (element name prefix, hinge count).
        :param allowed_contacts: bodies that may touch the floor (``None``: every body).
        """
        body = lambda name: mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, character.mj_name(name))  # noqa: E731
        end_effectors = tuple(body(name) for name in END_EFFECTORS)
        # the observation's end-effector block holds x, y, z relative to the root per body
        head_z_index = ROOT_OBSERVATION_SIZE + 2 * character.num_hinges + 3 * END_EFFECTORS.index("head") + 2
        return cls(body("root"), end_effectors, head_z_index, model.ngeom, _fall_pairs(model, body, allowed_contacts))


def _fall_pairs(model: mujoco.MjModel, body: Callable[[str], int], names: tuple[str, ...] | None) -> frozenset[int]:
    """The codes of the floor-body geom pairs that end an episode (see :class:`BodyLayout`)."""
    floor = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, FLOOR_GEOM)
    if floor < 0:
        raise RuntimeError(f"the humanoid model has no floor geom named {FLOOR_GEOM!r}")
    is_floor = np.zeros(model.ngeom, dtype=bool)
    is_floor[floor] = True
    on_walker = model.geom_bodyid > 0
    ids = list(range(model.nbody)) if names is None else [body(name) for name in names]
    if -1 in ids:
        raise ValueError(f"allowed_contacts: the humanoid has no body {names[ids.index(-1)]!r}")
    allowed = np.isin(model.geom_bodyid, ids)
    may_not_touch = on_walker & ~allowed
    ngeom = model.ngeom
    fall_pairs = set()
    for floor_geom in np.flatnonzero(is_floor).tolist():
        for body_geom in np.flatnonzero(may_not_touch).tolist():
            fall_pairs.update((floor_geom * ngeom + body_geom, body_geom * ngeom + floor_geom))
    return frozenset(fall_pairs)


__all__ = ["BodyLayout", "CONTACT_PRESETS", "END_EFFECTORS", "FLOOR_GEOM", "FOOT_BODIES", "observation_size"]
