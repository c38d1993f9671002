"""benchmarks/recipe_speed.py trains each recipe and reports its steps/s and the ratio."""

from __future__ import annotations

import json

from helpers import load_benchmark


def test_recipe_speed_reports_each_recipe_and_the_ratio(capsys, one_torch_thread):
    speed = load_benchmark("recipe_speed")
    assert speed.main(["--steps", "256", "--quick"]) == 0
    result = json.loads(capsys.readouterr().out)
    assert set(result["best_steps_per_s"]) == {"paper", "practical"}
    assert all(rate > 0 for rate in result["best_steps_per_s"].values())
    assert result["practical_over_paper"] == result["best_steps_per_s"]["practical"] / result["best_steps_per_s"]["paper"]
    assert speed.main(["--steps", "8"]) == 2
