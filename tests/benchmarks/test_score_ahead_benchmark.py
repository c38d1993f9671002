"""benchmarks/score_ahead.py times rollouts with the scoring during the rollout on and off, in turn, in one training."""

from __future__ import annotations

import json

from helpers import load_benchmark


def test_score_ahead_times_both_ways_in_turn(capsys, one_torch_thread):
    bench = load_benchmark("score_ahead")
    assert bench.main(["--rollouts", "4", "--quick", "--n-steps", "8", "--config", "run1", "--json"]) == 0
    result = json.loads(capsys.readouterr().out)
    periods = result["periods_s"]
    assert len(periods["ahead"]) == len(periods["at_end"]) == 2 and all(p > 0 for way in periods.values() for p in way)
    assert result["rollout_steps"] == 8 * 16 and result["ahead_over_at_end"] > 0
    assert result["steps_per_s"]["ahead"] == result["rollout_steps"] / result["mean_period_s"]["ahead"]
    assert bench.main(["--rollouts", "1"]) == 2
