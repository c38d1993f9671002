"""TempoEvalCallback: evaluations on fixed seeds as training goes, the best policy kept whole, resumable."""

from __future__ import annotations

import json

import pytest
import torch
from stable_baselines3.common.logger import Logger

from helpers import ppo, vec_env
from sb3_tempo import TempoCallback
from sb3_tempo.envs import CMUHumanoidEnv
from sb3_tempo.eval_callback import TempoEvalCallback
from sb3_tempo.runs import load_run


def scripted_evaluations(monkeypatch, means: list[float]) -> list[list[int]]:
    """Make evaluate_policy return these mean episode lengths in turn; returns the seeds each call got."""
    import sb3_tempo.evaluation as evaluation

    calls: list[list[int]] = []

    def fake_evaluate(model, env, seeds, **kwargs):
        calls.append(list(seeds))
        mean = means[len(calls) - 1]
        return {"episodes": [], "summary": {"episodes": len(seeds), "episode_seconds_mean": mean, "episode_seconds_max": mean, "pose_error_1s": 0.2}}

    monkeypatch.setattr(evaluation, "evaluate_policy", fake_evaluate)
    return calls


def drive(callback: TempoEvalCallback, model, steps: list[int]) -> None:
    """What model.learn does to the callback: start, then a step call at each step count."""
    callback.init_callback(model)
    callback.on_training_start({}, {})
    for step in steps:
        model.num_timesteps = step
        callback.on_step()


@pytest.fixture
def small_run():
    torch.set_num_threads(1)
    env = vec_env("run1", n_envs=1)
    model = ppo(env)
    model.set_logger(Logger(folder=None, output_formats=[]))
    tempo = TempoCallback(env, discriminator_updates=1, seed=0)
    tempo.init_callback(model)
    yield model, tempo
    env.close()


def test_the_best_evaluation_is_kept_and_a_worse_later_one_does_not_replace_it(small_run, monkeypatch, tmp_path):
    model, tempo = small_run
    calls = scripted_evaluations(monkeypatch, [1.0, 3.0, 2.0])
    callback = TempoEvalCallback(CMUHumanoidEnv("walk"), eval_every=100, episodes=3, seed=50, tempo_callback=tempo,
                                 best_dir=tmp_path / "best", log_path=tmp_path / "evaluations.json", metadata={"seed": 0})  # fmt: skip
    drive(callback, model, [60, 100, 150, 230, 299, 300])
    assert calls == [[50, 51, 52]] * 3  # at 100, 230 (past 200) and 300: the same fixed seeds each time
    assert [row["step"] for row in callback.evaluations] == [100, 230, 300]
    assert callback.best["step"] == 230
    manifest = json.loads((tmp_path / "best" / "run.json").read_text())
    assert manifest["evaluation"]["step"] == 230 and manifest["evaluation"]["episode_seconds_mean"] == 3.0 and manifest["seed"] == 0
    assert {"model.zip", "tempo.pt", "run.json"} <= {p.name for p in (tmp_path / "best").iterdir()}
    assert not (tmp_path / "best.new").exists() and not (tmp_path / "best.old").exists()
    assert load_run(tmp_path / "best").motion_type == tempo.motion_type  # sb3-tempo evaluate / render / export take it
    log = json.loads((tmp_path / "evaluations.json").read_text())
    assert log["best"]["step"] == 230 and [row["step"] for row in log["evaluations"]] == [100, 230, 300]


def test_a_resumed_run_keeps_the_earlier_sessions_best(small_run, monkeypatch, tmp_path):
    model, tempo = small_run
    scripted_evaluations(monkeypatch, [3.0, 1.0, 2.0, 2.5])
    first = TempoEvalCallback(CMUHumanoidEnv("walk"), eval_every=100, episodes=1, tempo_callback=tempo,
                              best_dir=tmp_path / "best", log_path=tmp_path / "evaluations.json")  # fmt: skip
    drive(first, model, [100, 200, 300])  # best at 100; the session's checkpoint is at 200, evaluation 300 is lost
    kept = (tmp_path / "best" / "model.zip").read_bytes()
    model.num_timesteps = 200  # resumed from the checkpoint at 200
    resumed = TempoEvalCallback(CMUHumanoidEnv("walk"), eval_every=100, episodes=1, tempo_callback=tempo,
                                best_dir=tmp_path / "best", log_path=tmp_path / "evaluations.json")  # fmt: skip
    resumed.init_callback(model)
    resumed.on_training_start({}, {})
    assert [row["step"] for row in resumed.evaluations] == [100, 200] and resumed.best["step"] == 100
    for step in (250, 300):
        model.num_timesteps = step
        resumed.on_step()
    assert [row["step"] for row in resumed.evaluations] == [100, 200, 300] and resumed.best["step"] == 100
    assert (tmp_path / "best" / "model.zip").read_bytes() == kept  # 2.5 s < 3.0 s: not replaced


def test_a_broken_log_is_named(small_run, tmp_path):
    model, tempo = small_run
    (tmp_path / "evaluations.json").write_text("{not json")
    callback = TempoEvalCallback(CMUHumanoidEnv("walk"), eval_every=100, log_path=tmp_path / "evaluations.json")
    with pytest.raises(ValueError, match="evaluations.json: not an evaluation log"):
        drive(callback, model, [])
    with pytest.raises(ValueError, match="TempoEvalCallback: eval_every: expected a positive int"):
        TempoEvalCallback(CMUHumanoidEnv("walk"), eval_every=0)


def test_a_real_evaluation_logs_its_figures(small_run, tmp_path):
    model, tempo = small_run
    callback = TempoEvalCallback(CMUHumanoidEnv("walk", time_limit=0.5), eval_every=10, episodes=2, tempo_callback=tempo, log_path=tmp_path / "e.json")
    drive(callback, model, [10])
    row = callback.evaluations[0]
    assert row["episodes"] == 2 and 0 < row["episode_seconds_mean"] <= 0.5 + 1e-9 and row["step"] == 10
    assert model.logger.name_to_value["eval/episode_seconds_mean"] == pytest.approx(row["episode_seconds_mean"])
