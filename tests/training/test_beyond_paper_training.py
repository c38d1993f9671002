"""Configurations beyond the paper train through TempoCallback: window="auto" measures the clip,
run7's separation weights follow the data, and every level's keys reach SB3's logger."""

from __future__ import annotations

import json

import numpy as np
import pytest
from stable_baselines3.common.logger import configure

from helpers import ppo, vec_env
from sb3_tempo.configs import get_config
from sb3_tempo.motion import load_motion
from sb3_tempo.training import TempoCallback, level_log_keys


@pytest.mark.parametrize("name", ["run5_auto", "run7_adaptive_weights"])
def test_beyond_paper_configs_train_and_log_level_weights(name, tmp_path):
    config = get_config(name).replace(hidden_sizes=(16, 16), warm_start=40)
    env = vec_env(config, n_envs=1)
    model = ppo(env, n_steps=64)
    model.set_logger(configure(str(tmp_path), ["json"]))
    callback = TempoCallback(env, discriminator_updates=4, seed=0)
    model.learn(256, callback=callback)
    disc = callback.discriminator
    assert callback.disc_updates_done > 0
    rows = [json.loads(line) for line in (tmp_path / "progress.json").read_text().splitlines()]
    tempo_rows = [row for row in rows if "tempo/buffer_size" in row and "time/fps" not in row]
    assert tempo_rows
    for row in tempo_rows:
        assert all(np.isfinite(row[key]) for key in level_log_keys(disc.level_names))
        assert sum(row[f"tempo/weight_{n}"] for n in disc.level_names) == pytest.approx(1.0, abs=1e-5)
    if name == "run5_auto":
        assert disc.windows == (1, round(load_motion("run").duration * 30))
        assert disc.current_weights() == (0.5, 0.5)
    else:
        assert disc.level_names == ["local", "w15", "w30", "global"]
        assert disc.current_weights() != pytest.approx((0.25,) * 4, abs=1e-3)  # they followed the data
        assert tempo_rows[-1]["tempo/weight_global"] == pytest.approx(disc.current_weights()[-1], abs=1e-6)
    env.close()
