"""The five paper configurations and PPO settings as data; TempoConfig validation."""

from __future__ import annotations

import pytest

from sb3_tempo.configs import CONFIGS, PAPER_PPO, TempoConfig, get_config


def test_the_five_runs():
    assert list(CONFIGS) == ["run0", "run1", "run2", "run3", "run4"]
    assert CONFIGS["run0"].baseline_amp and CONFIGS["run0"].window is None
    assert (CONFIGS["run1"].window, CONFIGS["run1"].weights) == (30, (0.5, 0.5))
    assert (CONFIGS["run2"].window, CONFIGS["run2"].weights) == (30, (0.7, 0.3))
    assert (CONFIGS["run3"].window, CONFIGS["run3"].weights) == (60, (0.5, 0.5))
    assert [CONFIGS["run4"].window_for(m) for m in ("walk", "jog", "run")] == [60, 45, 30]
    for config in CONFIGS.values():
        assert config.hidden_sizes == (1024, 1024) and config.disc_lr == 1e-3 and config.disc_batch_size == 32
        assert config.replay_capacity == 100_000 and config.warm_start == 300 and config.reward_transform == "d"
        assert (config.task_weight, config.style_weight, config.grad_penalty, config.logit_reg) == (0.0, 1.0, 0.0, 0.0)


def test_build_discriminator_per_motion():
    small = {name: config.replace(hidden_sizes=(8,)) for name, config in CONFIGS.items()}
    assert small["run0"].build_discriminator("walk").level_names == ["amp"]
    disc = small["run2"].build_discriminator("run")
    assert disc.windows == (1, 30) and disc.weights == (0.7, 0.3) and disc.hidden_sizes == (8,)
    assert small["run4"].build_discriminator("walk").max_window == 60
    assert small["run4"].build_discriminator("jog").max_window == 45
    assert small["run3"].build_discriminator("jog").max_window == 60  # fixed windows ignore the motion


def test_paper_ppo_settings():
    assert PAPER_PPO.ppo_kwargs() == dict(clip_range=0.2, actor_lr=2e-4, critic_lr=1e-3, batch_size=32)
    assert (PAPER_PPO.total_timesteps, PAPER_PPO.log_interval) == (10_000, 100)


def test_get_config_and_round_trip():
    assert get_config("run3") is CONFIGS["run3"]
    assert get_config(CONFIGS["run1"]) is CONFIGS["run1"]
    with pytest.raises(ValueError, match="'run5'.*run0, run1, run2, run3, run4"):
        get_config("run5")
    for config in CONFIGS.values():
        assert TempoConfig.from_dict(config.to_dict()) == config
    with pytest.raises(ValueError, match="unknown field.*windw"):
        TempoConfig.from_dict({"name": "x", "windw": 30})


@pytest.mark.parametrize(
    "kwargs, message",
    [
        (dict(window=None), "window must be None exactly when baseline_amp"),
        (dict(window=30, baseline_amp=True), "window must be None exactly when baseline_amp"),
        (dict(window=0), "window: expected a positive int"),
        (dict(window="fixed"), "window: expected a positive int, 'adaptive' or None"),
        (dict(weights=(0.6, 0.6)), "weights: .*summing to 1"),
        (dict(reward_transform="exp"), "reward_transform: expected one of d, neg_log, lsgan"),
        (dict(disc_batch_size=0), "disc_batch_size"),
    ],
)
def test_invalid_configs(kwargs, message):
    with pytest.raises(ValueError, match=message):
        TempoConfig(name="bad", **kwargs)
