"""GIFs of a trained policy beside its reference clip, to judge the motion by eye.

``sb3-tempo render --model runs/run4-run-seed0/model.zip -o run4.gif`` loads the model, reads
the motion and control rate from the ``tempo.pt`` saved next to it (or takes ``--motion``),
runs the policy deterministically in :class:`~sb3_tempo.envs.CMUHumanoidEnv` from the clip's
start and draws each step with the reference pose as a translucent blue ghost on the
character's left (the env's ``render_reference`` option). A fall restarts the episode; the
caption counts the restarts.

Rendering needs an OpenGL backend: set ``MUJOCO_GL=egl`` on a machine without a display.
"""

from __future__ import annotations

import math
import os
import warnings
from pathlib import Path
from typing import Any

import numpy as np

from sb3_tempo.envs import ENV_IDS, CMUHumanoidEnv

MAX_GIF_FPS = 30.0


def motion_from_tempo_file(model_path: str | os.PathLike) -> tuple[str, float] | None:
    """Return ``(motion_type, control_dt)`` from the ``tempo.pt`` beside ``model_path``, or ``None`` if there is none."""
    tempo = Path(model_path).with_name("tempo.pt")
    if not tempo.is_file():
        return None
    from sb3_tempo.callback import load_tempo_file

    payload = load_tempo_file(tempo)
    return str(payload["motion_type"]), float(payload["control_dt"])


def load_policy_model(model_path: str | os.PathLike, device: str = "cpu") -> Any:
    """Load a ``TempoPPO`` zip (or a plain SB3 ``PPO`` zip, e.g. from rl-zoo3) for prediction."""
    from stable_baselines3 import PPO

    from sb3_tempo.ppo import TempoPPO

    path = Path(model_path)
    if not path.is_file():
        raise FileNotFoundError(f"--model: {path}: no such model file")
    try:
        return TempoPPO.load(path, device=device)
    except Exception as tempo_error:  # a plain PPO zip has one optimizer param group
        try:
            return PPO.load(path, device=device)
        except Exception:
            raise ValueError(f"--model: {path}: not a TempoPPO/PPO model ({tempo_error})") from tempo_error


def _observation_normalizer(model_path: Path, env: CMUHumanoidEnv) -> Any:
    """VecNormalize statistics saved beside the model (``vecnormalize.pkl``), frozen; ``None`` if there are none."""
    stats = model_path.with_name("vecnormalize.pkl")
    if not stats.is_file():
        return None
    from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

    normalizer = VecNormalize.load(str(stats), DummyVecEnv([lambda: env]))
    normalizer.training = False
    return normalizer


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
) -> Path:
    """Run a trained policy and write a GIF of it beside the reference ghost.

    :param model_path: the saved model (``model.zip``); a ``tempo.pt`` beside it gives the motion.
    :param out_path: the ``.gif`` to write.
    :param motion: ``walk``/``jog``/``run`` or a clip path; default: the ``tempo.pt``'s motion.
    :param seconds: simulated seconds to draw.
    :param width: frame width in pixels.
    :param height: frame height in pixels.
    :param deterministic: use the policy's mean action (no exploration noise).
    :param seed: seed of the env reset.
    :param model: an already loaded model (then ``model_path`` only locates ``tempo.pt``).
    :return: the written path.
    """
    model_path, out_path = Path(model_path), Path(out_path)
    if out_path.suffix.lower() != ".gif":
        raise ValueError(f"output: a policy renders to a .gif animation, got {str(out_path)!r}")
    if not (isinstance(seconds, (int, float)) and math.isfinite(seconds) and seconds > 0):
        raise ValueError(f"seconds: expected a positive time span in seconds, got {seconds!r}")
    saved = motion_from_tempo_file(model_path)
    control_freq = 30.0
    if saved is not None:
        saved_motion, control_dt = saved
        control_freq = 1.0 / control_dt
        if motion is None:
            motion = saved_motion
        elif motion in ENV_IDS and motion != saved_motion:
            warnings.warn(f"--motion {motion!r} differs from the motion the model was trained on ({saved_motion!r})", stacklevel=2)
    if motion is None:
        raise ValueError(f"--motion: no tempo.pt beside {model_path} to read the motion from; pass --motion walk|jog|run")
    if model is None:
        model = load_policy_model(model_path)
    env = CMUHumanoidEnv(
        motion,
        control_freq=control_freq,
        time_limit=None,
        random_start=False,
        randomize_heading=False,
        render_mode="rgb_array",
        render_width=width,
        render_height=height,
        render_reference=True,
    )
    expected = model.observation_space.shape
    if expected != env.observation_space.shape:
        env.close()
        raise ValueError(
            f"--model: the policy expects observations of shape {expected} but the {motion!r} env gives "
            f"{env.observation_space.shape}; was it trained on another env or with observe_phase?"
        )
    normalizer = _observation_normalizer(model_path, env)
    steps = max(1, int(round(seconds * control_freq)))
    every = max(1, int(math.ceil(control_freq / MAX_GIF_FPS)))  # frames kept: at most 30 per second
    frames: list[np.ndarray] = []
    falls = 0
    try:
        obs, _ = env.reset(seed=seed)
        for step in range(steps):
            if step % every == 0:
                label = f"{motion}  t={env.time_since_reset:4.1f}s  falls={falls}  (blue: reference)"
                frames.append(_caption(env.render(), label))
            policy_obs = normalizer.normalize_obs(obs) if normalizer is not None else obs
            action, _ = model.predict(policy_obs, deterministic=deterministic)
            obs, _, terminated, truncated, _ = env.step(action)
            if terminated or truncated:
                falls += int(terminated)
                obs, _ = env.reset()
    finally:
        env.close()
    from sb3_tempo.render import import_imageio

    imageio = import_imageio()
    out_path.parent.mkdir(parents=True, exist_ok=True)
    imageio.mimsave(out_path, frames, duration=1000.0 * every / control_freq, loop=0)
    return out_path


__all__ = ["load_policy_model", "motion_from_tempo_file", "render_policy"]
