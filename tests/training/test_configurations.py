"""Every paper configuration trains 1,000 steps through TempoCallback and logs every key."""

from __future__ import annotations

import json

import numpy as np
import pytest
from stable_baselines3.common.logger import configure

from helpers import make_env, small
from sb3_tempo.configs import CONFIGS, PAPER_PPO
from sb3_tempo.ppo import TempoPPO
from sb3_tempo.training import LOG_KEYS, TempoCallback, level_log_keys

TRAIN_STEPS = 1000


@pytest.mark.slow
@pytest.mark.parametrize("name", list(CONFIGS))
def test_each_configuration_trains_1000_steps_and_logs_every_key(name, tmp_path):
    # run4 keeps the paper's 2x1024 discriminators; the others use small nets for speed.
    config = CONFIGS[name].replace(warm_start=300) if name == "run4" else small(name, warm_start=300, hidden_sizes=(64, 64))
    env = make_env(config, time_limit=2.0)
    model = TempoPPO(
        "MlpPolicy", env, n_steps=250, n_epochs=2, policy_kwargs=dict(net_arch=[64, 64]), seed=0,
        **{k: v for k, v in PAPER_PPO.ppo_kwargs().items() if k != "batch_size"}, batch_size=50,
    )  # fmt: skip
    model.set_logger(configure(str(tmp_path), ["csv", "json"]))
    callback = TempoCallback(env, discriminator_updates=4, log_interval=PAPER_PPO.log_interval, seed=0)
    model.learn(TRAIN_STEPS, callback=callback)
    assert callback.discriminator.config()["hidden_sizes"] == ([1024, 1024] if name == "run4" else [64, 64])
    assert callback.disc_updates_done == 4 * 3  # every rollout once 300 frames are in (rollout 2 on)
    rows = [json.loads(line) for line in (tmp_path / "progress.json").read_text().splitlines()]
    tempo_rows = [row for row in rows if "time/fps" not in row]
    assert [row["tempo/buffer_size"] for row in tempo_rows][-1] == TRAIN_STEPS
    assert len(tempo_rows) == TRAIN_STEPS // PAPER_PPO.log_interval
    levels = callback.discriminator.level_names
    assert levels == (["amp"] if name == "run0" else ["local", "global"])
    for key in list(LOG_KEYS) + level_log_keys(levels):
        values = [row[key] for row in tempo_rows]
        assert np.all(np.isfinite(values)), (key, values)
    late = tempo_rows[-1]
    assert late["tempo/d_ref"] > late["tempo/d_policy"]  # the discriminator learned something
    assert 0.0 <= late["tempo/reward_mean"] <= 1.0
