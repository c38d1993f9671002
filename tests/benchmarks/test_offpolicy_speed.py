"""benchmarks/offpolicy_speed.py trains each (off-policy algorithm, configuration) and reports steps/s against SAC's."""

from __future__ import annotations

import json

from helpers import load_benchmark
from sb3_tempo.recipes import get_recipe


def test_offpolicy_speed_reports_each_algorithm_against_sac(capsys, one_torch_thread):
    speed = load_benchmark("offpolicy_speed")
    argv = ["--steps", "16", "--learning-starts", "16", "--quick", "--json", "--algorithms", "sac", "crossq-qf256", "--configs", "bare", "run1"]
    assert speed.main(argv) == 0
    result = json.loads(capsys.readouterr().out)
    assert set(result["best_steps_per_s"]) == {f"{name}/{config}" for name in ("sac", "crossq-qf256") for config in ("bare", "run1")}
    assert all(rate > 0 for rate in result["best_steps_per_s"].values())
    assert result["over_sac"]["sac/run1"] == 1.0 and result["over_sac"]["crossq-qf256/run1"] > 0
    assert result["algorithms"] == {"sac": "stable_baselines3:SAC", "crossq-qf256": "sb3_contrib:CrossQ"}
    assert isinstance(result["machine"]["native_bfloat16"], bool)
    assert speed.main(["--steps", "8"]) == 2


def test_each_probe_builds_the_algorithm_and_critics_it_names():
    speed = load_benchmark("offpolicy_speed")
    small, default = speed.algorithm_recipe("crossq-qf256").algorithm, speed.algorithm_recipe("crossq").algorithm
    assert small.algorithm == default.algorithm == "sb3_contrib:CrossQ" and "tau" not in small.model_kwargs()
    assert small == get_recipe("crossq").algorithm and small.model_kwargs()["policy_kwargs"]["net_arch"] == [256, 256]
    assert default.model_kwargs()["policy_kwargs"]["net_arch"]["qf"] == [1024, 1024]
    assert speed.algorithm_recipe("tqc").algorithm.algorithm == "sb3_contrib:TQC"
