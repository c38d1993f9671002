"""Tests of sb3_tempo.motion.periodicity: cycle estimates on synthetic signals, looping clips, real clips."""

from __future__ import annotations

import dataclasses
import json
import logging
from pathlib import Path

import numpy as np
import pytest

from helpers import load_benchmark
from sb3_tempo import rotations as rot
from sb3_tempo.humanoid import NQ, NV
from sb3_tempo.motion import MotionClip, load_motion
from sb3_tempo.motion.deepmimic import load_motion_file
from sb3_tempo.motion.periodicity import CycleEstimate, auto_window, estimate_cycle

DEEPMIMIC_NAMES = ("walk", "jog", "run", "stealthy_walk", "zombie_walk")


def gait_signals(rng: np.random.Generator, period: float, fps: float, duration: float, channels: int = 12) -> np.ndarray:
    """A gait-like vector signal: each channel a fundamental plus harmonics with random phases."""
    t = np.arange(int(duration * fps)) / fps
    phase = 2 * np.pi * t[:, None] / period
    out = np.zeros((t.size, channels))
    for harmonic, amplitude in ((1, 1.0), (2, 0.5), (3, 0.2)):
        offsets = rng.uniform(0, 2 * np.pi, channels)
        gains = amplitude * rng.uniform(0.3, 1.0, channels)
        out += gains * np.sin(harmonic * phase + offsets)
    return out


def looping_clip(hinges: np.ndarray, fps: float) -> MotionClip:
    """A looping clip whose hinge angles are ``hinges`` (T, 56), standing upright at the origin."""
    frames = hinges.shape[0]
    qpos = np.zeros((frames, NQ))
    qpos[:, 2] = 0.9
    qpos[:, 3:7] = rot.quat_from_axis_angle([1.0, 0.0, 0.0], -np.pi / 2)
    qpos[:, 7:] = hinges
    return MotionClip(qpos=qpos, qvel=np.zeros((frames, NV)), fps=fps, loop=True, motion_type="synthetic")


def replayed(clip: MotionClip, speed: float, fps: float = 30.0) -> MotionClip:
    """The clip played ``speed`` times faster, resampled to ``fps``."""
    faster = dataclasses.replace(clip, fps=clip.fps * speed, qvel=clip.qvel * speed)
    return faster.resampled(fps)


# ---------------------------------------------------------------- synthetic signals
@pytest.mark.parametrize(
    "fps, period",
    [(30.0, 1.13), (24.0, 0.871), (60.0, 1.61), (100.0, 0.537), (30.0, 2.05)],
)
def test_synthetic_periods_within_5_percent(fps, period):
    """Several periods, noise, a slow drift and a non-integer period in frames, at several frame rates."""
    rng = np.random.default_rng(int(fps * period * 1000))
    assert abs(period * fps - round(period * fps)) > 0.05  # not a whole number of frames
    signals = gait_signals(rng, period, fps, duration=4.3 * period)
    signals += rng.normal(scale=0.15, size=signals.shape)
    signals += np.linspace(0.0, 0.8, signals.shape[0])[:, None]  # drift: removed by the detrend
    estimate = estimate_cycle(signals, fps=fps)
    assert isinstance(estimate, CycleEstimate) and not estimate.cyclic and estimate.fps == fps
    assert estimate.period == pytest.approx(period, rel=0.05)
    assert estimate.period_frames == pytest.approx(estimate.period * fps)
    assert estimate.frames_at(30.0) == pytest.approx(estimate.period * 30.0)
    assert 0.5 < estimate.score <= 1.0
    json.dumps(estimate.to_dict())  # plain values


def test_not_exactly_periodic_and_short_signals():
    """A tempo that wanders by 4% and amplitudes that swell: the mean period; 1.6 noisy periods suffice."""
    rng = np.random.default_rng(11)
    period, fps = 1.1, 30.0
    t = np.arange(int(6 * period * fps)) / fps
    phase = 2 * np.pi * np.cumsum((1 + 0.04 * np.sin(2 * np.pi * t / 5.1)) / period) / fps
    channels = [
        (1 + 0.3 * np.sin(2 * np.pi * t / 6.6 + c)) * np.sin(phase + o) + 0.3 * np.sin(2 * phase + 2 * o)
        for c, o in enumerate(rng.uniform(0, 2 * np.pi, 10))
    ]
    signals = np.stack(channels, axis=1) + rng.normal(scale=0.2, size=(t.size, 10))
    assert estimate_cycle(signals, fps=fps).period == pytest.approx(period, rel=0.05)
    for seed in range(5):
        short_rng = np.random.default_rng(seed)
        short = gait_signals(short_rng, period, fps, duration=1.6 * period)
        short += short_rng.normal(scale=0.15, size=short.shape)
        assert estimate_cycle(short, fps=fps).period == pytest.approx(period, rel=0.05)
    walk = load_motion("walk")
    played = walk.qpos_at(np.arange(int(2.2 * walk.duration * fps)) / fps)[:, 7:]  # not a loop: 2.2 strides
    assert estimate_cycle(played, fps=fps).period == pytest.approx(walk.duration, rel=0.05)


def test_subharmonics_and_noise_do_not_win():
    """A clean signal has equal peaks at P, 2P, 3P: the shortest is chosen; parabolic refinement is sub-frame."""
    period, fps = 0.9137, 30.0
    signals = gait_signals(np.random.default_rng(5), period, fps, duration=8 * period)
    estimate = estimate_cycle(signals, fps=fps)
    assert estimate.period == pytest.approx(period, rel=0.005)
    peaks = [lag for lag, score in estimate.candidates if score > 0.9]
    assert len(peaks) >= 2 and peaks[1] == pytest.approx(2 * period, rel=0.02)


def test_mirrored_halves_full_vector_vs_symmetric_feature():
    """Left/right channels half a period apart: the full vector repeats per stride, their sum per step."""
    period, fps = 1.2, 30.0
    t = np.arange(int(5 * period * fps)) / fps

    def leg(shift: float) -> np.ndarray:
        phase = 2 * np.pi * (t + shift) / period
        return np.stack([np.sin(phase), 0.5 * np.sin(2 * phase + 1.0) + 0.8 * np.cos(phase)], axis=1)

    left, right = leg(0.0), leg(period / 2)
    full = estimate_cycle(np.concatenate([left, right], axis=1), fps=fps)
    assert full.period == pytest.approx(period, rel=0.02)
    assert full.half_period_score < 0.5
    symmetric = estimate_cycle(left + right, fps=fps)  # "the legs' flexion, whichever leg"
    assert symmetric.period == pytest.approx(period / 2, rel=0.02)


def test_array_as_one_loop():
    """``cyclic=True``: T samples are one cycle, played over several cycles before the search."""
    fps, frames = 30.0, 41
    t = np.arange(frames) / fps
    phase = 2 * np.pi * t / (frames / fps)
    signals = np.stack([np.sin(phase), np.cos(phase) + 0.2 * np.sin(3 * phase)], axis=1)
    estimate = estimate_cycle(signals, fps=fps, cyclic=True)
    assert estimate.cyclic and estimate.period == pytest.approx(frames / fps, rel=0.01)
    with pytest.raises(ValueError, match="no repeating motion"):
        estimate_cycle(signals, fps=fps)  # one cycle, not played as a loop: no second period to find


def test_validation_and_failures_are_named():
    signals = gait_signals(np.random.default_rng(0), 1.0, 30.0, duration=4.0)
    with pytest.raises(ValueError, match="fps"):
        estimate_cycle(signals)
    with pytest.raises(ValueError, match="fps"):
        estimate_cycle(signals, fps=-1.0)
    with pytest.raises(ValueError, match="clip"):
        estimate_cycle(np.zeros((2, 3)), fps=30.0)
    with pytest.raises(ValueError, match="clip"):
        estimate_cycle(np.full((40, 2), np.nan), fps=30.0)
    with pytest.raises(ValueError, match="min_period"):
        estimate_cycle(signals, fps=30.0, min_period=0.0)
    with pytest.raises(ValueError, match="max_period"):
        estimate_cycle(signals, fps=30.0, max_period=0.1)
    with pytest.raises(ValueError, match="tolerance"):
        estimate_cycle(signals, fps=30.0, tolerance=1.5)
    with pytest.raises(ValueError, match="signal array.*do not move"):
        estimate_cycle(np.linspace(0.0, 1.0, 90), fps=30.0)  # a ramp: nothing but the trend
    with pytest.raises(ValueError, match="signal array.*no repeating motion"):
        estimate_cycle(np.exp(np.linspace(0.0, 3.0, 90)), fps=30.0)  # grows, never repeats
    random_walk = np.cumsum(np.random.default_rng(0).normal(size=(200, 5)), axis=0)
    with pytest.raises(ValueError, match="no repeating motion.*min_score"):
        estimate_cycle(random_walk, fps=30.0)
    with pytest.raises(ValueError, match="too short"):
        estimate_cycle(signals[:40], fps=30.0, min_period=1.0)  # 1.3 s cannot show a 1 s period 1.5 times


# ---------------------------------------------------------------- clips and speed
def test_looping_clip_is_measured_not_read():
    """A loop that holds TWO cycles gives half its length; one that holds one cycle gives its length."""
    rng = np.random.default_rng(1)
    frames, fps = 70, 30.0
    two_cycles = gait_signals(rng, period=frames / 2 / fps, fps=fps, duration=frames / fps, channels=56)
    clip = looping_clip(two_cycles, fps)
    assert estimate_cycle(clip).period == pytest.approx(clip.duration / 2, rel=0.01)
    one_cycle = looping_clip(two_cycles[: frames // 2], fps)
    estimate = estimate_cycle(one_cycle)
    assert estimate.cyclic and estimate.period == pytest.approx(one_cycle.duration, rel=0.01)
    assert estimate.signal == "56 hinge angles"


@pytest.mark.parametrize("name", ["walk", "jog", "run"])
def test_real_clips_within_5_percent_of_their_loop(name):
    clip = load_motion(name)
    estimate = estimate_cycle(clip)
    assert estimate.period == pytest.approx(clip.duration, rel=0.05)
    assert estimate.score > 0.9
    assert estimate.half_period_score < estimate.score - 0.3  # mirrored halves: the full stride wins


@pytest.mark.parametrize("name", DEEPMIMIC_NAMES)
def test_deepmimic_files_within_5_percent_of_their_loop(name, deepmimic_dir):
    path = Path(deepmimic_dir) / "motions" / f"humanoid3d_{name}.txt"
    motion = load_motion_file(path)
    estimate = estimate_cycle(path)
    assert estimate.period == pytest.approx(motion.cycle_duration, rel=0.05)
    assert estimate.fps == pytest.approx(1.0 / np.median(motion.durations[:-1]))
    assert "DeepMimic" in estimate.signal
    assert estimate_cycle(motion).period == estimate.period  # parsed motion or path alike


@pytest.mark.parametrize("name", ["walk", "run"])
def test_speed_scaled_clips_scale_the_window(name):
    """The same clip replayed at 0.5x and 2x speed (resampled to 30 fps) gets 2x and 0.5x the window."""
    clip = load_motion(name)
    normal = auto_window(clip)
    slow = auto_window(replayed(clip, 0.5))
    fast = auto_window(replayed(clip, 2.0))
    assert normal == round(clip.duration * 30.0)
    assert abs(slow - 2 * normal) <= 1
    assert abs(fast - normal / 2) <= 1
    assert estimate_cycle(replayed(clip, 0.5)).period == pytest.approx(2 * clip.duration, rel=0.05)


def test_clip_frame_rate_does_not_change_the_period():
    clip = load_motion("jog")
    at_60 = estimate_cycle(clip.resampled(60.0))
    assert at_60.fps == 60.0 and at_60.period == pytest.approx(clip.duration, rel=0.02)
    assert estimate_cycle(clip, fps=60.0).period == pytest.approx(clip.duration, rel=0.02)
    assert auto_window(clip.resampled(60.0), control_freq=30.0) == auto_window(clip)


# ---------------------------------------------------------------- auto_window
def test_auto_window_rounds_clips_and_explains(caplog, capsys):
    period, fps = 1.0, 30.0
    signals = gait_signals(np.random.default_rng(2), period, fps, duration=5.0)
    with caplog.at_level(logging.INFO, logger="sb3_tempo.periodicity"):
        window = auto_window(signals, fps=fps, control_freq=30.0)
    assert window == 30
    assert "30 frames at 30 Hz" in caplog.text and "r=" in caplog.text
    assert capsys.readouterr().out == ""
    assert auto_window(signals, fps=fps, control_freq=30.0, cycles=1.5, verbose=True) == 45
    assert "45 frames" in capsys.readouterr().out
    assert auto_window(signals, fps=fps, control_freq=60.0) == 60
    assert auto_window(signals, fps=fps, max_window=20) == 20
    assert auto_window(signals, fps=fps, control_freq=1.0, min_window=3) == 3
    assert auto_window("walk") == round(load_motion("walk").duration * 30)
    for kwargs, field in (
        (dict(control_freq=0.0), "control_freq"),
        (dict(cycles=-1.0), "cycles"),
        (dict(min_window=0), "min_window"),
        (dict(min_window=5, max_window=4), "max_window"),
    ):
        with pytest.raises(ValueError, match=field):
            auto_window(signals, fps=fps, **kwargs)


# ---------------------------------------------------------------- benchmark
def test_benchmark_quick_json(deepmimic_dir):
    report = load_benchmark("periodicity").run_benchmark(Path(deepmimic_dir) / "motions", quick=True)
    json.dumps(report)
    rows = {row["name"]: row for row in report["clips"]}
    assert set(rows) >= {"walk", "zombie_walk"}
    for row in rows.values():
        assert abs(row["ratio_to_loop"] - 1.0) < 0.05
        assert row["speed"]["0.5"]["frames_ratio"] == pytest.approx(2.0, rel=0.02)
        assert row["speed"]["2"]["frames_ratio"] == pytest.approx(0.5, rel=0.02)
    assert report["all_within_tolerance"] and report["max_speed_error_to_loop"] < 0.05
