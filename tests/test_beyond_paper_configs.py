"""Configurations beyond the paper: window="auto", four-level hierarchies, separation weights."""

from __future__ import annotations

import json

import numpy as np
import pytest
from stable_baselines3.common.logger import configure

from sb3_tempo.callback import TempoCallback, level_log_keys
from sb3_tempo.configs import ALL_CONFIGS, BEYOND_PAPER_CONFIGS, CONFIGS, TempoConfig, get_config
from sb3_tempo.motion import load_motion
from test_callback import ppo, vec_env


def test_beyond_paper_configs_are_data():
    assert list(BEYOND_PAPER_CONFIGS) == ["run5_auto", "run6_multiscale", "run7_adaptive_weights"]
    assert list(ALL_CONFIGS) == list(CONFIGS) + list(BEYOND_PAPER_CONFIGS)
    assert get_config("run7_adaptive_weights").weighting == "separation"
    for config in ALL_CONFIGS.values():
        assert TempoConfig.from_dict(config.to_dict()) == config


def test_auto_window_config_measures_the_clip():
    config = get_config("run5_auto").replace(hidden_sizes=(8,))
    for motion, frames in (("walk", 38), ("jog", 25), ("run", 24)):
        clip = load_motion(motion)
        assert config.window_for(motion, clip=clip) == frames == round(clip.duration * 30)
        assert config.build_discriminator(motion, clip=clip, control_freq=60.0).windows == (1, 2 * frames)
    assert config.replace(auto_cycles=1.5).window_for("walk", clip=load_motion("walk")) == 57
    with pytest.raises(ValueError, match="run5_auto.*clip"):
        config.window_for("walk")


def test_multiscale_configs_build_four_levels():
    for name in ("run6_multiscale", "run7_adaptive_weights"):
        disc = get_config(name).replace(hidden_sizes=(8,)).build_discriminator("walk")
        assert disc.windows == (1, 15, 30, 60) and disc.level_names == ["local", "w15", "w30", "global"]
        assert disc.weighting == get_config(name).weighting
    with pytest.raises(ValueError, match="weights"):
        TempoConfig(name="bad", window=60, windows=(1, 15, 60), weights=(0.5, 0.5))
    with pytest.raises(ValueError, match="window"):
        TempoConfig(name="bad", window=30, windows=(1, 15, 60), weights=(0.4, 0.3, 0.3))
    with pytest.raises(ValueError, match="weighting"):
        TempoConfig(name="bad", window=30, weighting="sometimes")


@pytest.mark.parametrize("name", ["run5_auto", "run7_adaptive_weights"])
def test_beyond_paper_configs_train_and_log_level_weights(name, tmp_path):
    config = get_config(name).replace(hidden_sizes=(16, 16), warm_start=40)
    env = vec_env(config, n_envs=1)
    model = ppo(env, n_steps=64)
    model.set_logger(configure(str(tmp_path), ["json"]))
    callback = TempoCallback(env, discriminator_updates=4, seed=0)
    model.learn(256, callback=callback)
    disc = callback.discriminator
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
        assert disc.current_weights() != pytest.approx((0.25,) * 4, abs=1e-3)  # they followed the data
        assert tempo_rows[-1]["tempo/weight_global"] == pytest.approx(disc.current_weights()[-1], abs=1e-6)
    env.close()
