"""DeepMimic -> CMU retargeting: IK, loop closure, resampling, velocities, the packaged clips."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import mujoco
import numpy as np
import pytest

from helpers import load_benchmark
from sb3_tempo.cli import main as cli_main
from sb3_tempo.humanoid import HINGE_NAMES, make_model
from sb3_tempo.motion import MotionClip, deepmimic, load_motion, reference_motions_dir, retarget
from sb3_tempo.rotations import heading_angle_y_up, quat_distance, quat_from_axis_angle, quat_multiply

#: DeepMimic root distance per cycle (m) from the source files.
SOURCE_DISTANCE = {"walk": 1.23859, "jog": 2.33294, "run": 2.84544}


@pytest.fixture(scope="module")
def model() -> mujoco.MjModel:
    return make_model()


@pytest.fixture(scope="module")
def walk_file(deepmimic_dir: Path, tmp_path_factory) -> Path:
    return tmp_path_factory.mktemp("retarget") / "walk.npz"


@pytest.fixture(scope="module")
def walk(deepmimic_dir: Path, walk_file: Path) -> tuple[MotionClip, retarget.RetargetReport]:
    return retarget.retarget_to_file(deepmimic_dir / "motions" / "humanoid3d_walk.txt", walk_file, fps=30.0)


# ---------------------------------------------------------------------------- unit: solver
def test_ik_recovers_a_known_cmu_pose(model: mujoco.MjModel) -> None:
    solver = retarget.KeypointIKSolver(model)
    rng = np.random.default_rng(3)
    truth = np.zeros(63)
    truth[:3] = [0.2, -0.1, 1.05]
    truth[3:7] = quat_multiply(quat_from_axis_angle(np.array([0.0, 0.0, 1.0]), 0.4), retarget.CMU_UPRIGHT)
    hinges = solver.neutral.copy()
    legs = [i for i, n in enumerate(HINGE_NAMES) if n[1:].startswith(("femur", "tibia", "foot"))]
    hinges[legs] += rng.uniform(-0.3, 0.3, len(legs))
    # clearly bent knees: with a straight knee, thigh and foot twist are the same motion
    hinges[HINGE_NAMES.index("ltibiarx")] = 0.8
    hinges[HINGE_NAMES.index("rtibiarx")] = 0.5
    truth[7:] = np.clip(hinges, solver.limits[:, 0], solver.limits[:, 1])
    positions = solver.keypoint_positions(truth)
    orientations = solver.data.xquat[solver.orientation_bodies].copy()

    start = np.zeros(63)
    start[:3] = truth[:3] + 0.05
    start[3:7] = retarget.CMU_UPRIGHT
    start[7:] = solver.neutral
    solved, _ = solver.solve(start, positions, orientations, 300, smooth=False)
    errors = np.linalg.norm(solver.keypoint_positions(solved) - positions, axis=1)
    assert errors.max() < 0.005
    np.testing.assert_allclose(solved[7:][legs], truth[7:][legs], atol=np.radians(3))
    assert np.all(solved[7:] >= solver.limits[:, 0] - 1e-9) and np.all(solved[7:] <= solver.limits[:, 1] + 1e-9)


def test_ik_respects_hinge_limits_for_unreachable_targets(model: mujoco.MjModel) -> None:
    solver = retarget.KeypointIKSolver(model)
    start = np.zeros(63)
    start[:3] = [0.0, 0.0, 1.0]
    start[3:7] = retarget.CMU_UPRIGHT
    start[7:] = solver.neutral
    positions = solver.keypoint_positions(start)
    orientations = solver.data.xquat[solver.orientation_bodies].copy()
    hand = retarget.KEYPOINTS.index("rhand")
    positions[hand] = positions[retarget.KEYPOINTS.index("root")] + [0.0, 0.0, 3.0]  # far out of reach
    solved, _ = solver.solve(start, positions, orientations, 100, smooth=False)
    assert np.all(solved[7:] >= solver.limits[:, 0] - 1e-9) and np.all(solved[7:] <= solver.limits[:, 1] + 1e-9)


# ---------------------------------------------------------------------------- unit: loop, resampling, velocities
def test_seam_blend_closes_the_loop_and_leaves_the_middle_alone() -> None:
    times = np.linspace(0.0, 1.0, 21)
    share = retarget.seam_blend(times, window=0.25)
    assert share[0] == pytest.approx(-0.5) and share[-1] == pytest.approx(0.5)
    assert share[-1] - share[0] == pytest.approx(1.0)
    np.testing.assert_allclose(share[5:16], 0.0, atol=1e-12)


def test_close_source_loop_removes_residual_and_heading_drift() -> None:
    count = 11
    times = np.linspace(0.0, 1.0, count)
    yaw = np.radians(8.0) * times  # a steady 8 degree turn over the cycle
    root_rotation = quat_from_axis_angle(np.array([0.0, 1.0, 0.0]), yaw)
    knee_angle = 0.3 * np.sin(2 * np.pi * times)
    knee_angle[-1] += 0.2  # the last frame does not match the first
    knee = quat_from_axis_angle(np.array([0.0, 0.0, 1.0]), knee_angle)
    identity = np.tile([1.0, 0.0, 0.0, 0.0], (count, 1))
    rotations = {name: identity for name, _ in deepmimic.FRAME_JOINTS}
    rotations["right_knee"] = knee
    root = np.zeros((count, 3))
    root[:, 0] = times
    root[:, 1] = 0.9
    root[-1, 1] = 0.93
    motion = deepmimic.DeepMimicMotion(
        durations=np.r_[np.diff(times), 0.0], root_position=root, root_rotation=root_rotation,
        joint_rotations=rotations, loop="wrap",
    )  # fmt: skip
    closed = retarget.close_source_loop(motion)
    assert quat_distance(closed.root_rotation[-1], closed.root_rotation[0]) < 1e-9
    assert quat_distance(closed.joint_rotations["right_knee"][-1], closed.joint_rotations["right_knee"][0]) < 1e-9
    assert closed.root_position[-1, 1] == pytest.approx(closed.root_position[0, 1])
    np.testing.assert_allclose(closed.cycle_offset, [1.0, 0.0, 0.0])
    middle = slice(3, 8)  # outside the seam window the joints are untouched
    assert np.all(quat_distance(closed.joint_rotations["right_knee"][middle], knee[middle]) < 1e-9)


def test_resampling_keeps_duration_and_hits_shared_frames() -> None:
    rng = np.random.default_rng(0)
    source = np.zeros((12, 63))
    source[:, 0] = np.linspace(0.0, 1.1, 12)
    source[:, 3:7] = quat_from_axis_angle(np.array([0.0, 0.0, 1.0]), np.linspace(0, 0.5, 12))
    source[:, 7:] = rng.normal(size=(12, 56)) * 0.1
    times = np.arange(12) / 10.0
    offset = np.array([1.2, 0.0, 0.0])
    at_10, rate_10 = retarget.resample_qpos(source, times, 1.2, 10.0, True, offset)
    at_30, rate_30 = retarget.resample_qpos(source, times, 1.2, 30.0, True, offset)
    assert at_10.shape[0] == 12 and at_30.shape[0] == 36 and (rate_10, rate_30) == (10.0, 30.0)
    assert at_10.shape[0] / 10.0 == pytest.approx(at_30.shape[0] / 30.0)  # same duration
    np.testing.assert_allclose(at_30[::3], source, atol=1e-9)
    np.testing.assert_allclose(np.linalg.norm(at_30[:, 3:7], axis=1), 1.0)
    # the last output frame interpolates toward frame 0 moved by the cycle offset
    assert at_30[-1, 0] == pytest.approx(source[-1, 0] + 2 / 3 * (source[0, 0] + 1.2 - source[-1, 0]))


def test_velocities_integrate_back_to_positions(model: mujoco.MjModel) -> None:
    rng = np.random.default_rng(1)
    count, fps = 20, 30.0
    qpos = np.zeros((count, 63))
    t = np.arange(count) / fps
    qpos[:, 0] = 1.5 * t
    qpos[:, 2] = 1.0 + 0.02 * np.sin(2 * np.pi * t / t[-1])
    qpos[:, 3:7] = quat_multiply(quat_from_axis_angle(np.array([0.3, 0.1, 1.0]), 0.5 * np.sin(2 * np.pi * t)), retarget.CMU_UPRIGHT)
    qpos[:, 7:] = 0.2 * np.sin(2 * np.pi * t[:, None] + rng.uniform(0, 6, 56))
    offset = np.array([1.5 * count / fps, 0.0, 0.0])
    qvel = retarget.finite_difference_velocities(model, qpos, fps, True, offset)
    padded = np.concatenate([qpos[-1:] - np.r_[offset, np.zeros(60)], qpos, qpos[:1] + np.r_[offset, np.zeros(60)]])
    for frame in range(count):  # central differences: q[k-1] + 2 dt * v[k] = q[k+1], seam included
        reached = padded[frame].copy()
        mujoco.mj_integratePos(model, reached, qvel[frame], 2.0 / fps)
        np.testing.assert_allclose(reached, padded[frame + 2], atol=1e-9)


# ---------------------------------------------------------------------------- integration: real clips
def test_walk_retarget_meets_the_quality_targets(walk) -> None:
    clip, report = walk
    assert report.leg_error_mean < 0.01 and report.leg_error_max < 0.03
    assert report.penetration <= 0.01 and report.stance_float <= 0.02
    assert report.seam_step <= report.max_step
    assert set(report.keypoint_error_mean) == set(retarget.KEYPOINTS)
    assert report.arm_error_max >= report.arm_error_mean > 0  # reported, not hidden
    assert clip.loop and clip.motion_type == "walk" and clip.source == "humanoid3d_walk.txt"


def test_retarget_to_file_saves_the_clip_it_returns(walk, walk_file: Path) -> None:
    clip, _ = walk
    saved = MotionClip.load(walk_file)
    np.testing.assert_array_equal(saved.qvel, clip.qvel)
    np.testing.assert_array_equal(saved.cycle_offset, clip.cycle_offset)
    np.testing.assert_allclose(saved.qpos, clip.qpos, rtol=0, atol=1e-15)  # loading re-normalises the root quaternion
    assert (saved.fps, saved.loop, saved.motion_type, saved.source_sha256) == (clip.fps, clip.loop, "walk", clip.source_sha256)


def test_walk_clip_has_one_cycle_at_any_rate(walk, deepmimic_dir: Path) -> None:
    clip, report = walk
    cycle = 38 * 0.033332
    assert clip.num_frames == round(cycle * 30)
    faster, _ = retarget.retarget_deepmimic(deepmimic_dir / "motions" / "humanoid3d_walk.txt", fps=60.0)
    assert faster.num_frames == round(cycle * 60)
    assert faster.duration == pytest.approx(clip.duration)
    np.testing.assert_allclose(faster.cycle_offset, clip.cycle_offset)
    np.testing.assert_allclose(faster.qpos[::2, 7:], clip.qpos[:, 7:], atol=0.05)


def test_walk_clip_velocities_match_positions(walk, model: mujoco.MjModel) -> None:
    clip, _ = walk
    dt = clip.dt
    for frame in range(1, clip.num_frames - 1):
        reached = clip.qpos[frame - 1].copy()
        mujoco.mj_integratePos(model, reached, clip.qvel[frame], 2 * dt)
        np.testing.assert_allclose(reached, clip.qpos[frame + 1], atol=1e-8)
    # across the seam: the frame after the last is frame 0 moved by the cycle offset
    after = clip.qpos[0].copy()
    after[:3] += clip.cycle_offset
    reached = clip.qpos[-2].copy()
    mujoco.mj_integratePos(model, reached, clip.qvel[-1], 2 * dt)
    np.testing.assert_allclose(reached, after, atol=1e-8)


def test_cli_retarget_writes_a_clip_and_reports_bad_files(deepmimic_dir: Path, tmp_path: Path, capsys) -> None:
    out = tmp_path / "jog.npz"
    assert cli_main(["retarget", str(deepmimic_dir / "motions" / "humanoid3d_jog.txt"), "-o", str(out), "--fps", "24"]) == 0
    clip = MotionClip.load(out)
    assert clip.fps == 24.0 and clip.motion_type == "jog" and clip.num_frames == round(25 * 0.0333333015 * 24)
    assert "legs: mean" in capsys.readouterr().out
    bad = tmp_path / "humanoid3d_bad.txt"
    bad.write_text('{"Loop": "wrap"}')
    character = deepmimic_dir / "characters" / "humanoid3d.txt"
    assert cli_main(["retarget", str(bad), "-o", str(tmp_path / "x.npz"), "--character", str(character)]) == 2
    assert "missing key 'Frames'" in capsys.readouterr().err


# ---------------------------------------------------------------------------- the committed clips
@pytest.mark.parametrize("name", ["walk", "jog", "run"])
def test_committed_clips_are_sane(name: str, model: mujoco.MjModel, deepmimic_dir: Path) -> None:
    clip = load_motion(name)
    assert clip.loop and clip.fps == 30.0 and clip.motion_type == name
    source = deepmimic_dir / "motions" / f"humanoid3d_{name}.txt"
    assert clip.source == source.name
    assert clip.source_sha256 == hashlib.sha256(source.read_bytes()).hexdigest()
    heights = retarget.foot_heights(model, clip.qpos)
    lowest = np.minimum(heights["left"], heights["right"])
    assert lowest.min() > -0.01  # no penetration
    assert lowest.min() < 0.01  # and the feet reach the floor
    assert np.mean(lowest < 0.02) > (0.5 if name == "walk" else 0.2)  # walk is mostly in stance
    # forward along +x at the source's speed times the leg-length scale
    skeleton_ratio = retarget.CMUSkeleton.from_model(model).leg_length / (0.421546 + 0.40987)
    assert clip.cycle_offset[0] == pytest.approx(SOURCE_DISTANCE[name] * skeleton_ratio, rel=0.01)
    assert abs(clip.cycle_offset[1]) < 1e-6 and clip.cycle_offset[2] == 0.0
    speed = clip.qvel[:, 0].mean()
    assert speed == pytest.approx(clip.cycle_offset[0] / clip.duration, rel=0.02)
    assert 0.85 < clip.qpos[:, 2].min() and clip.qpos[:, 2].max() < 1.3  # upright root height


def test_manifest_lists_the_clips_with_licence_and_command() -> None:
    folder = reference_motions_dir()
    manifest = json.loads((folder / "MANIFEST.json").read_text())
    entries = {entry["file"]: entry for entry in manifest["clips"]}
    assert set(entries) == {"walk.npz", "jog.npz", "run.npz"}
    for name in ("walk", "jog", "run"):
        entry = entries[f"{name}.npz"]
        assert entry["source"] == f"deepmimic/motions/humanoid3d_{name}.txt"
        assert entry["source_sha256"] == MotionClip.load(folder / f"{name}.npz").source_sha256
        assert entry["licence"].startswith("MIT, DeepMimic") and "Xue Bin Peng" in entry["licence"]
        assert entry["command"].startswith("sb3-tempo retarget ") and f"-o reference_motions/{name}.npz" in entry["command"]
    assert manifest["sb3_tempo_version"] and manifest["date"]
    assert not list(folder.glob("*stealthy*")) and not list(folder.glob("*zombie*"))


def test_benchmark_quick_mode_prints_json(deepmimic_dir: Path, capsys) -> None:
    assert load_benchmark("retarget_quality").main(["--quick", "--json", "--deepmimic-dir", str(deepmimic_dir)]) == 0
    result = json.loads(capsys.readouterr().out)
    walk = result["clips"]["walk"]
    assert walk["leg_error_mean_cm"] < 1.0 and walk["seam_step_rad"] <= walk["max_frame_step_rad"]
    assert walk["baseline"]["warm_start_speedup"] > 1.0
    assert set(walk["keypoints_cm"]) == set(retarget.KEYPOINTS)


def _sliding_heel_targets() -> tuple[retarget.KeypointTargets, np.ndarray, dict[str, np.ndarray]]:
    """A closed 13-frame loop (frame 12 repeats frame 0 one cycle on, 1.2 m along x) whose left
    heel slides during a contact phase across the seam; the left leg is bent forward in x-z."""
    count = 13
    times = np.arange(count) / 12.0
    xy = np.stack([1.2 * times + 0.05 * np.sin(2 * np.pi * times), np.zeros(count)], axis=1)
    sliding = [11, 12, 0, 1, 2]
    xy[sliding, 0] = [1.2 * 11 / 12 - 0.05, 1.2 - 0.1, -0.1, -0.08, -0.06]
    positions = {name: np.zeros((count, 3)) for name in retarget.KEYPOINTS}
    positions["lhip"] = np.column_stack([xy, np.full(count, 1.0)])
    positions["lankle"] = np.column_stack([xy, np.full(count, 0.2)])
    positions["lknee"] = positions["lhip"] + [0.3, 0.0, -0.4]
    targets = retarget.KeypointTargets(
        positions=positions, orientations={}, cycle_offset=np.array([1.2, 0.0, 0.0]), times=times
    )
    heel = np.zeros(count, dtype=bool)
    heel[sliding] = True
    contact = {part: np.zeros(count, dtype=bool) for part in ("lheel", "ltoes", "rheel", "rtoes")}
    contact["lheel"] = heel
    return targets, xy, contact


def _skeleton(thigh: float = 0.45, shin: float = 0.45) -> retarget.CMUSkeleton:
    return retarget.CMUSkeleton(lengths={"thigh": thigh, "shin": shin}, offsets={}, foot_pitch=0.0)


def test_lock_contact_feet_holds_a_sliding_heel_still() -> None:
    targets, xy, contact = _sliding_heel_targets()
    locked, largest = retarget.lock_contact_feet(targets, contact, _skeleton(), loop=True, blend_frames=2)
    ankle = locked.positions["lankle"]
    walked = np.r_[ankle[11, 0] - 1.2, ankle[0, 0], ankle[1, 0], ankle[2, 0]]
    np.testing.assert_allclose(walked, walked[0], atol=1e-12)  # one spot for the whole phase
    np.testing.assert_allclose(ankle[12], ankle[0] + targets.cycle_offset)  # still a closed loop
    np.testing.assert_allclose(ankle[:, 2], 0.2)  # pins move feet horizontally only
    np.testing.assert_allclose(ankle[5:9, :2], xy[5:9])  # swing frames far from contact are untouched
    shift = ankle[:, :2] - xy
    assert 0.0 < np.abs(shift[3, 0]) < np.abs(shift[2, 0])  # faded out after the phase
    assert largest == pytest.approx(np.linalg.norm(shift, axis=1).max())
    np.testing.assert_array_equal(locked.positions["ltoe"], targets.positions["ltoe"])  # toes not in contact
    np.testing.assert_array_equal(targets.positions["lankle"][:, :2], xy)  # the input is not modified


def test_lock_contact_feet_keeps_bone_lengths_and_bend_plane() -> None:
    targets, _, contact = _sliding_heel_targets()
    locked, _ = retarget.lock_contact_feet(targets, contact, _skeleton(0.45, 0.45), loop=True)
    hip, knee, ankle = (locked.positions[name] for name in ("lhip", "lknee", "lankle"))
    np.testing.assert_allclose(np.linalg.norm(knee - hip, axis=1), 0.45)
    np.testing.assert_allclose(np.linalg.norm(ankle - knee, axis=1), 0.45)
    np.testing.assert_allclose(knee[:, 1], 0.0, atol=1e-12)  # the old knee's (x-z) plane
    leg = (ankle - hip) / np.linalg.norm(ankle - hip, axis=1, keepdims=True)
    bend = (knee - hip) - np.sum((knee - hip) * leg, axis=1, keepdims=True) * leg
    assert np.all(bend[:, 0] > 0.05)  # still bent forward, like the old knee


def test_smooth_yaw_removes_a_one_frame_heading_jump() -> None:
    times = np.linspace(0.0, 1.0, 25)
    yaw = np.radians(4.0) * np.sin(2 * np.pi * times)
    yaw[12:] += np.radians(7.0)  # a mirrored half-cycle restarting its heading
    yaw[-1] = yaw[0]
    tilt = quat_from_axis_angle(np.array([0.0, 0.0, 1.0]), 0.1)  # keep a lean about DeepMimic's z
    rotations = quat_multiply(quat_from_axis_angle(np.array([0.0, 1.0, 0.0]), yaw), tilt)
    smooth = retarget.smooth_yaw(rotations, times, harmonics=3)
    heading = np.unwrap(heading_angle_y_up(smooth))
    assert np.max(np.abs(np.diff(heading))) < np.radians(3.0)  # the raw jump is 7+ degrees
    assert heading[-1] == pytest.approx(heading[0])  # periodic
    lean = quat_distance(smooth, quat_from_axis_angle(np.array([0.0, 1.0, 0.0]), heading))
    np.testing.assert_allclose(lean, 0.1, atol=1e-6)  # tilt untouched
