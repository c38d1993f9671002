"""MotionClip / MotionLibrary (sb3_tempo.motion) on small synthetic clips."""

from __future__ import annotations

import numpy as np
import pytest

from sb3_tempo.humanoid import NQ, NV
from sb3_tempo.motion import MotionClip, MotionLibrary, load_motion
from sb3_tempo.rotations import quat_distance, quat_from_yaw


def make_clip(frames: int = 10, fps: float = 10.0, loop: bool = True) -> MotionClip:
    """A clip whose root walks along x and yaws, and whose hinges trace one sine cycle."""
    phase = np.arange(frames) / frames
    qpos = np.zeros((frames, NQ))
    qpos[:, 0] = phase * 1.0
    qpos[:, 2] = 0.9
    qpos[:, 3:7] = quat_from_yaw(0.2 * np.sin(2 * np.pi * phase))
    qpos[:, 7:] = 0.5 * np.sin(2 * np.pi * phase)[:, None]
    return MotionClip(qpos, np.zeros((frames, NV)), fps=fps, loop=loop, cycle_offset=[1.0, 0.0, 0.0], motion_type="walk")


def test_duration_follows_loop_convention():
    assert make_clip(10, 10.0, loop=True).duration == pytest.approx(1.0)
    assert make_clip(10, 10.0, loop=False).duration == pytest.approx(0.9)


def test_qpos_at_frames_and_cyclic_offset():
    clip = make_clip()
    np.testing.assert_allclose(clip.qpos_at(0.3), clip.qpos[3], atol=1e-12)
    # One cycle later: same pose, root moved by the cycle offset.
    later = clip.qpos_at(1.3)
    np.testing.assert_allclose(later[7:], clip.qpos[3, 7:], atol=1e-12)
    np.testing.assert_allclose(later[:3], clip.qpos[3, :3] + [1.0, 0.0, 0.0], atol=1e-12)
    # Negative time goes back a cycle.
    np.testing.assert_allclose(clip.qpos_at(-0.7)[:3], clip.qpos[3, :3] - [1.0, 0.0, 0.0], atol=1e-12)


def test_qpos_at_interpolates_across_the_seam():
    clip = make_clip()
    mid = clip.qpos_at(0.95)  # halfway between the last frame and frame 0 of the next cycle
    np.testing.assert_allclose(mid[0], 0.5 * (clip.qpos[-1, 0] + 1.0 + clip.qpos[0, 0]), atol=1e-12)
    angle = quat_distance(mid[3:7], clip.qpos[-1, 3:7]) + quat_distance(mid[3:7], clip.qpos[0, 3:7])
    assert angle == pytest.approx(quat_distance(clip.qpos[-1, 3:7], clip.qpos[0, 3:7]), abs=1e-9)


def test_non_loop_clamps_to_ends():
    clip = make_clip(loop=False)
    np.testing.assert_allclose(clip.qpos_at(5.0), clip.qpos[-1])
    np.testing.assert_allclose(clip.qpos_at(-1.0), clip.qpos[0])


def test_vectorised_times_match_scalar():
    clip = make_clip()
    times = np.array([[0.05, 0.5], [1.95, -0.25]])
    batch = clip.qpos_at(times)
    assert batch.shape == (2, 2, NQ)
    np.testing.assert_allclose(batch[1, 0], clip.qpos_at(1.95))


def test_window_states_end_at_the_given_time():
    clip = make_clip()
    windows = clip.window_states(np.array([0.0, 0.5]), window=4, dt=0.1)
    assert windows.shape == (2, 4, NQ + NV)
    np.testing.assert_allclose(windows[1, -1, :NQ], clip.qpos[5])
    np.testing.assert_allclose(windows[1, 0, :NQ], clip.qpos[2])
    np.testing.assert_allclose(windows[0, 0, :3], clip.qpos[7, :3] - [1.0, 0.0, 0.0], atol=1e-12)


def test_resampled_keeps_duration():
    clip = make_clip(10, 10.0)
    fast = clip.resampled(30.0)
    assert fast.num_frames == 30 and fast.fps == pytest.approx(30.0)
    assert fast.duration == pytest.approx(clip.duration)
    np.testing.assert_allclose(fast.qpos[3], clip.qpos[1], atol=1e-12)
    # 12.5 frames per cycle at 25 Hz: 12 whole frames, the rate moves, the cycle does not.
    odd = make_clip(5, 10.0).resampled(25.0)
    assert odd.num_frames == 12 and odd.duration == pytest.approx(0.5) and odd.fps == pytest.approx(24.0)
    np.testing.assert_allclose(odd.qpos_at(0.25), make_clip(5, 10.0).qpos_at(0.25), atol=1e-12)
    # Not a loop: the rate is kept and the clip ends at its last whole frame.
    once = make_clip(10, 10.0, loop=False).resampled(25.0)
    assert once.fps == 25.0 and once.num_frames == 23 and once.duration == pytest.approx(0.88)
    with pytest.raises(ValueError, match="fps"):
        clip.resampled(0.0)


def test_save_load_round_trip(tmp_path):
    clip = make_clip()
    path = tmp_path / "clip.npz"
    clip.save(path)
    loaded = MotionClip.load(path)
    np.testing.assert_array_equal(loaded.qpos, clip.qpos)
    assert loaded.fps == clip.fps and loaded.loop and loaded.motion_type == "walk"
    assert not list(tmp_path.glob("*.tmp"))


@pytest.mark.parametrize(
    "field, value, message",
    [
        ("qpos", np.zeros((10, 60)), "qpos: expected shape"),
        ("qvel", np.zeros((9, NV)), "qvel: expected shape"),
        ("fps", 0.0, "fps: expected a positive"),
        ("qpos", np.full((10, NQ), np.nan), "qpos: expected finite"),
        ("qpos", np.zeros((10, NQ)), "non-zero root quaternions"),
    ],
)
def test_bad_clip_fields_name_the_field(field, value, message):
    clip = make_clip()
    kwargs = dict(qpos=clip.qpos, qvel=clip.qvel, fps=clip.fps)
    kwargs[field] = value
    with pytest.raises(ValueError, match=message):
        MotionClip(**kwargs)


def test_load_errors_name_the_file(tmp_path):
    bad = tmp_path / "bad.npz"
    bad.write_text("not a zip")
    with pytest.raises(ValueError, match="bad.npz"):
        MotionClip.load(bad)
    partial = tmp_path / "partial.npz"
    np.savez(partial, qpos=np.zeros((3, NQ)))
    with pytest.raises(ValueError, match="partial.npz: missing field"):
        MotionClip.load(partial)
    with pytest.raises(FileNotFoundError, match="missing.npz"):
        MotionClip.load(tmp_path / "missing.npz")


def test_failed_save_keeps_the_old_file(tmp_path, monkeypatch):
    clip = make_clip()
    path = tmp_path / "clip.npz"
    clip.save(path)
    before = path.read_bytes()

    def broken_savez(*args, **kwargs):
        raise OSError("disk full")

    monkeypatch.setattr(np, "savez", broken_savez)
    with pytest.raises(OSError):
        make_clip(12).save(path)
    assert path.read_bytes() == before


def test_library_samples_clips_by_weight():
    library = MotionLibrary([make_clip(), make_clip(20, 10.0)], weights=[1.0, 3.0])
    indices, times = library.sample(20_000, np.random.default_rng(0))
    assert abs(np.mean(indices == 1) - 0.75) < 0.02
    assert np.all(times[indices == 1] < 2.0) and np.all(times >= 0)
    clip_ids, windows = library.sample_windows(8, 5, 0.1, np.random.default_rng(1))
    assert windows.shape == (8, 5, NQ + NV) and windows.dtype == np.float32


def test_library_rejects_bad_weights():
    with pytest.raises(ValueError, match="weights"):
        MotionLibrary([make_clip()], weights=[-1.0])
    with pytest.raises(ValueError, match="weights"):
        MotionLibrary([make_clip()], weights=[1.0, 2.0])
    with pytest.raises(ValueError, match="clips"):
        MotionLibrary([])


def test_load_motion_rejects_unknown_names():
    with pytest.raises(ValueError, match="unknown motion 'swim'"):
        load_motion("swim")
