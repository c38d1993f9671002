"""The SB3 model of a run folder: the folder's file names, its manifest, the note a model carries
on how it was trained, and the loader for TempoPPO, PPO and the other SB3 algorithms.

The lowest layer of run folders: :mod:`sb3_tempo.training` (which writes the note) and
:mod:`sb3_tempo.runs` (which saves and loads whole folders) both build on it.
"""

from __future__ import annotations

import dataclasses
import json
import os
from pathlib import Path
from typing import Any

MODEL_FILE = "model.zip"
TEMPO_FILE = "tempo.pt"
VECNORMALIZE_FILE = "vecnormalize.pkl"
MANIFEST_FILE = "run.json"
RUN_FORMAT = "sb3_tempo.run/1"
#: The model attribute (saved in ``model.zip``) that :func:`record_training_setup` writes.
TRAINING_SETUP_ATTRIBUTE = "sb3_tempo_training"


def record_training_setup(model: Any, config: Any = None, motion_type: str | None = None) -> dict[str, Any]:
    """Note on ``model`` (an attribute ``model.save`` keeps) whether its env normalises observations.

    :class:`~sb3_tempo.training.TempoCallback` calls it when learning starts, so every model
    trained with it (quick start, examples, rl-zoo3, ``sb3-tempo train``) carries the note.

    :param model: the SB3 algorithm.
    :param config: the run's :class:`~sb3_tempo.configs.TempoConfig` (its name is noted).
    :param motion_type: the reference motion.
    :return: the note.
    """
    normalizer = model.get_vec_normalize_env()
    setup = {
        "vecnormalize": bool(normalizer is not None and normalizer.norm_obs),
        "config": getattr(config, "name", None),
        "motion_type": motion_type,
    }
    setattr(model, TRAINING_SETUP_ATTRIBUTE, setup)
    return setup


def read_manifest(folder: str | os.PathLike) -> dict[str, Any]:
    """The ``run.json`` of a run folder, or ``{}`` when there is none (a model saved by hand)."""
    path = Path(folder) / MANIFEST_FILE
    if not path.is_file():
        return {}
    try:
        manifest = json.loads(path.read_text())
    except ValueError as exc:
        raise ValueError(f"{path}: not a run manifest ({exc})") from exc
    if not isinstance(manifest, dict):
        raise ValueError(f"{path}: not a run manifest (expected a JSON object)")
    return manifest


#: The control rate of a run that names none (the envs' default).
DEFAULT_CONTROL_FREQ = 30.0
#: The character of a run that names none (runs written before characters existed).
DEFAULT_CHARACTER = "cmu_humanoid"


@dataclasses.dataclass(frozen=True)
class TrainedMotion:
    """What a saved run trained on: its motion, control rate, character and env options.

    :param motion_type: the reference motion, or ``None`` when nothing saved names it.
    :param control_freq: the control rate (Hz).
    :param character: the character's name.
    :param env_kwargs: the :class:`~sb3_tempo.envs.HumanoidEnv` options ``run.json`` saved.
    """

    motion_type: str | None
    control_freq: float
    character: str
    env_kwargs: dict[str, Any]

    def make_env(self, motion: str | None = None, policy: Any = None, where: str | os.PathLike = "the run", **options: Any) -> Any:
        """The :class:`~sb3_tempo.envs.HumanoidEnv` the run trained on (its character, control rate
        and saved options), for ``motion``.

        :param motion: the clip (default: the one the run trained on).
        :param policy: a model whose observation shape the env must give (checked), or ``None``.
        :param where: what the errors name (the model file).
        :param options: env options that replace the saved ones (``random_start``, ``render_mode``, ...).
        """
        from sb3_tempo.envs import HumanoidEnv

        motion = motion or self.motion_type
        if motion is None:
            raise ValueError(f"--motion: no tempo.pt beside {where} to read the motion from; pass --motion walk|jog|run")
        saved = {key: value for key, value in self.env_kwargs.items() if key != "motion"}
        env = HumanoidEnv(motion, **{**saved, "character": self.character, "control_freq": self.control_freq, **options})
        expected = getattr(getattr(policy, "observation_space", None), "shape", None)
        if policy is not None and expected != env.observation_space.shape:
            env.close()
            raise ValueError(
                f"--model: the policy expects observations of shape {expected} but the {motion!r} env gives "
                f"{env.observation_space.shape}; was it trained on another env, or with another observe_phase or observe_stride_clock?"
            )
        return env


def trained_motion(tempo: dict[str, Any] | None, manifest: dict[str, Any]) -> TrainedMotion:
    """What a run trained on, from its ``tempo.pt`` contents and else its ``run.json`` (a policy
    folder exported without the discriminator keeps motion and control rate there).

    :param tempo: the loaded ``tempo.pt`` (:func:`sb3_tempo.training.load_tempo_file`), or ``None``.
    :param manifest: the run's ``run.json`` (:func:`read_manifest`).
    """
    tempo = tempo or {}
    env_kwargs = dict(manifest.get("env_kwargs") or {})
    motion_type = tempo.get("motion_type") or manifest.get("motion_type")
    control_dt = tempo.get("control_dt") or manifest.get("control_dt")
    character = env_kwargs.get("character") or (tempo.get("discriminator_config") or {}).get("character") or DEFAULT_CHARACTER
    return TrainedMotion(
        motion_type=str(motion_type) if motion_type else None,
        control_freq=1.0 / float(control_dt) if control_dt else DEFAULT_CONTROL_FREQ,
        character=str(character),
        env_kwargs=env_kwargs,
    )


def model_path_of(path: str | os.PathLike) -> Path:
    """``path`` if it is a model file, else ``path/model.zip`` (a run folder); the file must exist."""
    path = Path(path)
    model_path = path / MODEL_FILE if path.is_dir() else path
    if not model_path.is_file():
        raise FileNotFoundError(f"--model: {model_path}: no such model file")
    return model_path


def write_inference_model(source: str | os.PathLike, target: str | os.PathLike) -> None:
    """Copy the SB3 model zip ``source`` to ``target`` without its optimisers' running state.

    Each ``*optimizer.pth`` entry keeps its parameter groups (learning rates, betas and the
    parameters that SB3 checks on load) and drops the per-parameter state: Adam's two moment
    estimates, twice the size of the weights they follow. The copy loads, predicts and renders
    as the source does; training it further starts the optimisers' moments afresh.

    :param source: the model ``.zip`` (as ``model.save`` writes it).
    :param target: the file to write.
    """
    import io
    import zipfile

    import torch

    with zipfile.ZipFile(source) as archive, zipfile.ZipFile(target, "w") as copy:
        for entry in archive.infolist():
            data = archive.read(entry)
            if entry.filename.endswith("optimizer.pth"):
                state = torch.load(io.BytesIO(data), map_location="cpu", weights_only=True)
                buffer = io.BytesIO()
                torch.save({**state, "state": {}}, buffer)
                data = buffer.getvalue()
            copy.writestr(entry, data)


def load_model(model_path: str | os.PathLike, env: Any = None, device: str = "auto") -> Any:
    """Load a ``TempoPPO`` zip, or a plain SB3 ``PPO`` zip (e.g. from rl-zoo3), or the SB3 or
    sb3-contrib algorithm (``SAC``, ``TQC``, ``CrossQ``, ...) that the ``run.json`` beside it names.

    :param model_path: the ``.zip``.
    :param env: the env to attach (for further training), or ``None``.
    :param device: torch device.
    """
    from stable_baselines3 import PPO

    from sb3_tempo.ppo import TempoPPO

    path = model_path_of(model_path)
    algorithm = read_manifest(path.parent).get("algorithm")
    if algorithm not in (None, "TempoPPO", "PPO"):
        from sb3_tempo.algorithms import import_algorithm

        try:
            algorithm_class = import_algorithm(str(algorithm))
        except ValueError as error:
            raise ValueError(f"--model: {path.parent / MANIFEST_FILE}: algorithm: {error}") from None
        return algorithm_class.load(path, env=env, device=device)
    try:
        return TempoPPO.load(path, env=env, device=device)
    except Exception as tempo_error:  # a plain PPO zip has one optimizer param group
        try:
            return PPO.load(path, env=env, device=device)
        except Exception:
            raise ValueError(f"--model: {path}: not a TempoPPO/PPO model ({tempo_error})") from tempo_error


__all__ = [
    "DEFAULT_CHARACTER",
    "DEFAULT_CONTROL_FREQ",
    "MANIFEST_FILE",
    "MODEL_FILE",
    "RUN_FORMAT",
    "TEMPO_FILE",
    "TRAINING_SETUP_ATTRIBUTE",
    "TrainedMotion",
    "VECNORMALIZE_FILE",
    "load_model",
    "model_path_of",
    "read_manifest",
    "record_training_setup",
    "trained_motion",
    "write_inference_model",
]
