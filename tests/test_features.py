"""Tests of sb3_tempo.features: layout, heading invariance, agreement with quaternion maths."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from sb3_tempo import rotations as rot
from sb3_tempo.features import FRAME_FEATURE_SIZE, FRAME_FEATURE_SLICES, SequenceFeatures, pack_states, window_features
from sb3_tempo.humanoid import NQ, STATE_SIZE
from sb3_tempo.motion import load_motion

FORWARD = np.array([0.0, 0.0, 1.0])  # the CMU root faces its local +z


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
    assert FRAME_FEATURE_SIZE == 127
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
