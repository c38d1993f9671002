"""The argument checks of :class:`~sb3_tempo.envs.HumanoidEnv`: each turns one option into
the value the env uses, or raises a ``ValueError`` (``TypeError``, ``FileNotFoundError``) that
names the option."""

from __future__ import annotations

import math
import numbers
import os
from typing import Any, Sequence

import numpy as np

from sb3_tempo.character import CharacterSpec, get_character
from sb3_tempo.envs.layout import CONTACT_PRESETS
from sb3_tempo.motion import MotionClip, MotionLibrary, load_motion

MAX_PHYSICS_TIMESTEP = 0.005  # s


def env_character(character: str | CharacterSpec | None, motion: Any) -> CharacterSpec:
    """Return the env's character: ``character`` itself, else the character of the clips ``motion``
    holds (a clip, a library, or a list with a clip), else the CMU humanoid (names are its clips).

    :param character: the env's ``character`` argument (a name, a spec or ``None``).
    :param motion: the env's ``motion`` argument.
    """
    if character is not None:
        try:
            return get_character(character)
        except ValueError as exc:
            raise ValueError(str(exc)) from None
    if isinstance(motion, (MotionClip, MotionLibrary)):
        return motion.character
    if isinstance(motion, (list, tuple)):
        for item in motion:
            if isinstance(item, MotionClip):
                return item.character
    return get_character(None)


def load_library(
    motion: str | os.PathLike | MotionClip | MotionLibrary | Sequence[str | os.PathLike | MotionClip],
    weights: Sequence[float] | None,
    character: CharacterSpec | None = None,
) -> MotionLibrary:
    """Return the env's clips as a library: one motion, a list of motions, or a library.

    :param motion: the env's ``motion`` argument.
    :param weights: its ``motion_weights`` (only with a list or a single motion).
    :param character: the env's character: names are its packaged clips, and every clip must be
        for it (``None``: names are the CMU humanoid's, clips are taken as they are).
    """
    if isinstance(motion, MotionLibrary):
        if weights is not None:
            raise ValueError("motion_weights: a MotionLibrary brings its own weights; pass motion_weights only with a list")
        if character is not None and motion.character != character:
            raise ValueError(f"motion: the library's clips are for {motion.character.name}, expected {character.name}")
        return motion
    if isinstance(motion, (list, tuple)):
        if len(motion) == 0:
            raise ValueError("motion: expected at least one motion, got an empty list")
        clips = []
        for index, item in enumerate(motion):
            try:
                clips.append(load_clip(item, character))
            except (TypeError, ValueError, FileNotFoundError) as exc:
                raise type(exc)(f"motion[{index}]: {exc}") from exc
        try:
            return MotionLibrary(clips, weights)
        except ValueError as exc:
            raise ValueError(f"motion_weights: {exc}") from exc
    if weights is not None and len(weights) != 1:
        raise ValueError(f"motion_weights: expected one weight for a single motion, got {len(weights)}")
    return MotionLibrary([load_clip(motion, character)])


def load_clip(motion: str | os.PathLike | MotionClip, character: CharacterSpec | None = None) -> MotionClip:
    """Return one clip: ``motion`` itself, or the packaged clip or ``.npz`` file it names.

    :param motion: a clip, a packaged motion name or a path.
    :param character: the character names refer to and clips must be for (``None``: as :func:`load_motion`).
    """
    if not isinstance(motion, (str, os.PathLike, MotionClip)):
        raise TypeError(f"motion: expected 'walk', 'jog', 'run', a .npz path or a MotionClip, got {type(motion).__name__}")
    try:
        return load_motion(motion, character)
    except (ValueError, FileNotFoundError) as exc:
        message = str(exc)
        if not message.startswith("motion"):
            message = f"motion: {message}"
        raise type(exc)(message) from exc


#: The names :func:`action_center_pose` accepts.
ACTION_CENTERS = ("range", "clip_mean")


def action_center_pose(center: str | Sequence[float], library: MotionLibrary, root_qpos: int, num_hinges: int) -> np.ndarray | None:
    """Return the hinge pose (rad) that action 0 targets, or ``None`` for control 0 (``"range"``).

    :param center: ``"range"`` (the middle of every servo's range), ``"clip_mean"`` (the clips'
        mean hinge pose, each clip's frames averaged and the clips weighted as they are drawn) or
        ``num_hinges`` angles in rad.
    :param library: the env's clips; :param root_qpos: qpos entries before the hinges.
    :param num_hinges: number of hinges.
    """
    if isinstance(center, str):
        if center == "range":
            return None
        if center == "clip_mean":
            means = np.stack([clip.qpos[:, root_qpos:].mean(axis=0) for clip in library])
            return library.weights @ means
        raise ValueError(f"action_center: expected one of {ACTION_CENTERS} or {num_hinges} hinge angles, got {center!r}")
    try:
        angles = np.asarray(center, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"action_center: expected one of {ACTION_CENTERS} or {num_hinges} hinge angles, got {type(center).__name__}") from exc
    if angles.shape != (num_hinges,) or not np.all(np.isfinite(angles)):
        raise ValueError(f"action_center: expected {num_hinges} finite hinge angles (rad), got shape {angles.shape}")
    return angles


def control_schedule(control_freq: float, physics_timestep: float) -> tuple[float, int]:
    """Return (control_freq, substeps) or raise a ValueError naming the bad argument.

    :param control_freq: control steps per second (Hz).
    :param physics_timestep: MuJoCo timestep (s).
    """
    if isinstance(control_freq, bool) or not isinstance(control_freq, numbers.Real):
        raise ValueError(f"control_freq: expected a positive rate in Hz (e.g. 30 or 60), got {control_freq!r}")
    if isinstance(physics_timestep, bool) or not isinstance(physics_timestep, numbers.Real):
        raise ValueError(f"physics_timestep: expected seconds, got {physics_timestep!r}")
    freq, dt = float(control_freq), float(physics_timestep)
    if not (math.isfinite(freq) and freq > 0):
        raise ValueError(f"control_freq: expected a positive rate in Hz (e.g. 30 or 60), got {control_freq!r}")
    if not (math.isfinite(dt) and 0 < dt <= MAX_PHYSICS_TIMESTEP + 1e-12):
        raise ValueError(f"physics_timestep: expected 0 < dt <= {MAX_PHYSICS_TIMESTEP} s, got {physics_timestep!r}")
    ratio = 1.0 / (freq * dt)
    substeps = int(round(ratio))
    if substeps < 1 or abs(ratio - substeps) > 1e-6 * max(1.0, ratio):
        raise ValueError(
            f"control_freq: {control_freq!r} Hz is not an integer number of physics steps of "
            f"{dt:.6g} s ({ratio:.4g} substeps); use a rate dividing {1.0 / dt:.6g} Hz (e.g. 30 or 60) "
            "or change physics_timestep"
        )
    return freq, substeps


def checked_action(action: Any, nu: int) -> np.ndarray:
    """``action`` as float64 of shape ``(nu,)``; a ``ValueError`` naming ``action`` for another shape or NaN/inf.

    :param action: one step's action.
    :param nu: number of actuators.
    """
    try:
        values = np.asarray(action, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"action: expected a float array of shape ({nu},), got {type(action).__name__}") from exc
    if values.shape != (nu,):
        got = "None" if action is None else f"shape {values.shape}"
        raise ValueError(f"action: expected shape ({nu},), got {got}; actions are not broadcast")
    if not math.isfinite(values.sum()) and not np.all(np.isfinite(values)):  # the sum is the fast path
        raise ValueError(f"action: expected finite values, got NaN or inf at index {int(np.flatnonzero(~np.isfinite(values))[0])}")
    return values


#: Largest |qpos| (m, rad) and |qvel| a reset state may have: beyond, the clip's units are wrong.
MAX_RESET_VALUE = 1e4


def check_reset_state(qpos: np.ndarray, qvel: np.ndarray, clip: MotionClip, clip_index: int, time: float) -> None:
    """Raise a ``ValueError`` when the reference state a reset starts from is not a usable pose.

    :param qpos: the reset's reference qpos; :param qvel: its qvel.
    :param clip: the episode's clip; :param clip_index: its index in the library.
    :param time: the clip time (s) the reset starts at.
    """
    largest = max(float(np.max(np.abs(qpos))), float(np.max(np.abs(qvel))))
    if not largest <= MAX_RESET_VALUE:  # also NaN
        name = clip.source or clip.motion_type
        raise ValueError(
            f"reset: clip {clip_index} ({name!r}) at t={time:.3f} s gives a state with values up to {largest:.3g} "
            f"(expected |qpos|, |qvel| <= {MAX_RESET_VALUE:g}); check the clip's units"
        )


def forced_clip_index(options: dict[str, Any] | None, num_clips: int) -> int | None:
    """Return the reset option ``clip_index`` (``None`` when not given) or raise a ValueError naming it.

    :param options: the ``options`` of ``reset``.
    :param num_clips: number of clips in the env's library.
    """
    forced = None if options is None else options.get("clip_index")
    if forced is None:
        return None
    if isinstance(forced, bool) or not isinstance(forced, numbers.Integral) or not 0 <= forced < num_clips:
        raise ValueError(f"options['clip_index']: expected an int in [0, {num_clips}), got {forced!r}")
    return int(forced)


def max_steps(time_limit: float | None, control_freq: float) -> int | None:
    """Return the control steps of ``time_limit`` seconds (``None``: no limit).

    :param time_limit: episode length (s) or ``None``.
    :param control_freq: control steps per second (Hz).
    """
    if time_limit is None:
        return None
    if isinstance(time_limit, bool) or not isinstance(time_limit, numbers.Real) or not time_limit > 0:
        raise ValueError(f"time_limit: expected positive seconds or None, got {time_limit!r}")
    return max(1, int(round(float(time_limit) * control_freq)))


def contact_bodies(allowed: str | Sequence[str], character: CharacterSpec | None = None) -> tuple[str, ...] | None:
    """The body names of ``allowed_contacts`` (``None``: every body), or a ValueError naming it.

    :param allowed: a preset of the character's ``contact_presets`` or body names.
    :param character: whose presets (``None``: the CMU humanoid's, :data:`~sb3_tempo.envs.layout.CONTACT_PRESETS`).
    """
    presets = CONTACT_PRESETS if character is None else character.contact_preset_map
    if isinstance(allowed, str):
        if allowed not in presets:
            raise ValueError(f"allowed_contacts: expected one of {sorted(presets)} or body names, got {allowed!r}")
        return presets[allowed]
    names = tuple(allowed)
    if not names or not all(isinstance(name, str) for name in names):
        raise ValueError(f"allowed_contacts: expected a preset or a non-empty tuple of body names, got {allowed!r}")
    return names


def non_negative(value: float, name: str) -> float:
    """Return ``value`` as a float if it is a real number >= 0, else raise a ValueError naming ``name``."""
    if isinstance(value, bool) or not isinstance(value, numbers.Real) or not value >= 0:
        raise ValueError(f"{name}: expected a non-negative number, got {value!r}")
    return float(value)


def positive(value: float, name: str) -> float:
    """Return ``value`` as a float if it is a real number > 0, else raise a ValueError naming ``name``."""
    if isinstance(value, bool) or not isinstance(value, numbers.Real) or not value > 0:
        raise ValueError(f"{name}: expected a positive number, got {value!r}")
    return float(value)


__all__ = [
    "MAX_PHYSICS_TIMESTEP",
    "MAX_RESET_VALUE",
    "check_reset_state",
    "checked_action",
    "contact_bodies",
    "control_schedule",
    "env_character",
    "forced_clip_index",
    "load_clip",
    "load_library",
    "max_steps",
    "non_negative",
    "positive",
]
