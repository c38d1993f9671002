"""benchmarks/efficacy_falls.py: what ends a saved policy's episodes, which way it leans, how fast it goes."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
from helpers import load_benchmark, ppo, vec_env

from sb3_tempo.runs import save_run
from sb3_tempo.training import TempoCallback


@pytest.mark.parametrize(
    ("degrees", "about_left_axis", "expected"),
    [(30.0, True, "forward"), (-30.0, True, "backward"), (30.0, False, "sideways"), (-30.0, False, "sideways")],
)
def test_lean_direction_from_gravity_in_the_root_frame(degrees, about_left_axis, expected):
    falls = load_benchmark("efficacy_falls")
    s, c = np.sin(np.radians(degrees)), np.cos(np.radians(degrees))
    # the root frame is x left, y up, z forward; upright, gravity is -y. Pitching forward by a
    # turn about the left axis moves gravity towards +z; rolling about the forward axis, towards x.
    gravity = np.array([0.0, -c, s]) if about_left_axis else np.array([s, -c, 0.0])
    assert falls.lean_direction(gravity) == expected


def test_a_saved_run_is_played_in_its_own_env_and_every_episode_end_is_explained(tmp_path):
    falls = load_benchmark("efficacy_falls")
    torch.set_num_threads(1)
    env_kwargs = {"action_center": "clip_mean"}
    env = vec_env("run1", n_envs=1, env_kwargs=env_kwargs)
    model = ppo(env, n_steps=32)
    callback = TempoCallback(env, discriminator_updates=1, seed=0)
    model.learn(32, callback=callback)
    folder = save_run(tmp_path / "run", model, callback, metadata={"env_kwargs": env_kwargs})
    out = tmp_path / "falls.json"
    assert falls.main([str(folder), "--episodes", "3", "--out", str(out)]) == 0
    (report,) = json.loads(out.read_text())
    assert report["env_kwargs"] == env_kwargs and report["motion"] == "run"
    assert report["clip_forward_speed"] > 2.0  # the run clip covers 2.85 m per 0.8 s cycle
    for mode in ("deterministic", "stochastic"):
        figures = report[mode]
        assert figures["episodes"] == 3 and sum(figures["ended_by"].values()) == 3
        falls_count = 3 - figures["ended_by"].get("time limit", 0)
        assert sum(figures["falls_lean"].values()) == falls_count
        assert all(cause == "head" or cause.startswith("contact:") for cause in figures["ended_by"] if cause != "time limit")
        assert 0.0 < figures["episode_seconds_mean"] <= figures["episode_seconds_max"] < 2.0  # an untrained policy falls within about a second


def test_a_folder_without_a_run_is_refused_in_one_line(tmp_path, capsys):
    falls = load_benchmark("efficacy_falls")
    assert falls.main([str(tmp_path / "nothing")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("efficacy_falls.py: ") and "\n" not in err


def test_probes_measure_how_long_the_untrained_humanoid_stays_up_under_each_servo_setting(tmp_path):
    falls = load_benchmark("efficacy_falls")
    out = tmp_path / "probes.json"
    assert falls.main(["--probes", "--episodes", "1", "--motions", "walk", "--no-extra", "--out", str(out)]) == 0
    result = json.loads(out.read_text())
    assert [row["name"] for row in result["rows"]][:2] == ["kp x1", "kp x1, kd=kp*0.1"] and len(result["rows"]) == 8
    for row in result["rows"]:
        for policy in ("zero", "reference"):
            assert 0.0 < row[policy]["mean_s"] < 10.0 and row[policy]["finite"] is not None
    default = next(row for row in result["rows"] if row["name"] == "kp x1")
    assert default["reference"]["joint_error_0.3s"] < 0.2  # replaying the clip's targets tracks its joints


def test_probes_and_run_folders_are_exclusive(capsys):
    falls = load_benchmark("efficacy_falls")
    with pytest.raises(SystemExit) as exit_info:
        falls.main([])
    assert exit_info.value.code == 2 and "--probes" in capsys.readouterr().err
