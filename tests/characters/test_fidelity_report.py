"""The fidelity report of the clips mapped onto humanoid3d (``retarget_quality.py --character``)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
from helpers import load_benchmark

from sb3_tempo import mapping_fidelity
from sb3_tempo.characters import deepmimic_clips
from sb3_tempo.motion import load_motion
from sb3_tempo.motion.deepmimic import packaged_deepmimic_dir


def test_the_report_puts_walk_jog_and_run_within_a_centimetre_of_the_source(deepmimic_dir: Path, capsys) -> None:
    benchmark = load_benchmark("retarget_quality")
    assert benchmark.main(["--character", "humanoid3d", "--json", "--deepmimic-dir", str(deepmimic_dir)]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["character"] == "humanoid3d" and set(report["clips"]) == {"walk", "jog", "run"}
    for name, clip in report["clips"].items():
        assert clip["keypoint_error_mean_cm"] <= 1.0, name  # the bound
        assert clip["targets_met"] == {"keypoint_error_mean_cm": True}
        assert set(clip["keypoints_cm"]) >= {"left_ankle", "right_wrist", "neck"}
    assert report["clips"]["walk"]["keypoint_error_max_cm"] == 0.0  # nothing clipped: the decomposition is exact
    assert report["all_targets_met"]


def test_the_report_refuses_an_unknown_character(deepmimic_dir: Path, capsys) -> None:
    benchmark = load_benchmark("retarget_quality")
    assert benchmark.main(["--character", "robot9", "--deepmimic-dir", str(deepmimic_dir)]) == 2
    assert "--character: expected one of cmu_humanoid, humanoid3d, got 'robot9'" in capsys.readouterr().err


def test_a_rotation_beyond_the_limits_becomes_the_closest_reachable_one(monkeypatch) -> None:
    """The run's shoulders leave their limits; projecting the whole rotation beats clipping one
    angle: the mapped run is closer to the source than the same angles merely clipped."""
    source = packaged_deepmimic_dir() / "motions" / "humanoid3d_run.txt"
    projected = mapping_fidelity(load_motion("run", character="humanoid3d"), source)
    monkeypatch.setattr(deepmimic_clips, "_closest_rotation_angles", lambda target, start, low, high: start)
    clipped = mapping_fidelity(deepmimic_clips.map_deepmimic_motion(source, motion_type="run"), source)
    assert projected.mean_error < clipped.mean_error and projected.max_error < clipped.max_error
    assert projected.mean_error <= 0.01


def test_closest_rotation_angles_stay_within_the_limits_and_recover_a_reachable_rotation() -> None:
    low, high = np.array([-1.0, -0.5, -0.7]), np.array([1.0, 0.5, 3.1])
    inside = np.array([0.3, -0.2, 1.0])
    found = deepmimic_clips._closest_rotation_angles(deepmimic_clips._xyz_matrix(inside), np.zeros(3), low, high)
    np.testing.assert_allclose(found, inside, atol=1e-6)
    beyond = deepmimic_clips._xyz_matrix(np.array([0.2, 0.1, -1.2]))
    found = deepmimic_clips._closest_rotation_angles(beyond, np.clip([0.2, 0.1, -1.2], low, high), low, high)
    assert np.all(found >= low) and np.all(found <= high)
    clipped_distance = np.linalg.norm(deepmimic_clips._xyz_matrix(np.clip([0.2, 0.1, -1.2], low, high)) - beyond)
    assert np.linalg.norm(deepmimic_clips._xyz_matrix(found) - beyond) <= clipped_distance + 1e-12
