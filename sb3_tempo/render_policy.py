"""GIFs of a trained policy beside its reference clip, to judge the motion by eye.

``sb3-tempo render --model runs/run4-run-seed0/model.zip -o run4.gif`` loads the model, reads
the motion and control rate from the ``tempo.pt`` saved next to it, else from its ``run.json`` (or takes ``--motion``)
and the env options from the run's ``run.json``, looks its observations up through the run's
``VecNormalize`` statistics (refusing a policy trained under ``VecNormalize`` whose statistics
are missing, :func:`sb3_tempo.runs.find_normalizer`), runs the policy deterministically in
:class:`~sb3_tempo.envs.CMUHumanoidEnv` and draws it with the reference pose as a translucent
blue ghost on the character's left (the env's ``render_reference`` option). Each episode
starts at a random time of the clip (reset seed ``seed``, then ``seed + 1`` ... after each
fall), so an untrained policy's GIF shows different falls; ``random_starts=False`` starts
every episode at the clip's start. The caption counts episodes and falls.

Speed: a frame is drawn every ``control_freq / fps`` steps (15 per second by default) and the
GIF is written with one shared palette (:func:`write_gif`), so a 5 s GIF costs 75 renders.

Rendering needs an OpenGL backend: set ``MUJOCO_GL=egl`` on a machine without a display.
"""

from __future__ import annotations

import math
import os
import warnings
from pathlib import Path
from typing import Any

import numpy as np

from sb3_tempo.envs import ENV_IDS, HumanoidEnv
from sb3_tempo.io import atomic_write
from sb3_tempo.model_io import TEMPO_FILE, read_manifest, trained_motion

MAX_GIF_FPS = 30.0
#: Frames per second of a policy GIF unless asked otherwise.
DEFAULT_GIF_FPS = 15.0


def motion_from_tempo_file(model_path: str | os.PathLike) -> tuple[str, float] | None:
    """Return ``(motion_type, control_dt)`` from the ``tempo.pt`` beside ``model_path``, or ``None`` if there is none."""
    tempo = _tempo_beside(model_path)
    return (str(tempo["motion_type"]), float(tempo["control_dt"])) if tempo is not None else None


def _tempo_beside(model_path: str | os.PathLike) -> dict[str, Any] | None:
    """The loaded ``tempo.pt`` beside ``model_path``, or ``None`` if there is none."""
    tempo = Path(model_path).with_name(TEMPO_FILE)
    if not tempo.is_file():
        return None
    from sb3_tempo.training.state_file import load_tempo_file

    return load_tempo_file(tempo)


def load_policy_model(model_path: str | os.PathLike, device: str = "cpu") -> Any:
    """Load a ``TempoPPO`` zip (or a plain SB3 ``PPO`` zip, e.g. from rl-zoo3) for prediction."""
    from sb3_tempo.runs import load_model

    return load_model(model_path, device=device)


def write_gif(path: str | os.PathLike, frames: list[np.ndarray], frame_seconds: float, comment: str | None = None) -> Path:
    """Write ``frames`` as a looping GIF quickly: one 255-colour palette from the first frame for all.

    :param path: the ``.gif``.
    :param frames: ``(H, W, 3)`` uint8 images.
    :param frame_seconds: how long each frame shows.
    :param comment: text stored in the GIF's comment block (what the animation shows).
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    try:
        from PIL import Image
    except ImportError:  # imageio's own writer (slower: a palette per frame)
        from sb3_tempo.render import import_imageio

        import_imageio().mimsave(path, frames, duration=1000.0 * frame_seconds, loop=0)
        return path
    first = Image.fromarray(frames[0]).quantize(colors=255, method=Image.Quantize.FASTOCTREE, dither=Image.Dither.NONE)
    images = [first] + [Image.fromarray(f).quantize(palette=first, dither=Image.Dither.NONE) for f in frames[1:]]
    extra = {"comment": comment.encode("utf-8")} if comment else {}
    duration = int(round(1000.0 * frame_seconds))
    return atomic_write(
        path, lambda tmp: images[0].save(tmp, format="GIF", save_all=True, append_images=images[1:], duration=duration, loop=0, **extra), fsync=False
    )


def _simplify_scene(env: HumanoidEnv) -> None:
    """Turn off shadows and reflections in ``env``'s renderer (the costly passes of software OpenGL)."""
    import mujoco

    renderer = getattr(getattr(env, "_renderer", None), "_renderer", None)
    if renderer is not None:
        renderer.scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = False
        renderer.scene.flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = False


def _caption(image: np.ndarray, text: str) -> np.ndarray:
    try:
        from PIL import Image, ImageDraw
    except ImportError:
        return image
    picture = Image.fromarray(image)
    draw = ImageDraw.Draw(picture)
    draw.rectangle((0, 0, picture.width, 15), fill=(0, 0, 0))
    draw.text((4, 2), text, fill=(255, 255, 255))
    return np.asarray(picture)


def render_policy(
    model_path: str | os.PathLike,
    out_path: str | os.PathLike,
    motion: str | None = None,
    seconds: float = 5.0,
    width: int = 320,
    height: int = 240,
    deterministic: bool = True,
    seed: int = 0,
    model: Any = None,
    random_starts: bool = True,
    fps: float = DEFAULT_GIF_FPS,
    vecnormalize: str | os.PathLike | None = None,
    fast: bool = False,
) -> Path:
    """Run a trained policy and write a GIF of it beside the reference ghost.

    :param model_path: the saved model (``model.zip``, or its run folder); a ``tempo.pt`` beside
        it gives the motion, a ``run.json`` the env options, a ``vecnormalize.pkl`` the statistics.
    :param out_path: the ``.gif`` to write.
    :param motion: ``walk``/``jog``/``run`` or a clip path; default: the ``tempo.pt``'s motion.
    :param seconds: simulated seconds to draw.
    :param width: frame width in pixels.
    :param height: frame height in pixels.
    :param deterministic: use the policy's mean action (no exploration noise).
    :param seed: seed of the first reset; each restart after a fall uses the next seed.
    :param model: an already loaded model (then ``model_path`` only locates ``tempo.pt``).
    :param random_starts: start episodes at random clip times (``False``: at the clip's start).
    :param fps: GIF frames per second (at most the control rate).
    :param vecnormalize: the ``VecNormalize`` statistics file (default: found beside the model).
    :param fast: draw without shadows and reflections (about 2.5x faster with software OpenGL).
    :return: the written path.
    """
    from sb3_tempo.runs import find_normalizer, model_path_of

    out_path = Path(out_path)
    if not (isinstance(fps, (int, float)) and math.isfinite(fps) and fps > 0):
        raise ValueError(f"fps: expected a positive number of frames per second, got {fps!r}")
    model_path = model_path_of(model_path) if model is None or Path(model_path).exists() else Path(model_path)
    if out_path.suffix.lower() != ".gif":
        raise ValueError(f"output: a policy renders to a .gif animation, got {str(out_path)!r}")
    if not (isinstance(seconds, (int, float)) and math.isfinite(seconds) and seconds > 0):
        raise ValueError(f"seconds: expected a positive time span in seconds, got {seconds!r}")
    trained = trained_motion(_tempo_beside(model_path), read_manifest(model_path.parent))
    control_freq = trained.control_freq
    if motion is not None and trained.motion_type is not None and motion in ENV_IDS and motion != trained.motion_type:
        warnings.warn(f"--motion {motion!r} differs from the motion the model was trained on ({trained.motion_type!r})", stacklevel=2)
    if model is None:
        model = load_policy_model(model_path)
    normalizer = find_normalizer(model_path, model, vecnormalize)  # before any work: refuses missing statistics
    env = trained.make_env(
        motion, policy=model, where=model_path, time_limit=None, random_start=random_starts, randomize_heading=False,
        render_mode="rgb_array", render_width=width, render_height=height, render_reference=True,
    )  # fmt: skip
    shown = _motion_label(motion if motion is not None else trained.motion_type)
    steps = max(1, int(round(seconds * control_freq)))
    every = max(1, int(math.ceil(control_freq / min(fps, MAX_GIF_FPS))))  # a frame every this many steps
    frames: list[np.ndarray] = []
    falls = episode = 0
    try:
        obs, _ = env.reset(seed=seed)
        for step in range(steps):
            if step % every == 0:
                if step == 0 and fast:
                    env.render()  # creates the renderer
                    _simplify_scene(env)
                label = f"{shown}  t={env.time_since_reset:4.1f}s  episode {episode + 1}  falls={falls}  (blue: reference)"
                frames.append(_caption(env.render(), label))
            policy_obs = normalizer.normalize_obs(obs) if normalizer is not None else obs
            action, _ = model.predict(policy_obs, deterministic=deterministic)
            obs, _, terminated, truncated, _ = env.step(action)
            if terminated or truncated:
                falls += int(terminated)
                episode += 1
                obs, _ = env.reset(seed=seed + episode)  # a new start time for each restart
    finally:
        env.close()
    actions = "deterministic" if deterministic else "sampled"
    comment = f"sb3-tempo render: {model_path} on {shown}, {actions} actions, seeds {seed} on; episodes: {episode + 1}, falls: {falls}"
    return write_gif(out_path, frames, every / control_freq, comment=comment)


def _motion_label(motion: str | os.PathLike | None) -> str:
    """The short name a caption shows for a motion: ``walk``, a clip file's stem, or ``clip``."""
    if motion is None:
        return "clip"
    return str(motion) if str(motion) in ENV_IDS else Path(motion).stem


__all__ = ["DEFAULT_GIF_FPS", "load_policy_model", "motion_from_tempo_file", "render_policy", "write_gif"]
