"""CMUHumanoidEnv's servo options: stiffness, damping and force-limit scales."""

from __future__ import annotations

import numpy as np
import pytest

from sb3_tempo.envs import CMUHumanoidEnv


def rollout(env: CMUHumanoidEnv, steps: int = 15, seed: int = 3) -> np.ndarray:
    """Observations of a seeded rollout under fixed pseudo-random actions."""
    rng = np.random.default_rng(0)
    obs, _ = env.reset(seed=seed)
    out = [obs]
    for _ in range(steps):
        obs, *_ = env.step(rng.uniform(-0.3, 0.3, env.action_space.shape).astype(np.float32))
        out.append(obs)
    return np.stack(out)


def replay_reference(env: CMUHumanoidEnv, seeds: range) -> tuple[float, float]:
    """Mean survival (s) and mean hinge error (rad, first 0.3 s) replaying the clip's own targets."""
    lengths, errors = [], []
    for seed in seeds:
        env.reset(seed=seed)
        steps = 0
        while True:
            _, _, terminated, truncated, info = env.step(env.reference_action())
            steps += 1
            if steps <= 9:
                errors.append(info["pose_error/joints"])
            if terminated or truncated:
                break
        lengths.append(steps * env.control_dt)
    return float(np.mean(lengths)), float(np.mean(errors))


def test_defaults_are_unchanged_bit_for_bit() -> None:
    default = CMUHumanoidEnv(motion="walk")
    explicit = CMUHumanoidEnv(motion="walk", servo_stiffness_scale=1.0, servo_damping_ratio=None, force_limit_scale=1.0)
    for name in ("actuator_gainprm", "actuator_biasprm", "actuator_forcerange", "dof_damping"):
        np.testing.assert_array_equal(getattr(default.model, name), getattr(explicit.model, name), err_msg=name)
    np.testing.assert_array_equal(rollout(default), rollout(explicit))


def test_stiffness_scales_kp_and_keeps_the_action_mapping() -> None:
    base = CMUHumanoidEnv(motion="walk")
    stiff = CMUHumanoidEnv(motion="walk", servo_stiffness_scale=5.0, servo_damping_ratio=0.05)
    np.testing.assert_allclose(stiff.model.actuator_biasprm[:, 1], 5.0 * base.model.actuator_biasprm[:, 1])
    np.testing.assert_allclose(stiff.model.actuator_forcerange, 5.0 * base.model.actuator_forcerange)
    np.testing.assert_allclose(stiff.model.actuator_biasprm[:, 2], 0.05 * stiff.model.actuator_biasprm[:, 1])
    assert stiff.force_limit_scale == 5.0
    action = np.linspace(-1.0, 1.0, base.action_space.shape[0], dtype=np.float32)
    np.testing.assert_allclose(stiff.action_to_hinge_pose(action), base.action_to_hinge_pose(action), atol=1e-12)
    limited = CMUHumanoidEnv(motion="walk", servo_stiffness_scale=5.0, force_limit_scale=1.0)
    np.testing.assert_array_equal(limited.model.actuator_forcerange, base.model.actuator_forcerange)


@pytest.mark.parametrize(
    ("kwargs", "name"),
    [
        ({"servo_stiffness_scale": 0.0}, "servo_stiffness_scale"),
        ({"servo_stiffness_scale": -2.0}, "servo_stiffness_scale"),
        ({"servo_damping_ratio": -0.1}, "servo_damping_ratio"),
        ({"force_limit_scale": 0.0}, "force_limit_scale"),
        ({"force_limit_scale": True}, "force_limit_scale"),
    ],
)
def test_invalid_servo_options_name_the_argument(kwargs: dict, name: str) -> None:
    with pytest.raises(ValueError, match=name):
        CMUHumanoidEnv(motion="walk", **kwargs)


def test_stiffer_servos_hold_the_walk_reference_longer() -> None:
    seeds = range(10)
    base_length, base_error = replay_reference(CMUHumanoidEnv(motion="walk"), seeds)
    stiff_length, stiff_error = replay_reference(CMUHumanoidEnv(motion="walk", servo_stiffness_scale=5.0), seeds)
    assert stiff_error < 0.6 * base_error  # the stiffer servos follow the clip's targets more closely
    assert stiff_length > base_length + 0.05  # and the open-loop replay stays up longer
