"""Tempo-Match state files (``tempo.pt``): writing, reading and verifying them.

A file is a ``torch.save`` dict of plain values and tensors (``weights_only`` loading):
``format`` (:data:`CHECKPOINT_FORMAT`), ``config``, ``motion_type``, ``control_dt``,
``discriminator_config``, ``discriminator`` (state dict), ``optimizer``,
``disc_updates_done``, ``rng``, ``replay_buffer`` (unless saved with ``save_buffer=False``) and
``checksum``: ``"sha256:<hex>"`` over a canonical serialisation of everything else
(:func:`payload_checksum`: keys sorted, each value tagged with its type, tensors as dtype,
shape and raw bytes). Loading recomputes it: a damaged file raises a ``ValueError`` naming it.
Files written before checksums existed (sb3-tempo 0.1 and this tree before #14) load with a
:class:`UncheckedStateFileWarning`; saving them again adds the checksum.

Every file is written atomically (:func:`sb3_tempo.io.atomic_write`). SB3 checkpoints that
carry these files are :mod:`sb3_tempo.training.checkpoint`'s.
"""

from __future__ import annotations

import dataclasses
import hashlib
import os
import warnings
from pathlib import Path
from typing import Any, Callable

import numpy as np
import torch

from sb3_tempo.configs import TempoConfig
from sb3_tempo.discriminators import Discriminator
from sb3_tempo.discriminators.builder import canonical_discriminator_config, discriminator_from_config
from sb3_tempo.io import atomic_write
from sb3_tempo.training.trainer import DiscriminatorTrainer

CHECKPOINT_FORMAT = "sb3_tempo.TempoCallback/1"
#: Keys a file for resuming training must hold (``replay_buffer`` and ``rng`` are optional).
TRAINING_KEYS = ("config", "motion_type", "control_dt", "discriminator_config", "discriminator", "optimizer")
#: Config fields that are labels, not settings: never compared on load.
LABEL_FIELDS = ("name",)


class UncheckedStateFileWarning(UserWarning):
    """A ``tempo.pt`` without a checksum (written before sb3-tempo had them) was loaded unverified."""


def state_file_path(path: str | os.PathLike) -> Path:
    """``path``, or ``path/tempo.pt`` when ``path`` is a folder."""
    path = Path(path)
    return path / "tempo.pt" if path.is_dir() else path


# ---------------------------------------------------------------------- integrity
def payload_checksum(payload: dict[str, Any]) -> str:
    """``"sha256:<hex>"`` of a canonical serialisation of ``payload`` (its ``checksum`` key left out).

    Dict keys are sorted (by type name, then ``repr``); every value is tagged with its type;
    tensors and arrays contribute dtype, shape and their raw bytes, so the digest does not
    depend on how ``torch.save`` laid the file out.

    :param payload: a state-file dict of plain values, tensors and arrays.
    """
    digest = hashlib.sha256()
    _feed(digest, {key: value for key, value in payload.items() if key != "checksum"})
    return "sha256:" + digest.hexdigest()


def _feed(digest: Any, value: Any) -> None:
    if isinstance(value, dict):
        digest.update(b"{%d" % len(value))
        for key in sorted(value, key=lambda k: (type(k).__name__, repr(k))):
            _feed(digest, key)
            _feed(digest, value[key])
        digest.update(b"}")
    elif isinstance(value, (list, tuple)):
        digest.update(b"[%d" % len(value) if isinstance(value, list) else b"(%d" % len(value))
        for item in value:
            _feed(digest, item)
    elif isinstance(value, torch.Tensor):
        tensor = value.detach().cpu().contiguous()
        digest.update(f"T{tensor.dtype}{tuple(tensor.shape)}:".encode())
        digest.update(tensor.reshape(-1).view(torch.uint8).numpy().tobytes())
    elif isinstance(value, np.ndarray):
        array = np.ascontiguousarray(value)
        digest.update(f"A{array.dtype.str}{array.shape}:".encode())
        digest.update(array.tobytes())
    elif value is None or isinstance(value, (bool, int, float, str, bytes, np.generic)):
        digest.update(f"{type(value).__name__}:{value!r};".encode())
    else:
        raise TypeError(f"payload_checksum: cannot serialise a {type(value).__name__}")


def one_line(exc: BaseException) -> str:
    text = str(exc).strip().splitlines()
    return f"{type(exc).__name__}: {text[0] if text else ''}".rstrip(": ")


def write_tempo_file(path: str | os.PathLike, payload: dict[str, Any]) -> Path:
    """Write ``payload`` (with :data:`CHECKPOINT_FORMAT` and its checksum) atomically; return the file."""
    path = state_file_path(path)
    payload = {"format": CHECKPOINT_FORMAT, **{key: value for key, value in payload.items() if key != "checksum"}}
    payload["checksum"] = payload_checksum(payload)
    return atomic_write(path, lambda tmp: torch.save(payload, tmp))


def load_tempo_file(path: str | os.PathLike) -> dict[str, Any]:
    """Read a :meth:`TempoCallback.save` file and verify its checksum; errors name the file and what is wrong.

    :raises FileNotFoundError: no such file.
    :raises ValueError: (one line) damaged, truncated, not a state file, or a checksum mismatch.
    """
    path = state_file_path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such Tempo-Match state file")
    try:
        payload = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:
        size = path.stat().st_size
        raise ValueError(
            f"{path}: not a Tempo-Match state file, or a damaged or truncated one ({size} bytes; {one_line(exc)})"
        ) from exc
    if not isinstance(payload, dict) or payload.get("format") != CHECKPOINT_FORMAT:
        raise ValueError(f"{path}: not a Tempo-Match state file (expected format {CHECKPOINT_FORMAT!r})")
    stored = payload.get("checksum")
    if stored is None:
        warnings.warn(
            f"{path}: no checksum (written before sb3-tempo verified state files); loaded unverified, save it again to add one",
            UncheckedStateFileWarning,
            stacklevel=2,
        )
    else:
        try:
            actual = payload_checksum(payload)
        except TypeError as exc:
            raise ValueError(f"{path}: damaged Tempo-Match state file ({exc})") from exc
        if actual != stored:
            raise ValueError(
                f"{path}: damaged Tempo-Match state file: checksum mismatch (stored {str(stored)[:19]}..., "
                f"computed {actual[:19]}...); use an earlier checkpoint"
            )
    return payload


def load_discriminator(path: str | os.PathLike) -> Discriminator:
    """Return the trained discriminator stored in a :meth:`TempoCallback.save` file (for evaluation,
    e.g. ``TempoRewardWrapper(env, discriminator=load_discriminator(path))``)."""
    path = state_file_path(path)
    payload = load_tempo_file(path)
    _require_keys(path, payload, ("discriminator_config", "discriminator"))
    discriminator = discriminator_from_config(payload["discriminator_config"])
    discriminator.load_state_dict(payload["discriminator"])
    return discriminator.eval()


def _require_keys(path: Path, payload: dict[str, Any], keys: tuple[str, ...]) -> None:
    missing = [key for key in keys if key not in payload]
    if missing:
        raise ValueError(f"{path}: incomplete Tempo-Match state file: missing {', '.join(missing)}")


def check_same_discriminator(path: Path, payload: dict[str, Any], discriminator: Discriminator, ignore: tuple[str, ...] = ()) -> None:
    """Raise a ``ValueError`` naming the differences when the file's discriminator is not built like ``discriminator``.

    Both configs are compared in today's form, so files written by older versions compare too.

    :param ignore: constructor arguments that may differ (``"weights"``: the level weights).
    """
    saved = {k: v for k, v in canonical_discriminator_config(payload["discriminator_config"]).items() if k not in ignore}
    mine = {k: v for k, v in canonical_discriminator_config(discriminator.config()).items() if k not in ignore}
    if saved != mine:
        keys = sorted(set(saved) | set(mine))
        diffs = ", ".join(f"{k}: file {saved.get(k)!r} vs this callback {mine.get(k)!r}" for k in keys if saved.get(k) != mine.get(k))
        raise ValueError(
            f"{path}: saved for discriminator windows/sizes that do not match ({diffs}); "
            f"the file's config is {payload['config'].get('name')!r} for motion {payload['motion_type']!r}"
        )


def save_training_state(
    path: str | os.PathLike,
    trainer: DiscriminatorTrainer,
    config: TempoConfig,
    motion_type: str,
    control_dt: float,
    save_buffer: bool = True,
) -> Path:
    """Write ``trainer``'s state with the run's configuration, motion and control step; return the file."""
    meta = {"config": config.to_dict(), "motion_type": motion_type, "control_dt": control_dt}
    return write_tempo_file(path, {**meta, **trainer.state_dict(save_buffer)})


#: The weight dtypes an inference-only file may store (:func:`save_inference_state`).
WEIGHT_DTYPES = {"float32": torch.float32, "float16": torch.float16, "bfloat16": torch.bfloat16}


def _weights_dtype(weights_dtype: str | torch.dtype | None) -> torch.dtype | None:
    if weights_dtype is None or isinstance(weights_dtype, torch.dtype) and weights_dtype in WEIGHT_DTYPES.values():
        return weights_dtype
    if isinstance(weights_dtype, str) and weights_dtype in WEIGHT_DTYPES:
        return WEIGHT_DTYPES[weights_dtype]
    raise ValueError(f"weights_dtype: expected None or one of {', '.join(WEIGHT_DTYPES)}, got {weights_dtype!r}")


def _inference_payload(
    meta: dict[str, Any],
    discriminator_config: dict[str, Any],
    state: dict[str, Any],
    updates_done: int,
    weights_dtype: torch.dtype | None,
    weights_of: Callable[[], Discriminator],
) -> dict[str, Any]:
    """``weights_of`` gives a discriminator of this layout, asked for only to cast (which entries are learned weights)."""
    if weights_dtype is not None:  # the learned weights only: normalisers and counters keep their precision
        names = {name for name, _ in weights_of().named_parameters()}
        state = {key: value.to(weights_dtype) if key in names and value.is_floating_point() else value for key, value in state.items()}
    return {
        **meta,
        "inference_only": True,
        "weights_dtype": None if weights_dtype is None else str(weights_dtype).removeprefix("torch."),
        "discriminator_config": discriminator_config,
        "discriminator": state,
        "disc_updates_done": updates_done,
    }


def save_inference_state(
    path: str | os.PathLike,
    trainer: DiscriminatorTrainer,
    config: TempoConfig,
    motion_type: str,
    control_dt: float,
    weights_dtype: str | torch.dtype | None = None,
) -> Path:
    """Write only what scoring needs (the discriminator's weights and input normalisers, the
    run's configuration, motion and control step: no optimiser, generator or buffer), marked
    ``inference_only``; :func:`load_discriminator` reads it, resuming refuses it. Return the file.

    :param weights_dtype: store the learned weights as ``"float16"`` or ``"bfloat16"`` (half
        the file; loading casts them back to the discriminator's float32); ``None`` keeps them as they are.
    """
    dtype = _weights_dtype(weights_dtype)
    trainer.finish()
    meta = {"config": config.to_dict(), "motion_type": motion_type, "control_dt": control_dt}
    disc = trainer.discriminator
    payload = _inference_payload(meta, disc.config(), disc.state_dict(), trainer.updates_done, dtype, lambda: disc)
    return write_tempo_file(path, payload)


def export_inference_file(source: str | os.PathLike, target: str | os.PathLike, weights_dtype: str | torch.dtype | None = None) -> Path:
    """Write an inference-only copy of a saved state file (training or inference) to ``target``:
    the discriminator and what scoring needs, without the optimiser and the replay buffer, e.g. to
    publish a run. ``source`` is read and verified first, and never changed. Return the file written.

    :param source: a :meth:`TempoCallback.save <sb3_tempo.training.TempoCallback.save>` file or a folder holding ``tempo.pt``.
    :param target: the file (or folder) to write; it may be ``source`` itself.
    :param weights_dtype: as for :func:`save_inference_state`.
    """
    dtype = _weights_dtype(weights_dtype)
    path = state_file_path(source)
    payload = load_tempo_file(path)
    _require_keys(path, payload, ("config", "motion_type", "control_dt", "discriminator_config", "discriminator"))
    meta = {key: payload[key] for key in ("config", "motion_type", "control_dt")}
    updates_done = int(payload.get("disc_updates_done", 0))
    config = payload["discriminator_config"]
    payload = _inference_payload(meta, config, payload["discriminator"], updates_done, dtype, lambda: discriminator_from_config(config))
    return write_tempo_file(target, payload)


def config_differences(saved: TempoConfig, mine: TempoConfig) -> dict[str, tuple[Any, Any]]:
    """``{field: (saved value, my value)}`` of the fields (labels aside) where two configurations differ."""
    a, b = saved.to_dict(), mine.to_dict()
    return {key: (a.get(key), b.get(key)) for key in sorted(set(a) | set(b)) if key not in LABEL_FIELDS and a.get(key) != b.get(key)}


def load_training_state(
    path: str | os.PathLike, trainer: DiscriminatorTrainer, use_file_config: bool = False, reweight_levels: bool = False
) -> TempoConfig:
    """Restore a :func:`save_training_state` file into ``trainer``; return the configuration now in effect.

    Everything is checked before anything changes (checksum, keys, discriminator, configuration,
    optimiser, generator, replay buffer): on any error the trainer is as it was.

    :param use_file_config: take the file's configuration (learning rate, batch size, capacity,
        warm start...) instead of refusing a file saved with different settings. The reward
        fields must still agree with the trainer's (they are the env wrappers').
    :param reweight_levels: train on under the trainer's level weights ``lambda_i`` (the same
        levels, windows and nets, combined with other weights) instead of refusing a file saved
        with other weights; the file's nets, optimiser and buffer are loaded as they are.
    :raises ValueError: one line naming the file and what does not fit.
    """
    from sb3_tempo.training.setup import REWARD_FIELDS

    path = state_file_path(path)
    payload = load_tempo_file(path)
    if payload.get("inference_only"):
        raise ValueError(
            f"{path}: an inference-only file (saved with inference_only=True: no optimiser state); "
            "load_discriminator() scores with it, but training cannot resume from it"
        )
    _require_keys(path, payload, TRAINING_KEYS)
    check_same_discriminator(path, payload, trainer.discriminator, ignore=("weights",) if reweight_levels else ())
    try:
        saved = TempoConfig.from_dict(payload["config"])
    except (ValueError, TypeError) as exc:
        raise ValueError(f"{path}: its configuration does not load ({one_line(exc)})") from exc
    if reweight_levels and saved.windows == trainer.config.windows:  # the levels differ in their weights alone
        saved = saved.replace(levels=trainer.config.levels)
    diffs = config_differences(saved, trainer.config)
    reward_diffs = {key: value for key, value in diffs.items() if key in REWARD_FIELDS}
    if diffs and not use_file_config:
        named = ", ".join(f"{key}: file {a!r} vs this callback {b!r}" for key, (a, b) in diffs.items())
        raise ValueError(
            f"{path}: saved with another configuration ({named}); build the callback with the file's config "
            "or pass use_file_config=True to train on with the file's settings"
        )
    if reward_diffs:
        named = ", ".join(f"{key}: file {a!r} vs the env's wrapper {b!r}" for key, (a, b) in reward_diffs.items())
        raise ValueError(f"{path}: the file's rewards are combined differently ({named}); wrap the env with the file's config")
    try:
        trainer.load_state_dict(payload, config=saved if use_file_config else None)
    except ValueError as exc:
        raise ValueError(f"{path}: {exc}") from exc
    return trainer.config
