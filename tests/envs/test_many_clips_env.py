"""Many clips in the env and the motion library: weighted draws, the drawn clip followed by
RSI, reference and info, and windows that never mix clips (reference and replay)."""

from __future__ import annotations

import numpy as np
import pytest

from helpers import reference_clip, synthetic_clip
from sb3_tempo.character import CMU_HUMANOID
from sb3_tempo.envs import CMUHumanoidEnv
from sb3_tempo.motion import MotionLibrary
from sb3_tempo.training import PolicyReplayBuffer

STATE_SIZE = CMU_HUMANOID.state_size
WALK_RUN = (reference_clip("walk"), reference_clip("run"))


def test_env_draws_each_clip_in_proportion_to_its_weight():
    env = CMUHumanoidEnv(motion=list(WALK_RUN), motion_weights=[3, 1])
    env.reset(seed=0)
    draws = np.array([env.reset()[1]["clip_index"] for _ in range(2000)])
    assert abs(np.mean(draws == 0) - 0.75) < 0.03  # 3 standard deviations
    # seeded resets repeat their clips; a MotionLibrary brings its own weights
    other = CMUHumanoidEnv(motion=MotionLibrary(list(WALK_RUN), [3, 1]))
    first = [env.reset(seed=5)[1]["clip_index"]] + [env.reset()[1]["clip_index"] for _ in range(20)]
    second = [other.reset(seed=5)[1]["clip_index"]] + [other.reset()[1]["clip_index"] for _ in range(20)]
    assert first == second and len(set(first)) == 2
    # a chosen clip, e.g. for evaluation
    assert {env.reset(seed=s, options={"clip_index": 1})[1]["clip_index"] for s in range(5)} == {1}
    with pytest.raises(ValueError, match="clip_index"):
        env.reset(options={"clip_index": 2})
    # weight 0: never drawn
    never = CMUHumanoidEnv(motion=list(WALK_RUN), motion_weights=[1, 0])
    assert {never.reset(seed=s)[1]["clip_index"] for s in range(30)} == {0}


def test_rsi_reference_and_info_follow_the_drawn_clip():
    env = CMUHumanoidEnv(motion=list(WALK_RUN), motion_weights=[1, 1], randomize_heading=False)
    seen = set()
    for seed in range(12):
        _, info = env.reset(seed=seed)
        index = info["clip_index"]
        clip = env.motion_library[index]
        seen.add(index)
        assert env.clip_index == index and env.motion_clip is clip and env.motion_type == clip.motion_type
        # the reset pose is the drawn clip's at the reset time (hinges are frame independent)
        np.testing.assert_allclose(info["qpos"][7:], clip.qpos_at(info["ref_time"])[7:], atol=1e-9)
        ref_qpos, _ = env.reference_state(np.array([0.0, 0.5]))
        np.testing.assert_allclose(ref_qpos[:, 7:], clip.qpos_at(info["ref_time"] + np.array([0.0, 0.5]))[:, 7:], atol=1e-9)
        _, _, _, _, step_info = env.step(env.hinge_pose_to_action(info["qpos"][7:]))
        assert step_info["clip_index"] == index
    assert seen == {0, 1}


def test_env_rejects_bad_clip_lists():
    with pytest.raises(ValueError, match="motion: expected at least one motion"):
        CMUHumanoidEnv(motion=[])
    with pytest.raises(ValueError, match="motion_weights"):
        CMUHumanoidEnv(motion=list(WALK_RUN), motion_weights=[1, 2, 3])
    with pytest.raises(ValueError, match=r"motion\[1\]"):
        CMUHumanoidEnv(motion=[WALK_RUN[0], "no_such_motion"])
    with pytest.raises(ValueError, match="brings its own weights"):
        CMUHumanoidEnv(motion=MotionLibrary(list(WALK_RUN)), motion_weights=[1, 1])
    single = CMUHumanoidEnv(motion=WALK_RUN[1])
    assert len(single.motion_library) == 1 and single.reset(seed=0)[1]["clip_index"] == 0


def test_windows_never_mix_clips():
    # reference windows: every row of a clip-i window comes from clip i
    library = MotionLibrary([synthetic_clip(speed=1.0), synthetic_clip(speed=3.0)], [3, 1])
    clips, windows = library.sample_windows(400, 60, 1 / 30, np.random.default_rng(0))
    speeds = windows[..., 63]  # qvel[0]: the root's x velocity
    np.testing.assert_allclose(speeds, np.array([1.0, 3.0])[clips][:, None] * np.ones((1, 60)), atol=1e-5)
    assert abs(np.mean(clips == 0) - 0.75) < 0.07
    # policy windows: every row comes from one episode, labelled with the episode's clip
    buffer = PolicyReplayBuffer(capacity=400, max_window=5, n_envs=2, warm_start=1)
    for episode in range(6):
        for env in range(2):
            clip = (episode + env) % 2
            marker = 10 * episode + env + 1
            buffer.start_episode(env, np.full((5, STATE_SIZE), marker, dtype=np.float32), clip_index=clip)
        for _ in range(7):
            buffer.add(np.array([[10 * episode + 1], [10 * episode + 2]], dtype=np.float32) * np.ones((2, STATE_SIZE)))
    sampled, labels = buffer.sample_windows(300, np.random.default_rng(1), return_clip_indices=True)
    markers = sampled[..., 0]
    assert np.all(markers == markers[:, :1])  # one episode per window
    episode, env = (markers[:, 0] - 1) // 10, (markers[:, 0] - 1) % 10
    np.testing.assert_array_equal(labels, (episode + env) % 2)
    np.testing.assert_array_equal(buffer.sample_windows(300, np.random.default_rng(1)), sampled)  # the same draws
    twin = PolicyReplayBuffer(capacity=400, max_window=5, n_envs=2, warm_start=1)
    twin.load_state_dict(buffer.state_dict())
    np.testing.assert_array_equal(twin.sample_windows(50, np.random.default_rng(2), True)[1], buffer.sample_windows(50, np.random.default_rng(2), True)[1])
