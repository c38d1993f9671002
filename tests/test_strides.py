"""sb3_tempo.strides: the gait period timed from foot touchdowns, synthetic feet and the walk clip."""

from __future__ import annotations

import numpy as np
import pytest

from sb3_tempo.envs import CMUHumanoidEnv
from sb3_tempo.strides import clip_foot_heights, flat_foot_heights, foot_heights, stride_period, stride_times, touchdowns

FREQ = 30.0


def lifting_foot(period: float, seconds: float = 4.0, flat: float = 0.05, lift: float = 0.2) -> np.ndarray:
    """A foot flat at ``flat`` that lifts ``lift`` once every ``period`` s."""
    t = np.arange(0, seconds, 1 / FREQ)
    return flat + lift * np.clip(np.sin(2 * np.pi * t / period), 0, None)


def test_a_touchdown_needs_the_foot_to_rise_above_the_swing_height_first():
    assert np.diff(touchdowns(lifting_foot(1.0), ground=0.05)).tolist() == [30, 30, 30]
    shuffle = np.full(120, 0.05)
    shuffle[np.arange(120) % 15 < 3] = 0.11  # rises 6 cm: under the 8 cm swing height
    assert touchdowns(shuffle, ground=0.05).size == 0
    assert touchdowns(shuffle, ground=0.05, swing=0.05).size == 8  # counted once the swing height is lower


def test_strides_of_both_feet_give_the_median_period():
    heights = np.stack([lifting_foot(1.0), lifting_foot(0.8)], axis=1)
    strides = stride_times(heights, [0.05, 0.05], FREQ)
    assert sorted(set(round(s, 6) for s in strides)) == [0.8, 1.0] and len(strides) == 3 + 4
    assert stride_period(strides) == pytest.approx(0.8)
    assert stride_period([]) is None and stride_times(np.full((60, 2), 0.05), [0.05, 0.05], FREQ) == []


def test_the_walk_clip_strides_once_per_cycle_on_flat_feet():
    env = CMUHumanoidEnv(motion="walk")
    heights = clip_foot_heights(env.model, env.character, env.motion_clip, env.control_dt)
    ground = flat_foot_heights(heights)
    assert heights.shape[1] == 2 and np.all((0.0 < ground) & (ground < 0.06))  # the foot body sits a few cm up
    assert np.ptp(heights, axis=0).min() > 0.15  # each foot swings well above the swing height
    strides = stride_times(heights, ground, env.control_freq)
    assert len(strides) >= 4 and stride_period(strides) == pytest.approx(env.motion_clip.duration, rel=0.03)
    np.testing.assert_allclose(foot_heights(env.model, env.character, np.asarray([env.motion_clip.qpos_at(0.0)])), heights[:1])
