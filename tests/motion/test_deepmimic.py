"""DeepMimic motion/character parsing and forward kinematics."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from sb3_tempo.motion import deepmimic
from sb3_tempo.motion.deepmimic import DeepMimicFormatError, forward_kinematics, load_character, load_motion_file

THIGH = 0.421546
SHIN = 0.40987
HIP = 0.084887


def _joint(index: int, name: str, joint_type: str, parent: int, offset: tuple[float, float, float]) -> dict:
    return {
        "ID": index, "Name": name, "Type": joint_type, "Parent": parent,
        "AttachX": offset[0], "AttachY": offset[1], "AttachZ": offset[2],
        "AttachThetaX": 0.0, "AttachThetaY": 0.0, "AttachThetaZ": 0.0,
    }  # fmt: skip


def _character_json() -> dict:
    """A humanoid3d-shaped skeleton (the real file's layout and leg offsets)."""
    joints = [
        ("root", "none", -1, (0, 0, 0)),
        ("chest", "spherical", 0, (0, 0.236151, 0)),
        ("neck", "spherical", 1, (0, 0.223894, 0)),
        ("right_hip", "spherical", 0, (0, 0, HIP)),
        ("right_knee", "revolute", 3, (0, -THIGH, 0)),
        ("right_ankle", "spherical", 4, (0, -SHIN, 0)),
        ("right_shoulder", "spherical", 1, (-0.02405, 0.2435, 0.18311)),
        ("right_elbow", "revolute", 6, (0, -0.274788, 0)),
        ("right_wrist", "fixed", 7, (0, -0.258947, 0)),
        ("left_hip", "spherical", 0, (0, 0, -HIP)),
        ("left_knee", "revolute", 9, (0, -THIGH, 0)),
        ("left_ankle", "spherical", 10, (0, -SHIN, 0)),
        ("left_shoulder", "spherical", 1, (-0.02405, 0.2435, -0.18311)),
        ("left_elbow", "revolute", 12, (0, -0.274788, 0)),
        ("left_wrist", "fixed", 13, (0, -0.258947, 0)),
    ]
    return {"Skeleton": {"Joints": [_joint(i, *j) for i, j in enumerate(joints)]}}


def _identity_frame(duration: float, root_height: float = 0.9) -> list[float]:
    frame = [duration, 0.0, root_height, 0.0, 1.0, 0.0, 0.0, 0.0]
    for _, size in deepmimic.FRAME_JOINTS:
        frame += [1.0, 0.0, 0.0, 0.0] if size == 4 else [0.0]
    return frame


def _write(path: Path, data: object) -> Path:
    path.write_text(data if isinstance(data, str) else json.dumps(data))
    return path


@pytest.fixture()
def character_file(tmp_path: Path) -> Path:
    return _write(tmp_path / "humanoid3d.txt", _character_json())


def _motion(frames: list[list[float]], loop: str = "wrap") -> dict:
    return {"Loop": loop, "Frames": frames}


# ---------------------------------------------------------------------------- good files
def test_parse_good_motion_respects_durations(tmp_path: Path) -> None:
    frames = [_identity_frame(1 / 24), _identity_frame(1 / 60), _identity_frame(0.0)]
    frames[2][1] = 0.5  # root moves 0.5 m along x over the cycle
    frames[2][2] = 0.95  # and rises; the vertical part must not carry over
    motion = load_motion_file(_write(tmp_path / "humanoid3d_test.txt", _motion(frames)))
    assert motion.num_frames == 3
    np.testing.assert_allclose(motion.times, [0.0, 1 / 24, 1 / 24 + 1 / 60])
    assert motion.cycle_duration == pytest.approx(1 / 24 + 1 / 60)
    np.testing.assert_allclose(motion.cycle_offset, [0.5, 0.0, 0.0])
    assert motion.is_loop
    assert len(motion.sha256) == 64
    # revolute joints become rotations about local z
    np.testing.assert_allclose(motion.joint_rotations["right_knee"][0], [1, 0, 0, 0])


def test_real_clips_parse_with_their_frame_rates(deepmimic_dir: Path) -> None:
    for name, frames, cycle in (("walk", 39, 38 * 0.033332), ("stealthy_walk", 97, None), ("zombie_walk", 102, None)):
        motion = load_motion_file(deepmimic_dir / "motions" / f"humanoid3d_{name}.txt")
        assert motion.num_frames == frames
        assert motion.durations[-1] == 0.0
        if cycle is not None:
            assert motion.cycle_duration == pytest.approx(cycle, rel=1e-6)
    stealthy = load_motion_file(deepmimic_dir / "motions" / "humanoid3d_stealthy_walk.txt")
    assert stealthy.durations[0] == pytest.approx(1 / 24, rel=1e-4)
    zombie = load_motion_file(deepmimic_dir / "motions" / "humanoid3d_zombie_walk.txt")
    assert zombie.durations[0] == pytest.approx(1 / 60, rel=1e-3)


# ---------------------------------------------------------------------------- bad files
@pytest.mark.parametrize(
    "mutate, message",
    [
        (lambda d: "{not json", "not valid JSON"),
        (lambda d: {"Loop": "wrap"}, "'Frames'"),
        (lambda d: {"Frames": d["Frames"]}, "'Loop'"),
        (lambda d: _motion([d["Frames"][0], d["Frames"][1][:-1], d["Frames"][2]]), "frame 1: expected 44 numbers, got 43"),
        (lambda d: _motion([d["Frames"][0], d["Frames"][1], ["x"] * 44]), "frame 2 (duration): expected a number"),
        (lambda d: _motion([d["Frames"][0], [*d["Frames"][1][:4], 0, 0, 0, 0, *d["Frames"][1][8:]], d["Frames"][2]]), "frame 1 (root rotation): zero-norm"),
        (lambda d: _motion([d["Frames"][0], [*d["Frames"][1][:12], 0, 0, 0, 0, *d["Frames"][1][16:]], d["Frames"][2]]), "frame 1 (neck): zero-norm"),
        (lambda d: _motion([[0.0, *d["Frames"][0][1:]], d["Frames"][1], d["Frames"][2]]), "frame 0 (duration): expected a positive"),
        (lambda d: _motion([d["Frames"][0], [-0.1, *d["Frames"][1][1:]], d["Frames"][2]]), "frame 1 (duration): expected a positive"),
        (lambda d: _motion([d["Frames"][0]]), "at least 2 frames"),
    ],
)
def test_bad_motion_files_name_file_and_field(tmp_path: Path, mutate, message: str) -> None:
    good = _motion([_identity_frame(1 / 30), _identity_frame(1 / 30), _identity_frame(0.0)])
    path = _write(tmp_path / "bad.txt", mutate(good))
    with pytest.raises(DeepMimicFormatError) as info:
        load_motion_file(path)
    assert str(path) in str(info.value)
    assert message in str(info.value)


@pytest.mark.parametrize("token, label", [("NaN", "chest x"), ("Infinity", "chest x"), ("-Infinity", "chest x")])
def test_non_finite_values_are_rejected(tmp_path: Path, token: str, label: str) -> None:
    frames = [_identity_frame(1 / 30), _identity_frame(1 / 30), _identity_frame(0.0)]
    text = json.dumps(_motion(frames))
    # JSON has no NaN; Python's json (like DeepMimic's writers) accepts these tokens.
    rows = text.split("], [")
    fields = rows[1].split(", ")
    fields[9] = token  # column 9 = chest x
    rows[1] = ", ".join(fields)
    path = _write(tmp_path / "nan.txt", "], [".join(rows))
    with pytest.raises(DeepMimicFormatError, match=rf"frame 1 \({label}\): expected a finite number"):
        load_motion_file(path)


def test_missing_motion_file_is_file_not_found(tmp_path: Path) -> None:
    with pytest.raises(FileNotFoundError, match="nope.txt"):
        load_motion_file(tmp_path / "nope.txt")


@pytest.mark.parametrize(
    "mutate, message",
    [
        (lambda d: {"Joints": []}, "missing Skeleton.Joints"),
        (lambda d: {"Skeleton": {"Joints": []}}, "non-empty list"),
        (lambda d: _set(d, 4, "Parent", 7), "Joints[4] (right_knee): Parent must be an earlier"),
        (lambda d: _set(d, 4, "Type", "prismatic"), "Joints[4] (right_knee): Type must be one of"),
        (lambda d: _set(d, 5, "AttachY", float("nan")), "Joints[5] (right_ankle): Attach (1): expected a finite"),
        (lambda d: _drop(d, 2, "AttachZ"), "Joints[2]: missing field 'AttachZ'"),
        (lambda d: _set(d, 3, "AttachThetaX", 0.3), "non-zero AttachTheta"),
    ],
)
def test_bad_character_files_name_file_and_field(tmp_path: Path, mutate, message: str) -> None:
    path = _write(tmp_path / "character.txt", mutate(_character_json()))
    with pytest.raises(DeepMimicFormatError) as info:
        load_character(path)
    assert str(path) in str(info.value)
    assert message in str(info.value)


def _set(data: dict, index: int, key: str, value: object) -> dict:
    data["Skeleton"]["Joints"][index][key] = value
    return data


def _drop(data: dict, index: int, key: str) -> dict:
    del data["Skeleton"]["Joints"][index][key]
    return data


# ---------------------------------------------------------------------------- kinematics
def test_identity_pose_hangs_legs_straight_down(tmp_path: Path, character_file: Path) -> None:
    motion = load_motion_file(_write(tmp_path / "m.txt", _motion([_identity_frame(1 / 30, 0.9), _identity_frame(0.0, 0.9)])))
    character = load_character(character_file)
    positions, rotations = forward_kinematics(character, motion)
    ankle = positions[0, character.index("right_ankle")]
    np.testing.assert_allclose(ankle, [0.0, 0.9 - THIGH - SHIN, HIP], atol=1e-12)
    np.testing.assert_allclose(positions[0, character.index("left_ankle")], [0.0, 0.9 - THIGH - SHIN, -HIP], atol=1e-12)
    np.testing.assert_allclose(rotations[0, :, 0], 1.0)


def test_knee_at_90_degrees_puts_the_ankle_behind_the_knee(tmp_path: Path, character_file: Path) -> None:
    frame = _identity_frame(1 / 30, 0.9)
    knee_column = 8 + 4 + 4 + 4  # chest, neck, right hip
    frame[knee_column] = -math.pi / 2  # DeepMimic knees flex negatively about local z
    motion = load_motion_file(_write(tmp_path / "m.txt", _motion([frame, _identity_frame(0.0)])))
    character = load_character(character_file)
    positions, _ = forward_kinematics(character, motion)
    knee = positions[0, character.index("right_knee")]
    ankle = positions[0, character.index("right_ankle")]
    np.testing.assert_allclose(knee, [0.0, 0.9 - THIGH, HIP], atol=1e-12)
    np.testing.assert_allclose(ankle - knee, [-SHIN, 0.0, 0.0], atol=1e-12)  # behind (-x), level


def test_root_rotation_turns_the_whole_body(tmp_path: Path, character_file: Path) -> None:
    frame = _identity_frame(1 / 30, 0.9)
    half = math.pi / 4  # 90 degrees about y: +x (forward) turns toward -z
    frame[4:8] = [math.cos(half), 0.0, math.sin(half), 0.0]
    motion = load_motion_file(_write(tmp_path / "m.txt", _motion([frame, _identity_frame(0.0)])))
    character = load_character(character_file)
    positions, _ = forward_kinematics(character, motion)
    np.testing.assert_allclose(positions[0, character.index("right_hip")], [HIP, 0.9, 0.0], atol=1e-12)


def test_real_character_matches_the_hand_checked_offsets(deepmimic_dir: Path) -> None:
    character = load_character(deepmimic_dir / "characters" / "humanoid3d.txt")
    assert character.names[0] == "root" and len(character.names) == 15
    np.testing.assert_allclose(character.joints[character.index("right_knee")].offset, [0, -THIGH, 0])
    np.testing.assert_allclose(character.joints[character.index("right_ankle")].offset, [0, -SHIN, 0])
    motion = load_motion_file(deepmimic_dir / "motions" / "humanoid3d_walk.txt")
    positions, _ = forward_kinematics(character, motion)
    thigh = positions[:, character.index("left_knee")] - positions[:, character.index("left_hip")]
    np.testing.assert_allclose(np.linalg.norm(thigh, axis=1), THIGH, rtol=1e-9)
    assert positions[:, character.index("left_ankle"), 1].min() == pytest.approx(0.0528, abs=2e-3)
