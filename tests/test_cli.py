"""The ``sb3-tempo`` command: train writes a run folder, evaluate reports it, render draws it; help and polish."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest
import torch

from sb3_tempo.training import load_tempo_file
from sb3_tempo.cli import build_parser, main
from sb3_tempo.configs import ALL_CONFIGS


@pytest.fixture(scope="module")
def trained_run(tmp_path_factory):
    """A short run of the CLI's default path (the paper recipe), small discriminator nets, an env option."""
    torch.set_num_threads(1)
    out = tmp_path_factory.mktemp("cli") / "run"
    argv = [
        "train", "--config", "RUN1", "--motion", "walk", "--steps", "300", "--n-steps", "256", "--disc-hidden", "32", "--progress-every", "256",
        "--env", "stride_weight=2", "--env", "observe_stride_clock=true", "-o", str(out),
    ]  # fmt: skip
    assert main(argv) == 0
    return out


@pytest.mark.slow
def test_train_writes_a_run_folder_and_prints_progress(trained_run, capsys):
    out = trained_run
    assert {p.name for p in out.iterdir()} >= {"model.zip", "tempo.pt", "run.json", "metrics.json"}
    payload = load_tempo_file(out / "tempo.pt")
    assert payload["config"]["name"] == "run1" and payload["motion_type"] == "walk" and payload["disc_updates_done"] > 0
    metrics = json.loads((out / "metrics.json").read_text())  # strict JSON: no bare NaN
    assert metrics["status"] == "ok" and metrics["steps"] == 512 and [row["step"] for row in metrics["rows"]] == [100, 200, 300, 400, 500]
    manifest = json.loads((out / "run.json").read_text())
    assert manifest["files"]["vecnormalize"] is None and manifest["trained_under_vecnormalize"] is False
    assert manifest["job"]["n_steps"] == 256 and manifest["motion_type"] == "walk"
    assert manifest["env_kwargs"]["stride_weight"] == 2 and manifest["job"]["env_options"] == {"stride_weight": 2, "observe_stride_clock": True}
    from sb3_tempo.runs import load_run

    env = load_run(out, device="cpu").make_env()  # evaluate and render rebuild the env with them
    assert env.stride_weight == 2 and env.observation_space.shape == (139,)


def test_train_refuses_an_env_option_the_env_does_not_have(tmp_path, capsys):
    assert main(["train", "--env", "stride_wieght=2", "-o", str(tmp_path / "run")]) == 2
    err = capsys.readouterr().err
    assert "'stride_wieght' is not an option of HumanoidEnv" in err and "stride_weight" in err
    assert main(["train", "--env", "stride_weight", "-o", str(tmp_path / "run")]) == 2
    assert "--env: expected KEY=VALUE" in capsys.readouterr().err
    assert not (tmp_path / "run").exists()


def test_train_output_lines(tmp_path, capsys):
    torch.set_num_threads(1)
    argv = ["train", "--config", "run1", "--motion", "walk", "--steps", "64", "--n-steps", "128", "--disc-hidden", "16", "--progress-every", "64", "-o", str(tmp_path)]
    assert main(argv) == 0
    out = capsys.readouterr().out
    assert "trains 128" in out  # whole rollouts, said up front
    assert "step 64/128" in out and "steps/s" in out  # a progress line
    assert "nan" not in out.lower() and "over the last 100 steps" in out
    assert main(argv) == 2  # a finished run is not overwritten ...
    err = capsys.readouterr().err
    assert "-o:" in err and "finished run" in err and "--force" in err
    assert main([*argv, "--force", "--progress-every", "0"]) == 0  # ... unless asked


@pytest.mark.slow
def test_evaluate_prints_and_writes_json(trained_run, tmp_path, capsys):
    out = tmp_path / "eval.json"
    assert main(["evaluate", "--model", str(trained_run), "--episodes", "2", "--seed", "3", "-o", str(out)]) == 0
    text = capsys.readouterr().out
    assert "falls 2/2" in text and "style reward" in text and "pose error" in text and "kW mean" in text
    report = json.loads(out.read_text())
    assert report["seeds"] == [3, 4] and report["deterministic"] and report["random_starts"]
    summary = report["summary"]
    assert summary["episodes"] == 2 and 0 < summary["style_reward"] < 1 and summary["pose_error_1s"] > 0
    assert {"episode_seconds_mean", "falls", "pose_error_episode", "gait_period"} <= set(summary)
    assert summary["servo_power"] > 0 and all(e["servo_power"] > 0 for e in report["episodes"])
    # random starts differ by seed; --clip-start makes the deterministic policy repeat itself
    assert main(["evaluate", "--model", str(trained_run / "model.zip"), "--episodes", "2", "--clip-start", "--json"]) == 0
    episodes = json.loads(capsys.readouterr().out)["episodes"]
    assert episodes[0]["seconds"] == episodes[1]["seconds"] and episodes[0]["pose_error_1s"] == pytest.approx(episodes[1]["pose_error_1s"])


@pytest.mark.slow
def test_render_a_trained_run_with_random_starts(trained_run, tmp_path, capsys):
    imageio = pytest.importorskip("imageio.v2")
    out = tmp_path / "policy.gif"
    argv = ["render", "--model", str(trained_run), "-o", str(out), "--seconds", "1.5", "--fps", "10", "--width", "64", "--height", "48", "--fast"]
    assert main(argv) == 0 and "wrote" in capsys.readouterr().out
    assert len(imageio.mimread(out)) == 15  # 1.5 s at 10 frames per second


def test_evaluate_and_render_refuse_missing_vecnormalize_statistics(tmp_path, capsys):
    from helpers import ppo, vec_env
    from stable_baselines3.common.vec_env import VecNormalize

    from sb3_tempo.runs import save_run
    from sb3_tempo.training import TempoCallback

    torch.set_num_threads(1)
    env = VecNormalize(vec_env("run1", n_envs=1), norm_reward=False)
    model = ppo(env, n_steps=32)
    callback = TempoCallback(env, discriminator_updates=1)
    model.learn(32, callback=callback)
    save_run(tmp_path, model, callback)
    (tmp_path / "vecnormalize.pkl").unlink()
    assert main(["evaluate", "--model", str(tmp_path), "--episodes", "1"]) == 2
    assert "trained under VecNormalize but its statistics are missing" in capsys.readouterr().err
    assert main(["render", "--model", str(tmp_path / "model.zip"), "-o", str(tmp_path / "x.gif")]) == 2
    assert "--vecnormalize PATH" in capsys.readouterr().err
    model.save(tmp_path / "bare.zip")  # model.save alone keeps the note too
    assert main(["evaluate", "--model", str(tmp_path / "bare.zip"), "--motion", "run", "--episodes", "1"]) == 2


def test_train_rejects_an_unknown_configuration(capsys):
    assert main(["train", "--config", "run9", "--steps", "10"]) == 2
    assert "config: expected one of run0" in capsys.readouterr().err


def test_help_shows_defaults_without_backticks_and_version(capsys):
    parser = build_parser()
    for command in ("train", "evaluate", "render", "retarget"):
        text = parser._subparsers._group_actions[0].choices[command].format_help()
        assert "``" not in text and "`" not in text
    train_help = parser._subparsers._group_actions[0].choices["train"].format_help()
    assert "(default: run4)" in train_help and "(default: 10000)" in train_help and "rollouts" in train_help
    assert "``" not in parser.format_help()
    with pytest.raises(SystemExit):
        main(["--version"])
    assert capsys.readouterr().out.startswith("sb3-tempo 0.")


def test_train_help_states_the_recipes_own_defaults():
    """The help text is written by hand (building the parser imports no torch): it must follow the recipes."""
    from sb3_tempo.recipes import PAPER, PRACTICAL

    train_help = " ".join(build_parser()._subparsers._group_actions[0].choices["train"].format_help().split())
    assert f"{PAPER.ppo.n_steps} paper / {PRACTICAL.ppo.n_steps} practical" in train_help  # --n-steps
    assert f"{PAPER.ppo.n_envs} paper / {PRACTICAL.ppo.n_envs} practical" in train_help  # --n-envs
    assert f"n-steps {PRACTICAL.ppo.n_steps}, {PRACTICAL.ppo.n_envs} envs" in train_help  # --recipe
    assert (PRACTICAL.ppo.vec_env_class().__name__ == "DummyVecEnv") == ("in one process" in train_help)


def test_help_imports_no_torch_sb3_or_mujoco():
    code = "import sys; from sb3_tempo.cli import build_parser; build_parser().format_help(); print(sorted(m for m in ('torch', 'stable_baselines3', 'mujoco') if m in sys.modules))"
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert result.stdout.strip() == "[]"


def test_config_names_are_case_insensitive():
    from sb3_tempo.experiment import TrainingJob

    for name in ALL_CONFIGS:
        assert TrainingJob.for_recipe(name.upper(), "run").config == name
