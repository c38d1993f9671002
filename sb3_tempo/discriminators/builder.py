"""Builders: turn a :class:`~sb3_tempo.configs.TempoConfig` (plain data), clips and a control rate into objects.

Symbolic windows are resolved per clip here: ``"adaptive"`` by the clip's motion type
(:data:`~sb3_tempo.configs.ADAPTIVE_WINDOWS`), ``"auto"`` from its measured cycle
(:func:`sb3_tempo.motion.periodicity.auto_window`). When the clips of a library get different
windows, the discriminator routes each window to the net of its clip.
"""

from __future__ import annotations

from typing import Any, Sequence

from sb3_tempo.character import CharacterSpec, get_character
from sb3_tempo.configs import TempoConfig, get_config, window_for_motion
from sb3_tempo.discriminators.hierarchy import TempoDiscriminator
from sb3_tempo.motion import MotionClip, MotionLibrary

Clips = MotionClip | MotionLibrary | Sequence[MotionClip]


def _clip_list(clips: Clips) -> list[MotionClip]:
    if isinstance(clips, MotionClip):
        return [clips]
    if isinstance(clips, MotionLibrary):
        return list(clips.clips)
    clips = list(clips)
    if not clips:
        raise ValueError("clips: expected at least one clip")
    return clips


def level_windows(config: TempoConfig | str, clip: MotionClip, control_freq: float = 30.0) -> list[int]:
    """Every level's window in frames for ``clip`` (symbolic windows resolved).

    :param config: the configuration (or its name).
    :param clip: the reference clip (its motion type, or its cycle for ``"auto"``).
    :param control_freq: the rate the discriminator sees frames at (Hz).
    """
    config = get_config(config)
    windows = []
    for level in config.levels:
        if level.window == "adaptive":
            try:
                windows.append(window_for_motion(clip.motion_type))
            except ValueError as exc:
                raise ValueError(f"{config.name} (window='adaptive'): {exc}") from None
        elif level.window == "auto":
            from sb3_tempo.motion.periodicity import auto_window  # measuring a cycle needs the motion layer

            windows.append(auto_window(clip, control_freq=control_freq, cycles=config.auto_cycles))
        else:
            windows.append(int(level.window))
    if any(b <= a for a, b in zip(windows, windows[1:])):
        raise ValueError(
            f"{config.name}: levels: the windows for clip {clip.source or clip.motion_type!r} are {windows}; "
            "expected strictly increasing windows"
        )
    return windows


def clip_windows(config: TempoConfig | str, clips: Clips, control_freq: float = 30.0) -> list[int]:
    """Frames of history each clip's windows need (its largest level window), in library order."""
    return [max(level_windows(config, clip, control_freq)) for clip in _clip_list(clips)]


def build_discriminator(
    config: TempoConfig | str,
    clips: Clips,
    control_freq: float = 30.0,
    character: str | CharacterSpec | None = None,
) -> TempoDiscriminator:
    """Return a fresh (untrained) discriminator for ``config`` judging ``clips`` (library order).

    A level whose window is the same for every clip has one net; one whose window differs by
    clip has a net per distinct window, each judging its clips' windows.

    :param config: the configuration (or its name, :func:`~sb3_tempo.configs.get_config`).
    :param clips: the reference clip(s) or a :class:`~sb3_tempo.motion.MotionLibrary`.
    :param control_freq: the control rate (Hz) at which the discriminator sees frames.
    :param character: the character whose states are judged (default the CMU humanoid).
    """
    config = get_config(config)
    per_clip = [level_windows(config, clip, control_freq) for clip in _clip_list(clips)]
    windows: list[Any] = []
    for level in range(len(config.levels)):
        entries = [resolved[level] for resolved in per_clip]
        windows.append(entries[0] if len(set(entries)) == 1 else entries)
    return TempoDiscriminator(
        windows=windows,
        weights=config.weights,
        hidden_sizes=config.hidden_sizes,
        grad_penalty=config.grad_penalty,
        logit_reg=config.logit_reg,
        weight_decay=config.weight_decay,
        weighting=config.weighting,
        weight_temperature=config.weight_temperature,
        weight_floor=config.weight_floor,
        weight_momentum=config.weight_momentum,
        objective=config.objective,
        character=get_character(character),
    )


def canonical_discriminator_config(config: dict[str, Any]) -> dict[str, Any]:
    """A discriminator ``config()`` dict in today's form (0.1 files lack keys or are ``"multiclip"``),
    without building nets: compare two of these to see whether a file fits a discriminator."""
    values = dict(config)
    if values.pop("kind", None) == "multiclip":
        values["windows"] = [1, list(values.pop("clip_windows"))]
    defaults = {
        "weights": [0.5, 0.5],
        "hidden_sizes": [1024, 1024],
        "grad_penalty": 0.0,
        "logit_reg": 0.0,
        "weight_decay": 0.0,
        "weighting": "fixed",
        "weight_temperature": 0.25,
        "weight_floor": 0.05,
        "weight_momentum": 0.9,
        "objective": "bce",
        "character": get_character(None).name,
    }
    out = {**defaults, **values}
    out["windows"] = [w if isinstance(w, int) else list(w) for w in out.get("windows", [1, 30])]
    for key in ("weights", "hidden_sizes"):
        out[key] = list(out[key])
    return out


def discriminator_from_config(config: dict[str, Any]) -> TempoDiscriminator:
    """Rebuild an untrained twin from a discriminator's ``config()`` (also 0.1 files' dicts)."""
    return TempoDiscriminator(**canonical_discriminator_config(config))
