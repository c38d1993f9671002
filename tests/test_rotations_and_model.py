"""Quaternion helpers against MuJoCo's own maths, and the CMU humanoid model layout."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from sb3_tempo import humanoid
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


def test_model_layout():
    model = humanoid.make_model(timestep=0.004)
    assert model.opt.timestep == pytest.approx(0.004)
    assert (model.nq, model.nv, model.nu) == (humanoid.NQ, humanoid.NV, humanoid.NUM_HINGES)
    assert mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, humanoid.mj_name("lfoot")) > 0
    limits = humanoid.hinge_limits(model)
    assert limits.shape == (56, 2) and np.all(limits[:, 0] < limits[:, 1])
    with pytest.raises(ValueError, match="timestep"):
        humanoid.make_model(timestep=0.0)
