"""The examples train each paper configuration and save model.zip + tempo.pt; the rl-zoo3 file resolves and trains."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path
from typing import Any

import gymnasium as gym
import pytest
import torch
from stable_baselines3 import PPO
from stable_baselines3.common.env_util import make_vec_env

from sb3_tempo.callback import load_tempo_file
from sb3_tempo.callback import TempoCallback
from sb3_tempo.ppo import TempoPPO

ROOT = Path(__file__).resolve().parent.parent
EXAMPLES = {
    "run0_baseline_amp": "run0",
    "run1_fixed30": "run1",
    "run2_weights_07_03": "run2",
    "run3_fixed60": "run3",
    "run4_adaptive": "run4",
}
ZOO_FILE = ROOT / "benchmarks" / "zoo" / "tempo_ppo.yml"

torch.set_num_threads(1)


def load_example(stem: str) -> Any:
    if str(ROOT / "examples") not in sys.path:  # as when run as `python examples/<stem>.py`
        sys.path.insert(0, str(ROOT / "examples"))
    spec = importlib.util.spec_from_file_location(f"example_{stem}", ROOT / "examples" / f"{stem}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_every_configuration_has_an_example_with_the_papers_defaults():
    assert sorted(p.stem for p in (ROOT / "examples").glob("run*.py")) == sorted(EXAMPLES)
    for stem, config in EXAMPLES.items():
        module = load_example(stem)
        assert module.CONFIG == config
        args = module.parse_args(module.__doc__, module.CONFIG, [])
        assert (args.motion, args.steps, args.n_envs, args.n_steps, args.disc_hidden) == ("run", 10_000, 1, 2048, None)
        assert str(args.out) == f"runs/{config}-run-seed0"


@pytest.mark.slow
@pytest.mark.parametrize("stem", list(EXAMPLES))
def test_example_trains_and_saves_model_and_discriminator(stem, tmp_path):
    module = load_example(stem)
    motion = {"run0_baseline_amp": "walk", "run2_weights_07_03": "jog"}.get(stem, "run")
    argv = ["--motion", motion, "--steps", "320", "--n-steps", "160", "--disc-hidden", "32", "--out", str(tmp_path), "--no-progress-bar"]
    if stem == "run4_adaptive":
        argv += ["--n-envs", "2", "--n-steps", "80"]  # make_vec_env with the wrapper class
    out = module.main(argv)
    assert out == tmp_path
    payload = load_tempo_file(tmp_path / "tempo.pt")
    assert payload["config"]["name"] == EXAMPLES[stem] and payload["motion_type"] == motion
    assert tuple(payload["discriminator_config"]["hidden_sizes"]) == (32,)
    assert payload["disc_updates_done"] > 0  # the second rollout passes the 300-frame warm start
    model = TempoPPO.load(tmp_path / "model.zip")
    assert model.num_timesteps == 320
    assert [group["lr"] for group in model.policy.optimizer.param_groups] == [2e-4, 1e-3]


def test_examples_progress_bar_needs_tqdm_and_rich(capsys, monkeypatch):
    load_example("run1_fixed30")
    common = sys.modules["_common"]  # examples/_common.py
    real_find_spec = importlib.util.find_spec
    assert common.progress_bar_available() == all(real_find_spec(n) is not None for n in ("tqdm", "rich"))
    monkeypatch.setattr(importlib.util, "find_spec", lambda name: None if name == "rich" else real_find_spec(name))
    capsys.readouterr()
    assert common.progress_bar_available() is False
    assert "no progress bar: pip install rich" in capsys.readouterr().out
    assert common.parse_args("x", "run1", []).progress_bar is False


# ---------------------------------------------------------------------- rl-zoo3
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
        assert callback is TempoCallback and callback_kwargs == {"log_interval": 100}
        assert (params["n_timesteps"], params["batch_size"], params["clip_range"], params["learning_rate"]) == (1e4, 32, 0.2, 2e-4)


@pytest.mark.slow
def test_zoo_style_training_builds_the_callback_from_the_models_env():
    # What rl_zoo3.train does with the file: wrapper inside make_vec_env, callbacks built without
    # an env, SB3's PPO with the remaining hyperparameters.
    params = dict(zoo_hyperparams()["sb3_tempo/CMUHumanoid-Run-v0"])
    (wrapper, wrapper_kwargs), = resolve_zoo_entries(params.pop("env_wrapper"))
    callbacks = [cls(**kwargs) for cls, kwargs in resolve_zoo_entries(params.pop("callback"))]
    for key in ("n_timesteps", "n_envs"):
        params.pop(key)
    params.update(n_steps=64, n_epochs=1)  # short, as -n / custom hyperparameters would make it
    env = make_vec_env("sb3_tempo/CMUHumanoid-Run-v0", n_envs=1, seed=0, wrapper_class=lambda e: wrapper(e, **wrapper_kwargs))
    model = PPO(env=env, seed=0, **params)
    callback = callbacks[0]
    model.learn(384, callback=callbacks)
    assert callback.config.name == "run4" and callback.motion_type == "run"
    assert tuple(callback.discriminator.windows) == (1, 30)  # run4 on run: the 30-frame global window
    assert callback.disc_updates_done > 0
    assert callback.history and callback.history[-1]["step"] % 100 == 0
