"""Images of a :class:`~sb3_tempo.envs.HumanoidEnv` episode: a side view of the episode's
walking direction that follows the agent, optionally with the reference pose drawn as a
translucent ghost beside it (a quarter view then, so that the ghost is not hidden)."""

from __future__ import annotations

import math
from typing import Any

import mujoco
import numpy as np

from sb3_tempo.character import CMU_HUMANOID, CharacterSpec
from sb3_tempo.envs.reference import EpisodeReference
from sb3_tempo.rotations import heading_angle

GHOST_VIEW_TURN = 35.0  # degrees the camera turns towards the front when a ghost is drawn


class EpisodeView:
    """Renders an env's simulator state; the renderer is made on the first image.

    :param model: the env's model.
    :param character: the env's character (root body, forward axis).
    """

    def __init__(self, model: mujoco.MjModel, character: CharacterSpec = CMU_HUMANOID) -> None:
        self.model = model
        self.character = character
        self._renderer: Any = None
        self._camera_azimuth: float | None = None

    def new_episode(self) -> None:
        """Aim the camera anew at the next image (the episode's heading changed)."""
        self._camera_azimuth = None

    def render(
        self,
        data: mujoco.MjData,
        reference: EpisodeReference,
        time_since_reset: float,
        root_position: np.ndarray,
        width: int,
        height: int,
        ghost_offset: float | None,
    ) -> np.ndarray:
        """Return an ``(height, width, 3)`` uint8 image of ``data``.

        :param data: the simulator state.
        :param reference: the episode's reference (camera direction, ghost pose).
        :param time_since_reset: seconds since the reset (the ghost's time).
        :param root_position: the agent's root body position (the camera follows it).
        :param width: image width; :param height: image height (pixels), read on the first image.
        :param ghost_offset: sideways distance (m) of the ghost to the reference's left; ``None``: no ghost.
        """
        from sb3_tempo.render import HumanoidRenderer, side_azimuth

        if self._renderer is None:
            self._renderer = HumanoidRenderer(self.model, width, height, character=self.character)
        ref_qpos, _ = reference.state(time_since_reset)
        if self._camera_azimuth is None:  # side view of the episode's walking direction
            self._camera_azimuth = side_azimuth(reference.state(0.0)[0][3:7], reference.root_forward)
            if ghost_offset is not None:  # a quarter view, so the ghost on the left is not hidden
                self._camera_azimuth += GHOST_VIEW_TURN
        lookat = np.array([root_position[0], root_position[1], 0.9])
        ghost = None
        if ghost_offset is not None:
            yaw = float(heading_angle(ref_qpos[3:7], reference.root_forward))
            left = ghost_offset * np.array([-math.sin(yaw), math.cos(yaw), 0.0])
            ghost = ref_qpos.copy()
            ghost[:3] += left
            lookat[:2] += 0.5 * left[:2]
        return self._renderer.render(data, self._camera_azimuth, ghost_qpos=ghost, lookat=lookat)

    def close(self) -> None:
        """Free the renderer, if any."""
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None


__all__ = ["EpisodeView", "GHOST_VIEW_TURN"]
