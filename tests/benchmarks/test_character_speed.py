"""benchmarks/character_speed.py: both characters' step time and clip replay, as JSON."""

from __future__ import annotations

import json

from helpers import load_benchmark


def test_quick_mode_times_and_replays_both_characters(capsys) -> None:
    assert load_benchmark("character_speed").main(["--quick"]) == 0
    result = json.loads(capsys.readouterr().out)
    assert set(result["characters"]) == {"cmu_humanoid", "humanoid3d"}
    for name, entry in result["characters"].items():
        speed, walk = entry["speed"], entry["replay"]["walk"]
        assert speed["env_step_us"] > 0 and speed["raw_step_us"] > 0, name  # no order: timings on a shared machine
        assert 0 < walk["seconds_min"] <= walk["seconds_mean"] <= walk["seconds_max"] <= 10.0
        assert sum(walk["ends"].values()) == walk["episodes"] == 2
    assert result["characters"]["humanoid3d"]["speed"]["hinges"] == 28


def test_an_unknown_character_is_refused(capsys) -> None:
    assert load_benchmark("character_speed").main(["--characters", "robot9"]) == 2
    assert "--characters: unknown 'robot9'" in capsys.readouterr().err
