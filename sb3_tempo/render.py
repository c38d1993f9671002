"""Offscreen pictures of a character (default the CMU humanoid): the one home of the camera and renderer setup.

:class:`HumanoidRenderer` draws an ``MjData`` of the character with a tracking camera and,
optionally, a translucent "ghost" of a second pose (a reference) beside it. The
environment's ``render()`` and :func:`render_clip` (``sb3-tempo render``) both use it.

Rendering needs an OpenGL backend; on a machine without a display set ``MUJOCO_GL=egl``
before ``mujoco`` is imported (the test suite does).
"""

from __future__ import annotations

import math
import os
from pathlib import Path
from types import ModuleType

import mujoco
import numpy as np

from sb3_tempo.character import CMU_HUMANOID, CharacterSpec, get_character
from sb3_tempo.motion import MotionClip, load_motion
from sb3_tempo.rotations import heading_angle

ROOT_FORWARD = np.array([0.0, 0.0, 1.0])  # the CMU root body faces its local +z
GHOST_RGBA = (0.35, 0.65, 1.0, 0.45)
LOOKAT_HEIGHT = 0.9  # m; a fixed height keeps the picture steady while the body bobs
OFFSCREEN_SIZE = (640, 480)  # the CMU humanoid model's offscreen buffer (width, height)


class HumanoidRenderer:
    """Offscreen renderer of a character with a tracking side camera.

    :param model: the character's model (:meth:`~sb3_tempo.character.CharacterSpec.make_model`).
    :param width: image width in pixels (at most the model's offscreen width, 640).
    :param height: image height in pixels (at most the model's offscreen height, 480).
    :param distance: camera distance from the tracked point in metres.
    :param elevation: camera elevation in degrees (negative looks down).
    :param character: the character ``model`` is of (its root body); default the CMU humanoid.
    """

    def __init__(
        self,
        model: mujoco.MjModel,
        width: int = 320,
        height: int = 240,
        distance: float = 4.0,
        elevation: float = -12.0,
        character: CharacterSpec = CMU_HUMANOID,
    ) -> None:
        check_image_size(width, height, model)
        self.model = model
        self.width = int(width)
        self.height = int(height)
        try:
            self._renderer = mujoco.Renderer(model, self.height, self.width)
        except Exception as exc:  # the GL backend's own error types vary
            raise RuntimeError(
                "offscreen rendering needs an OpenGL backend: set MUJOCO_GL=egl (or osmesa) "
                f"before importing mujoco; MUJOCO_GL={os.environ.get('MUJOCO_GL')!r} failed with: {exc}"
            ) from exc
        self.camera = mujoco.MjvCamera()
        self.camera.type = mujoco.mjtCamera.mjCAMERA_FREE
        self.camera.distance = float(distance)
        self.camera.elevation = float(elevation)
        self._option = mujoco.MjvOption()
        self._perturb = mujoco.MjvPerturb()
        self._ghost_data = mujoco.MjData(model)
        self._root_body = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, character.mj_name(character.root_body))

    def render(
        self,
        data: mujoco.MjData,
        azimuth: float,
        ghost_qpos: np.ndarray | None = None,
        lookat: np.ndarray | None = None,
    ) -> np.ndarray:
        """Return an ``(height, width, 3)`` uint8 picture of ``data``.

        :param data: the simulator state to draw (its kinematics must be current).
        :param azimuth: camera azimuth in degrees (the direction it looks, about world z).
        :param ghost_qpos: optional ``(nq,)`` pose drawn as a translucent second character.
        :param lookat: point the camera tracks; default the root at a fixed height.
        """
        if lookat is None:
            lookat = data.xpos[self._root_body].copy()
            lookat[2] = LOOKAT_HEIGHT
        self.camera.lookat[:] = lookat
        self.camera.azimuth = float(azimuth)
        self._renderer.update_scene(data, self.camera, self._option)
        if ghost_qpos is not None:
            self._add_ghost(np.asarray(ghost_qpos, dtype=np.float64))
        return self._renderer.render()

    def _add_ghost(self, qpos: np.ndarray) -> None:
        ghost = self._ghost_data
        ghost.qpos[:] = qpos
        mujoco.mj_kinematics(self.model, ghost)
        scene = self._renderer.scene
        first = scene.ngeom
        mujoco.mjv_addGeoms(
            self.model, ghost, self._option, self._perturb, mujoco.mjtCatBit.mjCAT_DYNAMIC, scene
        )
        for index in range(first, scene.ngeom):
            scene.geoms[index].rgba[:] = GHOST_RGBA

    def close(self) -> None:
        """Free the GL context."""
        if getattr(self, "_renderer", None) is not None:
            self._renderer.close()
            self._renderer = None


def side_azimuth(root_quat: np.ndarray, root_forward: np.ndarray = ROOT_FORWARD) -> float:
    """Return the azimuth (degrees) of a camera looking at the character's right side.

    :param root_quat: (4,) root quaternion (wxyz) whose heading the camera follows.
    :param root_forward: the root body's local forward axis (default the CMU root's +z).
    """
    return math.degrees(float(heading_angle(root_quat, root_forward))) + 90.0


def render_clip(
    clip: MotionClip | str | os.PathLike,
    out_path: str | os.PathLike,
    frames: int = 8,
    seconds: float | None = None,
    width: int = 320,
    height: int = 240,
    fps: float | None = None,
    character: str | CharacterSpec | None = None,
) -> Path:
    """Draw a clip on its character offscreen and write it to ``out_path``.

    ``.png`` writes a filmstrip of ``frames`` poses side by side, evenly spread over
    ``seconds``; ``.gif`` writes an animation of ``seconds`` at ``fps`` frames per second.

    :param clip: a :class:`MotionClip`, a packaged name (``"walk"``) or a ``.npz`` path.
    :param character: whose packaged clip a name means (default the CMU humanoid); a clip is drawn on its own character.
    :param out_path: output file, ``.png`` or ``.gif``.
    :param frames: number of poses in a PNG filmstrip.
    :param seconds: time span drawn; default one cycle (the clip's duration).
    :param width: width of one frame in pixels.
    :param height: height of one frame in pixels.
    :param fps: GIF frame rate; default the clip's rate, at most 30.
    :return: the written path.
    """
    out_path = Path(out_path)
    suffix = out_path.suffix.lower()
    if suffix not in (".png", ".gif"):
        raise ValueError(f"output: expected a .png (filmstrip) or .gif (animation) path, got {str(out_path)!r}")
    clip = load_motion(clip, character)
    if seconds is None:
        seconds = clip.duration
    if not (isinstance(seconds, (int, float)) and math.isfinite(seconds) and seconds > 0):
        raise ValueError(f"seconds: expected a positive time span in seconds, got {seconds!r}")
    if suffix == ".png":
        if not (isinstance(frames, int) and frames >= 1):
            raise ValueError(f"frames: expected a positive number of filmstrip frames, got {frames!r}")
        times = np.arange(frames) * (seconds / frames)
    else:
        rate = min(clip.fps, 30.0) if fps is None else float(fps)
        if not rate > 0:
            raise ValueError(f"fps: expected a positive GIF frame rate, got {fps!r}")
        times = np.arange(max(1, int(round(seconds * rate)))) / rate
    imageio = import_imageio()
    pictures = _render_poses(clip.qpos_at(times), width, height, clip.character)
    out_path.parent.mkdir(parents=True, exist_ok=True)
    if suffix == ".png":
        imageio.imwrite(out_path, np.concatenate(pictures, axis=1))
    else:
        imageio.mimsave(out_path, pictures, duration=1000.0 / rate, loop=0)
    return out_path


def _render_poses(qpos: np.ndarray, width: int, height: int, character: CharacterSpec = CMU_HUMANOID) -> list[np.ndarray]:
    """Render each ``(nq,)`` pose of ``qpos`` with a camera on the side of the first pose's heading."""
    character = get_character(character)
    model = character.make_model()
    data = mujoco.MjData(model)
    renderer = HumanoidRenderer(model, width, height, character=character)
    azimuth = side_azimuth(qpos[0, 3:7], np.eye(3)[character.forward_axis])
    pictures = []
    try:
        for pose in qpos:
            data.qpos[:] = pose
            mujoco.mj_forward(model, data)
            pictures.append(renderer.render(data, azimuth))
    finally:
        renderer.close()
    return pictures


def import_imageio() -> ModuleType:
    """Return ``imageio.v2``, or raise an ImportError that names the ``media`` extra to install."""
    try:
        import imageio.v2 as imageio
    except ImportError as exc:
        raise ImportError(
            "writing PNG/GIF files needs imageio: pip install 'sb3-tempo[media]'"
        ) from exc
    return imageio


def check_image_size(
    width: int,
    height: int,
    model: mujoco.MjModel | None = None,
    names: tuple[str, str] = ("width", "height"),
) -> None:
    """Raise a ValueError naming the argument unless ``width`` x ``height`` fits the offscreen buffer.

    :param model: the model whose buffer counts; default the CMU humanoid's (640 x 480).
    :param names: the argument names the error message uses.
    """
    if model is None:
        limits = OFFSCREEN_SIZE
    else:
        limits = (model.vis.global_.offwidth, model.vis.global_.offheight)
    for value, limit, name in zip((width, height), limits, names):
        if isinstance(value, bool) or not (isinstance(value, (int, np.integer)) and 1 <= value <= limit):
            raise ValueError(f"{name}: expected 1..{limit} pixels (the model's offscreen buffer), got {value!r}")


__all__ = ["HumanoidRenderer", "check_image_size", "import_imageio", "render_clip", "side_azimuth"]
