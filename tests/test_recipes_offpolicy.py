"""The off-policy recipe (``sac``): its settings are one owner for ``sb3-tempo train``,
``examples/train.py`` and ``benchmarks/efficacy.py``; its run folder resumes with the replay buffer."""

from __future__ import annotations

import dataclasses
import hashlib
import json
from pathlib import Path

import pytest
import torch

from helpers import REPO_ROOT, load_benchmark
from sb3_tempo.cli import CHECKPOINT_FOLDER, RECIPE_NAMES, main
from sb3_tempo.recipes import PRACTICAL, RECIPES, OffPolicySettings, get_recipe

#: Tiny nets and a short warm-up: a few hundred steps exercise every part of the recipe's wiring.
TINY = ["--set", "learning_starts=50", "--set", "buffer_size=2000", "--set", "batch_size=16", "--set", "net_arch=[16]"]


def tiny_train(out: Path, steps: int, *extra: str, recipe: str = "sac") -> int:
    argv = ["train", "--recipe", recipe, "--config", "run4", "--motion", "walk", "--steps", str(steps), "--disc-hidden", "16",
            "--progress-every", "0", "--threads", "1", "-o", str(out), *TINY, *extra]  # fmt: skip
    return main(argv)


def digests(folder: Path) -> dict[str, str]:
    return {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted(folder.iterdir())}


def test_sac_recipe_holds_rl_zoo3s_humanoid_settings_on_the_practical_env():
    sac = get_recipe("SAC")
    assert sac.ppo is None and sac.algorithm is sac.off_policy and sac.algorithm.algorithm == "stable_baselines3:SAC"
    assert sac.algorithm.sb3_settings() == {
        "learning_rate": 3e-4, "buffer_size": 1_000_000, "batch_size": 256, "learning_starts": 10_000, "tau": 0.005,
        "gamma": 0.99, "train_freq": 1, "gradient_steps": 1, "net_arch": [256, 256],
    }  # fmt: skip
    assert sac.tempo == PRACTICAL.tempo and sac.env_kwargs == PRACTICAL.env_kwargs and sac.algorithm.normalize_observations
    assert set(RECIPE_NAMES) == set(RECIPES)  # the CLI's hand-written choices follow the recipes
    assert json.loads(json.dumps(sac.to_dict()))["off_policy"]["net_arch"] == [256, 256]


def test_tqc_recipe_is_the_sac_recipe_with_sb3_contribs_tqc(tmp_path):
    tqc, sac = get_recipe("tqc"), get_recipe("sac")
    assert tqc.algorithm.algorithm == "sb3_contrib:TQC" and tqc.algorithm.sb3_settings() == sac.algorithm.sb3_settings()
    assert tqc.tempo == sac.tempo and tqc.env_kwargs == sac.env_kwargs
    assert tiny_train(tmp_path / "tqc", 120, recipe="tqc") == 0
    manifest = json.loads((tmp_path / "tqc" / "run.json").read_text())
    assert manifest["algorithm"] == "TQC" and manifest["num_timesteps"] == 120


def test_the_efficacy_benchmark_takes_sacs_settings_from_the_recipe():
    efficacy = load_benchmark("efficacy")
    assert efficacy.SAC_SETTINGS == get_recipe("sac").algorithm.sb3_settings()
    assert efficacy.parse_arguments(["--recipe", "sac"]).algo == "sac"  # an off-policy recipe implies SAC
    assert efficacy.parse_arguments([]).algo == "ppo"
    assert efficacy.main(["--algo", "ppo", "--recipe", "sac"]) == 2
    assert efficacy.main(["--rescore", "all"]) == 2  # PPO scores its rollouts with the current discriminator already


def test_off_policy_settings_errors_name_the_field():
    for changes, field in (({"buffer_size": 0}, "buffer_size"), ({"tau": 2.0}, "tau"), ({"algorithm": "SAC"}, "algorithm"),
                           ({"learning_starts": -1}, "learning_starts")):  # fmt: skip
        with pytest.raises(ValueError, match=f"OffPolicySettings: {field}:"):
            dataclasses.replace(OffPolicySettings(), **changes)
    sac = get_recipe("sac")
    with pytest.raises(ValueError, match="Recipe.replace: algorithm: unknown field.*n_epochs"):
        sac.replace(algorithm={"n_epochs": 3})
    with pytest.raises(ValueError, match="Recipe.replace: ppo: recipe sac is off-policy"):
        sac.replace(ppo={"gamma": 0.9})
    with pytest.raises(ValueError, match="has no PPO settings"):
        sac.ppo_kwargs()
    missing = sac.replace(algorithm={"algorithm": "not_an_installed_package:TQC"})
    with pytest.raises(ValueError, match="needs the not_an_installed_package package, which is not installed"):
        missing.algorithm.algorithm_class()


def test_a_jobs_env_options_go_on_top_of_its_recipes_and_travel_with_it():
    from sb3_tempo.experiment import TrainingJob, build_recipe_env, run_metadata

    job = TrainingJob.for_recipe("run4", "walk", "crossq", env_options={"stride_weight": 3.0}, torch_threads=1)
    assert TrainingJob.from_dict(json.loads(json.dumps(job.to_dict()))) == job  # as it travels to a worker or job.json
    assert run_metadata(job)["env_kwargs"] == {**get_recipe("crossq").env_kwargs, "stride_weight": 3.0}
    venv = build_recipe_env(job)
    assert venv.get_attr("stride_weight") == [3.0] and venv.get_attr("alive_bonus") == [0.2]
    venv.close()
    paper = TrainingJob("run4", "walk", env_options={"velocity_weight": 0.0})
    assert paper.training_recipe().env_kwargs == {"velocity_weight": 0.0} and "env_options" not in TrainingJob("run4", "walk").to_dict()
    with pytest.raises(ValueError, match="env_options: 'motion' is not an option of HumanoidEnv"):
        TrainingJob("run4", "walk", env_options={"motion": "run"})


def test_model_kwargs_build_sb3s_sac_with_a_tempo_replay_buffer():
    from stable_baselines3 import SAC
    from stable_baselines3.common.vec_env import DummyVecEnv

    from helpers import make_env
    from sb3_tempo.training import TempoReplayBuffer

    recipe = get_recipe("sac").replace(algorithm={"buffer_size": 100, "net_arch": [8], "learning_starts": 5})
    env = DummyVecEnv([lambda: make_env("run1", time_limit=1.0)])
    model = recipe.algorithm.algorithm_class()("MlpPolicy", env, seed=0, **recipe.model_kwargs())
    assert isinstance(model, SAC) and isinstance(model.replay_buffer, TempoReplayBuffer)
    assert model.buffer_size == 100 and model.learning_starts == 5 and model.batch_size == 256
    env.close()


def test_cli_trains_the_sac_recipe_and_resumes_it_with_its_replay_buffer(tmp_path, capsys):
    from sb3_tempo.experiment import TrainingJob, resume_job
    from sb3_tempo.runs import load_run

    torch.set_num_threads(1)
    out = tmp_path / "run"
    assert tiny_train(out, 150, "--checkpoint-every", "100") == 0
    printed = capsys.readouterr().out
    assert "with the sac recipe to 150 steps" in printed and "checkpoints/ holds the checkpoint" in printed
    assert json.loads((out / "run.json").read_text())["algorithm"] == "SAC"
    checkpoints = out / CHECKPOINT_FOLDER
    names = {p.name for p in checkpoints.iterdir()}
    assert {"train_150_steps.zip", "train_replay_buffer_150_steps.pkl", "train_tempo_150_steps.pt", "job.json"} <= names
    assert not any("_100_steps" in name for name in names)  # only the newest checkpoint is kept
    assert load_run(out).model.num_timesteps == 150

    job = TrainingJob.from_dict(json.loads((checkpoints / "job.json").read_text()))
    assert job.recipe == "sac" and job.algorithm["learning_starts"] == 50
    model, callback = resume_job(job, checkpoints)  # what --resume loads: the step count and the whole buffer
    assert model.num_timesteps == 150 and model.replay_buffer.size() == 150 and model.learning_starts == 50
    model.get_env().close()

    assert tiny_train(out, 300, "--resume") == 0  # --resume reads the job from job.json
    assert "resumed from 150" in capsys.readouterr().out
    metrics = json.loads((out / "metrics.json").read_text())
    assert (metrics["resumed_from"], metrics["steps"], metrics["session_steps"]) == (150, 300, 150)
    resumed, _ = resume_job(job, checkpoints)
    assert resumed.num_timesteps == 300 and resumed.replay_buffer.size() == 300
    resumed.get_env().close()

    assert tiny_train(out, 400) == 2  # a run folder with checkpoints is neither overwritten nor mixed with a new run
    assert "--resume to go on" in capsys.readouterr().err


def test_a_damaged_or_missing_checkpoint_file_fails_in_one_line_and_is_left_as_it_was(tmp_path, capsys):
    torch.set_num_threads(1)
    out = tmp_path / "run"
    assert tiny_train(out, 80) == 0
    checkpoints = out / CHECKPOINT_FOLDER
    buffer = checkpoints / "train_replay_buffer_80_steps.pkl"
    buffer.write_bytes(b"\0" * buffer.stat().st_size)  # damaged in place: the manifest's sizes still match
    before = digests(checkpoints)
    capsys.readouterr()
    assert tiny_train(out, 160, "--resume") == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "train_replay_buffer_80_steps.pkl: the replay buffer does not load" in err
    assert digests(checkpoints) == before

    (checkpoints / "train_tempo_80_steps.pt").unlink()
    before = digests(checkpoints)
    assert tiny_train(out, 160, "--resume") == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "no complete checkpoint" in err
    assert digests(checkpoints) == before
    assert tiny_train(tmp_path / "elsewhere", 160, "--resume") == 2
    assert "no off-policy checkpoints to go on from" in capsys.readouterr().err


def test_rescore_option_reaches_the_callback(tmp_path, capsys):
    torch.set_num_threads(1)
    out = tmp_path / "run"
    # the discriminator first trains at 1,000 steps: no gradient steps before it (learning_starts)
    assert main(["train", "--recipe", "sac", "--config", "run4", "--motion", "walk", "--steps", "1100", "--disc-hidden", "16",
                 "--progress-every", "0", "--threads", "1", "--rescore", "all", "-o", str(out), *TINY,
                 "--set", "learning_starts=1000"]) == 0  # fmt: skip
    assert "rescored" in capsys.readouterr().out
    rescore = json.loads((out / "metrics.json").read_text())["rescore"]
    assert rescore["calls"] >= 1 and rescore["transitions"] > 0 and 0 < rescore["share_of_training_time"] < 1
    assert main(["train", "--recipe", "practical", "--rescore", "all", "--steps", "10", "-o", str(tmp_path / "ppo")]) == 2
    assert "only with an off-policy recipe" in capsys.readouterr().err


def test_examples_train_takes_the_sac_recipe(tmp_path, monkeypatch):
    import importlib.util
    import sys

    examples = REPO_ROOT / "examples"
    monkeypatch.syspath_prepend(str(examples))
    spec = importlib.util.spec_from_file_location("train_sac_example", examples / "train.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    monkeypatch.setitem(sys.modules, "train_sac_example", module)
    args = module.parse_args(["--recipe", "sac", "--motion", "walk", "--steps", "120", "--learning-starts", "60", "--disc-hidden", "16",
                              "--no-progress-bar", "--out", str(tmp_path / "run")])  # fmt: skip
    assert args.n_envs == 1 and args.n_steps is None
    threads = torch.get_num_threads()
    try:
        folder = module.train(args)
    finally:
        torch.set_num_threads(threads)
    manifest = json.loads((folder / "run.json").read_text())
    assert manifest["algorithm"] == "SAC" and manifest["num_timesteps"] == 120 and manifest["recipe"]["name"].startswith("sac")


def test_crossq_recipe_trains_without_sacs_target_critic_rate(tmp_path):
    crossq, sac = get_recipe("crossq"), get_recipe("sac")
    assert crossq.algorithm == dataclasses.replace(sac.algorithm, algorithm="sb3_contrib:CrossQ", learning_rate=1e-3)
    assert crossq.tempo == sac.tempo and crossq.env_kwargs == sac.env_kwargs
    assert "tau" not in crossq.model_kwargs()  # CrossQ has no target critics: SB3 would reject tau
    with pytest.raises(ValueError, match="OffPolicySettings: tau: sb3_contrib:CrossQ takes no tau"):
        dataclasses.replace(crossq.algorithm, tau=0.01).model_kwargs()
    # another algorithm on the sac recipe, as the docs show it
    assert sac.replace(algorithm={"algorithm": "sb3_contrib:CrossQ"}).model_kwargs()["learning_rate"] == 3e-4
    assert tiny_train(tmp_path / "crossq", 120, recipe="crossq") == 0
    manifest = json.loads((tmp_path / "crossq" / "run.json").read_text())
    assert manifest["algorithm"] == "CrossQ" and manifest["num_timesteps"] == 120
    # sb3-contrib's algorithms load where the run folder goes: evaluate, render, export
    assert main(["evaluate", "--model", str(tmp_path / "crossq"), "--episodes", "1", "-o", str(tmp_path / "eval.json")]) == 0
    assert json.loads((tmp_path / "eval.json").read_text())["summary"]["episodes"] == 1


def test_cli_keeps_the_best_evaluated_policy_and_goes_on_with_its_evaluations(tmp_path, capsys):
    torch.set_num_threads(1)
    out = tmp_path / "run"
    assert tiny_train(out, 200, "--eval-every", "100", "--eval-episodes", "2", "--checkpoint-every", "200") == 0
    assert "best/ holds the best evaluated policy" in capsys.readouterr().out
    log = json.loads((out / "evaluations.json").read_text())
    assert [row["step"] for row in log["evaluations"]] == [100, 200] and log["seeds"] == [10_000, 10_001]
    best = max(log["evaluations"], key=lambda row: row["episode_seconds_mean"])
    assert log["best"]["step"] == best["step"] == json.loads((out / "best" / "run.json").read_text())["evaluation"]["step"]
    assert main(["evaluate", "--model", str(out / "best"), "--episodes", "1"]) == 0  # the best folder is a run folder
    assert tiny_train(out, 250, "--resume", "--eval-every", "100", "--eval-episodes", "2") == 0
    log = json.loads((out / "evaluations.json").read_text())
    assert [row["step"] for row in log["evaluations"]] == [100, 200, 250]  # the earlier session's and the final one
    assert tiny_train(out, 60, "--force") == 0  # starting over drops the earlier run's best policy and evaluations
    assert not (out / "best").exists() and not (out / "evaluations.json").exists()
    assert main(["train", "--eval-every", "-1", "-o", str(tmp_path / "x")]) == 2
    assert "--eval-every: expected a number of steps >= 0" in capsys.readouterr().err
