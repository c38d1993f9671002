"""``sb3-tempo export``: a run or checkpoint folder becomes the small policy folder that is
committed, which ``sb3-tempo evaluate --model`` and ``render --model`` take as it is."""

from __future__ import annotations

import io
import json
import zipfile

import numpy as np
import pytest
import torch

from sb3_tempo.cli import main
from sb3_tempo.export import EXPORT_SEED_BASE, export_policy, gait_against_clip
from sb3_tempo.model_io import load_model, write_inference_model
from sb3_tempo.training import load_tempo_file

TINY = ["--set", "learning_starts=50", "--set", "buffer_size=1000", "--set", "batch_size=16", "--set", "net_arch=[16]"]


@pytest.fixture(scope="module")
def trained_sac_run(tmp_path_factory):
    torch.set_num_threads(1)
    out = tmp_path_factory.mktemp("export") / "run"
    argv = ["train", "--recipe", "sac", "--config", "run4", "--motion", "walk", "--steps", "120", "--disc-hidden", "16",
            "--progress-every", "0", "--threads", "1", "-o", str(out), *TINY]  # fmt: skip
    assert main(argv) == 0
    return out


def test_export_writes_a_policy_folder_that_evaluate_and_render_take(trained_sac_run, tmp_path, capsys):
    policy = tmp_path / "policy"
    capsys.readouterr()
    assert main(["export", str(trained_sac_run), "-o", str(policy), "--episodes", "3", "--gif-seconds", "0.5"]) == 0
    report = json.loads(capsys.readouterr().out)  # the whole output is JSON
    assert {"model.zip", "vecnormalize.pkl", "run.json", "tempo.pt", "evaluation.json", "policy.gif"} == set(report["files"])
    assert report["total_bytes"] == sum(p.stat().st_size for p in policy.iterdir())
    assert report["seeds"] == [EXPORT_SEED_BASE, EXPORT_SEED_BASE + 2] and report["num_timesteps"] == 120
    tempo = load_tempo_file(policy / "tempo.pt")
    assert tempo["inference_only"] and tempo["weights_dtype"] == "float16" and "optimizer" not in tempo and "replay_buffer" not in tempo
    assert (policy / "tempo.pt").stat().st_size < (trained_sac_run / "tempo.pt").stat().st_size
    assert (policy / "model.zip").stat().st_size < (trained_sac_run / "model.zip").stat().st_size  # no optimiser state
    evaluation = json.loads((policy / "evaluation.json").read_text())
    assert evaluation["seeds"] == [EXPORT_SEED_BASE + i for i in range(3)] and evaluation["deterministic"]
    assert evaluation["gait"]["status"].startswith("not measurable: no episode lasted two cycles")  # 120 steps: it falls at once
    manifest = json.loads((policy / "run.json").read_text())
    assert manifest["algorithm"] == "SAC" and manifest["env_kwargs"]["action_center"] == "clip_mean"

    assert main(["evaluate", "--model", str(policy), "--episodes", "1", "--seed", str(EXPORT_SEED_BASE), "--json"]) == 0
    again = json.loads(capsys.readouterr().out)
    assert again["episodes"][0]["seconds"] == evaluation["episodes"][0]["seconds"]  # the same policy, statistics and env
    assert main(["render", "--model", str(policy), "-o", str(tmp_path / "again.gif"), "--seconds", "0.3", "--fast"]) == 0
    assert (tmp_path / "again.gif").stat().st_size > 0

    assert main(["export", str(trained_sac_run), "-o", str(policy), "--episodes", "1", "--gif-seconds", "0"]) == 2
    assert "holds a policy already" in capsys.readouterr().err


def test_the_exported_model_acts_as_its_source_without_the_optimisers_state(trained_sac_run, tmp_path):
    copy = tmp_path / "copy"
    copy.mkdir()
    (copy / "run.json").write_bytes((trained_sac_run / "run.json").read_bytes())  # names the algorithm
    write_inference_model(trained_sac_run / "model.zip", copy / "model.zip")
    with zipfile.ZipFile(trained_sac_run / "model.zip") as source, zipfile.ZipFile(copy / "model.zip") as exported:
        assert exported.namelist() == source.namelist()
        optimizers = [name for name in source.namelist() if name.endswith("optimizer.pth")]
        assert len(optimizers) == 3  # SAC's actor, critic and entropy coefficient
        for name in optimizers:
            before, after = (torch.load(io.BytesIO(archive.read(name)), weights_only=True) for archive in (source, exported))
            assert before["state"] and after["state"] == {} and after["param_groups"] == before["param_groups"]
        assert all(exported.read(name) == source.read(name) for name in source.namelist() if name not in optimizers)
    original, inference = load_model(trained_sac_run / "model.zip"), load_model(copy / "model.zip")
    observations = np.random.default_rng(0).normal(size=(8, *original.observation_space.shape)).astype(np.float32)
    np.testing.assert_array_equal(original.predict(observations, deterministic=True)[0], inference.predict(observations, deterministic=True)[0])


def test_export_takes_a_checkpoint_folder(trained_sac_run, tmp_path, capsys):
    policy = tmp_path / "from-checkpoint"
    assert main(["export", str(trained_sac_run / "checkpoints"), "-o", str(policy), "--episodes", "1", "--gif-seconds", "0"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert "policy.gif" not in report["files"] and report["source"].endswith("train_checkpoint_120_steps.json")
    manifest = json.loads((policy / "run.json").read_text())
    assert manifest["num_timesteps"] == 120 and manifest["motion_type"] == "walk" and manifest["env_kwargs"]["alive_bonus"] == 0.2
    bare = tmp_path / "bare"  # checkpoints without the job.json that names their recipe
    bare.mkdir()
    for path in (trained_sac_run / "checkpoints").iterdir():
        if path.name != "job.json":
            (bare / path.name).write_bytes(path.read_bytes())
    assert main(["export", str(bare), "-o", str(tmp_path / "p2"), "--episodes", "1", "--gif-seconds", "0"]) == 2
    assert "--recipe:" in capsys.readouterr().err
    assert main(["export", str(bare), "-o", str(tmp_path / "p2"), "--episodes", "1", "--gif-seconds", "0", "--recipe", "sac"]) == 0
    assert main(["export", str(tmp_path / "nothing"), "-o", str(tmp_path / "p3")]) == 2


def test_export_without_the_discriminator_still_evaluates(trained_sac_run, tmp_path, capsys):
    policy = tmp_path / "small"
    (policy).mkdir()
    (policy / "tempo.pt").write_bytes(b"stale")  # a discriminator of an earlier export is not read as this policy's
    argv = ["export", str(trained_sac_run), "-o", str(policy), "--episodes", "1", "--gif-seconds", "0", "--discriminator", "none"]
    assert main(argv) == 0
    report = json.loads(capsys.readouterr().out)
    assert "tempo.pt" not in report["files"] and not (policy / "tempo.pt").exists()
    manifest = json.loads((policy / "run.json").read_text())
    assert manifest["files"]["tempo"] is None and manifest["weights_dtype"] is None
    assert main(["evaluate", "--model", str(policy), "--episodes", "1", "--seed", str(EXPORT_SEED_BASE), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["episodes"][0]["seconds"] == report["evaluation"]["episode_seconds_mean"]
    # render reads the motion from run.json where no tempo.pt is (export draws policy.gif so too)
    argv = ["render", "--model", str(policy), "-o", str(tmp_path / "small.gif"), "--seconds", "0.3", "--fps", "10", "--width", "64", "--height", "48", "--fast"]
    assert main(argv) == 0 and (tmp_path / "small.gif").stat().st_size > 0
    with pytest.raises(ValueError, match="--discriminator: expected one of float16, bfloat16, float32, none, got 'int8'"):
        export_policy(trained_sac_run, tmp_path / "x", discriminator="int8")
    # such a folder exports again without its discriminator (e.g. on other seeds): run.json names the motion
    again = export_policy(policy, tmp_path / "again", episodes=1, seed=950_000, gif_seconds=None, discriminator="none")
    assert again["seeds"] == [950_000, 950_000] and (tmp_path / "again" / "model.zip").read_bytes() == (policy / "model.zip").read_bytes()
    assert json.loads((tmp_path / "again" / "run.json").read_text())["motion_type"] == manifest["motion_type"]
    with pytest.raises(ValueError, match="small has a model but no tempo.pt"):
        export_policy(policy, tmp_path / "x")  # a discriminator to export needs one
    (policy / "run.json").write_text(json.dumps({**manifest, "motion_type": None}))
    with pytest.raises(ValueError, match="and its run.json names no motion_type"):
        export_policy(policy, tmp_path / "x", discriminator="none")


def test_gait_is_measured_only_on_episodes_of_two_cycles():
    measured = gait_against_clip({"gait_period": 1.2, "clip_period": 1.0, "rhythm_error": 0.2, "gait_episodes": 4, "gait_searched_episodes": 5})
    assert measured["status"] == "measured" and measured["error_percent"] == pytest.approx(20.0)
    no_cycle = gait_against_clip({"gait_period": None, "clip_period": 1.0, "gait_searched_episodes": 2, "gait_score": 0.1})
    assert no_cycle["status"].startswith("not measurable: no clear cycle in the 2 episodes") and no_cycle["period_s"] is None
    assert measured["stride_period_s"] is None and measured["stride_episodes"] == 0  # no strides in the summary
    with_strides = gait_against_clip({"gait_period": None, "clip_period": 1.0, "gait_searched_episodes": 3, "stride_period": 0.85, "stride_error": 0.15,
                                      "stride_episodes": 3, "strides_within_tolerance": 1})  # fmt: skip
    assert with_strides["stride_error_percent"] == pytest.approx(15.0) and with_strides["stride_episodes"] == 3
    assert with_strides["strides_within_tolerance"] == 1 and measured["strides_within_tolerance"] == 0
