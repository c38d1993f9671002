"""Tempo-Match state files (``tempo.pt``): writing, reading, and SB3's checkpoint callback.

A file is a ``torch.save`` dict of plain values and tensors (``weights_only`` loading):
``format`` (:data:`CHECKPOINT_FORMAT`), ``config``, ``motion_type``, ``control_dt``,
``discriminator_config``, ``discriminator`` (state dict), ``optimizer``,
``disc_updates_done``, ``rng`` and, when saved with the buffer, ``replay_buffer``.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import TYPE_CHECKING, Any

import torch
from stable_baselines3.common.callbacks import CheckpointCallback

from sb3_tempo.discriminators import Discriminator
from sb3_tempo.discriminators.builder import canonical_discriminator_config, discriminator_from_config

from sb3_tempo.configs import TempoConfig
from sb3_tempo.training.trainer import DiscriminatorTrainer

if TYPE_CHECKING:
    from sb3_tempo.training.callback import TempoCallback

CHECKPOINT_FORMAT = "sb3_tempo.TempoCallback/1"


def state_file_path(path: str | os.PathLike) -> Path:
    """``path``, or ``path/tempo.pt`` when ``path`` is a folder."""
    path = Path(path)
    return path / "tempo.pt" if path.is_dir() else path


def write_tempo_file(path: str | os.PathLike, payload: dict[str, Any]) -> Path:
    """Write ``payload`` (with :data:`CHECKPOINT_FORMAT`) atomically: temporary file + ``os.replace``.

    :return: the file written.
    """
    path = state_file_path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    torch.save({"format": CHECKPOINT_FORMAT, **payload}, tmp)
    os.replace(tmp, path)
    return path


def load_tempo_file(path: str | os.PathLike) -> dict[str, Any]:
    """Read a :meth:`TempoCallback.save` file; errors name the file and what is wrong with it."""
    path = state_file_path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such Tempo-Match state file")
    try:
        payload = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:
        raise ValueError(f"{path}: not a Tempo-Match state file ({exc})") from exc
    if not isinstance(payload, dict) or payload.get("format") != CHECKPOINT_FORMAT:
        raise ValueError(f"{path}: not a Tempo-Match state file (expected format {CHECKPOINT_FORMAT!r})")
    return payload


def load_discriminator(path: str | os.PathLike) -> Discriminator:
    """Return the trained discriminator stored in a :meth:`TempoCallback.save` file (for evaluation,
    e.g. ``TempoRewardWrapper(env, discriminator=load_discriminator(path))``)."""
    payload = load_tempo_file(path)
    discriminator = discriminator_from_config(payload["discriminator_config"])
    discriminator.load_state_dict(payload["discriminator"])
    return discriminator.eval()


def check_same_discriminator(path: Path, payload: dict[str, Any], discriminator: Discriminator) -> None:
    """Raise a ``ValueError`` naming the differences when the file's discriminator is not built like ``discriminator``.

    Both configs are compared in today's form, so files written by older versions compare too.
    """
    saved = canonical_discriminator_config(payload["discriminator_config"])
    mine = canonical_discriminator_config(discriminator.config())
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
    save_buffer: bool = False,
) -> Path:
    """Write ``trainer``'s state with the run's configuration, motion and control step; return the file."""
    meta = {"config": config.to_dict(), "motion_type": motion_type, "control_dt": control_dt}
    return write_tempo_file(path, {**meta, **trainer.state_dict(save_buffer)})


def save_inference_state(
    path: str | os.PathLike, trainer: DiscriminatorTrainer, config: TempoConfig, motion_type: str, control_dt: float
) -> Path:
    """Write only what scoring needs (the discriminator's weights and input normalisers, the
    run's configuration, motion and control step: no optimiser, generator or buffer), marked
    ``inference_only``; :func:`load_discriminator` reads it, resuming refuses it. Return the file."""
    trainer.finish()
    meta = {"config": config.to_dict(), "motion_type": motion_type, "control_dt": control_dt, "inference_only": True}
    state = {
        "discriminator_config": trainer.discriminator.config(),
        "discriminator": trainer.discriminator.state_dict(),
        "disc_updates_done": trainer.updates_done,
    }
    return write_tempo_file(path, {**meta, **state})


def load_training_state(path: str | os.PathLike, trainer: DiscriminatorTrainer) -> None:
    """Restore a :func:`save_training_state` file into ``trainer`` after checking that its discriminator matches."""
    path = state_file_path(path)
    payload = load_tempo_file(path)
    if payload.get("inference_only"):
        raise ValueError(
            f"{path}: an inference-only file (saved with inference_only=True: no optimiser state); "
            "load_discriminator() scores with it, but training cannot resume from it"
        )
    check_same_discriminator(path, payload, trainer.discriminator)
    try:
        trainer.load_state_dict(payload)
    except ValueError as exc:
        raise ValueError(f"{path}: {exc}") from exc


class TempoCheckpointCallback(CheckpointCallback):
    """SB3's ``CheckpointCallback`` that also saves the Tempo-Match state beside each model.

    Writes ``<name_prefix>_tempo_<steps>_steps.pt`` next to ``<name_prefix>_<steps>_steps.zip``.
    Resume with ``TempoPPO.load(zip, env)``, ``TempoCallback(env).load(pt)`` and
    ``model.learn(..., reset_num_timesteps=False)``. Place it after the TempoCallback in a
    ``CallbackList``.

    :param tempo_callback: the :class:`TempoCallback` whose state to save.
    :param save_freq: save every this many calls of ``env.step()`` (as ``CheckpointCallback``).
    :param save_path: folder of the checkpoints.
    :param kwargs: forwarded to ``CheckpointCallback`` (``name_prefix``, ``save_vecnormalize``...).
    """

    def __init__(self, tempo_callback: "TempoCallback", save_freq: int, save_path: str, **kwargs: Any) -> None:
        super().__init__(save_freq, save_path, **kwargs)
        self.tempo_callback = tempo_callback

    def _on_step(self) -> bool:
        result = super()._on_step()
        if self.n_calls % self.save_freq == 0:
            path = self.tempo_callback.save(self._checkpoint_path("tempo_", extension="pt"))
            if self.verbose >= 2:
                print(f"Saving Tempo-Match state to {path}")
        return result
