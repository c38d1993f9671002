"""Retargeting clips built to break it (turns, a horizontal torso, floor drift, odd timing), checked against the SOURCE.

Each clip comes from ``benchmarks/retarget_quality.py``'s :func:`write_synthetic_sources` and is
retargeted once per module. Before the fixes of issue 12 each of these checks failed: the
turning walk's heading was 142 deg off (p95), the lying walk's 20 deg (legs p95 11.5 deg), the
drifting floor left the feet 8.6 cm (p95) above the floor with the body hovering in half the
contact frames, the odd-length loop was 1.03 % short and the two-frame loop twice as long; in
the tiptoe stance (one foot flat, the other on its toes) the flat foot floated 5.0 cm (p95).
"""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np
import pytest

from helpers import load_benchmark
from sb3_tempo.motion import MotionClip, deepmimic, retarget
from sb3_tempo.rotations import heading_angle, quat_distance, quat_rotate


@pytest.fixture(scope="module")
def synthetic(deepmimic_dir: Path, tmp_path_factory) -> dict[str, tuple[MotionClip, retarget.RetargetReport]]:
    folder = tmp_path_factory.mktemp("synthetic")
    sources = load_benchmark("retarget_quality").write_synthetic_sources(deepmimic_dir, folder)
    out = {}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        for name, path in sources.items():
            out[name] = retarget.retarget_deepmimic(path, fps=30.0)
    return out


def _meets_the_issue_bounds(report: retarget.RetargetReport) -> None:
    f = report.fidelity
    assert f.leg_direction_median_deg <= 3.0 and f.leg_direction_p95_deg <= 15.0
    assert f.heading_p95_deg <= 10.0 and f.heading_frames > 0.9
    assert f.foot_contact_p95_m <= 0.02 and f.hover_share <= 0.05 and f.penetration_m <= 0.01
    assert f.duration_error <= 1e-3
    assert report.problems == []


@pytest.mark.parametrize(
    "name", ["turning_walk", "lying_walk", "drifting_floor_walk", "odd_length_walk", "two_frame_loop", "tiptoe_stance"]
)
def test_synthetic_clips_follow_their_source(synthetic, name: str) -> None:
    _meets_the_issue_bounds(synthetic[name][1])


def test_turning_walk_keeps_its_turn_and_never_snaps(synthetic) -> None:
    clip, _ = synthetic["turning_walk"]
    assert clip.loop and np.degrees(clip.cycle_yaw) == pytest.approx(366.8, abs=1.0)  # 360 + the walk's own drift
    times = np.arange(0.0, 3 * clip.duration, clip.dt / 2)
    qpos = clip.qpos_at(times)
    steps = np.degrees(quat_distance(qpos[1:, 3:7], qpos[:-1, 3:7]))
    assert steps.max() < 10.0  # ~5 deg per half frame of turning; no seam flip
    assert np.linalg.norm(np.diff(qpos[:, :2], axis=0), axis=1).max() < 0.05
    yaw = np.unwrap(heading_angle(qpos[:, 3:7], np.array([0.0, 0.0, 1.0])))
    assert np.degrees(yaw[-1] - yaw[0]) == pytest.approx(3 * 366.8 * (times[-1] / (3 * clip.duration)), abs=15.0)


def test_lying_walk_lies_on_the_floor(synthetic, model) -> None:
    clip, report = synthetic["lying_walk"]
    lowest, _ = retarget.contacts.geom_tracks(model, clip.qpos, retarget.contacts.walker_geoms(model))
    lowest = lowest.min(axis=1)
    assert lowest.min() > -0.01 and np.mean(lowest < 0.01) > 0.1  # nothing sinks; the body reaches the floor
    assert report.fidelity.hover_share == 0.0  # wherever the source's body touches its floor, the clip's does
    spine = quat_rotate(clip.qpos[:, 3:7], np.array([0.0, 1.0, 0.0]))  # the root's up axis
    assert np.abs(spine[:, 2]).max() < 0.5  # the torso stays horizontal
    assert report.fidelity.heading_p95_deg < 3.0


def test_drifting_floor_follows_the_floor_level(synthetic, model) -> None:
    clip, report = synthetic["drifting_floor_walk"]
    assert not clip.loop and clip.duration == pytest.approx(report.fidelity.source_duration, rel=1e-3)
    heights = retarget.foot_heights(model, clip.qpos)
    lowest = np.minimum(heights["left"], heights["right"])
    assert lowest.min() > -0.01 and np.median(lowest) < 0.01  # a foot on the floor in stance, start to end
    third = len(lowest) // 3
    assert np.median(lowest[-third:]) < 0.01  # the end too, 12 cm of source drift later


def test_tiptoe_stance_puts_both_feet_down(synthetic, model) -> None:
    clip, report = synthetic["tiptoe_stance"]
    heights = retarget.foot_heights(model, clip.qpos)
    higher = np.maximum(heights["left"], heights["right"])
    assert np.median(higher) < 0.015  # both feet on the floor at once, as in the source
    assert np.minimum(heights["left"], heights["right"]).min() > -0.01
    assert report.fidelity.foot_contact_max_m < 0.02 and report.fidelity.hover_share == 0.0
    assert report.fidelity.leg_direction_p95_deg < 10.0  # the legs bend to reach, within the bounds


def test_loop_timing_is_exact(synthetic) -> None:
    odd, _ = synthetic["odd_length_walk"]
    assert odd.duration == pytest.approx(1.037 * 38 * 0.033332, rel=1e-6)
    assert odd.num_frames == 39 and odd.fps != 30.0  # 39.4 frames at 30 fps: the rate follows the cycle
    two, _ = synthetic["two_frame_loop"]
    assert two.duration == pytest.approx(1.0 / 30.0)  # one 1/30 s frame of source, not two


def test_output_timing_keeps_a_rate_that_already_fits() -> None:
    assert retarget.output_timing(38 * 0.033332, 30.0, loop=True) == (38, 30.0)  # DeepMimic's rounded 1/30 s
    frames, rate = retarget.output_timing(1.6833670, 30.0, loop=True)
    assert frames == 51 and frames / rate == pytest.approx(1.683367)  # 50.5 frames at 30 fps
    frames, rate = retarget.output_timing(0.5, 30.0, loop=False)
    assert (frames, rate) == (16, 30.0)
    with pytest.raises(ValueError, match="fps: .* frames"):
        retarget.output_timing(3600.0, 1000.0, loop=False)


def test_fidelity_flags_a_clip_that_is_not_its_source(synthetic, deepmimic_dir: Path, model) -> None:
    clip, _ = synthetic["odd_length_walk"]
    character = deepmimic.load_character(deepmimic.DEFAULT_CHARACTER)
    jog = deepmimic.load_motion_file(deepmimic_dir / "motions" / "humanoid3d_jog.txt")
    result = retarget.measure_fidelity(model, character, jog, clip)
    assert any("lasts" in p for p in result.problems) and any("leg bones" in p for p in result.problems)


def test_retarget_warns_when_a_clip_is_off(deepmimic_dir: Path, monkeypatch) -> None:
    monkeypatch.setitem(retarget.fidelity.LIMITS, "leg_direction_median_deg", 0.01)
    with pytest.warns(UserWarning, match="off its source: leg bones median"):
        _, report = retarget.retarget_deepmimic(deepmimic_dir / "motions" / "humanoid3d_run.txt")
    assert "WARNING: leg bones median" in report.summary()


def test_smooth_yaw_follows_a_full_turn_and_stands_aside_when_inverted() -> None:
    from sb3_tempo.rotations import heading_angle_y_up, quat_from_axis_angle, quat_multiply

    times = np.linspace(0.0, 1.0, 31)
    up, right = np.array([0.0, 1.0, 0.0]), np.array([0.0, 0.0, 1.0])
    spin = quat_from_axis_angle(up, 2 * np.pi * times + np.radians(4) * np.sin(2 * np.pi * times))
    smooth = retarget.smooth_yaw(spin, times, 3, cycle_yaw=2 * np.pi)
    assert np.degrees(quat_distance(smooth, spin)).max() < 1.0  # the ramp is kept, not flattened
    flip = quat_multiply(quat_from_axis_angle(up, 0.3), quat_from_axis_angle(right, 2 * np.pi * times))
    smooth = retarget.smooth_yaw(flip, times, 3)
    assert np.degrees(quat_distance(smooth, flip)).max() < 1e-6  # a backflip's heading is steady: nothing to do
    np.testing.assert_allclose(heading_angle_y_up(smooth[:5]), 0.3, atol=1e-9)


@pytest.fixture(scope="module")
def model():
    from sb3_tempo.humanoid import make_model

    return make_model()
