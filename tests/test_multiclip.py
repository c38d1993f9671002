"""Many clips: the env draws clips by weight, each clip has its own global window and net,
windows never mix clips, and a multi-clip training run trains, logs, saves and loads."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.vec_env import DummyVecEnv

from sb3_tempo.callback import TempoCallback, load_discriminator
from sb3_tempo.configs import get_config
from sb3_tempo.discriminators import TempoDiscriminator
from sb3_tempo.envs import CMUHumanoidEnv
from sb3_tempo.features import pack_states, window_features
from sb3_tempo.humanoid import STATE_SIZE
from sb3_tempo.motion import MotionLibrary
from sb3_tempo.multiclip import MultiClipDiscriminator
from sb3_tempo.ppo import TempoPPO
from sb3_tempo.replay_buffer import PolicyReplayBuffer
from sb3_tempo.wrapper import TempoRewardWrapper
from test_callback import POLICY, RecordingTempoCallback
from test_wrapper import reference_clip, small, synthetic_clip

WALK_RUN = (reference_clip("walk"), reference_clip("run"))


def multiclip_vec_env(config="run4", n_envs=2, time_limit=1.0, weights=(3, 1), **config_changes):
    return make_vec_env(
        CMUHumanoidEnv,
        n_envs=n_envs,
        seed=0,
        env_kwargs=dict(motion=list(WALK_RUN), motion_weights=list(weights), time_limit=time_limit),
        wrapper_class=TempoRewardWrapper,
        wrapper_kwargs=dict(config=small(config, warm_start=20, **config_changes)),
        vec_env_cls=DummyVecEnv,
    )


def random_windows(count: int, frames: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    states = rng.normal(size=(count, frames, STATE_SIZE)).astype(np.float32)
    states[..., 3] = 1.0  # unit root quaternions
    states[..., 4:7] = 0.0
    return states


# ---------------------------------------------------------------------- env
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


# ---------------------------------------------------------------------- windows and nets
def test_each_clip_gets_its_own_window_and_net():
    walk, run = WALK_RUN
    disc = small("run4").build_library_discriminator([walk, run, walk])
    assert isinstance(disc, MultiClipDiscriminator)
    assert disc.clip_windows == (60, 30, 60) and disc.max_window == 60
    assert sorted(disc.nets) == ["global_30", "global_60", "local"]
    assert disc.nets["global_60"].window == 60 and disc.nets["global_30"].window == 30
    assert [disc.clip_net_name(i) for i in range(3)] == ["global_60", "global_30", "global_60"]
    auto = small(get_config("run5_auto")).build_library_discriminator([walk, run])
    assert isinstance(auto, MultiClipDiscriminator) and auto.clip_windows[0] > auto.clip_windows[1]
    # the same window for every clip: one plain TempoDiscriminator judges them all
    fixed = small("run1").build_library_discriminator([walk, run])
    assert type(fixed) is TempoDiscriminator and fixed.windows == (1, 30)
    with pytest.raises(ValueError, match="weighting='fixed'"):
        small("run4", weighting="separation").build_library_discriminator([walk, run])


def test_a_window_is_scored_by_its_clips_global_net():
    torch.manual_seed(0)
    disc = MultiClipDiscriminator(clip_windows=(60, 30), hidden_sizes=(16, 16))
    windows = torch.as_tensor(random_windows(6, 60))
    disc.update_normalizers(windows, [0, 1, 0, 1, 0, 1])
    as_a = disc.score(windows, clip_indices=np.zeros(6, dtype=int))
    as_b = disc.score(windows, clip_indices=np.ones(6, dtype=int))
    mixed = disc.score(windows, clip_indices=np.array([0, 1, 0, 1, 0, 1]))
    with torch.no_grad():
        for name, frames, out in (("global_60", 60, as_a), ("global_30", 30, as_b)):
            logits = disc.nets[name](disc.normalizers[name](window_features(windows[:, -frames:])))
            np.testing.assert_allclose(out["d/global"], torch.sigmoid(logits).numpy(), rtol=1e-5, atol=1e-6)
    np.testing.assert_array_equal(as_a["d/local"], as_b["d/local"])
    np.testing.assert_allclose(as_a["d"], 0.5 * as_a["d/local"] + 0.5 * as_a["d/global"], atol=1e-6)
    np.testing.assert_array_equal(mixed["d"][::2], as_a["d"][::2])
    np.testing.assert_array_equal(mixed["d"][1::2], as_b["d"][1::2])
    # a 30-frame clip does not look at the frames before its window
    changed = windows.clone()
    changed[:, :30] += 1.0
    np.testing.assert_array_equal(disc.score(changed, clip_indices=np.ones(6, dtype=int))["d"], as_b["d"])
    assert not np.allclose(disc.score(changed, clip_indices=np.zeros(6, dtype=int))["d"], as_a["d"])
    with pytest.raises(ValueError, match="clip index"):
        disc.score(windows)
    with pytest.raises(ValueError, match=r"clip indices in \[0, 2\)"):
        disc.score(windows, clip_indices=np.full(6, 2))


@pytest.mark.parametrize("dtype", ["float32", "bfloat16"])
def test_score_sequence_equals_scoring_the_gathered_windows_by_clip(dtype):
    import pickle

    torch.manual_seed(0)
    disc = MultiClipDiscriminator(clip_windows=(12, 5, 12), hidden_sizes=(16, 16))
    sequence = random_windows(1, 40, seed=3)[0]
    disc.update_normalizers(random_windows(30, 12, seed=4), np.arange(30) % 3)
    rng = np.random.default_rng(5)
    ends = np.concatenate([[11, 39], rng.integers(11, 40, size=25)])
    clips = rng.integers(0, 3, size=len(ends))
    windows = np.stack([sequence[end - 11 : end + 1] for end in ends])
    expected = disc.score(windows, batch_size=6, dtype=dtype, clip_indices=clips)
    got = disc.score_sequence(sequence, ends, batch_size=6, dtype=dtype, clip_indices=clips)
    for key, value in expected.items():
        np.testing.assert_array_equal(got[key], value)
    if dtype == "bfloat16":  # on cached bfloat16 copies, close to float32 and never pickled
        exact = disc.score_sequence(sequence, ends, clip_indices=clips)
        np.testing.assert_allclose(got["d"], exact["d"], atol=5e-3)
        assert "_bfloat16_cache" in disc.__dict__ and "_bfloat16_cache" not in pickle.loads(pickle.dumps(disc)).__dict__
    with pytest.raises(ValueError, match="clip index"):
        disc.score_sequence(sequence, ends)
    with pytest.raises(ValueError, match="ends: every scored frame needs 11 frames before it, got end 10"):
        disc.score_sequence(sequence, [10], clip_indices=[1])


def test_training_moves_only_the_global_nets_of_the_clips_in_the_batch():
    torch.manual_seed(0)
    disc = MultiClipDiscriminator(clip_windows=(60, 30), hidden_sizes=(16, 16), grad_penalty=1.0)
    before = {name: [p.detach().clone() for p in net.parameters()] for name, net in disc.nets.items()}
    ref, policy = random_windows(8, 60, seed=1), random_windows(8, 60, seed=2)
    loss, stats = disc.loss(ref, policy, np.zeros(8, dtype=int), np.zeros(8, dtype=int))
    loss.backward()
    torch.optim.SGD(disc.parameters(), lr=0.1).step()
    moved = {name: any(not torch.equal(a, b) for a, b in zip(before[name], net.parameters())) for name, net in disc.nets.items()}
    assert moved == {"local": True, "global_60": True, "global_30": False}
    assert {"clip_0_d_ref", "clip_0_d_policy", "grad_penalty"} <= set(stats) and "clip_1_d_ref" not in stats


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


def test_wrapper_keeps_the_longest_window_and_the_episodes_clip():
    env = TempoRewardWrapper(CMUHumanoidEnv(motion=list(WALK_RUN), time_limit=1.0), small("run4"))
    assert isinstance(env.discriminator, MultiClipDiscriminator) and env.max_window == 60
    for seed in range(4):
        _, info = env.reset(seed=seed)
        base = env.unwrapped
        assert info["tempo/clip_index"] == base.clip_index
        history = env.tempo_history()
        assert history["history"].shape == (60, STATE_SIZE) and history["clip_index"] == base.clip_index
        ref = pack_states(*base.reference_state(-np.arange(59, 0, -1) / 30.0))
        np.testing.assert_allclose(history["history"][:-1], ref, atol=1e-5)
        _, reward, _, _, step_info = env.step(env.action_space.sample())
        assert step_info["tempo/clip_index"] == base.clip_index
        expected = env.discriminator.score(env.tempo_history()["history"][None], clip_indices=[base.clip_index])["d"][0]
        assert reward == pytest.approx(float(expected), abs=1e-6)


# ---------------------------------------------------------------------- training
def test_batched_multiclip_rewards_match_the_per_step_rewards():
    env = multiclip_vec_env(n_envs=2, time_limit=0.5, weights=(1, 1), score_dtype="float32")  # exact scoring
    model = TempoPPO("MlpPolicy", env, n_steps=32, n_epochs=1, policy_kwargs=POLICY, seed=0)
    # in line, so that the per-step wrappers score with the weights the batched path scores with
    callback = RecordingTempoCallback(env, discriminator_updates=2, seed=0, background_training=False)
    model.learn(128, callback=callback)
    assert callback.disc_updates_done > 0 and len(callback.rewards_after) == 2
    assert set(np.stack(callback._rollout_clips).ravel().tolist()) == {0, 1}
    for before, after in zip(callback.rewards_before, callback.rewards_after):
        np.testing.assert_allclose(after, before, atol=1e-5)


def test_multiclip_training_run_trains_logs_saves_and_loads(tmp_path):
    env = multiclip_vec_env(n_envs=2, time_limit=1.0)
    model = TempoPPO("MlpPolicy", env, n_steps=64, n_epochs=1, policy_kwargs=POLICY, seed=0)
    callback = TempoCallback(env, discriminator_updates=2, seed=0, save_buffer=True)
    disc = callback.discriminator
    assert isinstance(disc, MultiClipDiscriminator) and disc.clip_windows == (60, 30)
    assert callback.library.weights.tolist() == [0.75, 0.25]
    initial = {name: net.logit_layer.weight.detach().clone() for name, net in disc.nets.items()}
    model.learn(384, callback=callback)
    assert callback.disc_updates_done >= 4
    for name, net in disc.nets.items():
        assert not torch.equal(net.logit_layer.weight, initial[name]), f"{name} did not train"
    rows = callback.history
    assert [row["step"] for row in rows] == [100, 200, 300]
    last = rows[-1]
    assert last["tempo/clip_0_steps"] + last["tempo/clip_1_steps"] == pytest.approx(1.0)
    for key in ("tempo/disc_loss", "tempo/d_global_policy", "tempo/clip_0_d_ref", "tempo/clip_0_d_policy"):
        assert np.isfinite(last[key]), key
    # the replay buffer's episodes carry both clips
    _, labels = callback.replay.sample_windows(200, np.random.default_rng(0), return_clip_indices=True)
    assert set(labels.tolist()) == {0, 1}
    # save / load: the same discriminator, buffer and clip labels
    path = callback.save(tmp_path)
    restored = TempoCallback(env)
    restored.load(path)
    windows, labels = callback.replay.sample_windows(16, np.random.default_rng(1), return_clip_indices=True)
    expected = disc.score(windows, clip_indices=labels)["d"]
    np.testing.assert_array_equal(restored.discriminator.score(windows, clip_indices=labels)["d"], expected)
    loaded = load_discriminator(path)
    assert isinstance(loaded, MultiClipDiscriminator)
    np.testing.assert_array_equal(loaded.score(windows, clip_indices=labels)["d"], expected)
    np.testing.assert_array_equal(restored.replay.sample_windows(16, np.random.default_rng(1), True)[1], labels)
    stats_a, stats_b = callback.train_discriminator(1), restored.train_discriminator(1)
    assert stats_a["disc_loss"] == pytest.approx(stats_b["disc_loss"], rel=1e-6)
    with pytest.raises(ValueError, match="motions=None"):
        TempoCallback(env, motions=["walk"])


def test_clips_sharing_a_window_train_one_plain_discriminator():
    env = multiclip_vec_env("run1", n_envs=2, time_limit=0.5)
    model = TempoPPO("MlpPolicy", env, n_steps=64, n_epochs=1, policy_kwargs=POLICY, seed=0)
    callback = TempoCallback(env, discriminator_updates=2, seed=0)
    assert type(callback.discriminator) is TempoDiscriminator and callback.multi_clip
    model.learn(256, callback=callback)
    assert callback.disc_updates_done >= 2
    last = callback.history[-1]
    assert last["tempo/clip_0_steps"] + last["tempo/clip_1_steps"] == pytest.approx(1.0)
    assert "tempo/clip_0_d_policy" not in last and np.isfinite(last["tempo/d_global_policy"])
