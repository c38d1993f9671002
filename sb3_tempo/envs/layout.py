"""Where :class:`~sb3_tempo.envs.HumanoidEnv` finds things in its character's MuJoCo model and
in its observation: the root body, the end effectors, the head height's observation index and
the contact pairs that count as a fall. :class:`BodyLayout` holds them once; the CPU env and
the batched envs both read it. The names come from the character
(:class:`~sb3_tempo.character.CharacterSpec`: ``root_body``, ``end_effectors``, ``head_body``,
``contact_presets``); the module-level names below are the CMU humanoid's, kept for imports."""

from __future__ import annotations

import dataclasses
from typing import Callable

import mujoco
import numpy as np

from sb3_tempo.character import CMU_HUMANOID, CharacterSpec

#: The CMU humanoid's end effectors (``CMU_HUMANOID.end_effectors``).
END_EFFECTORS = CMU_HUMANOID.end_effectors
#: The CMU humanoid's ``allowed_contacts`` presets (``CMU_HUMANOID.contact_presets``): the bodies that
#: may touch the floor without ending the episode (``None``: every body).
CONTACT_PRESETS = CMU_HUMANOID.contact_preset_map
FOOT_BODIES = CONTACT_PRESETS["feet"]  # the CMU bodies allowed to touch the floor by default
FLOOR_GEOM = "groundplane"
#: Observation entries before the hinge angles: root height (1), gravity (3), linear and angular velocity (3 + 3).
ROOT_OBSERVATION_SIZE = 10


def end_effector_observation_index(character: CharacterSpec, end_effector: int, axis: int) -> int:
    """Return the observation index of end effector ``end_effector``'s coordinate ``axis`` relative
    to the root (heading frame: x forward, y left, z up; the block holds x, y, z per end effector).

    :param character: the character (its hinge count).
    :param end_effector: the index in the character's ``end_effectors``.
    :param axis: 0, 1 or 2.
    """
    return ROOT_OBSERVATION_SIZE + 2 * character.num_hinges + 3 * end_effector + axis


#: Values the stride clock adds to the observation: one per foot (``end_effectors[2:4]``).
STRIDE_CLOCK_SIZE = 2


def observation_size(character: CharacterSpec, observe_phase: bool, observe_stride_clock: bool = False) -> int:
    """Return the length of the env's observation.

    :param character: the character (its hinge count).
    :param observe_phase: whether sin/cos of the clip phase are appended.
    :param observe_stride_clock: whether the feet's stride clock (two values) is appended last.
    """
    size = ROOT_OBSERVATION_SIZE + 2 * character.num_hinges + 3 * len(character.end_effectors)
    return size + (2 if observe_phase else 0) + (STRIDE_CLOCK_SIZE if observe_stride_clock else 0)


@dataclasses.dataclass(frozen=True, eq=False)
class BodyLayout:
    """The model and observation indices the env reads each step.

    :param root_body: body id of the root.
    :param end_effector_bodies: body ids of the character's ``end_effectors``, in observation order.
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

        :param model: the character's model (with a floor geom named :data:`FLOOR_GEOM`).
        :param character: the character (element name prefix, hinge count, root, end effectors, head).
        :param allowed_contacts: bodies that may touch the floor (``None``: every body).
        """
        body = lambda name: mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, character.mj_name(name))  # noqa: E731
        for field, names in (("root_body", (character.root_body,)), ("end_effectors", character.end_effectors)):
            missing = [name for name in names if body(name) < 0]
            if missing:
                raise ValueError(f"{character.name}: {field}: the model has no body {missing[0]!r}")
        end_effectors = tuple(body(name) for name in character.end_effectors)
        head_z_index = end_effector_observation_index(character, character.end_effectors.index(character.head_body), 2)
        return cls(body(character.root_body), end_effectors, head_z_index, model.ngeom, _fall_pairs(model, body, allowed_contacts))


def _fall_pairs(model: mujoco.MjModel, body: Callable[[str], int], names: tuple[str, ...] | None) -> frozenset[int]:
    """The codes of the floor-body geom pairs that end an episode (see :class:`BodyLayout`)."""
    floor = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, FLOOR_GEOM)
    if floor < 0:
        raise RuntimeError(f"the character's model has no floor geom named {FLOOR_GEOM!r}")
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


__all__ = ["BodyLayout", "CONTACT_PRESETS", "END_EFFECTORS", "FLOOR_GEOM", "FOOT_BODIES", "STRIDE_CLOCK_SIZE", "end_effector_observation_index", "observation_size"]
