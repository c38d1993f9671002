"""What :class:`~sb3_tempo.envs.HumanoidEnv` reads off the simulator after each step: the
observation vector and whether the humanoid has fallen.

The hot path reads small vectors as Python floats (``tolist``) and does the 3-D maths in plain
Python: a handful of numpy calls per step instead of dozens.
"""

from __future__ import annotations

import math

import mujoco
import numpy as np

from sb3_tempo.character import CharacterSpec
from sb3_tempo.envs.layout import ROOT_OBSERVATION_SIZE, BodyLayout, observation_size


class StateObserver:
    """Observations and falls of one ``MjData``, through views cached for its lifetime.

    :param data: the simulator state.
    :param layout: the model's indices.
    :param character: the character (state layout, forward axis, end effectors).
    :param observe_phase: whether the observation holds sin/cos of the clip phase.
    :param observe_stride_clock: whether it ends with the feet's stride clock.
    """

    def __init__(
        self, data: mujoco.MjData, layout: BodyLayout, character: CharacterSpec, observe_phase: bool, observe_stride_clock: bool = False
    ) -> None:
        self.data = data
        self.layout = layout
        self.num_hinges = character.num_hinges
        self._forward = character.forward_axis
        self._num_end_effectors = len(character.end_effectors)
        #: The last observation (float64); :meth:`fallen` and the env's reward read it.
        self.obs = np.zeros(observation_size(character, observe_phase, observe_stride_clock), dtype=np.float64)
        self._root_body = layout.root_body
        self._end_effector_bodies = np.array(layout.end_effector_bodies)
        self._xpos = data.xpos
        self._root_xmat = data.xmat[layout.root_body]  # (9,) body-to-world, row-major
        self._hinge_qvel = data.qvel[character.root_qvel :]
        self._root_qvel = data.qvel[: character.root_qvel]
        #: Views of the root's and the hinges' qpos.
        self.root_qpos = data.qpos[: character.root_qpos]
        self.hinge_qpos = data.qpos[character.root_qpos :]

    def observe(self, phase: float | None, stride_clock: np.ndarray | None = None) -> np.ndarray:
        """Fill :attr:`obs` from the simulator state and return a float32 copy.

        :param phase: the clip's cycle phase in [0, 1) (``None`` when the phase is not observed).
        :param stride_clock: ``(feet,)`` the feet's stride clock (``None`` when it is not observed).
        """
        obs, n = self.obs, self.num_hinges
        rot = self._root_xmat.tolist()
        r00, r01, r02, r10, r11, r12, r20, r21, r22 = rot
        vx, vy, vz, wx, wy, wz = self._root_qvel.tolist()
        fx, fy = rot[self._forward], rot[3 + self._forward]  # the root's forward axis in world x, y
        norm = math.hypot(fx, fy)
        c, s = (fx / norm, fy / norm) if norm > 1e-9 else (1.0, 0.0)
        # body-frame angular velocity to world
        ax, ay, az = r00 * wx + r01 * wy + r02 * wz, r10 * wx + r11 * wy + r12 * wz, r20 * wx + r21 * wy + r22 * wz
        obs[:ROOT_OBSERVATION_SIZE] = (
            self.root_qpos[2],
            -r20, -r21, -r22,  # world gravity direction (0, 0, -1) in the root frame
            c * vx + s * vy, -s * vx + c * vy, vz,
            c * ax + s * ay, -s * ax + c * ay, az,
        )  # fmt: skip
        obs[10 : 10 + n] = self.hinge_qpos
        obs[10 + n : 10 + 2 * n] = self._hinge_qvel
        xpos = self._xpos
        rx, ry, rz = xpos[self._root_body].tolist()
        end = 10 + 2 * n + 3 * self._num_end_effectors
        obs[10 + 2 * n : end] = [
            value
            for x, y, z in xpos[self._end_effector_bodies].tolist()
            for value in (c * (x - rx) + s * (y - ry), -s * (x - rx) + c * (y - ry), z - rz)
        ]
        if phase is not None:
            angle = 2.0 * math.pi * phase
            obs[end : end + 2] = (math.sin(angle), math.cos(angle))
            end += 2
        if stride_clock is not None:
            obs[end:] = stride_clock
        return obs.astype(np.float32)

    def fallen(self, min_head_height: float | None, terminate_on_contact: bool) -> bool:
        """Whether the state of the last :meth:`observe` is a fall (see :meth:`fall_cause`).

        :param min_head_height: head height (m) below which the humanoid has fallen (``None``: no limit).
        :param terminate_on_contact: whether a contact of :attr:`BodyLayout.fall_pairs` is a fall.
        """
        return self.fall_cause(min_head_height, terminate_on_contact) is not None

    def fall_cause(self, min_head_height: float | None, terminate_on_contact: bool) -> str | None:
        """The first fall rule the state of the last :meth:`observe` meets: ``"head"`` (below
        ``min_head_height``), ``"contact"`` (a contact of :attr:`BodyLayout.fall_pairs`, with
        ``terminate_on_contact``), ``"non-finite"``, or ``None`` when it is not a fall.

        :param min_head_height: head height (m) below which the humanoid has fallen (``None``: no limit).
        :param terminate_on_contact: whether a contact of :attr:`BodyLayout.fall_pairs` is a fall.
        """
        obs = self.obs
        if min_head_height is not None and obs[0] + obs[self.layout.head_z_index] < min_head_height:
            return "head"
        if terminate_on_contact and self.data.ncon and self.fall_contacts():
            return "contact"
        # MuJoCo resets a diverging simulation itself; this catches what slips through.
        return None if math.isfinite(obs[:ROOT_OBSERVATION_SIZE].sum()) else "non-finite"

    def fall_contacts(self) -> list[tuple[int, int]]:
        """The geom pairs of the current contacts that are falls (:attr:`BodyLayout.fall_pairs`)."""
        ngeom, fall_pairs = self.layout.ngeom, self.layout.fall_pairs
        return [(g1, g2) for g1, g2 in self.data.contact.geom.tolist() if g1 * ngeom + g2 in fall_pairs]

__all__ = ["StateObserver"]
