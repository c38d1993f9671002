"""The feet's stride clock in the observation (``observe_stride_clock``): each foot's time since
its last touchdown in clip periods, timed by the touchdowns the offline stride measure finds, the
rest of the env unchanged, the same clock and stride pay in the batched env, and a cap for a foot
that stays down."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from helpers import episode_frame, load_benchmark

from sb3_tempo.envs import CMUHumanoidEnv, CMUHumanoidVecEnv
from sb3_tempo.envs.stride_pay import CLOCK_CAP, StridePay
from sb3_tempo.strides import foot_heights, touchdowns

WALKING_POLICY = Path(__file__).resolve().parents[2] / "benchmarks/results/efficacy/v16-gait-selection/policy"


@pytest.fixture(scope="module")
def walking_run():
    """The committed walking policy (AMP, 4.2 s on fresh seeds); it was trained without the clock."""
    from sb3_tempo.runs import load_run

    return load_run(WALKING_POLICY, device="cpu")


def _act(run, obs: np.ndarray) -> np.ndarray:
    """The walking policy's action for observations that may end with the clock (it does not read it)."""
    width = run.model.observation_space.shape[0]
    return run.model.predict(run.normalizer.normalize_obs(obs[..., :width]), deterministic=True)[0]


@pytest.fixture(scope="module")
def clocked(walking_run):
    """Two episodes of the walking policy in an env with the clock and its twin without:
    observations, rewards and ``qpos`` of each step (row 0: the reset), and the twin's transitions
    in an SB3 replay buffer as an off-policy run without the clock stores them."""
    from stable_baselines3.common.buffers import ReplayBuffer

    run = walking_run
    options = dict(run.env_kwargs, time_limit=3.0)
    options.pop("character", None)
    env, plain = CMUHumanoidEnv("walk", observe_stride_clock=True, **options), CMUHumanoidEnv("walk", **options)
    buffer = ReplayBuffer(400, plain.observation_space, plain.action_space, device="cpu", n_envs=1)
    episodes = []
    for seed in (3005, 3009):
        obs, info = env.reset(seed=seed)
        plain_obs, _ = plain.reset(seed=seed)
        rows = [(obs, plain_obs, 0.0, 0.0, info["qpos"])]
        while True:
            action = _act(run, obs)
            obs, reward, terminated, truncated, info = env.step(action)
            next_plain_obs, plain_reward = plain.step(action)[:2]
            ended = [{"TimeLimit.truncated": truncated and not terminated}]
            buffer.add(plain_obs[None], next_plain_obs[None], action[None], np.array([plain_reward]), np.array([terminated or truncated]), ended)
            plain_obs = next_plain_obs
            rows.append((obs, plain_obs, reward, plain_reward, info["qpos"]))
            if terminated or truncated:
                break
        episodes.append([np.asarray(column) for column in zip(*rows)])
    return env, episodes, buffer


def test_the_clock_counts_from_each_touchdown_the_stride_measure_finds(clocked):
    env, episodes, _ = clocked
    ground, period = env.stride_pay.clip_ground[0], float(env.stride_pay.clip_period[0])
    steps_touched = 0
    for obs, _, _, _, qpos in episodes:
        heights = foot_heights(env.model, env.character, qpos)
        steps = np.arange(len(qpos))
        for foot in range(2):
            last = np.zeros(len(qpos))  # the reset counts as the last touchdown before the first
            for event in touchdowns(heights[:, foot], float(ground[foot])):
                last[event:] = event
                steps_touched += 1
            expected = np.minimum((steps - last) * env.control_dt / period, CLOCK_CAP)
            np.testing.assert_allclose(obs[:, -2 + foot], expected, atol=1e-6)
    assert steps_touched >= 4, "the policy should take strides"


def test_the_clock_changes_nothing_else(clocked):
    env, episodes, _ = clocked
    assert env.observation_space.shape == (137 + 2,)
    for obs, plain_obs, rewards, plain_rewards, _ in episodes:
        np.testing.assert_array_equal(obs[:, :-2], plain_obs)
        np.testing.assert_array_equal(rewards, plain_rewards)  # the clock alone pays nothing
    assert env.stride_weight == 0.0


def test_replaying_a_replay_buffer_gives_the_clock_the_env_observed(clocked):
    env, episodes, buffer = clocked
    relabel = load_benchmark("relabel_stride_pay")
    _, clocks, next_clocks = relabel.replay_feet(buffer, env.stride_pay, env.character)
    observed = np.concatenate([obs[:-1, -2:] for obs, *_ in episodes])
    next_observed = np.concatenate([obs[1:, -2:] for obs, *_ in episodes])
    np.testing.assert_allclose(clocks, observed, atol=1e-6)
    np.testing.assert_allclose(next_clocks, next_observed, atol=1e-6)
    assert np.ptp(next_clocks) > 0.3


def test_a_foot_that_stays_down_reads_the_cap():
    env = CMUHumanoidEnv("walk")
    pay = StridePay(env.model, env.character, env.motion_library, env.control_dt, 0.0, 0.2, n_worlds=2)
    ground = pay.clip_ground[0]
    pay.start(slice(None), [0, 0], np.stack([ground, ground + 0.2]))  # world 1's feet start in the air
    period = float(pay.clip_period[0])
    clocks = []
    for step in range(1, 3 * int(np.ceil(period / env.control_dt))):
        flat = np.stack([ground, ground + 0.2 if step < 10 else ground])  # world 1 lands at step 10
        assert pay.pay(flat, [step, step]).tolist() == [0.0, 0.0]
        clocks.append(pay.clock([step, step]))
        assert clocks[-1][0].tolist() == pytest.approx([min(step * env.control_dt / period, CLOCK_CAP)] * 2)
    assert clocks[-1].tolist() == [[CLOCK_CAP] * 2] * 2  # both worlds' feet stayed down too long
    assert clocks[9 + 15][1] == pytest.approx(np.full(2, 15 * env.control_dt / period))  # 15 steps after landing


def test_the_batched_env_observes_the_clock_pays_and_charges_as_cmu_humanoid_env(walking_run):
    run = walking_run
    options = dict(run.env_kwargs, observe_stride_clock=True, stride_weight=3.0, energy_weight=0.02)
    options.pop("character", None)
    single = [CMUHumanoidEnv("walk", **options) for _ in range(2)]
    venv = CMUHumanoidVecEnv("walk", n_envs=2, seed=0, n_threads=1, **options)
    assert venv.observation_space.shape == single[0].observation_space.shape == (139,)
    first = venv.reset()
    assert np.all(first[:, -2:] == 0.0)  # a reset starts both feet's clocks
    resets = [env.reset(seed=seed) for env, seed in zip(single, (3002, 3004))]
    frames = [episode_frame(env, info) for env, (_, info) in zip(single, resets)]
    venv.reset_worlds([0, 1], start_times=[f[0] for f in frames], yaws=[f[1] for f in frames])
    observations = np.stack([obs for obs, _ in resets])
    ticking = paid_steps = 0
    for step in range(120):
        actions = _act(run, observations)
        batched, rewards, dones, infos = venv.step(actions)
        outcomes = [env.step(actions[index]) for index, env in enumerate(single)]
        powers = venv.power().numpy()
        for index, (obs, reward, terminated, truncated, _) in enumerate(outcomes):
            seen = infos[index].get("terminal_observation", batched[index])
            np.testing.assert_allclose(seen[-2:], obs[-2:], atol=1e-6, err_msg=f"step {step} env {index}")
            assert rewards[index] == pytest.approx(reward, abs=1e-5), f"step {step} env {index}"
            if not dones[index]:  # an ended world's power is its new episode's
                assert powers[index] == pytest.approx(single[index].power(), rel=1e-6), f"step {step} env {index}"
            charge = 0.02 * single[index].power() / 1000.0
            paid_steps += reward > 0.2 - charge + 1e-3  # a step the style-free reward pays a stride on
            assert bool(dones[index]) == (terminated or truncated)
        ticking += int(np.any(np.abs(batched[:, -2:] - observations[:, -2:]) > 0.5))  # a clock went back: a touchdown
        if dones.any():
            break
        observations = np.stack([outcome[0] for outcome in outcomes])
    assert ticking >= 1 and paid_steps >= 2
    venv.close()
