"""benchmarks/efficacy.py --quick trains, evaluates and writes every promised file."""

from __future__ import annotations

import json

import numpy as np
import pytest

from helpers import load_benchmark
from sb3_tempo.configs import TempoConfig
from sb3_tempo.training import latest_checkpoint


def test_quick_efficacy_run_on_the_batched_env_writes_curves_summary_table_and_best(tmp_path, one_torch_thread, capsys):
    """Tempo-Match and the tracking yardstick on the batched env (the practical recipe's; --quick's
    own default is wrapped envs, which the other runs here take), under --ppo/--tempo/--env overrides."""
    efficacy = load_benchmark("efficacy")
    argv = ["--quick", "--configs", "tracking", "run4", "--env-backend", "batched", "--out", str(tmp_path),
            "--ppo", '{"gamma": 0.9}', "--tempo", '{"style_weight": 2}', "--env", '{"observe_phase": true}']  # fmt: skip
    assert efficacy.main(argv) == 0
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert set(summary["configs"]) == {"tracking", "run4"}
    for name in ("tracking", "run4"):
        run = json.loads((tmp_path / "runs" / f"{name}-seed0.json").read_text())
        assert run["env_backend"] == "batched" and [row["step"] for row in run["curve"]] == [0, 512, 1024]
        assert all(row["episode_seconds_mean"] > 0 for row in run["curve"])
        assert run["curve"][0]["train_episode_seconds"] is None  # no training episode has ended yet
        assert 0 < run["curve"][-1]["train_episode_seconds"] < 10  # sampled-action episodes since training began
        assert run["curve"][-1]["action_std"] == pytest.approx(np.exp(-1.0), rel=0.05)  # the recipe's log_std_init -1
        assert run["curve"][-1]["ent_coef"] is None
        assert run["train_steps_per_s"] > 0
        assert run["machine"]["cpu"] and run["machine"]["versions"]["stable-baselines3"]
        assert "status" not in run  # the finished record replaced the one written while it ran
        assert run["recipe"]["ppo"]["gamma"] == 0.9 and run["recipe"]["name"] == "practical+gamma=0.9+style_weight=2+observe_phase=True"
    run4 = json.loads((tmp_path / "runs" / "run4-seed0.json").read_text())
    assert run4["tempo_config"]["grad_penalty"] == 5.0 and run4["tempo_config"]["style_weight"] == 2  # the recipe's, and --tempo's
    assert run4["curve"][-1]["style_reward"] is not None
    table = (tmp_path / "table.md").read_text()
    assert "| run4 | 1 | 1024 |" in table and "| tracking |" in table and "| gait score |" in table
    assert (tmp_path / "best" / "model.zip").is_file() and (tmp_path / "best" / "tempo.pt").is_file()
    # the best policy's folder names the env it trained on, so its GIF (and evaluate) rebuild that env
    assert json.loads((tmp_path / "best" / "run.json").read_text())["env_kwargs"]["observe_phase"] is True
    assert (tmp_path / "best" / "best.gif").is_file()
    assert (tmp_path / "curves.png").is_file()
    with pytest.raises(SystemExit):
        efficacy.main(["--quick", "--ppo", "[0.9]"])
    assert "--ppo: expected a JSON object" in capsys.readouterr().err


def test_a_local_run_writes_its_curve_to_out_while_it_trains(tmp_path, one_torch_thread):
    """A run killed mid-way (a machine restart) must leave its curve so far under --out."""
    efficacy = load_benchmark("efficacy")
    args = efficacy.task_arguments(efficacy.parse_arguments(["--quick", "--configs", "tracking", "--out", str(tmp_path)]))
    outcome = efficacy.run_in_sandbox({"config": "tracking", "seed": 0, "args": args})
    assert outcome["status"] == "ok"
    live = json.loads((tmp_path / "runs" / "tracking-seed0.json").read_text())  # written by the run, not the driver
    assert live["status"] == "running" and [row["step"] for row in live["curve"]] == [0, 512, 1024]
    ray_args = {**args, "out": str(tmp_path / "ray"), "backend": "ray"}
    assert efficacy.run_in_sandbox({"config": "tracking", "seed": 0, "args": ray_args})["status"] == "ok"
    assert not (tmp_path / "ray").exists()  # a cluster worker does not share the driver's disk


def test_options_that_do_not_fit_together_are_refused(tmp_path, capsys):
    efficacy = load_benchmark("efficacy")
    for argv, message in (
        (["--device", "cpu"], "--device: only with --env-backend warp"),
        (["--sac", '{"tau": 0.01}'], "--sac: only with --algo sac"),
        (["--algo", "sac", "--sac", '{"tua": 0.01}'], "--sac: unknown setting(s) tua"),
        (["--algo", "sac", "--env-backend", "warp"], "--algo sac: the CPU env only"),
        (["--fork-from", str(tmp_path)], "--fork-from: only with --checkpoint-dir"),
    ):
        assert efficacy.main(["--quick", "--out", str(tmp_path), *argv]) == 2
        assert message in capsys.readouterr().err
    assert not (tmp_path / "runs").exists()


def test_a_sac_run_trains_off_policy_and_its_best_folder_loads_and_renders(tmp_path, one_torch_thread):
    efficacy = load_benchmark("efficacy")
    argv = ["--quick", "--algo", "sac", "--sac", '{"tau": 0.01, "batch_size": 32}', "--configs", "run4", "--out", str(tmp_path),
            "--steps", "512", "--eval-every", "256"]  # fmt: skip
    assert efficacy.main(argv) == 0
    run = json.loads((tmp_path / "runs" / "run4-seed0.json").read_text())
    assert run["algo"] == "sac" and run["sac"]["tau"] == 0.01 and run["n_envs"] == 1
    assert run["sac"]["batch_size"] == 32 and run["sac"]["learning_starts"] == 256  # --sac wins over --quick's small settings
    assert run["sac"]["algorithm"] == "stable_baselines3:SAC"  # the record names the algorithm (CrossQ, TQC runs through --sac)
    assert [row["step"] for row in run["curve"]] == [0, 256, 512] and run["curve"][-1]["style_reward"] is not None
    assert run["curve"][-1]["action_std"] is None and run["curve"][-1]["ent_coef"] > 0  # SAC's noise is its entropy coefficient
    assert json.loads((tmp_path / "best" / "run.json").read_text())["algorithm"] == "SAC"
    assert (tmp_path / "best" / "best.gif").is_file()  # render_policy loaded the SAC model


def test_the_warp_backend_trains_on_the_warp_env_on_its_device_path(tmp_path, one_torch_thread):
    pytest.importorskip("mujoco_warp", reason='mujoco-warp is not installed (pip install -e ".[gpu]")')
    efficacy = load_benchmark("efficacy")
    args = efficacy.parse_arguments(["--quick", "--configs", "run4", "--env-backend", "warp", "--device", "cpu", "--out", str(tmp_path)])
    args.steps, args.eval_every, args.eval_episodes, args.n_envs, args.n_steps = 128, 64, 1, 2, 32  # warp's CPU device is slow
    result = efficacy.run_one("run4", 0, args, tmp_path)
    assert result["env_backend"] == "warp" and result["device"] == "cpu" and result["n_envs"] == 2
    assert result["rollout_recorder"] == "DeviceRolloutRecorder"  # recorded, scored and relabelled on the env's device
    assert [row["step"] for row in result["curve"]] == [0, 64, 128] and result["steps"] == 128
    assert (tmp_path / "models" / "run4-seed0" / "model.zip").is_file()


def test_the_tracking_yardstick_on_the_warp_env_pays_the_pose_terms_and_nothing_on_a_fall():
    pytest.importorskip("mujoco_warp", reason='mujoco-warp is not installed (pip install -e ".[gpu]")')
    from sb3_tempo.envs import CMUHumanoidWarpVecEnv

    efficacy = load_benchmark("efficacy")
    venv = efficacy.tracking_vec_env(CMUHumanoidWarpVecEnv("walk", n_envs=2, device="cpu", seed=0, infos="full"))
    venv.reset()
    actions = np.zeros((2, venv.action_space.shape[0]), dtype=np.float32)
    falls = 0
    for _ in range(20):  # zero actions fall in about 0.42 s (13 steps)
        _, rewards, dones, infos = venv.step(actions)
        for reward, done, info in zip(rewards, dones, infos):
            if done and not info["TimeLimit.truncated"]:
                falls += 1
                assert reward == 0.0
            else:
                assert 0.0 < reward <= 1.0 and reward == pytest.approx(efficacy.tracking_reward(info), rel=1e-6)
    venv.close()
    assert falls >= 2


def test_a_run_resumes_from_its_checkpoint_in_a_later_session(tmp_path, one_torch_thread):
    efficacy = load_benchmark("efficacy")
    run = ["--quick", "--configs", "run4", "--checkpoint-every", "256", "--gif-seconds", "0"]
    common = [*run, "--out", str(tmp_path / "out"), "--checkpoint-dir", str(tmp_path / "ck")]
    assert efficacy.main([*common, "--steps", "512"]) == 0
    first = json.loads((tmp_path / "out" / "runs" / "run4-seed0.json").read_text())
    assert [row["step"] for row in first["curve"]] == [0, 512] and any((tmp_path / "ck" / "run4-seed0").iterdir())
    assert efficacy.main([*common, "--steps", "1024"]) == 0
    second = json.loads((tmp_path / "out" / "runs" / "run4-seed0.json").read_text())
    assert [row["step"] for row in second["curve"]] == [0, 512, 1024]  # the first session's rows kept, not retrained
    assert second["curve"][1] == first["curve"][1]
    # a fork: the run's 1,024-step checkpoint trained on in another folder under other level weights
    fork = [*run, "--out", str(tmp_path / "fork"), "--checkpoint-dir", str(tmp_path / "fork-ck")]
    assert efficacy.main([*fork, "--fork-from", str(tmp_path / "ck"), "--tempo", '{"weights": [0.25, 0.75]}', "--steps", "1536"]) == 0
    forked = json.loads((tmp_path / "fork" / "runs" / "run4-seed0.json").read_text())
    assert forked["forked_from"]["steps"] == 1024 and [row["step"] for row in forked["curve"]] == [1024, 1536]
    assert TempoConfig.from_dict(forked["tempo_config"]).weights == (0.25, 0.75)
    assert latest_checkpoint(tmp_path / "fork-ck" / "run4-seed0").steps == 1536 and latest_checkpoint(tmp_path / "ck" / "run4-seed0").steps == 1024
