"""benchmarks/efficacy_compare.py: curves of runs from several folders, compared at equal steps."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from helpers import load_benchmark


def write_run(folder: Path, config: str, seed: int, lengths: list[float], every: int = 25_000) -> None:
    curve = [{"step": i * every, "episode_seconds_mean": value, "pose_error_1s": 0.3} for i, value in enumerate(lengths)]
    (folder / "runs").mkdir(parents=True, exist_ok=True)
    run = {"name": f"{config}-seed{seed}", "config": config, "seed": seed, "curve": curve}
    (folder / "runs" / f"{config}-seed{seed}.json").write_text(json.dumps(run))


def test_ratios_pair_seeds_at_equal_steps_across_folders(tmp_path):
    compare = load_benchmark("efficacy_compare")
    write_run(tmp_path / "a", "tracking", 0, [0.4, 1.0, 2.0])
    write_run(tmp_path / "a", "run4", 0, [0.4, 0.5, 1.8])
    write_run(tmp_path / "b", "tracking", 1, [0.4, 1.0, 1.0])
    write_run(tmp_path / "b", "run4", 1, [0.4, 1.0, 1.0, 3.0])  # longer: its 75k point has no yardstick
    write_run(tmp_path / "c", "run4", 1, [0.4, 0.1])  # the same run, shorter: the longer one is kept
    assert compare.main([str(tmp_path / d) for d in "abc"] + ["--every", "25000", "--out", str(tmp_path / "out")]) == 0
    table = json.loads((tmp_path / "out" / "compare.json").read_text())
    ratios = {int(k): v for k, v in table["ratio_to_yardstick"]["run4"].items()}
    assert ratios[25_000]["mean"] == pytest.approx((0.5 + 1.0) / 2) and ratios[25_000]["min"] == pytest.approx(0.5)
    assert ratios[50_000]["mean"] == pytest.approx((0.9 + 1.0) / 2) and ratios[50_000]["n"] == 2
    assert 75_000 not in ratios
    assert table["ratio_over_curve"]["run4"] == {"mean": pytest.approx((0.75 + 0.95) / 2), "steps": 2}
    run4 = {int(k): v for k, v in table["configs"]["run4"]["at"].items()}
    assert run4[75_000] == {"mean": 3.0, "min": 3.0, "max": 3.0, "n": 1}
    text = (tmp_path / "out" / "compare.md").read_text()
    assert "| run4 | 0,1 |" in text and "0.75 (0.50; 2)" in text
    assert (tmp_path / "out" / "compare.png").is_file()


def test_a_labelled_folder_is_a_variant_of_its_configurations(tmp_path):
    compare = load_benchmark("efficacy_compare")
    write_run(tmp_path / "a", "tracking", 0, [0.4, 1.0])
    write_run(tmp_path / "a", "run4", 0, [0.4, 0.5])
    write_run(tmp_path / "b", "run4", 0, [0.4, 0.8])
    table = compare.compare(compare.load_runs([tmp_path / "a", f"{tmp_path / 'b'}=alive"]), "episode_seconds_mean", 25_000)
    assert set(table["configs"]) == {"tracking", "run4", "run4 (alive)"}
    assert table["ratio_to_yardstick"]["run4 (alive)"][25_000]["mean"] == pytest.approx(0.8)
    assert table["ratio_to_yardstick"]["run4"][25_000]["mean"] == pytest.approx(0.5)


def test_bad_folders_and_files_get_one_line_errors(tmp_path, capsys):
    compare = load_benchmark("efficacy_compare")
    assert compare.main([str(tmp_path)]) == 2
    assert f"{tmp_path}: no runs/*.json" in capsys.readouterr().err
    (tmp_path / "runs").mkdir()
    (tmp_path / "runs" / "broken.json").write_text("{")
    assert compare.main([str(tmp_path)]) == 2
    assert "broken.json: not an efficacy run" in capsys.readouterr().err


def test_the_recorded_command_runs_again_as_written(tmp_path):
    import shlex

    compare = load_benchmark("efficacy_compare")
    write_run(tmp_path / "a", "tracking", 0, [0.4, 1.0])
    write_run(tmp_path / "a b", "run4", 0, [0.4, 0.8])
    argv = [str(tmp_path / "a"), f"{tmp_path / 'a b'}=alive, reward x0.1", "--every", "25000", "--out", str(tmp_path / "out")]
    assert compare.main(argv) == 0
    command = (tmp_path / "out" / "compare.md").read_text().splitlines()[0].strip("`")
    assert shlex.split(command) == ["python", "benchmarks/efficacy_compare.py", *argv]


def test_the_plot_legend_says_where_seeds_stop(tmp_path):
    compare = load_benchmark("efficacy_compare")
    for seed, length in ((0, 5), (1, 3), (2, 3)):
        write_run(tmp_path, "run4", seed, [1.0] * length)
    runs = compare.load_runs([tmp_path])
    assert compare.seed_label(runs) == "3 seeds to 50k, 1 to 100k"
    assert compare.seed_label(runs[1:]) == "2 seeds"
    assert compare.seed_label(runs[:1]) == "1 seed"
