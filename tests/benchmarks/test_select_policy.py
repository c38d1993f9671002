"""benchmarks/select_policy.py: the gait rule, its cache, and that only the chosen policy meets the test seeds."""

from __future__ import annotations

import json

import pytest
from helpers import load_benchmark, saved_walk_run


def row(name, seconds, stride_error, period=1.0):
    return {"name": name, "episode_seconds_mean": seconds, "stride_error": stride_error, "stride_period": period}


def test_the_rule_takes_the_closest_stride_among_long_enough_candidates():
    select = load_benchmark("select_policy")
    rows = [row("short", 2.9, 0.01), row("long", 7.0, 0.30), row("close", 4.0, 0.12), row("no strides", 9.0, None)]
    assert select.choose(rows, min_seconds=3.0) == "close"
    assert select.choose(rows, min_seconds=2.0) == "short"
    assert select.choose(rows, min_seconds=8.0) is None  # the one long enough has no two-cycle episode
    assert select.choose([row("a", 3.0, 0.1), row("b", 5.0, 0.1)], min_seconds=3.0) == "b"  # tie: longer episodes


def test_seed_ranges_and_candidate_names_parse_or_fail_with_the_argument():
    select = load_benchmark("select_policy")
    assert select.parse_seeds("10:3") == [10, 11, 12]
    for bad in ("10", "10:0", "a:2"):
        with pytest.raises(ValueError, match="FIRST:COUNT"):
            select.parse_seeds(bad)
    assert select.parse_candidate("s1=runs/a")[0] == "s1" and str(select.parse_candidate("runs/a")[0]) == "runs/a"
    assert select._ranges([1, 2, 3, 7, 8]) == [[1, 3], [7, 8]]


def fake_figures(seconds, stride_period):
    error = None if stride_period is None else abs(stride_period - 1.2) / 1.2
    return {"episode_seconds_mean": seconds, "episode_seconds_max": seconds, "gait_searched_episodes": 3, "clip_period": 1.2,
            "stride_period": stride_period, "stride_error": error, "strides_within_tolerance": 1}  # fmt: skip


def test_only_the_chosen_candidate_plays_the_test_seeds_and_the_cache_spares_replays(tmp_path, monkeypatch):
    select = load_benchmark("select_policy")
    figures = {"a": fake_figures(6.0, 0.8), "b": fake_figures(4.0, 1.1), "c": fake_figures(2.0, 1.2)}
    for name in figures:
        (tmp_path / name).mkdir()
        (tmp_path / name / "model.zip").write_bytes(name.encode())
    played = []

    def play(folder, seeds):
        played.append((folder.name, seeds[0]))
        return figures[folder.name]

    monkeypatch.setattr(select, "play", play)
    candidates = [(name, tmp_path / name) for name in figures]
    report = select.select(candidates, [1, 2, 3], 3.0, [100, 101], cache=tmp_path / "cache")
    assert report["chosen"] == "b" and report["test"]["folder"] == str(tmp_path / "b")
    assert played == [("a", 1), ("b", 1), ("c", 1), ("b", 100)]
    assert report["selection_seeds"] == [[1, 3]] and report["test"]["seeds"] == [[100, 101]]
    played.clear()
    again = select.select(candidates, [1, 2, 3], 3.0, [], cache=tmp_path / "cache")
    assert played == [] and again["candidates"] == report["candidates"] and again["test"] is None
    (tmp_path / "a" / "model.zip").write_bytes(b"retrained")  # a new model is played again
    select.select(candidates, [1, 2, 3], 3.0, [], cache=tmp_path / "cache")
    assert played == [("a", 1)]
    with pytest.raises(ValueError, match="unseen seeds"):
        select.select(candidates, [1, 2, 3], 3.0, [3, 4])
    with pytest.raises(ValueError, match="distinct names"):
        select.select([candidates[0], candidates[0]], [1], 3.0, [])


def test_a_saved_run_is_played_on_the_selection_seeds(tmp_path, capsys):
    select = load_benchmark("select_policy")
    folder = saved_walk_run(tmp_path / "run")
    out = tmp_path / "selection.json"
    assert select.main([f"untrained={folder}", "--selection", "7:2", "--test", "50:1", "--out", str(out)]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report == json.loads(out.read_text())
    (candidate,) = report["candidates"]
    assert candidate["name"] == "untrained" and candidate["episodes"] == 2 and candidate["clip_period"] > 1.0
    assert report["chosen"] is None and report["test"] is None  # it falls at once: not eligible, nothing tested
    assert select.main([str(folder), "--markdown", "--test", "none"]) == 0 and "| untrained" not in capsys.readouterr().out
    assert select.main([f"x={tmp_path / 'missing'}"]) == 2
    assert "missing: expected a policy folder with model.zip" in capsys.readouterr().err
