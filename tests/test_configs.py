"""TempoConfig as plain data: the named configurations run0-run7, LevelSpec validation, 0.1
dicts, objective/reward pairing, the PPO settings, and how the builder turns a config and
clips into a discriminator."""

from __future__ import annotations

import ast
import dataclasses
import math
from pathlib import Path

import pytest

from sb3_tempo.configs import (
    ALL_CONFIGS,
    BEYOND_PAPER_CONFIGS,
    CONFIGS,
    PAPER_PPO,
    LevelSpec,
    TempoConfig,
    get_config,
)
from sb3_tempo.discriminators import build_discriminator, clip_windows, level_windows
from sb3_tempo.motion import MotionClip, load_motion

CONFIGS_SOURCE = Path(__file__).resolve().parent.parent / "sb3_tempo" / "configs.py"
ALL_NAMES = ["run0", "run1", "run2", "run3", "run4", "run5_auto", "run6_multiscale", "run7_adaptive_weights"]


# ---------------------------------------------------------------- the named configurations
def test_the_five_runs():
    assert list(CONFIGS) == ["run0", "run1", "run2", "run3", "run4"]
    run0 = CONFIGS["run0"]
    assert run0.baseline_amp and run0.window is None and run0.levels == (LevelSpec(2, 1.0),)
    assert (CONFIGS["run1"].window, CONFIGS["run1"].weights) == (30, (0.5, 0.5))
    assert (CONFIGS["run2"].window, CONFIGS["run2"].weights) == (30, (0.7, 0.3))
    assert (CONFIGS["run3"].window, CONFIGS["run3"].weights) == (60, (0.5, 0.5))
    assert CONFIGS["run4"].levels == (LevelSpec(1, 0.5), LevelSpec("adaptive", 0.5))
    assert [level_windows(CONFIGS["run4"], load_motion(m)) for m in ("walk", "jog", "run")] == [[1, 60], [1, 45], [1, 30]]
    for name, config in CONFIGS.items():
        assert config.name == name and config.objective == "bce" and config.weighting == "fixed"
        assert not config.baseline_amp or name == "run0"
        assert config.hidden_sizes == (1024, 1024) and config.disc_lr == 1e-3 and config.disc_batch_size == 32
        assert config.replay_capacity == 100_000 and config.warm_start == 300 and config.reward_transform == "d"
        assert (config.task_weight, config.style_weight, config.grad_penalty, config.logit_reg) == (0.0, 1.0, 0.0, 0.0)


def test_beyond_paper_configs_are_data():
    assert list(BEYOND_PAPER_CONFIGS) == ["run5_auto", "run6_multiscale", "run7_adaptive_weights"]
    assert list(ALL_CONFIGS) == list(CONFIGS) + list(BEYOND_PAPER_CONFIGS) == ALL_NAMES
    assert get_config("run5_auto").levels == (LevelSpec(1, 0.5), LevelSpec("auto", 0.5))
    for name in ("run6_multiscale", "run7_adaptive_weights"):
        assert get_config(name).windows == (1, 15, 30, 60) and get_config(name).weights == (0.25,) * 4
    assert get_config("run6_multiscale").weighting == "fixed"
    assert get_config("run7_adaptive_weights").weighting == "separation"
    for config in ALL_CONFIGS.values():
        assert TempoConfig.from_dict(config.to_dict()) == config


def test_paper_ppo_settings():
    assert PAPER_PPO.ppo_kwargs() == dict(clip_range=0.2, actor_lr=2e-4, critic_lr=1e-3, batch_size=32)
    assert (PAPER_PPO.total_timesteps, PAPER_PPO.log_interval) == (10_000, 100)


def test_get_config_and_round_trip():
    assert get_config("run3") is CONFIGS["run3"]
    assert get_config("RUN3") is CONFIGS["run3"] and get_config("Run7_Adaptive_Weights") is ALL_CONFIGS["run7_adaptive_weights"]
    assert get_config(CONFIGS["run1"]) is CONFIGS["run1"]
    with pytest.raises(ValueError, match="config: unknown Tempo-Match configuration 'run5'; expected one of " + ", ".join(ALL_NAMES)):
        get_config("run5")
    for config in ALL_CONFIGS.values():
        data = config.to_dict()
        assert data["levels"][-1] == dataclasses.asdict(config.levels[-1])  # plain dicts, for checkpoints
        assert TempoConfig.from_dict(data) == config
    with pytest.raises(ValueError, match="unknown field.*windw"):
        TempoConfig.from_dict({"name": "x", "windw": 30})


def test_constructors_views_and_replace():
    amp = TempoConfig.amp()
    assert amp.name == "amp" and amp.baseline_amp and amp.windows == (2,) and amp.window is None
    pair = TempoConfig.hierarchy("pair", 2, (0.6, 0.4))  # a 2-frame global level is not AMP
    assert not pair.baseline_amp and pair.windows == (1, 2) and pair.window == 2
    deep = TempoConfig.multiscale("deep", (1, 10, "adaptive"), (0.2, 0.3, 0.5), disc_updates=3)
    assert deep.window == "adaptive" and deep.weights == (0.2, 0.3, 0.5) and deep.disc_updates == 3
    assert TempoConfig(levels=((1, 0.5), (30, 0.5))).levels == (LevelSpec(1, 0.5), LevelSpec(30, 0.5))
    run1 = CONFIGS["run1"]
    assert run1.replace(window=45).levels == (LevelSpec(1, 0.5), LevelSpec(45, 0.5))
    assert run1.replace(weights=(0.9, 0.1)).levels == (LevelSpec(1, 0.9), LevelSpec(30, 0.1))
    assert run1.replace(windows=(1, 5, 20), weights=(0.2, 0.3, 0.5)).windows == (1, 5, 20)
    assert run1.replace(hidden_sizes=[8]).hidden_sizes == (8,) and run1.hidden_sizes == (1024, 1024)  # a copy
    with pytest.raises(ValueError, match="weights: expected one weight per level"):
        run1.replace(windows=(1, 5, 20))
    with pytest.raises(dataclasses.FrozenInstanceError):
        run1.disc_lr = 1.0  # type: ignore[misc]


# ---------------------------------------------------------------- validation
@pytest.mark.parametrize(
    "window, weight, message",
    [
        (0, 0.5, "window: expected a positive int, 'adaptive' or 'auto', got 0"),
        (-3, 0.5, "window: expected a positive int"),
        (1.5, 0.5, "window: expected a positive int"),
        (True, 0.5, "window: expected a positive int"),
        ("fixed", 0.5, "window: expected a positive int, 'adaptive' or 'auto', got 'fixed'"),
        (30, -0.1, "weight: expected a non-negative number, got -0.1"),
        (30, math.nan, "weight: expected a non-negative number"),
        (30, math.inf, "weight: expected a non-negative number"),
    ],
)
def test_level_spec_validation_names_the_field(window, weight, message):
    with pytest.raises(ValueError, match=message):
        LevelSpec(window, weight)


def test_level_spec_normalises_its_values():
    level = LevelSpec(30.0, 1)
    assert level == LevelSpec(30, 1.0) and type(level.window) is int and type(level.weight) is float
    assert LevelSpec("auto", 0.5).window == "auto"


@pytest.mark.parametrize(
    "kwargs, message",
    [
        (dict(levels=()), "bad: levels: expected at least one level"),
        (dict(levels=((1, 0.6), (30, 0.6))), r"bad: levels: expected level weights summing to 1, got \(0.6, 0.6\)"),
        (dict(levels=((1, 0.5), ("adaptive", 0.25), (60, 0.25))), "bad: levels: an 'adaptive'/'auto' window may only be the last"),
        (dict(levels=((30, 0.5), (30, 0.5))), "bad: levels: expected strictly increasing windows"),
        (dict(levels=((60, 0.5), (30, 0.5))), "bad: levels: expected strictly increasing windows"),
        (dict(levels=((0, 1.0),)), "window: expected a positive int"),
        (dict(hidden_sizes=()), "bad: hidden_sizes: expected positive layer widths"),
        (dict(hidden_sizes=(8, 0)), "bad: hidden_sizes"),
        (dict(objective="wgan"), "bad: objective: expected one of bce, lsgan, got 'wgan'"),
        (dict(reward_transform="exp"), "bad: reward_transform: expected one of d, neg_log, quadratic, lsgan"),
        (dict(weighting="sometimes"), "bad: weighting: expected one of fixed, separation, learned"),
        (dict(score_dtype="int8"), "bad: score_dtype"),
        (dict(disc_batch_size=0), "bad: disc_batch_size: expected a positive int"),
        (dict(replay_capacity=2.5), "bad: replay_capacity: expected a positive int"),
        (dict(disc_updates=-1), "bad: disc_updates: expected a non-negative int"),
        (dict(disc_lr=0.0), "bad: disc_lr: expected a positive number"),
        (dict(auto_cycles=-1.0), "bad: auto_cycles: expected a positive number"),
        (dict(style_weight=-1.0), "bad: style_weight: expected a finite number >= 0"),
        (dict(grad_penalty=math.inf), "bad: grad_penalty: expected a finite number >= 0"),
        (dict(weight_momentum=1.0), r"bad: weight_momentum: expected a value in \[0, 1\)"),
    ],
)
def test_invalid_configs_name_the_field(kwargs, message):
    with pytest.raises(ValueError, match=message):
        TempoConfig(name="bad", **kwargs)


def test_constructors_validate_their_levels():
    with pytest.raises(ValueError, match=r"weights: expected one weight per level \(3\)"):
        TempoConfig.multiscale("bad", (1, 15, 60), (0.5, 0.5))
    with pytest.raises(ValueError, match="weights: expected one weight per level"):
        TempoConfig.hierarchy("bad", 30, (1.0,))
    with pytest.raises(ValueError, match="window: expected a positive int"):
        TempoConfig.hierarchy("bad", 0)
    with pytest.raises(ValueError, match="bad: levels: expected strictly increasing windows"):
        TempoConfig.hierarchy("bad", 1)  # a 1-frame global window repeats the local level


def test_objective_and_reward_must_pair():
    lsgan = TempoConfig.amp("amp_lsgan", objective="lsgan", reward_transform="lsgan")
    assert lsgan.objective == "lsgan" and lsgan.reward_transform == "lsgan"
    for transform in ("d", "neg_log", "quadratic"):
        assert TempoConfig.amp("ok", reward_transform=transform).reward_transform == transform
        with pytest.raises(ValueError, match=f"bad: reward_transform: the 'lsgan' reward reads the raw output.*objective='lsgan' with reward_transform='{transform}'"):
            TempoConfig.amp("bad", objective="lsgan", reward_transform=transform)
    with pytest.raises(ValueError, match="bad: reward_transform: .*objective='bce' with reward_transform='lsgan'"):
        TempoConfig.amp("bad", reward_transform="lsgan")
    with pytest.raises(ValueError, match="bad: weighting: the 'lsgan' objective supports only 'fixed', got 'separation'"):
        get_config("run7_adaptive_weights").replace(name="bad", objective="lsgan", reward_transform="lsgan")


# ---------------------------------------------------------------- 0.1 dicts
def v01_dict(name: str, window, weights=(0.5, 0.5), baseline_amp: bool = False, windows=None, **changes) -> dict:
    """A ``TempoConfig.to_dict()`` of sb3-tempo 0.1 (its fields, in its order, as its checkpoints store them)."""
    values = {
        "name": name, "window": window, "weights": list(weights), "baseline_amp": baseline_amp,
        "hidden_sizes": [1024, 1024], "disc_lr": 0.001, "disc_batch_size": 32, "disc_updates": 10,
        "replay_capacity": 100000, "warm_start": 300, "reward_transform": "d", "task_weight": 0.0,
        "style_weight": 1.0, "grad_penalty": 0.0, "logit_reg": 0.0, "weight_decay": 0.0, "score_dtype": "auto",
        "windows": None if windows is None else list(windows), "weighting": "fixed", "weight_temperature": 0.25,
        "weight_floor": 0.05, "weight_momentum": 0.9, "auto_cycles": 1.0,
    }  # fmt: skip
    values.update(changes)
    return values


V01_CONFIGS = {
    "run0": v01_dict("run0", None, baseline_amp=True),
    "run1": v01_dict("run1", 30),
    "run2": v01_dict("run2", 30, (0.7, 0.3)),
    "run3": v01_dict("run3", 60),
    "run4": v01_dict("run4", "adaptive"),
    "run5_auto": v01_dict("run5_auto", "auto"),
    "run6_multiscale": v01_dict("run6_multiscale", 60, (0.25,) * 4, windows=(1, 15, 30, 60)),
    "run7_adaptive_weights": v01_dict("run7_adaptive_weights", 60, (0.25,) * 4, windows=(1, 15, 30, 60), weighting="separation"),
}


@pytest.mark.parametrize("name", ALL_NAMES)
def test_0_1_dicts_of_the_named_configs_load_as_today(name):
    assert TempoConfig.from_dict(V01_CONFIGS[name]) == get_config(name)


def test_0_1_dicts_convert_levels_and_the_lsgan_reward():
    custom = TempoConfig.from_dict(v01_dict("mine", 45, (0.8, 0.2), hidden_sizes=[64], reward_transform="lsgan", task_weight=0.5))
    assert custom.levels == (LevelSpec(1, 0.8), LevelSpec(45, 0.2)) and custom.hidden_sizes == (64,)
    assert custom.reward_transform == "quadratic" and custom.objective == "bce"  # 0.1's "lsgan" was 1 - (1 - D)^2
    assert custom.task_weight == 0.5
    for transform in ("d", "neg_log"):
        assert TempoConfig.from_dict(v01_dict("mine", 30, reward_transform=transform)).reward_transform == transform
    # a 0.1 dict with only some of its fields: the 0.1 defaults fill the rest
    assert TempoConfig.from_dict({"name": "short", "window": 30}).levels == (LevelSpec(1, 0.5), LevelSpec(30, 0.5))
    assert TempoConfig.from_dict({"name": "short", "baseline_amp": True}).baseline_amp
    # today's dicts with an lsgan objective keep their reward
    lsgan = TempoConfig.amp("amp_lsgan", objective="lsgan", reward_transform="lsgan")
    assert TempoConfig.from_dict(lsgan.to_dict()) == lsgan
    with pytest.raises(ValueError, match="weights: expected one weight per level"):
        TempoConfig.from_dict(v01_dict("bad", 60, (0.5, 0.5), windows=(1, 15, 60)))
    with pytest.raises(ValueError, match="unknown field.*colour"):
        TempoConfig.from_dict(v01_dict("bad", 30, colour="red"))


# ---------------------------------------------------------------- configs import nothing from the package
def test_configs_imports_nothing_from_the_package():
    """configs.py is data: no import statement (lazy ones in functions included) names sb3_tempo."""
    tree = ast.parse(CONFIGS_SOURCE.read_text(), filename=str(CONFIGS_SOURCE))
    imported = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            imported += [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            assert node.level == 0, f"relative import in configs.py: line {node.lineno}"
            imported.append(node.module or "")
    assert imported and not [name for name in imported if name.split(".")[0] == "sb3_tempo"], imported
    assert {name.split(".")[0] for name in imported} <= {"__future__", "dataclasses", "math", "typing"}


# ---------------------------------------------------------------- from a config to a discriminator
def test_build_discriminator_per_motion():
    small = {name: config.replace(hidden_sizes=(8,)) for name, config in CONFIGS.items()}
    walk, jog, run = (load_motion(m) for m in ("walk", "jog", "run"))
    assert build_discriminator(small["run0"], walk).level_names == ["amp"]
    disc = build_discriminator(small["run2"], run)
    assert disc.windows == (1, 30) and disc.weights == (0.7, 0.3) and disc.hidden_sizes == (8,)
    assert build_discriminator(small["run4"], walk).max_window == 60
    assert build_discriminator(small["run4"], jog).max_window == 45
    assert build_discriminator(small["run3"], jog).max_window == 60  # fixed windows ignore the motion
    assert clip_windows(small["run4"], [walk, jog, run]) == [60, 45, 30]
    regularised = small["run1"].replace(grad_penalty=2.0, logit_reg=0.1, weight_decay=1e-3, weighting="learned")
    config = build_discriminator(regularised, run).config()
    assert (config["grad_penalty"], config["logit_reg"], config["weight_decay"], config["weighting"]) == (2.0, 0.1, 1e-3, "learned")
    assert build_discriminator("run1", run).hidden_sizes == (1024, 1024)  # a name is looked up


def test_adaptive_windows_need_a_known_motion_type():
    walk = load_motion("walk")
    dance = MotionClip(walk.qpos, walk.qvel, walk.fps, motion_type="dance")
    with pytest.raises(ValueError, match="run4 \\(window='adaptive'\\): motion_type: no adaptive window for motion type 'dance'"):
        level_windows("run4", dance)
    assert level_windows("run1", dance) == [1, 30]
    # a symbolic window that resolves below a fixed one is caught per clip
    with pytest.raises(ValueError, match="deep: levels: the windows for clip .* are \\[1, 45, 30\\]; expected strictly increasing"):
        level_windows(TempoConfig.multiscale("deep", (1, 45, "adaptive"), (0.2, 0.3, 0.5)), load_motion("run"))


def test_auto_window_config_measures_the_clip():
    config = get_config("run5_auto").replace(hidden_sizes=(8,))
    for motion, frames in (("walk", 38), ("jog", 25), ("run", 24)):
        clip = load_motion(motion)
        assert level_windows(config, clip) == [1, frames] and frames == round(clip.duration * 30)
        assert build_discriminator(config, clip, control_freq=60.0).windows == (1, 2 * frames)
    assert level_windows(config.replace(auto_cycles=1.5), load_motion("walk")) == [1, 57]


def test_multiscale_configs_build_four_levels():
    for name in ("run6_multiscale", "run7_adaptive_weights"):
        disc = build_discriminator(get_config(name).replace(hidden_sizes=(8,)), load_motion("walk"))
        assert disc.windows == (1, 15, 30, 60) and disc.level_names == ["local", "w15", "w30", "global"]
        assert disc.weighting == get_config(name).weighting and disc.current_weights() == pytest.approx((0.25,) * 4)
