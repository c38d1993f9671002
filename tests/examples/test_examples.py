"""examples/train.py trains any configuration and saves model.zip + tempo.pt; the five per-run
scripts are train.py with the configuration fixed."""

from __future__ import annotations

import importlib.util
import runpy
import sys
from pathlib import Path
from types import ModuleType

import pytest
import torch

from sb3_tempo.configs import ALL_CONFIGS, PAPER_PPO
from sb3_tempo.ppo import TempoPPO
from sb3_tempo.training import load_tempo_file

EXAMPLES_DIR = Path(__file__).resolve().parents[2] / "examples"
RUN_SCRIPTS = {
    "run0_baseline_amp": "run0",
    "run1_fixed30": "run1",
    "run2_weights_07_03": "run2",
    "run3_fixed60": "run3",
    "run4_adaptive": "run4",
}


@pytest.fixture(scope="module")
def train_script() -> ModuleType:
    """examples/train.py, imported as the per-run scripts import it (``from train import main``)."""
    sys.path.insert(0, str(EXAMPLES_DIR))
    try:
        spec = importlib.util.spec_from_file_location("train", EXAMPLES_DIR / "train.py")
        module = importlib.util.module_from_spec(spec)
        sys.modules["train"] = module
        spec.loader.exec_module(module)
        yield module
    finally:
        sys.path.remove(str(EXAMPLES_DIR))
        sys.modules.pop("train", None)


def test_flags_default_to_the_papers_settings(train_script):
    args = train_script.parse_args([])
    assert (args.config, args.motion, args.steps, args.n_envs, args.n_steps, args.disc_hidden) == ("run4", "run", PAPER_PPO.total_timesteps, 1, 2048, None)
    assert str(args.out) == "runs/run4-run-seed0"
    for name in ALL_CONFIGS:
        assert train_script.parse_args(["--config", name, "--seed", "2"]).out == Path(f"runs/{name}-run-seed2")
    with pytest.raises(SystemExit):
        train_script.parse_args(["--config", "run9"])


def test_each_run_script_is_train_with_its_configuration(train_script, monkeypatch):
    assert sorted(p.stem for p in EXAMPLES_DIR.glob("run*.py")) == sorted(RUN_SCRIPTS)
    calls = []
    monkeypatch.setattr(train_script, "main", lambda argv=None, config=None, description=None: calls.append(config))
    for stem, config in RUN_SCRIPTS.items():
        namespace = runpy.run_path(str(EXAMPLES_DIR / f"{stem}.py"), run_name="__main__")
        assert namespace["CONFIG"] == config
    assert calls == list(RUN_SCRIPTS.values())


@pytest.mark.slow
@pytest.mark.parametrize("config, motion, extra", [("run0", "walk", []), ("run4", "run", ["--n-envs", "2", "--n-steps", "80"])])
def test_train_trains_and_saves_model_and_discriminator(train_script, tmp_path, config, motion, extra):
    torch.set_num_threads(1)
    argv = ["--config", config, "--motion", motion, "--steps", "320", "--n-steps", "160", "--disc-hidden", "32", "--out", str(tmp_path), "--no-progress-bar", *extra]
    assert train_script.main(argv) == tmp_path
    payload = load_tempo_file(tmp_path / "tempo.pt")
    assert payload["config"]["name"] == config and payload["motion_type"] == motion
    assert payload["discriminator_config"]["hidden_sizes"] == [32]
    assert payload["disc_updates_done"] > 0  # the second rollout passes the 300-frame warm start
    assert (tmp_path / "run.json").is_file()  # save_run: the whole run folder
    model = TempoPPO.load(tmp_path / "model.zip")
    assert model.num_timesteps == 320
    assert [group["lr"] for group in model.policy.optimizer.param_groups] == [PAPER_PPO.actor_lr, PAPER_PPO.critic_lr]


def test_progress_bar_needs_tqdm_and_rich(train_script, capsys, monkeypatch):
    real_find_spec = importlib.util.find_spec
    assert train_script.progress_bar_available() == all(real_find_spec(n) is not None for n in ("tqdm", "rich"))
    monkeypatch.setattr(importlib.util, "find_spec", lambda name: None if name == "rich" else real_find_spec(name))
    capsys.readouterr()
    assert train_script.progress_bar_available() is False
    assert "no progress bar: pip install rich" in capsys.readouterr().out
    assert train_script.parse_args([]).progress_bar is False


def test_recipe_flag_takes_the_recipes_settings(train_script):
    args = train_script.parse_args(["--recipe", "practical"])
    assert (args.n_envs, args.n_steps, args.subproc) == (16, 128, False)  # 16 envs batched in the training process
    assert train_script.parse_args(["--recipe", "practical", "--n-steps", "64", "--n-envs", "1"]).n_steps == 64
