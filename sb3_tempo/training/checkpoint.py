"""Tempo-Match state files (``tempo.pt``): writing, reading, and checkpoints beside SB3's models.

A file is a ``torch.save`` dict of plain values and tensors (``weights_only`` loading):
``format`` (:data:`CHECKPOINT_FORMAT`), ``config``, ``motion_type``, ``control_dt``,
``discriminator_config``, ``discriminator`` (state dict), ``optimizer``,
``disc_updates_done``, ``rng``, ``replay_buffer`` (unless saved with ``save_buffer=False``) and
``checksum``: ``"sha256:<hex>"`` over a canonical serialisation of everything else
(:func:`payload_checksum`: keys sorted, each value tagged with its type, tensors as dtype,
shape and raw bytes). Loading recomputes it: a damaged file raises a ``ValueError`` naming it.
Files written before checksums existed (sb3-tempo 0.1 and this tree before #14) load with a
:class:`UncheckedStateFileWarning`; saving them again adds the checksum.

Every file is written atomically (:func:`sb3_tempo.io.atomic_write`). :class:`TempoCheckpointCallback`
writes complete checkpoints (model zip, ``tempo.pt``, VecNormalize statistics, then a small
manifest that marks the set complete), :func:`latest_checkpoint` finds the newest complete one and
:func:`resume_training` loads it.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import re
import warnings
from pathlib import Path
from typing import TYPE_CHECKING, Any, Callable

import numpy as np
import torch
from stable_baselines3.common.callbacks import CheckpointCallback

from sb3_tempo.discriminators import Discriminator
from sb3_tempo.discriminators.builder import canonical_discriminator_config, discriminator_from_config

from sb3_tempo.configs import TempoConfig
from sb3_tempo.io import atomic_open, atomic_write, remove_stale_temporaries
from sb3_tempo.training.trainer import DiscriminatorTrainer

if TYPE_CHECKING:
    from sb3_tempo.training.callback import TempoCallback

CHECKPOINT_FORMAT = "sb3_tempo.TempoCallback/1"
#: Format of the manifest that marks a :class:`TempoCheckpointCallback` checkpoint complete.
MANIFEST_FORMAT = "sb3_tempo.checkpoint/1"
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


def _one_line(exc: BaseException) -> str:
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
            f"{path}: not a Tempo-Match state file, or a damaged or truncated one ({size} bytes; {_one_line(exc)})"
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


def load_training_state(path: str | os.PathLike, trainer: DiscriminatorTrainer, use_file_config: bool = False) -> TempoConfig:
    """Restore a :func:`save_training_state` file into ``trainer``; return the configuration now in effect.

    Everything is checked before anything changes (checksum, keys, discriminator, configuration,
    optimiser, generator, replay buffer): on any error the trainer is as it was.

    :param use_file_config: take the file's configuration (learning rate, batch size, capacity,
        warm start...) instead of refusing a file saved with different settings. The reward
        fields must still agree with the trainer's (they are the env wrappers').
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
    check_same_discriminator(path, payload, trainer.discriminator)
    try:
        saved = TempoConfig.from_dict(payload["config"])
    except (ValueError, TypeError) as exc:
        raise ValueError(f"{path}: its configuration does not load ({_one_line(exc)})") from exc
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


# ---------------------------------------------------------------------- checkpoints
_KINDS = {"": "model", "tempo_": "tempo", "vecnormalize_": "vecnormalize", "replay_buffer_": "replay_buffer", "checkpoint_": "manifest"}
_NAME = re.compile(r"^(?P<prefix>.+?)_(?P<kind>tempo_|vecnormalize_|replay_buffer_|checkpoint_|)(?P<steps>\d+)_steps\.(?P<ext>zip|pt|pkl|json)$")


@dataclasses.dataclass(frozen=True)
class Checkpoint:
    """One complete checkpoint of a :class:`TempoCheckpointCallback` folder.

    :param steps: the model's ``num_timesteps`` when it was saved.
    :param model: the SB3 model zip.
    :param tempo: the ``tempo.pt`` state file.
    :param vecnormalize: the ``VecNormalize`` statistics, if the model's env had them.
    :param replay_buffer: the off-policy algorithm's replay buffer, if saved.
    :param manifest: the manifest marking it complete (``None`` for an older pair without one).
    :param algorithm: ``"module:Class"`` of the model, as the manifest records it.
    """

    steps: int
    model: Path
    tempo: Path
    vecnormalize: Path | None = None
    replay_buffer: Path | None = None
    manifest: Path | None = None
    algorithm: str | None = None

    @property
    def files(self) -> list[Path]:
        """Every file of the checkpoint (the manifest last)."""
        return [p for p in (self.model, self.replay_buffer, self.vecnormalize, self.tempo, self.manifest) if p is not None]


def _parse(path: Path) -> tuple[str, str, int] | None:
    match = _NAME.match(path.name)
    return None if match is None else (match["prefix"], _KINDS[match["kind"]], int(match["steps"]))


def list_checkpoints(folder: str | os.PathLike, name_prefix: str | None = None) -> list[Checkpoint]:
    """The complete checkpoints in ``folder``, newest first.

    Complete: a manifest whose files all exist with the sizes it lists. Folders written before
    manifests existed: a model zip and its ``tempo.pt`` with the same steps, both non-empty.

    :param folder: a :class:`TempoCheckpointCallback` ``save_path``.
    :param name_prefix: only this prefix (default: any).
    """
    folder = Path(folder)
    if not folder.is_dir():
        return []
    found: dict[tuple[str, int], dict[str, Path]] = {}
    for path in folder.iterdir():
        parsed = _parse(path)
        if parsed is not None and (name_prefix is None or parsed[0] == name_prefix):
            found.setdefault((parsed[0], parsed[2]), {})[parsed[1]] = path
    complete = []
    for (_, steps), files in found.items():
        if "manifest" in files:
            checkpoint = _read_manifest(files["manifest"])
        elif "model" in files and "tempo" in files and all(files[k].stat().st_size > 0 for k in ("model", "tempo")):
            checkpoint = Checkpoint(steps, files["model"], files["tempo"], files.get("vecnormalize"), files.get("replay_buffer"))
        else:
            checkpoint = None
        if checkpoint is not None:
            complete.append(checkpoint)
    return sorted(complete, key=lambda c: (c.steps, c.manifest is not None, str(c.model)), reverse=True)


def _read_manifest(path: Path) -> Checkpoint | None:
    """The checkpoint a manifest describes, or ``None`` when the manifest or a file it lists is missing or wrong."""
    try:
        manifest = json.loads(path.read_text())
        if manifest.get("format") != MANIFEST_FORMAT:
            return None
        sizes = manifest["sizes"]
        for name, size in sizes.items():
            if (path.parent / name).stat().st_size != size:
                return None
        file = lambda key: None if manifest.get(key) is None else path.parent / manifest[key]  # noqa: E731
        return Checkpoint(int(manifest["steps"]), file("model"), file("tempo"), file("vecnormalize"), file("replay_buffer"), path, manifest.get("algorithm"))
    except (OSError, ValueError, KeyError, TypeError, AttributeError):
        return None


def latest_checkpoint(folder: str | os.PathLike, name_prefix: str | None = None) -> Checkpoint | None:
    """The newest complete checkpoint in ``folder`` (see :func:`list_checkpoints`), or ``None``.

    :param folder: a :class:`TempoCheckpointCallback` ``save_path``.
    :param name_prefix: only this prefix (default: any).
    """
    checkpoints = list_checkpoints(folder, name_prefix)
    return checkpoints[0] if checkpoints else None


class TempoCheckpointCallback(CheckpointCallback):
    """SB3's ``CheckpointCallback`` writing complete, crash-safe checkpoints with the Tempo-Match state.

    Every ``save_freq`` calls of ``env.step()`` it writes, each file atomically (a temporary
    file beside it, fsync'ed, then renamed): ``<prefix>_<steps>_steps.zip`` (the model),
    ``<prefix>_replay_buffer_<steps>_steps.pkl`` (off-policy, if ``save_replay_buffer``),
    ``<prefix>_vecnormalize_<steps>_steps.pkl`` (if the model's env has ``VecNormalize`` and
    ``save_vecnormalize``), ``<prefix>_tempo_<steps>_steps.pt`` (the TempoCallback's state, with
    its replay buffer unless it was built with ``save_buffer=False``) and last
    ``<prefix>_checkpoint_<steps>_steps.json``, the manifest that makes the set complete. A
    run killed at any moment leaves the newest complete checkpoint intact:
    :func:`latest_checkpoint` finds it and :func:`resume_training` loads it. Place it after
    the TempoCallback in a ``CallbackList``.

    :param tempo_callback: the :class:`TempoCallback` whose state to save.
    :param save_freq: save every this many calls of ``env.step()`` (as ``CheckpointCallback``).
    :param save_path: folder of the checkpoints.
    :param name_prefix: file name prefix.
    :param save_replay_buffer: also save an off-policy algorithm's replay buffer.
    :param save_vecnormalize: also save the ``VecNormalize`` statistics when the env has them.
    :param keep_last: keep only the newest this many complete checkpoints (older ones and
        leftovers of interrupted saves are deleted); ``None`` keeps all.
    :param verbose: 2 prints each file saved.
    """

    def __init__(
        self,
        tempo_callback: "TempoCallback",
        save_freq: int,
        save_path: str | os.PathLike,
        name_prefix: str = "rl_model",
        save_replay_buffer: bool = False,
        save_vecnormalize: bool = True,
        keep_last: int | None = None,
        verbose: int = 0,
    ) -> None:
        if isinstance(save_freq, bool) or int(save_freq) != save_freq or save_freq < 1:
            raise ValueError(f"save_freq: expected a positive number of steps, got {save_freq!r}")
        if keep_last is not None and (isinstance(keep_last, bool) or int(keep_last) != keep_last or keep_last < 1):
            raise ValueError(f"keep_last: expected a positive number of checkpoints or None, got {keep_last!r}")
        super().__init__(int(save_freq), os.fspath(save_path), name_prefix, save_replay_buffer, save_vecnormalize, verbose)
        self.tempo_callback = tempo_callback
        self.keep_last = None if keep_last is None else int(keep_last)
        #: The last checkpoint written.
        self.last_checkpoint: Checkpoint | None = None

    def _init_callback(self) -> None:
        super()._init_callback()
        remove_stale_temporaries(self.save_path, prefix=self.name_prefix + "_")  # left by a killed run

    def _on_step(self) -> bool:
        if self.n_calls % self.save_freq == 0:
            self.save_checkpoint()
        return True

    def _write(self, path: str, write: Any) -> Path:
        atomic_write(path, write)
        if self.verbose >= 2:
            print(f"Saving checkpoint file {path}")
        return Path(path)

    def save_checkpoint(self) -> Checkpoint:
        """Write a complete checkpoint now (the manifest last) and prune; return it."""
        model = self._write(self._checkpoint_path(extension="zip"), self.model.save)
        replay = None
        if self.save_replay_buffer and getattr(self.model, "replay_buffer", None) is not None:
            replay = self._write(self._checkpoint_path("replay_buffer_", extension="pkl"), self.model.save_replay_buffer)
        normalizer = self.model.get_vec_normalize_env()
        stats = None
        if self.save_vecnormalize and normalizer is not None:
            stats = self._write(self._checkpoint_path("vecnormalize_", extension="pkl"), normalizer.save)
        tempo = Path(self._checkpoint_path("tempo_", extension="pt"))
        self.tempo_callback.save(tempo)
        files = [p for p in (model, replay, stats, tempo) if p is not None]
        algorithm = f"{type(self.model).__module__}:{type(self.model).__qualname__}"
        manifest = {
            "format": MANIFEST_FORMAT,
            "steps": int(self.num_timesteps),
            "model": model.name,
            "tempo": tempo.name,
            "vecnormalize": None if stats is None else stats.name,
            "replay_buffer": None if replay is None else replay.name,
            "algorithm": algorithm,
            "sizes": {p.name: p.stat().st_size for p in files},
        }
        manifest_path = Path(self._checkpoint_path("checkpoint_", extension="json"))
        with atomic_open(manifest_path, "w", encoding="utf-8") as handle:
            json.dump(manifest, handle, indent=1)
        self.last_checkpoint = Checkpoint(int(self.num_timesteps), model, tempo, stats, replay, manifest_path, algorithm)
        if self.keep_last is not None:
            self.prune()
        return self.last_checkpoint

    def prune(self) -> list[Path]:
        """Delete all but the newest ``keep_last`` complete checkpoints, and leftovers of interrupted
        saves older than the newest; return the files deleted (manifests before their files)."""
        checkpoints = list_checkpoints(self.save_path, self.name_prefix)
        if not checkpoints:
            return []
        kept = checkpoints[: self.keep_last]
        keep = {p for c in kept for p in c.files}
        newest = checkpoints[0].steps
        doomed = []
        for path in Path(self.save_path).iterdir():
            parsed = _parse(path)
            if parsed is not None and parsed[0] == self.name_prefix and parsed[2] < newest and path not in keep:
                doomed.append(path)
        doomed.sort(key=lambda p: _parse(p)[1] != "manifest")  # a checkpoint stops being complete first
        for path in doomed:
            try:
                path.unlink()
            except FileNotFoundError:
                pass
        return doomed


@dataclasses.dataclass
class ResumedTraining:
    """What :func:`resume_training` loaded.

    :param model: the SB3 model, attached to ``env``.
    :param callback: the :class:`TempoCallback`, with the checkpoint's state.
    :param env: the VecEnv the model trains on (wrapped in the saved ``VecNormalize``, if any).
    :param checkpoint: the checkpoint loaded.
    """

    model: Any
    callback: "TempoCallback"
    env: Any
    checkpoint: Checkpoint

    @property
    def steps(self) -> int:
        """Steps already trained (the model's ``num_timesteps``)."""
        return int(self.model.num_timesteps)


def _import_algorithm(spec: str | None) -> Any:
    if not spec or ":" not in spec:
        return None
    import importlib

    module, _, name = spec.partition(":")
    try:
        value: Any = importlib.import_module(module)
        for part in name.split("."):
            value = getattr(value, part)
        return value
    except (ImportError, AttributeError):
        return None


def resume_training(
    folder: str | os.PathLike,
    env: Any,
    algorithm: Any = None,
    name_prefix: str | None = None,
    device: str = "auto",
    use_file_config: bool = False,
    fall_back: bool = True,
    **callback_kwargs: Any,
) -> ResumedTraining:
    """Load the newest complete checkpoint of a :class:`TempoCheckpointCallback` folder to train on.

    Carry on with ``r.model.learn(remaining, callback=CallbackList([r.callback,
    TempoCheckpointCallback(r.callback, ...)]), reset_num_timesteps=False)``.

    :param folder: the checkpoints' ``save_path``.
    :param env: a VecEnv (or env) of ``TempoRewardWrapper`` envs, as in training; when the
        checkpoint has ``VecNormalize`` statistics, they wrap it (replacing a ``VecNormalize`` it has).
    :param algorithm: the SB3 class to load the zip with (default: the one the manifest names,
        else ``TempoPPO``/``PPO``).
    :param name_prefix: only checkpoints of this prefix.
    :param device: torch device of the model.
    :param use_file_config: passed to :meth:`TempoCallback.load`.
    :param fall_back: if the newest checkpoint does not load (a damaged file), warn and try the next.
    :param callback_kwargs: for the new :class:`TempoCallback` (``device``, ``discriminator_updates``...).
    :raises FileNotFoundError: no complete checkpoint in ``folder``.
    """
    from stable_baselines3.common.vec_env import DummyVecEnv, VecEnv, VecNormalize

    from sb3_tempo.training.callback import TempoCallback

    checkpoints = list_checkpoints(folder, name_prefix)
    if not checkpoints:
        raise FileNotFoundError(f"{folder}: no complete checkpoint (model zip, tempo.pt and manifest) to resume from")
    venv = env if isinstance(env, VecEnv) else DummyVecEnv([lambda: env])
    errors = []
    for checkpoint in checkpoints if fall_back else checkpoints[:1]:
        try:
            return _resume_from(checkpoint, venv, algorithm, device, use_file_config, callback_kwargs, VecNormalize, TempoCallback)
        except ValueError as exc:
            errors.append(f"{checkpoint.steps} steps: {exc}")
            if fall_back and checkpoint is not checkpoints[-1]:
                warnings.warn(f"{checkpoint.model}: does not load ({exc}); trying the previous checkpoint", stacklevel=2)
    raise ValueError(f"{folder}: no checkpoint loads ({'; '.join(errors)})")


def _resume_from(
    checkpoint: Checkpoint, venv: Any, algorithm: Any, device: str, use_file_config: bool, callback_kwargs: dict[str, Any], vec_normalize: Any, tempo_class: Any
) -> ResumedTraining:
    from sb3_tempo.runs import load_model

    callback = tempo_class(venv, **callback_kwargs)
    callback.load(checkpoint.tempo, use_file_config=use_file_config)  # checks first: nothing else is loaded if it fails
    if checkpoint.vecnormalize is not None:
        base = venv.venv if isinstance(venv, vec_normalize) else venv  # the saved statistics replace these
        try:
            venv = vec_normalize.load(str(checkpoint.vecnormalize), base)
        except Exception as exc:
            raise ValueError(f"{checkpoint.vecnormalize}: VecNormalize statistics do not load ({_one_line(exc)})") from exc
    cls = algorithm or _import_algorithm(checkpoint.algorithm)
    try:
        model = cls.load(checkpoint.model, env=venv, device=device) if cls is not None else load_model(checkpoint.model, env=venv, device=device)
    except Exception as exc:
        raise ValueError(f"{checkpoint.model}: the model does not load ({_one_line(exc)})") from exc
    if checkpoint.replay_buffer is not None and hasattr(model, "load_replay_buffer"):
        model.load_replay_buffer(checkpoint.replay_buffer)
    return ResumedTraining(model, callback, venv, checkpoint)
