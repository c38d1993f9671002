"""Bad inputs refused with one line naming file and field; the CLI; cycle_yaw clips; auto_window on flips;
the env's allowed_contacts; the packaged DeepMimic data."""

from __future__ import annotations

import dataclasses
import hashlib
import json
import warnings
from pathlib import Path

import numpy as np
import pytest

from sb3_tempo.cli import main as cli_main
from sb3_tempo.motion import MotionClip, auto_window, deepmimic, load_motion, retarget
from sb3_tempo.motion.clip import advance_cycles
from sb3_tempo.rotations import heading_angle, quat_from_axis_angle, quat_multiply


def _walk_frames(deepmimic_dir: Path) -> list[list[float]]:
    return json.loads((deepmimic_dir / "motions" / "humanoid3d_walk.txt").read_text())["Frames"]


def _write(path: Path, frames: list, loop: str = "wrap") -> Path:
    path.write_text(json.dumps({"Loop": loop, "Frames": frames}))
    return path


# ---------------------------------------------------------------------------- bad inputs
@pytest.mark.parametrize(
    "field, value, message",
    [(0, 1e6, r"frame 3 \(duration\): expected a positive duration of at most 10 s"),
     (1, 1e300, r"frame 3 \(root position x\): expected \|value\| <= 10000 m")],
)  # fmt: skip
def test_out_of_range_values_name_file_frame_and_field(deepmimic_dir, tmp_path, field, value, message) -> None:
    frames = _walk_frames(deepmimic_dir)
    frames[3][field] = value
    source = _write(tmp_path / "humanoid3d_bad.txt", frames)
    with pytest.raises(ValueError, match=str(source) + ": " + message):
        retarget.retarget_to_file(source, tmp_path / "out.npz")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["humanoid3d_bad.txt"]  # nothing written


def test_a_very_long_motion_is_refused(deepmimic_dir, tmp_path) -> None:
    frames = _walk_frames(deepmimic_dir) * 10
    for frame in frames:
        frame[0] = 9.9  # each frame is allowed, but 389 frames of 9.9 s last more than an hour
    with pytest.raises(ValueError, match=r"Frames \(duration\): the motion lasts"):
        deepmimic.load_motion_file(_write(tmp_path / "long.txt", frames))


@pytest.mark.parametrize("fps", [float("inf"), float("nan"), 0.0, 1e5])
def test_bad_rates_are_refused_before_any_work(deepmimic_dir, tmp_path, fps) -> None:
    with pytest.raises(ValueError, match=r"^fps: expected a frame rate between 1 and 1000"):
        retarget.retarget_to_file(tmp_path / "missing.txt", tmp_path / "out.npz", fps=fps)


def test_output_folder_and_missing_clip_are_named(deepmimic_dir, tmp_path) -> None:
    source = deepmimic_dir / "motions" / "humanoid3d_walk.txt"
    with pytest.raises(ValueError, match=r"out/: output is a folder"):
        retarget.retarget_to_file(source, str(tmp_path / "out") + "/")
    with pytest.raises(FileNotFoundError, match=r"humanoid3d_wlak\.txt: no such DeepMimic motion file"):
        retarget.retarget_to_file(tmp_path / "elsewhere" / "humanoid3d_wlak.txt", tmp_path / "x.npz")
    assert list(tmp_path.iterdir()) == []


def test_cli_retargets_a_clip_in_any_folder_and_describes_one_off_clips(deepmimic_dir, tmp_path, capsys) -> None:
    frames = _walk_frames(deepmimic_dir)[:8]
    frames[-1][0] = 0.0
    (tmp_path / "anywhere").mkdir()
    source = _write(tmp_path / "anywhere" / "step.txt", frames, "none")
    out = tmp_path / "step.npz"
    assert cli_main(["retarget", str(source), "-o", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "plays once (not a loop), 0.2333 s" in printed and "per cycle" not in printed
    assert "vs source: leg bones" in printed
    clip = MotionClip.load(out)
    assert not clip.loop and clip.duration == pytest.approx(7 * 0.033332, rel=1e-3)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["anywhere", "step.npz"]  # no stray temporary file

    assert cli_main(["retarget", str(tmp_path / "anywhere" / "stpe.txt"), "-o", str(out)]) == 2
    error = capsys.readouterr().err.strip()
    assert error.endswith("stpe.txt: no such DeepMimic motion file") and "\n" not in error
    assert cli_main(["retarget", str(source), "-o", str(tmp_path) + "/"]) == 2
    assert "output is a folder" in capsys.readouterr().err
    assert cli_main(["retarget", str(source), "-o", str(out), "--fps", "inf"]) == 2
    assert "fps: expected a frame rate" in capsys.readouterr().err


def test_cli_prints_a_warning_line_for_a_clip_that_is_off(deepmimic_dir, tmp_path, capsys, monkeypatch) -> None:
    monkeypatch.setitem(retarget.fidelity.LIMITS, "heading_p95_deg", 0.01)
    source = deepmimic_dir / "motions" / "humanoid3d_run.txt"
    assert cli_main(["retarget", str(source), "-o", str(tmp_path / "run.npz")]) == 0
    assert "WARNING: heading p95" in capsys.readouterr().out


# ---------------------------------------------------------------------------- cycle_yaw
def _turning_clip(yaw: float = 0.5) -> MotionClip:
    walk = load_motion("walk")
    return dataclasses.replace(walk, cycle_yaw=yaw)


def test_advance_cycles_is_the_cycle_applied_k_times() -> None:
    clip = _turning_clip(0.7)
    frames = clip.qpos[:4]
    once = clip.advance(frames, 1)
    np.testing.assert_allclose(clip.advance(once, 1), clip.advance(frames, 2), atol=1e-12)
    np.testing.assert_allclose(clip.advance(clip.advance(frames, -3), 3), frames, atol=1e-12)
    np.testing.assert_allclose(once[0, :3], clip.qpos[0, :3] + clip.cycle_offset, atol=1e-12)  # frame 0's root moves by the offset
    full = advance_cycles(frames, 5, clip.cycle_offset, 2 * np.pi, clip.qpos[0, :2])  # a whole turn is no turn
    np.testing.assert_allclose(full[:, :3], frames[:, :3] + 5 * clip.cycle_offset, atol=1e-9)


def test_a_turning_clip_plays_on_turning_and_the_env_follows(tmp_path) -> None:
    from sb3_tempo.envs.cmu_humanoid import CMUHumanoidEnv

    clip = _turning_clip(0.5)
    forward = np.array([0.0, 0.0, 1.0])
    for k in (1, 2, -1):
        turned = heading_angle(clip.qpos_at(k * clip.duration + 0.1)[3:7], forward) - heading_angle(clip.qpos_at(0.1)[3:7], forward)
        assert np.angle(np.exp(1j * turned)) == pytest.approx(np.angle(np.exp(1j * 0.5 * k)), abs=1e-9)
        v0, vk = clip.qvel_at(0.1)[:2], clip.qvel_at(k * clip.duration + 0.1)[:2]
        c, s = np.cos(0.5 * k), np.sin(0.5 * k)
        np.testing.assert_allclose(vk, [c * v0[0] - s * v0[1], s * v0[0] + c * v0[1]], atol=1e-9)
    seam = clip.qpos_at(np.array([clip.duration - 1e-6, clip.duration + 1e-6]))
    assert np.abs(seam[1, :3] - seam[0, :3]).max() < 1e-3  # continuous across the seam

    path = tmp_path / "turning.npz"
    clip.save(path)
    assert MotionClip.load(path).cycle_yaw == 0.5
    env = CMUHumanoidEnv(motion=path, random_start=False, randomize_heading=False)
    env.reset(seed=0)
    ref, _ = env.reference_state(np.array([0.1, clip.duration + 0.1]))
    turned = heading_angle(ref[1, 3:7], forward) - heading_angle(ref[0, 3:7], forward)
    assert np.angle(np.exp(1j * turned)) == pytest.approx(0.5, abs=1e-9)


def test_clip_files_without_cycle_yaw_load_with_zero(tmp_path) -> None:
    walk = load_motion("walk")
    path = tmp_path / "old.npz"
    np.savez(path, qpos=walk.qpos, qvel=walk.qvel, fps=walk.fps, loop=True, cycle_offset=walk.cycle_offset, motion_type="walk")
    assert MotionClip.load(path).cycle_yaw == 0.0
    with pytest.raises(IsADirectoryError, match="output is a folder"):
        walk.save(tmp_path)


# ---------------------------------------------------------------------------- auto_window, env contacts, data
def test_auto_window_warns_on_a_loop_that_turns_over(deepmimic_dir) -> None:
    walk = deepmimic.load_motion_file(deepmimic_dir / "motions" / "humanoid3d_walk.txt")
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert auto_window(walk) == 38  # a gait: no warning
    pitch = quat_from_axis_angle(np.array([0.0, 0.0, 1.0]), 2 * np.pi * walk.times / walk.cycle_duration)
    flip = dataclasses.replace(walk, root_rotation=quat_multiply(pitch, walk.root_rotation))
    with pytest.warns(UserWarning, match="turns its torso over .* does not repeat within itself"):
        assert auto_window(flip) == 38
    with pytest.raises(ValueError, match="flip or a roll"):
        auto_window(flip, non_repeating="raise")


def test_allowed_contacts_presets_and_names() -> None:
    from sb3_tempo.envs.cmu_humanoid import CMUHumanoidEnv

    counts = {name: len(CMUHumanoidEnv(allowed_contacts=name).layout.fall_pairs) for name in ("feet", "feet+hands", "limbs", "all")}
    assert counts["feet"] > counts["feet+hands"] > counts["limbs"] > counts["all"] == 0
    assert CMUHumanoidEnv().allowed_contacts == ("lfoot", "rfoot", "ltoes", "rtoes")  # the default is unchanged
    assert len(CMUHumanoidEnv(allowed_contacts=("lfoot", "rfoot", "ltoes", "rtoes")).layout.fall_pairs) == counts["feet"]
    with pytest.raises(ValueError, match="allowed_contacts: the humanoid has no body 'tail'"):
        CMUHumanoidEnv(allowed_contacts=("lfoot", "tail"))
    with pytest.raises(ValueError, match="allowed_contacts: expected one of"):
        CMUHumanoidEnv(allowed_contacts="hands")


def test_packaged_deepmimic_data_matches_its_manifest() -> None:
    folder = deepmimic.packaged_deepmimic_dir()
    manifest = json.loads((folder / "MANIFEST.json").read_text())
    assert "MIT" in manifest["licence"] and (folder / "LICENSE").read_text().startswith("MIT License")
    names = {entry["path"] for entry in manifest["files"]}
    assert {"characters/humanoid3d.txt", "motions/humanoid3d_walk.txt", "LICENSE"} <= names
    for entry in manifest["files"]:
        assert hashlib.sha256((folder / entry["path"]).read_bytes()).hexdigest() == entry["sha256"]
    assert deepmimic.DEFAULT_CHARACTER.is_file() and deepmimic.load_character(deepmimic.DEFAULT_CHARACTER).bodies
