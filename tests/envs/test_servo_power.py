"""The servos' mechanical power and the env's ``energy_weight``: the power is MuJoCo's own actuator
model at the step's end, the cost is charged on each step the env does not end by a fall, the
activations replay from the controls, a replay buffer is charged afterwards what the env charged,
evaluations report the power, and bad weights are refused (the batched envs' power and cost:
tests/envs/test_stride_clock.py and test_warp_env.py)."""

from __future__ import annotations

from pathlib import Path

import mujoco
import numpy as np
import pytest

from helpers import load_benchmark

from sb3_tempo.envs import CMUHumanoidEnv, HumanoidEnv
from sb3_tempo.envs.servo_power import WATTS_PER_KW, hinge_states_from_observations

WEIGHT = 0.02
WALKING_POLICY = Path(__file__).resolve().parents[2] / "benchmarks/results/efficacy/v16-gait-selection/policy"


def _env(character: str, **options) -> HumanoidEnv:
    return CMUHumanoidEnv("walk", **options) if character == "cmu_humanoid" else HumanoidEnv(character=character, **options)


def _random_actions(env: HumanoidEnv, seed: int, steps: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    low, high = env.action_space.low, env.action_space.high
    return rng.uniform(low, high, (steps, len(low))).astype(np.float32)


@pytest.mark.parametrize("character", ["cmu_humanoid", "humanoid3d"])
def test_the_power_is_mujocos_actuator_model_at_the_steps_end(character):
    env = _env(character)
    env.reset(seed=3001)
    scratch = mujoco.MjData(env.model)
    checked = 0
    for action in _random_actions(env, 3002, 25):
        _, _, terminated, _, _ = env.step(action)
        for name in ("qpos", "qvel", "act", "ctrl"):
            getattr(scratch, name)[:] = getattr(env.data, name)
        mujoco.mj_forward(env.model, scratch)
        expected = np.abs(scratch.actuator_force * scratch.actuator_velocity).sum()
        assert env.power() == pytest.approx(expected, rel=1e-9)
        checked += 1
        if terminated:
            break
    assert checked >= 5 and env.power() > 10.0  # random actions swing the joints


@pytest.mark.parametrize("character", ["cmu_humanoid", "humanoid3d"])
def test_energy_weight_charges_the_power_on_every_step_but_a_fall(character):
    charged, free = _env(character, energy_weight=WEIGHT), _env(character)
    obs_a, _ = charged.reset(seed=3003)
    obs_b, _ = free.reset(seed=3003)
    np.testing.assert_array_equal(obs_a, obs_b)
    fell = False
    for step, action in enumerate(_random_actions(charged, 3004, 60)):
        obs_a, reward_a, terminated, truncated, _ = charged.step(action)
        obs_b, reward_b, *_ = free.step(action)
        np.testing.assert_array_equal(obs_a, obs_b)  # the cost changes the reward only
        expected = 0.0 if terminated else reward_b - WEIGHT * charged.power() / WATTS_PER_KW
        assert reward_a == pytest.approx(expected, abs=1e-12), f"step {step}"
        if not terminated:
            assert reward_a < reward_b
        fell |= terminated
        if terminated or truncated:
            break
    assert fell  # the random actions topple it: the fall's step is charged nothing


def test_the_activations_replay_from_the_controls_and_the_observations_give_the_power():
    env = CMUHumanoidEnv("walk", action_center="clip_mean")
    obs, _ = env.reset(seed=3005)
    angles, _ = hinge_states_from_observations(obs, env.character)
    drive = env.servos.hinge_pose_to_ctrl(angles).astype(np.float64)  # what the reset settled the servos on
    np.testing.assert_allclose(drive, env.data.act, atol=1e-6)
    for action in _random_actions(env, 3006, 20) * 0.3:
        obs, _, terminated, _, _ = env.step(action)
        drive = env.servo_power.drive_after_step(drive, action.astype(np.float64) + env.servos.ctrl_center)
        np.testing.assert_allclose(drive, env.data.act, atol=1e-6)  # the reset pose came from float32
        angles, velocities = hinge_states_from_observations(obs, env.character)
        assert env.servo_power.power(drive, angles, velocities) == pytest.approx(env.power(), rel=1e-4)
        if terminated:
            break


def test_relabelling_a_replay_buffer_charges_what_the_env_charged():
    """The walking policy's transitions stored as an SB3 off-policy run stores them (actions scaled
    to [-1, 1], the recipe's centred actions) are charged afterwards what the env charged."""
    from stable_baselines3.common.buffers import ReplayBuffer

    from sb3_tempo.runs import load_run

    run = load_run(WALKING_POLICY, device="cpu")
    charged, free = run.make_env(energy_weight=WEIGHT, time_limit=3.0), run.make_env(time_limit=3.0)
    assert charged.unwrapped.servos.ctrl_center.any()  # centred actions: the unscaling matters
    buffer = ReplayBuffer(400, charged.observation_space, charged.action_space, device="cpu", n_envs=1)
    charges, falls = [], 0
    for seed in (3007, 3011):
        obs, _ = charged.reset(seed=seed)
        free.reset(seed=seed)
        while True:
            action = run.model.predict(run.normalizer.normalize_obs(obs[None]), deterministic=True)[0][0]
            next_obs, reward, terminated, truncated, _ = charged.step(action)
            charges.append(free.step(action)[1] - reward)
            stored = run.model.policy.scale_action(action)  # what SB3's off-policy collection stores
            buffer.add(obs[None], next_obs[None], stored[None], np.array([reward]), np.array([terminated or truncated]), [{"TimeLimit.truncated": truncated and not terminated}])
            obs = next_obs
            if terminated or truncated:
                falls += terminated
                break
    costs, power = load_benchmark("relabel_stride_pay").energy_costs(buffer, charged.unwrapped, WEIGHT)
    assert falls == 1 and len(costs) == len(charges) > 100
    assert costs[-1] == 0.0 and charges[-1] == 0.0  # the fall's step is charged nothing
    np.testing.assert_allclose(costs, charges, rtol=1e-3, atol=1e-6)  # hinge states read back from float32 observations
    assert power.mean() > 100.0


def test_an_evaluation_reports_the_episodes_mean_power():
    from sb3_tempo.evaluation import evaluate_policy

    env = CMUHumanoidEnv("walk", time_limit=1.0)
    actions = iter(_random_actions(env, 3007, 100) * 0.2)
    powers = []

    class Recorded:
        def predict(self, obs, deterministic=True):
            return next(actions), None

    played = evaluate_policy(Recorded(), env, [3008])["episodes"][0]
    actions = iter(_random_actions(env, 3007, 100) * 0.2)
    env.reset(seed=3008)
    for _ in range(int(round(played["seconds"] * env.control_freq))):
        env.step(next(actions))
        powers.append(env.power())
    assert played["servo_power"] == pytest.approx(np.mean(powers), rel=1e-9)


@pytest.mark.parametrize("value", [-0.1, float("nan")])
def test_a_bad_energy_weight_is_refused_by_name(value):
    with pytest.raises(ValueError, match="energy_weight"):
        CMUHumanoidEnv("walk", energy_weight=value)
