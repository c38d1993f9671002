"""benchmarks/recipe_speed.py trains each (recipe, env path, configuration) and reports steps/s and the ratios."""

from __future__ import annotations

import json
import sys

from helpers import load_benchmark


def test_recipe_speed_reports_each_path_and_the_ratios(capsys, one_torch_thread):
    speed = load_benchmark("recipe_speed")
    assert speed.main(["--steps", "512", "--quick", "--json", "--paths", "today", "batched", "--configs", "bare", "run1"]) == 0
    result = json.loads(capsys.readouterr().out)
    best = result["best_steps_per_s"]
    assert set(best) == {f"practical/{path}/{config}" for path in ("today", "batched") for config in ("bare", "run1")}
    assert all(rate > 0 for rate in best.values())
    # figures of different CPUs differ (bfloat16 in hardware or not): the record names the CPU
    assert result["machine"]["cpu"] and isinstance(result["machine"]["native_bfloat16"], bool)
    assert result["allocator_kept"] == sys.platform.startswith("linux")  # training's allocator settings, as the record says
    assert speed.main(["--steps", "8"]) == 2


def test_each_path_trains_on_what_it_names():
    speed = load_benchmark("recipe_speed")
    today, batched = speed.path_recipe("practical", "today"), speed.path_recipe("practical", "batched")
    assert not today.ppo.batched_env and batched.ppo.batched_env and (today.ppo.n_envs, today.ppo.n_steps) == (8, 256)
    assert today.tempo_config("run4").disc_train_dtype == "float32" and today.tempo_config("run4").grad_penalty_every == 1
    assert batched.tempo_config("run4").grad_penalty_every == 4


def test_ratios_name_the_targets():
    speed = load_benchmark("recipe_speed")
    best = {"p/today/run4": 500.0, "p/batched/run4": 1000.0, "p/batched/bare": 1250.0}
    assert speed.ratios(best, "p") == {"p:run4_batched_over_today": 2.0, "p:run4_over_bare_batched": 0.8}
