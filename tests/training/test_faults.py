"""Faults (#14): damaged and truncated files, kill -9 during checkpointed training, loads that
do not fit, misuse. Each numbered fault of the issue has a regression test here (item 3, the
replay capacity, is in test_replay_buffer.py; item 6, benchmarks/paper.py, elsewhere)."""

from __future__ import annotations

import math
import zipfile
from pathlib import Path

import numpy as np
import pytest
import torch
from stable_baselines3.common.callbacks import CallbackList
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv, VecNormalize

from helpers import REPO_ROOT, load_benchmark, make_env, ppo, reference_clip, small, vec_env
from sb3_tempo.envs import CMUHumanoidEnv
from sb3_tempo.io import atomic_write
from sb3_tempo.motion import MotionClip
from sb3_tempo.training import CHECKPOINT_FORMAT, TempoCallback, TempoCheckpointCallback, latest_checkpoint, load_discriminator, load_tempo_file, resume_training
from sb3_tempo.training.checkpoint import list_checkpoints
from sb3_tempo.training.state_file import UncheckedStateFileWarning, payload_checksum
from sb3_tempo.wrapper import TempoRewardWrapper

pytestmark = pytest.mark.usefixtures("one_torch_thread")


def trained_callback(n_envs: int = 1, steps: int = 64, **callback_kwargs) -> TempoCallback:
    env = vec_env("run1", n_envs=n_envs)
    callback = TempoCallback(env, discriminator_updates=2, seed=0, **callback_kwargs)
    ppo(env, n_steps=32).learn(steps, callback=callback)
    return callback


def callback_state(callback: TempoCallback) -> str:
    """Digest of everything a load may replace."""
    return payload_checksum({"config": callback.config.to_dict(), **callback.trainer.state_dict(save_buffer=True)})


def assert_one_line(exc: pytest.ExceptionInfo, path: Path) -> None:
    message = str(exc.value)
    assert str(path) in message and "\n" not in message, message


@pytest.fixture(scope="module")
def saved_file(tmp_path_factory) -> Path:
    return trained_callback().save(tmp_path_factory.mktemp("saved") / "tempo.pt")


# ---------------------------------------------------------------------- 1: integrity
def largest_record_middle(path: Path) -> int:
    """The offset of the middle byte of the largest tensor record of a torch.save zip."""
    with zipfile.ZipFile(path) as archive:
        info = max(archive.infolist(), key=lambda i: i.file_size)
    with open(path, "rb") as handle:
        handle.seek(info.header_offset + 26)
        name_len, extra_len = np.frombuffer(handle.read(4), dtype="<u2")
    return info.header_offset + 30 + int(name_len) + int(extra_len) + info.file_size // 2


def test_a_flipped_byte_is_caught_by_the_checksum_with_one_line_naming_the_file(saved_file, tmp_path):
    # #14 item 1: one byte flipped at a third of the file changed a weight by 323.5, unnoticed.
    data = saved_file.read_bytes()
    original = load_tempo_file(saved_file)
    assert original["checksum"] == payload_checksum(original) and original["checksum"].startswith("sha256:")
    rng = np.random.default_rng(0)
    positions = [len(data) // 3, largest_record_middle(saved_file), *rng.integers(0, len(data), size=12).tolist()]
    for index, position in enumerate(positions):
        damaged = tmp_path / f"flip_{position}.pt"
        damaged.write_bytes(data[:position] + bytes([data[position] ^ 0xFF]) + data[position + 1 :])
        try:
            payload = load_tempo_file(damaged)
        except ValueError as exc:
            assert str(damaged) in str(exc) and "\n" not in str(exc), str(exc)
            continue
        # Only bytes torch never reads (zip padding, unused headers) may change without an error.
        assert index >= 2, f"a flip at {position} was not detected"
        assert payload["checksum"] == original["checksum"] == payload_checksum(payload)
    damaged = tmp_path / f"flip_{positions[1]}.pt"
    with pytest.raises(ValueError, match="checksum mismatch") as exc:
        TempoCallback(make_env("run1")).load(damaged)
    assert_one_line(exc, damaged)
    with pytest.raises(ValueError, match="checksum mismatch"):
        load_discriminator(damaged)


def test_truncated_and_empty_files_give_one_line_errors(saved_file, tmp_path):
    data = saved_file.read_bytes()
    for size in (0, 1, 100, len(data) // 2, len(data) - 1):
        cut = tmp_path / f"cut_{size}.pt"
        cut.write_bytes(data[:size])
        with pytest.raises(ValueError, match="damaged or truncated") as exc:
            load_tempo_file(cut)
        assert_one_line(exc, cut)


# ---------------------------------------------------------------------- 2: atomic writes, complete checkpoints
def test_an_interrupted_write_leaves_the_old_file_and_no_temporary(tmp_path, saved_file, monkeypatch):
    target = tmp_path / "model.zip"
    target.write_bytes(b"old model")

    def half_then_fail(path: Path) -> None:
        Path(path).write_bytes(b"half a mod")
        raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        atomic_write(target, half_then_fail)
    assert target.read_bytes() == b"old model" and sorted(p.name for p in tmp_path.iterdir()) == ["model.zip"]
    # The same for a tempo.pt whose torch.save dies part-way.
    callback = trained_callback(steps=32)
    state = tmp_path / "tempo.pt"
    state.write_bytes(saved_file.read_bytes())
    real_save = torch.save

    def dying_save(obj, f, *args, **kwargs):
        real_save({"partial": torch.zeros(3)}, f)
        raise OSError("disk full")

    monkeypatch.setattr(torch, "save", dying_save)
    with pytest.raises(OSError, match="disk full"):
        callback.save(state)
    monkeypatch.setattr(torch, "save", real_save)
    assert state.read_bytes() == saved_file.read_bytes() and sorted(p.name for p in tmp_path.iterdir()) == ["model.zip", "tempo.pt"]


def test_checkpoints_are_complete_sets_pruned_to_keep_last_and_resumed_from_the_newest(tmp_path):
    # #14 item 2: a kill during SB3's save left a 0-byte zip under its final name, newest models
    # lacked their tempo.pt, nothing pruned.
    env = VecNormalize(vec_env("run1", n_envs=1), norm_reward=False)
    model = ppo(env, n_steps=32)
    tempo = TempoCallback(env, discriminator_updates=1, seed=0)
    checkpoints = TempoCheckpointCallback(tempo, save_freq=32, save_path=tmp_path, name_prefix="rl", keep_last=2)
    model.learn(128, callback=CallbackList([tempo, checkpoints]))
    names = sorted(p.name for p in tmp_path.iterdir())
    assert names == sorted(
        f"rl_{kind}{steps}_steps.{ext}"
        for steps in (96, 128)
        for kind, ext in (("", "zip"), ("tempo_", "pt"), ("vecnormalize_", "pkl"), ("checkpoint_", "json"))
    )
    # What a kill during the save at 160 leaves: a complete zip (atomic), no tempo.pt, no manifest;
    # and leftovers of older layouts: a 0-byte zip, a model without its state.
    (tmp_path / "rl_160_steps.zip").write_bytes((tmp_path / "rl_128_steps.zip").read_bytes())
    (tmp_path / "rl_192_steps.zip").write_bytes(b"")
    (tmp_path / "rl_tempo_192_steps.pt").write_bytes((tmp_path / "rl_tempo_128_steps.pt").read_bytes())
    (tmp_path / ".rl_tempo_160_steps.pt.abc123.tmp").write_bytes(b"half")
    latest = latest_checkpoint(tmp_path)
    assert latest.steps == 128 and latest.vecnormalize.name == "rl_vecnormalize_128_steps.pkl"
    assert [c.steps for c in list_checkpoints(tmp_path, "rl")] == [128, 96]
    resumed = resume_training(tmp_path, vec_env("run1", n_envs=1), discriminator_updates=1)
    assert resumed.steps == 128 and isinstance(resumed.env, VecNormalize)
    assert resumed.callback.disc_updates_done == tempo.disc_updates_done - 1  # saved before the last rollout's update
    assert len(resumed.callback.replay) == 128
    np.testing.assert_array_equal(resumed.env.obs_rms.mean, np.asarray(env.obs_rms.mean))  # saved at 128 = the end
    again = TempoCheckpointCallback(resumed.callback, save_freq=32, save_path=tmp_path, name_prefix="rl", keep_last=2)
    resumed.model.learn(64, callback=CallbackList([resumed.callback, again]), reset_num_timesteps=False)
    assert resumed.model.num_timesteps == 192 and latest_checkpoint(tmp_path).steps == 192
    assert {p.name for p in tmp_path.iterdir() if p.name.startswith("rl_checkpoint_")} == {"rl_checkpoint_160_steps.json", "rl_checkpoint_192_steps.json"}
    assert not list(tmp_path.glob(".*.tmp")) and not (tmp_path / "rl_128_steps.zip").exists()
    with pytest.raises(FileNotFoundError, match="no complete checkpoint"):
        resume_training(tmp_path / "empty", vec_env("run1", n_envs=1))


@pytest.mark.slow
def test_kill_9_during_checkpointed_training_loses_only_the_steps_since_the_last_complete_checkpoint(tmp_path):
    # The drill's short version (benchmarks/kill_drill.py --kills 10 is the full one): 2 kills at
    # random moments (start-up, resume, training, saving), then a run to the end.
    drill = load_benchmark("kill_drill")
    result = drill.run_drill(kills=2, save_freq=32, n_envs=1, capacity=2000, kill_after=(0.3, 3.0), startup_kills=0.0, save_kills=0.5, seed=1, folder=tmp_path)
    summary = {key: value for key, value in result.items() if key != "per_kill"}
    assert result["ok"], (summary, result["per_kill"])
    assert result["empty_files"] == result["damaged_files"] == 0 and result["newest_complete_never_behind"]
    assert result["resumes"] >= 1 and result["resumes_exact"] == result["resumes"]
    assert result["final_run"]["done"] and result["final_run"]["resume_ok"]


# ---------------------------------------------------------------------- 4: the buffer is saved by default
def test_checkpoints_hold_the_replay_buffer_by_default(tmp_path):
    # #14 item 4: save_buffer=False by default: a resumed run started with an empty buffer.
    callback = trained_callback()
    payload = load_tempo_file(callback.save(tmp_path / "tempo.pt"))
    assert "replay_buffer" in payload
    restored = TempoCallback(vec_env("run1", n_envs=1))
    restored.load(tmp_path / "tempo.pt")
    assert len(restored.replay) == len(callback.replay) == 64
    rng = lambda: np.random.default_rng(3)  # noqa: E731
    np.testing.assert_array_equal(restored.replay.sample_windows(32, rng()), callback.replay.sample_windows(32, rng()))
    lean = TempoCallback(vec_env("run1", n_envs=1), save_buffer=False)
    assert "replay_buffer" not in load_tempo_file(lean.save(tmp_path / "lean.pt"))


# ---------------------------------------------------------------------- 5: loads check everything first
def test_a_load_that_does_not_fit_changes_nothing(tmp_path):
    # #14 item 5: a 1-env buffer loaded into 2 envs raised after the discriminator, optimiser and
    # counters were replaced.
    path = trained_callback(n_envs=1).save(tmp_path / "one_env.pt")
    target = trained_callback(n_envs=2, steps=128)
    before = callback_state(target)
    with pytest.raises(ValueError, match="replay buffer: state: n_envs is 1 but this buffer has 2") as exc:
        target.load(path)
    assert_one_line(exc, path)
    assert callback_state(target) == before


def test_a_file_saved_with_other_settings_is_refused_unless_asked_for(tmp_path):
    # #14 item 5: a file saved with disc_lr=5e-4 silently overrode a callback configured with 1e-3.
    saved_config = small("run1", disc_lr=5e-4, replay_capacity=3000)
    env = vec_env(saved_config, n_envs=1)
    source = TempoCallback(env, seed=0)
    ppo(env, n_steps=32).learn(64, callback=source)
    path = source.save(tmp_path / "lr.pt")
    target = TempoCallback(vec_env("run1", n_envs=1))
    before = callback_state(target)
    with pytest.raises(ValueError, match=r"disc_lr: file 0.0005 vs this callback 0.001.*replay_capacity: file 3000 vs this callback 100000.*use_file_config=True") as exc:
        target.load(path)
    assert_one_line(exc, path)
    assert callback_state(target) == before and target.config.disc_lr == 1e-3
    target.load(path, use_file_config=True)
    assert target.config.disc_lr == 5e-4 and target.optimizer.param_groups[0]["lr"] == 5e-4
    assert target.replay.capacity == 3000 and len(target.replay) == 64
    # The reward fields are the env wrappers': never taken from a file.
    weighted = TempoCallback(vec_env(small("run1", task_weight=0.5), n_envs=1))
    with pytest.raises(ValueError, match="task_weight: file 0.5 vs the env's wrapper 0.0"):
        TempoCallback(vec_env("run1", n_envs=1)).load(weighted.save(tmp_path / "weighted.pt"), use_file_config=True)


# ---------------------------------------------------------------------- 7: clear one-line errors
def test_envs_without_the_wrapper_get_one_line_errors_and_no_worker_tracebacks(capfd):
    # SubprocVecEnv of unwrapped envs: an empty EOFError after 68 lines of worker tracebacks.
    env = make_vec_env(CMUHumanoidEnv, n_envs=1, env_kwargs=dict(motion=reference_clip("run")), vec_env_cls=SubprocVecEnv, vec_env_kwargs=dict(start_method="fork"))
    try:
        with pytest.raises(ValueError, match="env: its envs are not wrapped with TempoRewardWrapper") as exc:
            TempoCallback(env)
        assert "\n" not in str(exc.value)
        assert env.get_attr("control_dt")[0] > 0  # the worker is alive
    finally:
        env.close()
    assert "Traceback" not in capfd.readouterr().err
    # A model on an unwrapped env, the callback on a wrapped one: AttributeError ... tempo_history.
    raw = DummyVecEnv([lambda: CMUHumanoidEnv(reference_clip("run"), time_limit=2.0)])
    with pytest.raises(ValueError, match="the model's env: its envs are not wrapped with TempoRewardWrapper"):
        ppo(raw).learn(32, callback=TempoCallback(vec_env("run1", n_envs=1)))


def test_nan_settings_name_their_field():
    # task_weight=nan gave "the env's wrapper uses nan"; disc_lr=nan torch's message without the field.
    with pytest.raises(ValueError, match="task_weight: expected a finite number >= 0, got nan"):
        make_env("run1", task_weight=math.nan)
    with pytest.raises(ValueError, match="task_weight: expected a finite number >= 0, got nan"):
        TempoCallback(make_env("run1"), config=small("run1", task_weight=math.nan))
    with pytest.raises(ValueError, match="disc_lr: expected a positive number, got nan"):
        TempoCallback(make_env("run1"), config=small("run1", disc_lr=math.nan))


def test_clip_files_with_bad_fps_name_the_file(tmp_path):
    # fps=inf loaded, then IndexError at reset; fps of shape (2,) gave a TypeError without the file.
    clip = reference_clip("run")
    clip.save(tmp_path / "good.npz")
    arrays = dict(np.load(tmp_path / "good.npz"))
    for name, fps, expected in (("inf", np.float64(np.inf), "fps: expected a positive frame rate, got inf"), ("pair", np.array([30.0, 30.0]), r"fps: expected a scalar, got an array of shape \(2,\)")):
        np.savez(tmp_path / f"{name}.npz", **dict(arrays, fps=fps))
        with pytest.raises(ValueError, match=f"{name}.npz: {expected}"):
            MotionClip.load(tmp_path / f"{name}.npz")


def test_a_reset_to_absurd_reference_values_is_refused():
    # qpos x 1e200: OverflowError at reset (then silently huge observations).
    clip = reference_clip("run")
    with np.errstate(all="ignore"):
        huge = MotionClip(clip.qpos * 1e200, clip.qvel, clip.fps, loop=clip.loop, cycle_offset=clip.cycle_offset, motion_type="run")
    with pytest.raises(ValueError, match=r"reset: clip 0 .* values up to 1\.\d+e\+200 .*check the clip's units"):
        CMUHumanoidEnv(huge).reset(seed=0)


def test_a_state_file_with_only_its_format_key(tmp_path):
    # KeyError: 'discriminator_config'.
    path = tmp_path / "bare.pt"
    torch.save({"format": CHECKPOINT_FORMAT}, path)
    with pytest.warns(UncheckedStateFileWarning), pytest.raises(ValueError, match="incomplete Tempo-Match state file: missing config, motion_type") as exc:
        TempoCallback(make_env("run1")).load(path)
    assert_one_line(exc, path)
    with pytest.warns(UncheckedStateFileWarning), pytest.raises(ValueError, match="missing discriminator_config, discriminator"):
        load_discriminator(path)


# ---------------------------------------------------------------------- 8: actions
def test_actions_must_have_shape_56_and_be_finite_and_are_clipped_to_their_range():
    # (1, 56), a scalar, (1,) and None broadcast to all actuators; NaN became zero controls.
    env = CMUHumanoidEnv(reference_clip("run"))
    env.reset(seed=0)
    for action in (np.zeros((1, 56)), 0.0, np.zeros(1), None, np.zeros(57), "up"):
        with pytest.raises(ValueError, match="action: expected"):
            env.step(action)
    for bad in (np.nan, np.inf):
        action = np.zeros(56)
        action[7] = bad
        with pytest.raises(ValueError, match="action: expected finite values, got NaN or inf at index 7"):
            env.step(action)
    # Out of range: clipped to [-1, 1] (documented), as MuJoCo's ctrlrange does.
    twin = CMUHumanoidEnv(reference_clip("run"))
    env.reset(seed=1)
    twin.reset(seed=1)
    np.testing.assert_array_equal(env.step(np.full(56, 5.0))[0], twin.step(np.ones(56))[0])


# ---------------------------------------------------------------------- 9: pose error on long episodes
def test_the_pose_errors_root_term_stays_meaningful_on_long_episodes():
    # 281 after 20,000 steps: runaway root distance while the joints stayed at 0.31-0.34 rad.
    def root_errors(period):
        env = CMUHumanoidEnv(reference_clip("run"), time_limit=None, min_head_height=None, terminate_on_contact=False)
        env.pose_anchor_period = period
        env.reset(seed=0)
        return np.array([env.step(np.zeros(56))[4]["pose_error/root_pos"] for _ in range(1500)])  # 50 s

    anchored, runaway = root_errors(10.0), root_errors(None)
    np.testing.assert_array_equal(anchored[:300], runaway[:300])  # the first 10 s (a default episode) as before
    first = anchored[:300].max()
    assert anchored[300:].max() <= 1.2 * first  # drift since the last anchor: bounded
    assert runaway[-1] > 4 * first  # what it was: the reference keeps travelling


# ---------------------------------------------------------------------- 10: reproducibility notes
def test_the_docs_say_results_depend_on_the_torch_thread_count():
    performance = (REPO_ROOT / "docs" / "performance.md").read_text()
    assert "torch.set_num_threads" in performance and "thread count" in performance
