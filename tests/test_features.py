"""Tests of sb3_tempo.features: layout, heading invariance, agreement with quaternion maths."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

from sb3_tempo import rotations as rot
from sb3_tempo.character import CMU_HUMANOID, CharacterSpec
from sb3_tempo.features import (
    FRAME_FEATURE_SIZE,
    FRAME_FEATURE_SLICES,
    SequenceFeatures,
    as_state_tensor,
    pack_states,
    window_features,
)
from sb3_tempo.motion import load_motion

NQ = CMU_HUMANOID.nq
STATE_SIZE = CMU_HUMANOID.state_size
FORWARD = np.array([0.0, 0.0, 1.0])  # the CMU root faces its local +z
#: A small made-up character: three hinges, facing its root's local +x.
TINY = CharacterSpec(name="tiny", hinge_names=("hip", "knee", "ankle"), forward_axis=0)


def random_states(rng: np.random.Generator, shape: tuple[int, ...]) -> np.ndarray:
    """Random state rows with unit root quaternions, shape ``shape + (125,)``."""
    states = rng.normal(size=shape + (STATE_SIZE,))
    states[..., 3:7] = rot.quat_normalize(states[..., 3:7])
    states[..., 2] = 0.9 + 0.1 * states[..., 2]
    return states


def reference_window_features(window: np.ndarray) -> np.ndarray:
    """A quaternion-based numpy re-derivation of the documented layout, for one (w, 125) window."""
    pos, quat = window[:, 0:3], window[:, 3:7]
    heading = rot.heading_quat(quat[0], FORWARD)
    local_quat = rot.quat_multiply(rot.quat_conjugate(heading)[None], quat)
    rel = pos.copy()
    rel[:, :2] -= pos[0, :2]
    ang_world = rot.quat_rotate(quat, window[:, NQ + 3 : NQ + 6])
    to_heading = lambda v: rot.quat_rotate_inverse(np.broadcast_to(heading, v.shape[:-1] + (4,)), v)  # noqa: E731
    frames = np.concatenate(
        [
            to_heading(rel),
            rot.quat_to_tangent_normal(local_quat),
            window[:, 7:NQ],
            to_heading(window[:, NQ : NQ + 3]),
            to_heading(ang_world),
            window[:, NQ + 6 :],
        ],
        axis=-1,
    )
    return frames.reshape(-1)


def transform_states(states: np.ndarray, yaw: float, shift: np.ndarray) -> np.ndarray:
    """Rotate the whole scene by ``yaw`` about world z and move it by ``shift`` (x, y)."""
    out = states.copy()
    q_yaw = rot.quat_from_yaw(np.full(states.shape[:-1], yaw))
    out[..., 0:3] = rot.quat_rotate(q_yaw, states[..., 0:3])
    out[..., 0:2] += shift
    out[..., 3:7] = rot.quat_multiply(q_yaw, states[..., 3:7])
    out[..., NQ : NQ + 3] = rot.quat_rotate(q_yaw, states[..., NQ : NQ + 3])
    # The angular velocity is in the body frame: a world rotation leaves it unchanged.
    return out


def test_layout_and_shapes():
    assert FRAME_FEATURE_SIZE == 127 == CMU_HUMANOID.frame_feature_size and FRAME_FEATURE_SLICES == CMU_HUMANOID.frame_feature_slices
    assert (CMU_HUMANOID.nq, CMU_HUMANOID.nv, CMU_HUMANOID.state_size) == (63, 62, 125)
    sizes = {name: s.stop - s.start for name, s in FRAME_FEATURE_SLICES.items()}
    assert sizes == {"root_pos": 3, "root_rot": 6, "joint_pos": 56, "root_lin_vel": 3, "root_ang_vel": 3, "joint_vel": 56}
    assert sum(sizes.values()) == FRAME_FEATURE_SIZE
    states = random_states(np.random.default_rng(0), (4, 3, 7))
    out = window_features(states)  # numpy in, torch out
    assert isinstance(out, torch.Tensor) and out.dtype == torch.float32
    assert out.shape == (4, 3, 7 * FRAME_FEATURE_SIZE)
    assert window_features(torch.as_tensor(states)).dtype == torch.float64  # torch keeps its dtype


def test_matches_quaternion_reference():
    rng = np.random.default_rng(1)
    windows = random_states(rng, (5, 6))
    got = window_features(torch.as_tensor(windows)).numpy()
    for window, features in zip(windows, got):
        np.testing.assert_allclose(features, reference_window_features(window), atol=1e-9)


def test_invariant_to_position_and_heading():
    rng = np.random.default_rng(2)
    windows = random_states(rng, (8, 10))
    base = window_features(torch.as_tensor(windows))
    for yaw, shift in ((0.7, np.array([3.0, -2.0])), (-2.9, np.array([-40.0, 15.0]))):
        moved = window_features(torch.as_tensor(transform_states(windows, yaw, shift)))
        torch.testing.assert_close(moved, base, atol=1e-9, rtol=0)


def test_single_frame_is_local():
    rng = np.random.default_rng(3)
    states = random_states(rng, (16, 1))
    features = window_features(torch.as_tensor(states))
    root_pos = features[:, FRAME_FEATURE_SLICES["root_pos"]]
    assert torch.all(root_pos[:, :2] == 0)
    torch.testing.assert_close(root_pos[:, 2], torch.as_tensor(states[:, 0, 2]))
    # In its own heading frame the root's forward axis (+z, the normal column) has no sideways part.
    forward = features[:, FRAME_FEATURE_SLICES["root_rot"]][:, 3:6]
    assert torch.all(forward[:, 1].abs() < 1e-9) and torch.all(forward[:, 0] >= 0)
    torch.testing.assert_close(features[:, FRAME_FEATURE_SLICES["joint_pos"]], torch.as_tensor(states[:, 0, 7:NQ]))


def test_heading_is_the_first_frame_of_the_window():
    """Later frames keep their own yaw relative to frame 0, so turning is visible in a window."""
    yaws = np.array([0.0, 0.5])
    states = np.zeros((1, 2, STATE_SIZE))
    states[0, :, 3:7] = rot.quat_multiply(rot.quat_from_yaw(yaws), rot.quat_from_axis_angle([1.0, 0, 0], -np.pi / 2))
    states[0, 1, 0:2] = [1.0, 1.0]
    features = window_features(torch.as_tensor(states)).reshape(2, FRAME_FEATURE_SIZE).numpy()
    forward = features[:, FRAME_FEATURE_SLICES["root_rot"]][:, 3:6]
    # -90 deg about x turns the root's +z onto world +y: heading = 90 deg; frame 1 turns 0.5 rad more.
    np.testing.assert_allclose(forward[0], [1.0, 0.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(forward[1], [np.cos(0.5), np.sin(0.5), 0.0], atol=1e-12)
    # Frame 1 moved (+1, +1) in the world; in the heading frame (facing +y) that is 1 forward, 1 to the right.
    np.testing.assert_allclose(features[1, FRAME_FEATURE_SLICES["root_pos"]], [1.0, -1.0, 0.0], atol=1e-12)


def test_bad_shapes_and_pack_states():
    with pytest.raises(ValueError, match="states"):
        window_features(np.zeros((3, 124)))
    with pytest.raises(ValueError, match="states"):
        window_features(np.zeros(125))
    qpos, qvel = np.ones((2, 4, 63)), np.full((2, 4, 62), 2.0)
    packed = pack_states(qpos, qvel)
    assert packed.shape == (2, 4, 125) and packed.dtype == np.float32
    assert np.all(packed[..., :63] == 1) and np.all(packed[..., 63:] == 2)
    with pytest.raises(ValueError, match="qvel"):
        pack_states(qpos, np.ones((2, 4, 61)))
    with pytest.raises(ValueError, match="qpos"):
        pack_states(np.ones((2, 62)), np.ones((2, 62)))


@pytest.mark.parametrize("name", ["walk", "jog", "run"])
def test_real_clip_moves_forward_in_its_heading_frame(name):
    """On the retargeted clips the root velocity points forward (+x of the heading frame)."""
    clip = load_motion(name)
    states = pack_states(clip.qpos, clip.qvel)[:, None, :]
    features = window_features(states)
    velocity = features[:, FRAME_FEATURE_SLICES["root_lin_vel"]].numpy()
    mean_speed = np.linalg.norm(clip.cycle_offset[:2]) / clip.duration
    assert 0.8 * mean_speed < velocity[:, 0].mean() < 1.2 * mean_speed
    assert abs(velocity[:, 1].mean()) < 0.3 * velocity[:, 0].mean()
    assert np.all(np.isfinite(features.numpy()))


@pytest.mark.parametrize("window", [1, 2, 30])
def test_sequence_features_equal_the_features_of_the_gathered_windows(window):
    rng = np.random.default_rng(window)
    states = random_states(rng, (80,)).astype(np.float32)
    states[:, 0:2] += np.cumsum(rng.normal(size=(80, 2)), axis=0)  # a path that wanders off the origin
    ends = np.concatenate([[window - 1, 79], rng.integers(window - 1, 80, size=20)])
    windows = np.stack([states[end - window + 1 : end + 1] for end in ends])
    got = SequenceFeatures(states).windows(ends, window)
    assert got.shape == (len(ends), window * FRAME_FEATURE_SIZE)
    np.testing.assert_array_equal(got.numpy(), window_features(windows).numpy())
    np.testing.assert_allclose(got[1].numpy(), reference_window_features(windows[1].astype(np.float64)), atol=1e-5)


def test_sequence_features_reject_bad_sequences_and_ends():
    sequence = SequenceFeatures(random_states(np.random.default_rng(0), (10,)))
    assert sequence.length == 10 and sequence.windows(np.zeros(0, dtype=np.int64), 3).shape == (0, 3 * FRAME_FEATURE_SIZE)
    with pytest.raises(ValueError, match=r"ends: a window of 3 frames needs ends in \[2, 9\], got \[1, 4\]"):
        sequence.windows([1, 4], 3)
    with pytest.raises(ValueError, match="ends: a window of 3 frames needs ends in"):
        sequence.windows([10], 3)
    with pytest.raises(ValueError, match="ends: expected a 1-D array of frame indices"):
        sequence.windows([[4]], 3)
    with pytest.raises(ValueError, match="ends: expected a 1-D array of frame indices"):
        sequence.windows([4.0], 3)
    with pytest.raises(ValueError, match="window: expected a positive number of frames"):
        sequence.windows([4], 0)
    with pytest.raises(ValueError, match=r"states: expected one sequence of shape \(T, 125\)"):
        SequenceFeatures(np.zeros((2, 5, 125), dtype=np.float32))


# ---------------------------------------------------------------- another character
def tiny_states(rng: np.random.Generator, shape: tuple[int, ...]) -> np.ndarray:
    """Random state rows of :data:`TINY` (7 + 3 qpos, 6 + 3 qvel = 19) with unit root quaternions."""
    states = rng.normal(size=shape + (TINY.state_size,))
    states[..., 3:7] = rot.quat_normalize(states[..., 3:7])
    return states


def test_features_follow_the_character_spec_sizes():
    assert (TINY.nq, TINY.nv, TINY.state_size, TINY.frame_feature_size) == (10, 9, 19, 21)
    sizes = {name: s.stop - s.start for name, s in TINY.frame_feature_slices.items()}
    assert sizes == {"root_pos": 3, "root_rot": 6, "joint_pos": 3, "root_lin_vel": 3, "root_ang_vel": 3, "joint_vel": 3}
    rng = np.random.default_rng(4)
    states = tiny_states(rng, (5, 4))
    features = window_features(torch.as_tensor(states), character=TINY)
    assert features.shape == (5, 4 * 21)
    frames = features.reshape(5, 4, 21)
    # hinge angles and velocities come from the spec's places in the state row, unrotated
    torch.testing.assert_close(frames[..., TINY.frame_feature_slices["joint_pos"]], torch.as_tensor(states[..., 7:10]))
    torch.testing.assert_close(frames[..., TINY.frame_feature_slices["joint_vel"]], torch.as_tensor(states[..., 16:19]))
    ends = np.array([3, 7, 9])
    sequence = tiny_states(rng, (10,)).astype(np.float32)
    got = SequenceFeatures(sequence, character=TINY).windows(ends, 4)
    np.testing.assert_array_equal(got.numpy(), window_features(np.stack([sequence[e - 3 : e + 1] for e in ends]), TINY).numpy())
    packed = pack_states(np.ones((2, 10)), np.zeros((2, 9)), character=TINY)
    assert packed.shape == (2, 19)
    with pytest.raises(ValueError, match=r"qpos: expected shape \(\.\.\., 10\)"):
        pack_states(np.ones((2, 63)), np.ones((2, 62)), character=TINY)
    with pytest.raises(ValueError, match=r"states: expected shape \(\.\.\., window, 19\)"):
        window_features(np.zeros((2, 3, STATE_SIZE)), character=TINY)
    with pytest.raises(ValueError, match=r"states: expected shape \(\.\.\., window, 19\)"):
        as_state_tensor(np.zeros((2, 125)), character=TINY)


def test_heading_follows_the_characters_forward_axis():
    """A root yawed by 0.8 rad and moving along its local +x: TINY (forward +x) sees it walk straight
    ahead; the CMU spec (forward +z, here pointing up) has no heading and keeps the world axes."""
    yaw = 0.8
    states = np.zeros((1, 2, TINY.state_size))
    states[0, :, 3:7] = rot.quat_from_yaw(np.full(2, yaw))
    direction = np.array([np.cos(yaw), np.sin(yaw), 0.0])
    states[0, 1, 0:3] = direction  # one metre along the root's +x
    states[0, :, 10:13] = 2.0 * direction  # root linear velocity (world axes)
    features = window_features(states, character=TINY).reshape(2, 21).numpy()
    slices = TINY.frame_feature_slices
    np.testing.assert_allclose(features[1, slices["root_pos"]], [1.0, 0.0, 0.0], atol=1e-6)
    np.testing.assert_allclose(features[:, slices["root_lin_vel"]], [[2.0, 0.0, 0.0]] * 2, atol=1e-6)
    np.testing.assert_allclose(features[:, slices["root_rot"]][:, 0:3], [[1.0, 0.0, 0.0]] * 2, atol=1e-6)  # column 0: forward
    # the same root seen with the forward axis +z (straight up): atan2(0, 0) = yaw 0, world axes kept
    upward = dataclasses.replace(TINY, forward_axis=2)
    world = window_features(states, character=upward).reshape(2, 21).numpy()
    np.testing.assert_allclose(world[:, slices["root_lin_vel"]], [2.0 * direction] * 2, atol=1e-6)
    # and with +y forward the heading is a quarter turn on: the motion is to the character's right
    sideways = window_features(states, character=dataclasses.replace(TINY, forward_axis=1)).reshape(2, 21).numpy()
    np.testing.assert_allclose(sideways[1, slices["root_pos"]], [0.0, -1.0, 0.0], atol=1e-6)


def test_character_spec_validation_names_the_field():
    with pytest.raises(ValueError, match="bad: hinge_names: expected distinct hinge names"):
        CharacterSpec(name="bad", hinge_names=("a", "a"))
    with pytest.raises(ValueError, match="bad: hinge_names"):
        CharacterSpec(name="bad", hinge_names=())
    with pytest.raises(ValueError, match="bad: forward_axis: expected 0, 1 or 2, got 3"):
        CharacterSpec(name="bad", hinge_names=("a",), forward_axis=3)
    with pytest.raises(ValueError, match="bad: rotation_columns"):
        CharacterSpec(name="bad", hinge_names=("a",), rotation_columns=(1, 1))
    with pytest.raises(ValueError, match="bad: up_axis: only z-up worlds"):
        CharacterSpec(name="bad", hinge_names=("a",), up_axis=1)
