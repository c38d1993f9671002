"""Quaternion helpers (sb3_tempo.rotations) against MuJoCo's own maths and each other."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from sb3_tempo import rotations as rot


@pytest.fixture
def random_quats():
    rng = np.random.default_rng(0)
    return rot.quat_normalize(rng.normal(size=(5, 4))), rot.quat_normalize(rng.normal(size=(5, 4))), rng.normal(size=(5, 3))


def test_products_and_rotations_match_mujoco(random_quats):
    a, b, v = random_quats
    for i in range(len(a)):
        product = np.zeros(4)
        mujoco.mju_mulQuat(product, a[i], b[i])
        np.testing.assert_allclose(rot.quat_multiply(a, b)[i], product, atol=1e-12)
        rotated = np.zeros(3)
        mujoco.mju_rotVecQuat(rotated, v[i], a[i])
        np.testing.assert_allclose(rot.quat_rotate(a, v)[i], rotated, atol=1e-12)
        matrix = np.zeros(9)
        mujoco.mju_quat2Mat(matrix, a[i])
        np.testing.assert_allclose(rot.quat_to_matrix(a)[i], matrix.reshape(3, 3), atol=1e-12)
    np.testing.assert_allclose(rot.quat_rotate_inverse(a, rot.quat_rotate(a, v)), v, atol=1e-12)


def test_slerp_end_points_and_midpoint(random_quats):
    a, b, _ = random_quats
    np.testing.assert_allclose(np.abs(np.sum(rot.quat_slerp(a, b, 0.0) * a, -1)), 1.0, atol=1e-12)
    np.testing.assert_allclose(np.abs(np.sum(rot.quat_slerp(a, b, 1.0) * b, -1)), 1.0, atol=1e-12)
    mid = rot.quat_slerp(a, b, 0.5)
    np.testing.assert_allclose(rot.quat_distance(a, mid), rot.quat_distance(mid, b), atol=1e-9)


def test_heading_of_a_yaw_rotation():
    yaw = np.array([0.3, -2.0, 3.0])
    np.testing.assert_allclose(rot.heading_angle(rot.quat_from_yaw(yaw)), yaw, atol=1e-12)
    # A pitch does not change the heading.
    pitched = rot.quat_multiply(rot.quat_from_yaw(yaw), rot.quat_from_axis_angle([0, 1, 0], 0.4))
    np.testing.assert_allclose(rot.heading_angle(pitched), yaw, atol=1e-12)


def test_tangent_normal_encoding_is_sign_invariant(random_quats):
    a, _, _ = random_quats
    np.testing.assert_allclose(rot.quat_to_tangent_normal(a), rot.quat_to_tangent_normal(-a), atol=1e-12)


def test_rotation_vectors_match_mujoco_and_round_trip(random_quats):
    a, _, _ = random_quats
    vectors = rot.quat_to_rotation_vector(a)
    for i in range(len(a)):
        expected = np.zeros(3)
        mujoco.mju_quat2Vel(expected, a[i], 1.0)  # the rotation vector, as an angular velocity over 1 s
        np.testing.assert_allclose(vectors[i], expected, atol=1e-12)
    np.testing.assert_allclose(rot.quat_to_rotation_vector(-a), vectors, atol=1e-12)  # q and -q: one rotation
    assert np.all(np.linalg.norm(vectors, axis=-1) <= np.pi + 1e-12)  # shortest arc
    back = rot.quat_from_rotation_vector(vectors)
    np.testing.assert_allclose(rot.quat_distance(back, a), 0.0, atol=1e-7)
    np.testing.assert_allclose(rot.quat_from_rotation_vector(np.zeros((2, 3))), [[1.0, 0.0, 0.0, 0.0]] * 2)
    np.testing.assert_allclose(rot.quat_to_rotation_vector(np.array([1.0, 0.0, 0.0, 0.0])), 0.0)


def test_z_rotation_angle_of_a_rotation_about_z():
    angle = np.array([0.3, -1.2, 2.9])
    np.testing.assert_allclose(rot.z_rotation_angle(rot.quat_from_axis_angle([0, 0, 1], angle)), angle, atol=1e-12)


def test_heading_about_y_for_a_y_up_world():
    yaw = np.array([0.3, -2.0, 3.0])
    turned = rot.quat_from_axis_angle([0.0, 1.0, 0.0], yaw)
    np.testing.assert_allclose(rot.heading_angle_y_up(turned), yaw, atol=1e-12)
    # pitching the body (about its own z, DeepMimic's right) tilts +x up but keeps the heading
    leaned = rot.quat_multiply(turned, rot.quat_from_axis_angle([0.0, 0.0, 1.0], 0.4))
    np.testing.assert_allclose(rot.heading_angle_y_up(leaned), yaw, atol=1e-12)
