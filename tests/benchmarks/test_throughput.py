"""benchmarks/throughput.py --quick --json runs every variant (the per-step one through the main-process scorer)."""

from __future__ import annotations

import json

import pytest

from helpers import load_benchmark
from sb3_tempo.configs import CONFIGS
from sb3_tempo.discriminators import resolve_score_dtype


@pytest.mark.slow
def test_throughput_benchmark_quick_mode(capsys):
    module = load_benchmark("throughput")
    assert module.main(["--quick", "--json", "--steps", "384"]) == 0
    results = json.loads(capsys.readouterr().out)
    assert set(results["training_steps_per_s"]) == {"bare", "amp", "tempo_per_step", "tempo_batched", "amp_float32", "tempo_batched_float32"}
    assert all(value > 0 for value in results["training_steps_per_s"].values())
    assert results["ratios"]["bytes_per_frame_w60_over_w30"] == 1.0 and results["targets"]["bytes_per_frame_w60_over_w30"][2]
    for run in results["training_runs"]["tempo_batched"] + results["training_runs"]["tempo_batched_float32"]:
        assert run["disc_updates"] == CONFIGS["run4"].disc_updates  # trained once: after the third rollout (384 >= the 300-frame warm start)
    assert results["training_runs"]["tempo_per_step"][0]["disc_updates"] == CONFIGS["run4"].disc_updates
    assert results["training_runs"]["tempo_batched_float32"][0]["score_dtype"] == "float32"
    assert results["training_runs"]["tempo_batched"][0]["score_dtype"] == resolve_score_dtype("auto")
    error = results["bfloat16_error"]
    assert error["windows"] == 2048 and 0 < error["max_abs_d_error_policy"] < 0.05 and error["max_abs_d_error_reference"] < 0.05
    scoring = results["scoring_us_per_sample"]
    assert 0 < scoring["tempo_w30_rollout_us"] and 0 < scoring["tempo_w30_rollout_float32_us"]
    assert set(results["targets"]) == {"tempo_batched_over_amp", "rollout_score_over_env_step", "batched_score_over_env_step", "bytes_per_frame_w60_over_w30"}
    floor = results["float32_floor"]
    assert floor["multiply_adds_per_window"] == 127 * 1024 + 30 * 127 * 1024 + 2 * (1024 * 1024 + 1024)
    assert floor["us"] > 0 and floor["gemm_macs_per_s"] > 0
    assert results["settings"]["scoring_batch"] == 256  # --quick's batch; the full run scores 1,024 windows a call
    assert scoring["tempo_w30_batched_us"] < scoring["tempo_w30_batch1_us"]
