"""benchmarks/policy_gait.py: the gait period by joint group, the clip itself as the check."""

from __future__ import annotations

import json

import numpy as np
import pytest
from helpers import load_benchmark, saved_walk_run

from sb3_tempo.humanoid import HINGE_NAMES


def test_groups_are_found_by_name():
    gait = load_benchmark("policy_gait")
    groups = gait.groups_of(HINGE_NAMES)
    assert len(groups["all"]) == 56 and len(groups["legs"]) == 14
    assert [HINGE_NAMES[i] for i in groups["sagittal_legs"]] == ["lfemurrx", "ltibiarx", "rfemurrx", "rtibiarx"]


def test_stepping_legs_show_their_period_where_irregular_arms_hide_it():
    gait = load_benchmark("policy_gait")
    rng = np.random.default_rng(0)
    freq, period, seconds = 30.0, 0.8, 4.0
    t = np.arange(0, seconds, 1 / freq)[:, None]
    legs = np.sin(2 * np.pi * t / period + np.linspace(0, np.pi, 4))  # four leg hinges in a rhythm
    arms = np.cumsum(rng.normal(0, 0.6, (len(t), 12)), axis=0)  # large, wandering arm angles
    cycles = gait.cycle_by_group(np.hstack([legs, arms]), {"all": list(range(16)), "legs": [0, 1, 2, 3], "sagittal_legs": []}, freq, 2.5)
    assert cycles["legs"]["period"] == pytest.approx(period, rel=0.03) and cycles["legs"]["score"] > 0.9
    assert cycles["all"]["score"] is None or cycles["all"]["score"] < 0.5
    assert cycles["sagittal_legs"] == {"period": None, "score": None}
    summary = gait.summarize_groups([{"cycles": cycles}, {"cycles": None}], ["legs", "all"], clip_period=1.0, min_score=0.25)
    assert summary["legs"]["with_period"] == 1 and summary["legs"]["error_percent"] == pytest.approx(-20.0, abs=3)


def test_the_stride_figures_are_evaluate_policys_with_a_signed_error():
    gait = load_benchmark("policy_gait")
    summary = {"clip_period": 1.0, "gait_searched_episodes": 3, "stride_episodes": 2, "stride_period": 0.925, "strides_within_tolerance": 1}
    strides = gait.stride_summary(summary)
    assert (strides["searched"], strides["with_period"], strides["within_tolerance"]) == (3, 2, 1)
    assert strides["error_percent"] == pytest.approx(-7.5) and strides["tolerance_percent"] == 10.0
    none = gait.stride_summary({"clip_period": 1.0, "gait_searched_episodes": 0, "stride_episodes": 0, "stride_period": None})
    assert none["error_percent"] is None and none["within_tolerance"] == 0


def _stepping_feet(strides_s: list[float], freq: float, lift: float = 0.2) -> np.ndarray:
    """``(T, 1)`` heights of one foot that lifts ``lift`` m between touchdowns ``strides_s`` apart (ground 0)."""
    heights = [0.0]
    for stride in strides_s:
        steps = int(round(stride * freq))
        heights += list(lift * np.sin(np.pi * np.arange(1, steps + 1) / steps) ** 2)
    return np.asarray(heights)[:, None]


def test_the_rhythm_tells_uneven_steps_at_the_clips_rate_from_quick_ones():
    gait = load_benchmark("policy_gait")
    freq = 30.0
    even = gait.episode_rhythm(_stepping_feet([1.2] * 5, freq), [0.0], 6.0, freq)
    uneven = gait.episode_rhythm(_stepping_feet([1.8, 0.6] * 2 + [1.2], freq), [0.0], 6.0, freq)
    quick = gait.episode_rhythm(_stepping_feet([0.8] * 7 + [0.4], freq), [0.0], 6.0, freq)
    assert even["touchdowns_per_s"] == uneven["touchdowns_per_s"] == pytest.approx([5 / 6.0])  # the same rate ...
    assert even["stride_cv"] == pytest.approx(0.0, abs=0.02) and uneven["stride_cv"] > 0.3  # ... evenly or not
    assert quick["touchdowns_per_s"] == pytest.approx([8 / 6.0]) and quick["stride_cv"] < 0.25
    summary = gait.rhythm_summary([uneven, uneven], even, 1.2)
    assert summary["rate_period_s"] == pytest.approx(1.2) and summary["rate_period_error_percent"] == pytest.approx(0.0, abs=1e-9)
    assert summary["stride_cv_mean"] == pytest.approx(uneven["stride_cv"]) and summary["clip_stride_cv"] == even["stride_cv"]
    assert gait.rhythm_summary([], even, 1.2)["rate_period_s"] is None


def test_the_clips_own_feet_earn_the_pay_at_its_cadence():
    from sb3_tempo.envs import CMUHumanoidEnv
    from sb3_tempo.strides import clip_foot_heights

    gait = load_benchmark("policy_gait")
    env = CMUHumanoidEnv("walk", stride_weight=3.0)
    heights = clip_foot_heights(env.model, env.character, env.motion_clip, env.control_dt)  # three cycles
    pays = env.stride_pay.episode_pays(heights, fell=False)
    summary = gait.stride_pay_summary([pays], 3.0, float(env.stride_pay.clip_period[0]), env.control_dt)
    assert summary["touchdowns_paid"] >= 4 and summary["mean_at_paid_touchdown"] == pytest.approx(3.0, abs=0.15)
    assert summary["at_clip_cadence_per_step"] == pytest.approx(2 * 3.0 / (1.27 * 30), rel=0.05)
    assert env.stride_pay.episode_pays(heights, fell=True)[-1] == 0.0  # the step that falls pays nothing
    twice = env.stride_pay.episode_pays(heights[::2], fell=False)  # the same feet twice as fast
    assert twice.max() < 0.05 * 3.0


def test_a_saved_run_reports_each_group_and_the_clip_at_its_own_period(tmp_path, capsys):
    gait = load_benchmark("policy_gait")
    folder = saved_walk_run(tmp_path / "run")
    assert gait.main([str(folder), "--episodes", "2", "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["motion"] == "walk" and len(report["episodes"]) == 2 and report["seeds"] == [900_000, 900_001]
    for name in ("all", "legs", "sagittal_legs"):  # the clip, played for three cycles, repeats at its period
        assert report["clip"]["cycles"][name]["period"] == pytest.approx(report["clip"]["period_s"], rel=0.02)
        assert report["clip"]["cycles"][name]["score"] > 0.9
    assert report["clip"]["stride_period"] == pytest.approx(report["clip"]["period_s"], rel=0.03)  # one stride a cycle
    assert report["clip"]["strides"] >= 4  # both feet, three cycles
    assert report["clip"]["root_speed"] > 0.5 and all(e["cycles"] is None and e["strides"] == 0 for e in report["episodes"])  # falls at once
    assert report["strides"]["searched"] == 0
    assert report["stride_pay"]["touchdowns_paid"] == 0 and (report["stride_pay"]["weight"], report["stride_pay"]["scale"]) == (3.0, 0.2)
    assert report["servo_power_mean_w"] > 0.0  # the servos hold it up while it falls
    rhythm = report["rhythm"]  # the clip's feet come down once a cycle, evenly; no episode lasted two
    assert rhythm["clip_touchdowns_per_s_by_foot"] == pytest.approx([1.0 / report["clip"]["period_s"]] * 2, rel=0.1)
    assert rhythm["clip_stride_cv"] < 0.1 and rhythm["episodes"] == 0 and rhythm["rate_period_s"] is None
    assert gait.main([str(tmp_path / "missing")]) == 2
