"""The env's pay for stepping at the clip's cadence (``stride_weight``): paid at touchdowns for
strides of the clip's period and not for quicker ones, the same touchdowns as the offline stride
measure, and bad options named (the batched env's pay: tests/envs/test_stride_clock.py)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from helpers import load_benchmark

from sb3_tempo.envs import CMUHumanoidEnv
from sb3_tempo.envs.stride_pay import StridePay
from sb3_tempo.motion import load_motion
from sb3_tempo.strides import clip_foot_heights, touchdowns

WALKING_POLICY = Path(__file__).resolve().parents[2] / "benchmarks/results/efficacy/v16-gait-selection/policy"
OPTIONS = dict(action_center="clip_mean", alive_bonus=0.2, velocity_weight=0.0)


def _walk_pay(weight: float = 2.0, scale: float = 0.2) -> tuple[CMUHumanoidEnv, StridePay]:
    env = CMUHumanoidEnv("walk", **OPTIONS)
    return env, StridePay(env.model, env.character, env.motion_library, env.control_dt, weight, scale)


@pytest.fixture(scope="module")
def walking_run():
    """The committed walking policy (AMP, 4.2 s on fresh seeds)."""
    from sb3_tempo.runs import load_run

    return load_run(WALKING_POLICY, device="cpu")


@pytest.fixture(scope="module")
def walked(walking_run):
    """Three episodes of the walking policy (one truncated at 3 s, two falls) in an env with the
    stride pay and its twin without: each step's extra reward, ``qpos`` and ``(episode, step)``,
    and the transitions in an SB3 replay buffer as an off-policy run stores them."""
    from stable_baselines3.common.buffers import ReplayBuffer

    run = walking_run
    env, plain = run.make_env(stride_weight=3.0, time_limit=3.0), run.make_env(time_limit=3.0)
    buffer = ReplayBuffer(400, env.observation_space, env.action_space, device="cpu", n_envs=1)
    extra, qpos, ends = [], [], []
    for seed in (3007, 3011, 3012):
        obs, info = env.reset(seed=seed)
        plain.reset(seed=seed)
        episode_qpos = [info["qpos"]]
        while True:
            action = run.model.predict(run.normalizer.normalize_obs(obs[None]), deterministic=True)[0][0]
            next_obs, reward, terminated, truncated, info = env.step(action)
            extra.append(reward - plain.step(action)[1])
            episode_qpos.append(info["qpos"])
            buffer.add(obs[None], next_obs[None], action[None], np.array([reward]), np.array([terminated or truncated]), [{"TimeLimit.truncated": truncated and not terminated}])
            obs = next_obs
            if terminated or truncated:
                break
        qpos.append(np.asarray(episode_qpos))
        ends.append(terminated)
    return env, np.asarray(extra), qpos, ends, buffer


def test_a_walking_policy_is_paid_at_the_touchdowns_its_strides_are_timed_from(walked):
    from sb3_tempo.strides import foot_heights

    env, extra, qpos, ends, _ = walked
    ground, period = env.stride_pay.clip_ground[0], float(env.stride_pay.clip_period[0])
    expected = []
    for episode, terminated in zip(qpos, ends):
        heights = foot_heights(env.model, env.character, episode)  # row 0: the reset
        pays = np.zeros(len(episode))
        for foot in range(2):
            events = touchdowns(heights[:, foot], float(ground[foot]))
            for before, now in zip(events[:-1], events[1:]):
                pays[now] += 3.0 * np.exp(-(((now - before) * env.control_dt - period) / (0.2 * period)) ** 2)
        if terminated:
            pays[-1] = 0.0  # a fall pays nothing
        expected.append(pays[1:])
    expected = np.concatenate(expected)
    assert np.count_nonzero(expected) >= 4, "the policy should take strides"
    np.testing.assert_allclose(extra, expected, atol=1e-9)
    assert ends.count(True) >= 1 and ends.count(False) >= 1


def test_relabelling_a_replay_buffer_pays_what_the_env_paid(walked):
    env, extra, _, _, buffer = walked
    relabel = load_benchmark("relabel_stride_pay")
    pays = relabel.stride_pays(buffer, env.stride_pay, env.character)
    np.testing.assert_allclose(pays, extra, atol=1e-4)  # the feet read back from float32 observations


def test_the_clips_own_strides_are_paid_in_full_and_quicker_ones_hardly():
    env, pay = _walk_pay(weight=2.0)
    assert float(pay.clip_period[0]) == pytest.approx(1.27, abs=0.04)  # the walk's cycle, timed from its feet
    heights = clip_foot_heights(env.model, env.character, env.motion_clip, env.control_dt)
    paid = pay.episode_pays(heights)
    touched = [touchdowns(heights[:, foot], float(pay.clip_ground[0, foot])) for foot in range(2)]
    timed = sum(max(0, len(events) - 1) for events in touched)  # each foot's first touchdown is not paid
    assert timed >= 2
    assert np.count_nonzero(paid) == timed
    assert paid[paid > 0] == pytest.approx(np.full(timed, 2.0), abs=0.1)
    quick = pay.episode_pays(heights[(np.arange(len(heights) * 2 // 3) * 1.5).astype(int)])  # the clip's feet 1.5x as fast
    assert np.count_nonzero(quick) >= 2
    assert quick.max() < 0.1 * 2.0


def test_the_first_touchdown_after_a_reset_is_not_paid():
    env, pay = _walk_pay()
    heights = clip_foot_heights(env.model, env.character, env.motion_clip, env.control_dt)
    first_paid = np.flatnonzero(pay.episode_pays(heights))[0]
    again = pay.episode_pays(heights)  # start() forgets the last episode's touchdowns
    assert np.flatnonzero(again)[0] == first_paid
    first_touchdowns = [touchdowns(heights[:, foot], float(pay.clip_ground[0, foot]))[0] for foot in range(2)]
    assert first_paid + 1 > max(first_touchdowns)


@pytest.mark.parametrize(
    ("options", "message"),
    [
        (dict(stride_weight=-1.0), "stride_weight"),
        (dict(stride_weight=1.0, stride_scale=0.0), "stride_scale"),
    ],
)
def test_bad_stride_options_name_themselves(options, message):
    with pytest.raises(ValueError, match=message):
        CMUHumanoidEnv("walk", **options)


def test_a_clip_without_strides_is_refused_by_name():
    clip = load_motion("walk")
    standing = clip.__class__(np.repeat(clip.qpos[:1], 60, axis=0), np.zeros((60, clip.qvel.shape[1])), clip.fps, loop=False, motion_type="stand", source="test")
    with pytest.raises(ValueError, match="clip 0 .'stand'. shows no strides"):
        CMUHumanoidEnv(standing, stride_weight=1.0)
    assert CMUHumanoidEnv(standing).stride_pay is None  # without the pay the clip is fine

