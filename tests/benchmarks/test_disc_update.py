"""benchmarks/disc_update.py times each cheaper discriminator update and measures its separation."""

from __future__ import annotations

import json
import sys

from helpers import load_benchmark


def test_disc_update_reports_cost_and_separation_per_variant(capsys, one_torch_thread):
    bench = load_benchmark("disc_update")
    assert bench.main(["--quick", "--json", "--variants", "today", "bf16+lazy_gp4", "--config", "run1"]) == 0
    result = json.loads(capsys.readouterr().out)
    assert result["machine"]["cpu"] and isinstance(result["machine"]["native_bfloat16"], bool)
    assert result["allocator_kept"] == sys.platform.startswith("linux")
    today, cheap = result["variants"]
    assert (today["variant"], cheap["variant"]) == ("today", "bf16+lazy_gp4")
    assert today["samples_per_rollout"] == cheap["samples_per_rollout"] == 320
    assert cheap["train_dtype"] == "bfloat16" and today["train_dtype"] == "float32"
    assert today["speedup_vs_today"] == 1.0 and cheap["speedup_vs_today"] > 0
    for row in result["variants"]:
        assert row["s_per_rollout"] > 0 and set(row["separation_by_level"]) == {"local", "global"}
        assert -1.0 <= row["separation"] <= 1.0 and 0.0 <= row["accuracy"] <= 1.0
