"""DeepMimic clips map onto humanoid3d without retargeting: keypoints agree with the source's kinematics."""

from __future__ import annotations

import numpy as np
import pytest

from sb3_tempo import get_character
from sb3_tempo import map_deepmimic_motion, mapping_fidelity
from sb3_tempo.motion import MotionClip, MotionLibrary, load_motion
from sb3_tempo.motion.deepmimic import packaged_deepmimic_dir


def _source(name: str):
    return packaged_deepmimic_dir() / "motions" / f"humanoid3d_{name}.txt"


@pytest.mark.parametrize("name", ["walk", "jog", "run"])
def test_packaged_clips_keep_the_source_keypoints_within_a_centimetre(name) -> None:
    clip = load_motion(name, character="humanoid3d")
    fidelity = mapping_fidelity(clip, _source(name))
    assert fidelity.mean_error <= 0.01
    assert fidelity.frames == clip.num_frames
    if fidelity.clipped_share == 0.0:  # only the limits move a joint: unclipped, the decomposition is exact
        assert fidelity.max_error < 1e-6


def test_the_walk_is_exact_and_the_run_only_loses_what_the_limits_clip() -> None:
    walk = mapping_fidelity(load_motion("walk", character="humanoid3d"), _source("walk"))
    run = mapping_fidelity(load_motion("run", character="humanoid3d"), _source("run"))
    assert walk.clipped_share == 0.0 and walk.max_error < 1e-6
    assert 0.0 < run.clipped_share < 0.05
    legs = [run.joint_mean_error[name] for name in ("left_knee", "right_knee", "left_ankle", "right_ankle")]
    assert max(legs) < 1e-6  # the run clips only the shoulders


def test_a_mapped_clip_is_a_humanoid3d_clip_through_the_usual_paths(tmp_path) -> None:
    spec = get_character("humanoid3d")
    clip = load_motion("jog", character="humanoid3d")
    assert clip.character == spec and clip.qpos.shape[1] == spec.nq and clip.qvel.shape[1] == spec.nv
    assert clip.loop and clip.duration == pytest.approx(25 * 0.033333, rel=1e-4)  # 26 frames, the last closing the loop
    assert clip.motion_type == "jog"
    low, high = spec.make_model().jnt_range[1:].T
    assert np.all(clip.qpos[:, 7:] >= low - 1e-12) and np.all(clip.qpos[:, 7:] <= high + 1e-12)
    clip.save(tmp_path / "jog.npz")
    again = load_motion(tmp_path / "jog.npz", character="humanoid3d")
    np.testing.assert_array_equal(again.qpos, clip.qpos)
    assert again.character == spec
    windows = MotionLibrary([clip]).sample_windows(4, 3, 1 / 30, np.random.default_rng(0))[1]
    assert windows.shape == (4, 3, spec.state_size)


def test_clips_of_one_character_do_not_pass_for_another(tmp_path) -> None:
    clip = map_deepmimic_motion(_source("walk"))
    with pytest.raises(ValueError, match="is for humanoid3d, expected cmu_humanoid"):
        load_motion(clip, character="cmu_humanoid")
    with pytest.raises(ValueError, match="clips of one character"):
        MotionLibrary([clip, load_motion("walk")])
    with pytest.raises(ValueError, match=r"qpos: expected shape \(T, 35\) \(humanoid3d\)"):
        MotionClip(qpos=np.zeros((3, 63)), qvel=np.zeros((3, 62)), fps=30.0, character="humanoid3d")
