"""benchmarks/tempo_sensitivity.py: the clip played at other cadences, scored by a saved
discriminator, beside the policy frames of its state file."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
from helpers import load_benchmark, ppo, vec_env

from sb3_tempo.motion import load_motion
from sb3_tempo.training import TempoCallback


def test_a_quicker_clip_keeps_its_ground_speed_only_when_asked():
    sensitivity = load_benchmark("tempo_sensitivity")
    clip = load_motion("walk")
    speed = np.linalg.norm(clip.cycle_offset[:2]) / clip.duration
    for same_speed, expected in ((True, speed), (False, 1.5 * speed)):
        quick = sensitivity.played_faster(clip, 1.5, same_speed)
        assert quick.duration == pytest.approx(clip.duration / 1.5)
        assert np.linalg.norm(quick.cycle_offset[:2]) / quick.duration == pytest.approx(expected)
        travelled = np.linalg.norm(quick.qpos_at(np.array([0.5 * quick.duration]))[0, :2] - quick.qpos[0, :2])
        assert travelled / (0.5 * quick.duration) == pytest.approx(expected, rel=0.3)  # half a cycle's ground, at that speed
        np.testing.assert_allclose(quick.qpos[:, 7:], clip.qpos[:, 7:])  # the same poses, sooner
        np.testing.assert_allclose(quick.qvel[:, 6:], 1.5 * clip.qvel[:, 6:])  # joints turn 1.5x as fast
    assert sensitivity.played_faster(clip, 1.0, True).duration == pytest.approx(clip.duration)


def test_a_state_file_is_scored_on_each_cadence_and_its_policy_frames(tmp_path, capsys):
    sensitivity = load_benchmark("tempo_sensitivity")
    torch.set_num_threads(1)
    env = vec_env("run4", n_envs=1, motion="walk")
    callback = TempoCallback(env, discriminator_updates=1, seed=0)
    ppo(env, n_steps=64).learn(64, callback=callback)
    callback.save(tmp_path / "tempo.pt")
    argv = [f"run4={tmp_path / 'tempo.pt'}", "--windows", "8", "--factors", "1", "1.5", "--json", "--out", str(tmp_path / "s.json")]
    assert sensitivity.main(argv) == 0
    report = json.loads(capsys.readouterr().out)
    assert json.loads((tmp_path / "s.json").read_text()) == report
    entry = report["discriminators"]["run4"]
    assert entry["levels"] == ["local", "global"] and entry["control_dt"] == pytest.approx(1 / 30)
    assert [row["variant"] for row in entry["rows"]] == ["clip", "scaled", "same_speed", "policy"]
    clip_row, quick_row = entry["rows"][0], entry["rows"][2]
    assert quick_row["cycle_s"] == pytest.approx(clip_row["cycle_s"] / 1.5)
    for row in entry["rows"]:
        assert {"d", "d/local", "d/global"} <= set(row) and all(0.0 < row[key] < 1.0 for key in ("d", "d/local", "d/global"))
        assert row["d"] == pytest.approx(0.5 * row["d/local"] + 0.5 * row["d/global"], abs=1e-5)  # run4's fixed weights
    assert quick_row["d/global"] != pytest.approx(clip_row["d/global"], abs=1e-6)  # the window sees the cadence
    with pytest.raises(SystemExit):
        sensitivity.main([str(tmp_path / "missing.pt")])
    assert "expected NAME=PATH of an existing tempo.pt" in capsys.readouterr().err
