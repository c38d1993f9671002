"""benchmarks/zoo/tempo_ppo.yml: its entries resolve, and training as rl-zoo3 does it (callbacks
built without an env, inside an ExperimentManager) builds the callback from the model's env and
saves tempo.pt beside the zoo's model."""

from __future__ import annotations

import importlib
from typing import Any

import gymnasium as gym
import pytest
import torch
from stable_baselines3 import PPO
from stable_baselines3.common.env_util import make_vec_env

from helpers import REPO_ROOT
from sb3_tempo.training import TempoCallback, load_tempo_file
from sb3_tempo.zoo import ZooTempoCallback

ZOO_FILE = REPO_ROOT / "benchmarks" / "zoo" / "tempo_ppo.yml"


def zoo_hyperparams() -> dict[str, Any]:
    yaml = pytest.importorskip("yaml")  # rl-zoo3's own dependency, not one of sb3-tempo's
    return yaml.safe_load(ZOO_FILE.read_text())


def resolve_zoo_entries(entries: Any) -> list[tuple[type, dict[str, Any]]]:
    """rl-zoo3's parsing of ``env_wrapper``/``callback``: a name or a list of names / one-key {name: kwargs} dicts."""
    entries = entries if isinstance(entries, list) else [entries]
    resolved = []
    for entry in entries:
        name, kwargs = next(iter(entry.items())) if isinstance(entry, dict) else (entry, {})
        assert not isinstance(entry, dict) or len(entry) == 1
        module, _, attribute = name.rpartition(".")
        resolved.append((getattr(importlib.import_module(module), attribute), kwargs or {}))
    return resolved


def test_zoo_file_resolves_for_every_motion():
    hyperparams = zoo_hyperparams()
    assert set(hyperparams) == {"sb3_tempo/CMUHumanoid-Walk-v0", "sb3_tempo/CMUHumanoid-Jog-v0", "sb3_tempo/CMUHumanoid-Run-v0"}
    for env_id, params in hyperparams.items():
        assert env_id in gym.registry
        (wrapper, wrapper_kwargs), = resolve_zoo_entries(params["env_wrapper"])
        (callback, callback_kwargs), = resolve_zoo_entries(params["callback"])
        assert wrapper.__name__ == "TempoRewardWrapper" and wrapper_kwargs == {"config": "run4"}
        assert callback is ZooTempoCallback and issubclass(callback, TempoCallback) and callback_kwargs == {"log_interval": 100}
        assert (params["n_timesteps"], params["batch_size"], params["clip_range"], params["learning_rate"]) == (1e4, 32, 0.2, 2e-4)
        assert params["n_steps"] == 2048  # the paper's, as everywhere else


class ExperimentManager:
    """Stands in for rl_zoo3's: the callback finds ``save_path`` on the call stack."""

    def __init__(self, save_path: str) -> None:
        self.save_path = save_path

    def learn(self, model, total: int, callbacks) -> None:
        model.learn(total, callback=callbacks)


@pytest.mark.slow
def test_zoo_style_training_builds_the_callback_from_the_models_env(tmp_path):
    # What rl_zoo3.train does with the file: wrapper inside make_vec_env, callbacks built without
    # an env, SB3's PPO with the remaining hyperparameters.
    torch.set_num_threads(1)
    params = dict(zoo_hyperparams()["sb3_tempo/CMUHumanoid-Run-v0"])
    (wrapper, wrapper_kwargs), = resolve_zoo_entries(params.pop("env_wrapper"))
    callbacks = [cls(**kwargs) for cls, kwargs in resolve_zoo_entries(params.pop("callback"))]
    for key in ("n_timesteps", "n_envs"):
        params.pop(key)
    params.update(n_steps=64, n_epochs=1)  # short, as -n / custom hyperparameters would make it
    env = make_vec_env("sb3_tempo/CMUHumanoid-Run-v0", n_envs=1, seed=0, wrapper_class=lambda e: wrapper(e, **wrapper_kwargs))
    model = PPO(env=env, seed=0, **params)
    callback = callbacks[0]
    ExperimentManager(str(tmp_path)).learn(model, 384, callbacks)
    assert callback.config.name == "run4" and callback.motion_type == "run"
    assert callback.discriminator.config()["windows"] == [1, 30]  # run4 on run: the 30-frame global window
    assert callback.batched and callback.disc_updates_done > 0
    assert callback.history and callback.history[-1]["step"] % 100 == 0
    assert callback.saved_to == tmp_path / "tempo.pt" and load_tempo_file(tmp_path / "tempo.pt")["motion_type"] == "run"
