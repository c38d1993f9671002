"""Checkpoints beside SB3's models: :class:`TempoCheckpointCallback` writes complete sets (model
zip, ``tempo.pt``, VecNormalize statistics, then a small manifest that marks the set complete),
:func:`latest_checkpoint` finds the newest complete one and :func:`resume_training` loads it.

The ``tempo.pt`` format itself is :mod:`sb3_tempo.training.state_file`'s; its public names are
importable from here too.
"""

from __future__ import annotations

import dataclasses
import json
import os
import re
import warnings
from pathlib import Path
from typing import Any

from stable_baselines3.common.callbacks import CheckpointCallback
from stable_baselines3.common.vec_env import DummyVecEnv, VecEnv, VecNormalize

from sb3_tempo.io import atomic_open, atomic_write, remove_stale_temporaries
from sb3_tempo.model_io import load_model
from sb3_tempo.training.callback import TempoCallback
from sb3_tempo.training.state_file import (  # noqa: F401  (re-exported: the state file's public names)
    CHECKPOINT_FORMAT,
    UncheckedStateFileWarning,
    export_inference_file,
    load_discriminator,
    load_tempo_file,
    one_line,
    payload_checksum,
)

#: Format of the manifest that marks a :class:`TempoCheckpointCallback` checkpoint complete.
MANIFEST_FORMAT = "sb3_tempo.checkpoint/1"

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
        tempo_callback: TempoCallback,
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
    callback: TempoCallback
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
    reweight_levels: bool = False,
    fall_back: bool = True,
    callback_class: type | None = None,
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
    :param reweight_levels: passed to :meth:`TempoCallback.load`: go on under the level weights of
        the callback that ``callback_kwargs`` build (``config=``), e.g. to fork a run.
    :param fall_back: if the newest checkpoint does not load (a damaged file), warn and try the next.
    :param callback_class: the :class:`TempoCallback` subclass to rebuild (default: ``TempoCallback``).
    :param callback_kwargs: for the new :class:`TempoCallback` (``device``, ``discriminator_updates``...).
    :raises FileNotFoundError: no complete checkpoint in ``folder``.
    """
    checkpoints = list_checkpoints(folder, name_prefix)
    if not checkpoints:
        raise FileNotFoundError(f"{folder}: no complete checkpoint (model zip, tempo.pt and manifest) to resume from")
    venv = env if isinstance(env, VecEnv) else DummyVecEnv([lambda: env])
    errors = []
    loading = {"use_file_config": use_file_config, "reweight_levels": reweight_levels}
    for checkpoint in checkpoints if fall_back else checkpoints[:1]:
        try:
            return _resume_from(checkpoint, venv, algorithm, device, loading, callback_kwargs, callback_class or TempoCallback)
        except ValueError as exc:
            errors.append(f"{checkpoint.steps} steps: {exc}")
            if fall_back and checkpoint is not checkpoints[-1]:
                warnings.warn(f"{checkpoint.model}: does not load ({exc}); trying the previous checkpoint", stacklevel=2)
    raise ValueError(f"{folder}: no checkpoint loads ({'; '.join(errors)})")


def _resume_from(
    checkpoint: Checkpoint, venv: Any, algorithm: Any, device: str, loading: dict[str, bool], callback_kwargs: dict[str, Any], callback_class: type
) -> ResumedTraining:
    callback = callback_class(venv, **callback_kwargs)
    callback.load(checkpoint.tempo, **loading)  # checks first: nothing else is loaded if it fails
    if checkpoint.vecnormalize is not None:
        base = venv.venv if isinstance(venv, VecNormalize) else venv  # the saved statistics replace these
        try:
            venv = VecNormalize.load(str(checkpoint.vecnormalize), base)
        except Exception as exc:
            raise ValueError(f"{checkpoint.vecnormalize}: VecNormalize statistics do not load ({one_line(exc)})") from exc
    cls = algorithm or _import_algorithm(checkpoint.algorithm)
    try:
        model = cls.load(checkpoint.model, env=venv, device=device) if cls is not None else load_model(checkpoint.model, env=venv, device=device)
    except Exception as exc:
        raise ValueError(f"{checkpoint.model}: the model does not load ({one_line(exc)})") from exc
    if checkpoint.replay_buffer is not None and hasattr(model, "load_replay_buffer"):
        try:
            model.load_replay_buffer(checkpoint.replay_buffer)
        except Exception as exc:  # a damaged pickle raises anything from EOFError to UnpicklingError
            raise ValueError(f"{checkpoint.replay_buffer}: the replay buffer does not load ({one_line(exc)})") from exc
    return ResumedTraining(model, callback, venv, checkpoint)
