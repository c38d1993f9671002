"""Deeper Tempo-Match hierarchies: four levels over 1, 15, 30 and 60 frames, with every weighting."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from helpers import train_discriminator as train
from sb3_tempo import rotations as rot
from sb3_tempo.character import CMU_HUMANOID
from sb3_tempo.discriminators import GlobalDiscriminator, LocalDiscriminator, TempoDiscriminator
from sb3_tempo.motion import load_motion

WINDOWS = (1, 15, 30, 60)
NAMES = ["local", "w15", "w30", "global"]
SMALL = (32, 32)
FPS = 30.0
NQ = CMU_HUMANOID.nq
STATE_SIZE = CMU_HUMANOID.state_size
FRAME_FEATURE_SIZE = CMU_HUMANOID.frame_feature_size


pytestmark = pytest.mark.usefixtures("one_torch_thread")


def chunked_windows(rng: np.random.Generator, count: int, window: int = 60, chunk: int | None = None) -> np.ndarray:
    """Windows of a periodic "walk" (hinges at 1 Hz, root moving forward, random heading).

    ``chunk``: the window is cut, from its end, into chunks of ``chunk`` frames that each
    continue the motion smoothly but start at an independent phase: any ``chunk`` frames at
    the end look like the reference, longer spans do not. ``None``: one coherent window.
    """
    frames = np.arange(window)
    t = frames / FPS
    if chunk is None:
        phase = rng.random((count, 1)) * 2 * np.pi
    else:
        chunk_of_frame = (window - 1 - frames) // chunk  # 0 for the last chunk
        phase = (rng.random((count, chunk_of_frame.max() + 1)) * 2 * np.pi)[:, chunk_of_frame]
    angle = 2 * np.pi * t[None, :] + phase
    amplitude = np.linspace(0.2, 0.8, 56)
    offsets = np.linspace(0.0, np.pi, 56)
    states = np.zeros((count, window, STATE_SIZE))
    states[..., 7:NQ] = amplitude * np.sin(angle[..., None] + offsets)
    states[..., NQ + 6 :] = amplitude * 2 * np.pi * np.cos(angle[..., None] + offsets)
    yaw = rng.uniform(-np.pi, np.pi, count)
    upright = rot.quat_from_axis_angle([1.0, 0.0, 0.0], -np.pi / 2)
    states[..., 3:7] = rot.quat_multiply(rot.quat_from_yaw(yaw), upright)[:, None, :]
    direction = np.stack([np.cos(yaw), np.sin(yaw)], axis=-1)
    states[..., 0:2] = rng.uniform(-5, 5, (count, 1, 2)) + t[None, :, None] * direction[:, None, :]
    states[..., 2] = 0.9 + 0.02 * np.sin(2 * angle)
    states[..., NQ : NQ + 2] = direction[:, None, :]
    return states.astype(np.float32)


def four_levels(weights=(0.25, 0.25, 0.25, 0.25), **kwargs) -> TempoDiscriminator:
    return TempoDiscriminator(windows=WINDOWS, weights=weights, hidden_sizes=SMALL, **kwargs)


# ---------------------------------------------------------------- construction
def test_four_level_names_nets_and_windows():
    disc = four_levels((0.4, 0.2, 0.2, 0.2))
    assert disc.level_names == NAMES and disc.windows == WINDOWS and disc.max_window == 60
    assert disc.weights == (0.4, 0.2, 0.2, 0.2) and disc.current_weights() == pytest.approx((0.4, 0.2, 0.2, 0.2))
    assert isinstance(disc.nets["local"], LocalDiscriminator)
    for name, window in zip(NAMES[1:], WINDOWS[1:]):
        assert isinstance(disc.nets[name], GlobalDiscriminator) and disc.nets[name].window == window
        assert disc.nets[name].in_features == window * FRAME_FEATURE_SIZE
        assert disc.normalizers[name].size == window * FRAME_FEATURE_SIZE
    unsorted = TempoDiscriminator(windows=(60, 1, 30, 15), weights=(0.1, 0.2, 0.3, 0.4), hidden_sizes=SMALL)
    assert unsorted.level_names == ["global", "local", "w30", "w15"]  # names follow the windows given
    assert unsorted.nets["global"].window == 60 and unsorted.max_window == 60


@pytest.mark.parametrize(
    "weights",
    [(0.25, 0.25, 0.25, 0.3), (0.5, 0.5, 0.5, -0.5), (0.25, 0.25, 0.5), (0.2, 0.2, 0.2, 0.2, 0.2), (0.25, 0.25, 0.25, float("nan"))],
)
def test_four_level_weights_must_be_one_per_level_and_sum_to_one(weights):
    with pytest.raises(ValueError, match="weights"):
        four_levels(weights)


def test_four_level_weights_that_sum_to_one_are_accepted():
    assert four_levels((0.0, 0.1, 0.2, 0.7)).weights == (0.0, 0.1, 0.2, 0.7)
    assert four_levels((1 / 3, 1 / 3, 1 / 3, 0.0)).weights == pytest.approx((1 / 3, 1 / 3, 1 / 3, 0.0))
    with pytest.raises(ValueError, match="weight_floor"):
        four_levels(weighting="separation", weight_floor=0.25)  # 4 levels x 0.25 leaves nothing to share


# ---------------------------------------------------------------- outputs
def test_four_level_forward_shapes_and_combination():
    rng = np.random.default_rng(0)
    disc = four_levels((0.4, 0.3, 0.2, 0.1))
    states = chunked_windows(rng, 9)
    disc.update_normalizers(states)
    out = disc(states)
    assert set(out) == {f"{kind}/{name}" for name in NAMES for kind in ("logits", "d")} | {"d"}
    assert all(value.shape == (9,) for value in out.values())
    expected = sum(lam * out[f"d/{name}"] for lam, name in zip((0.4, 0.3, 0.2, 0.1), NAMES))
    torch.testing.assert_close(out["d"], expected)
    assert ((out["d"] >= 0) & (out["d"] <= 1)).all()
    scored = disc.score(states, batch_size=4)
    np.testing.assert_allclose(scored["d"], out["d"].detach().numpy(), atol=1e-6)
    with pytest.raises(ValueError, match=r"states.*\(batch, 60, 125\)"):
        disc(states[:, :59])


def test_each_level_reads_only_its_last_frames():
    """Changing frames before the last 30 moves only the 60-frame level; before the last 15, w30 too."""
    rng = np.random.default_rng(1)
    disc = four_levels()
    states = torch.as_tensor(chunked_windows(rng, 4))
    base = disc(states)
    unchanged = {30: ("local", "w15", "w30"), 15: ("local", "w15")}
    for keep, same in unchanged.items():
        changed = states.clone()
        changed[:, : 60 - keep, 7:NQ] += 0.5
        out = disc(changed)
        for name in NAMES:
            if name in same:
                torch.testing.assert_close(out[f"logits/{name}"], base[f"logits/{name}"])
            else:
                assert not torch.allclose(out[f"logits/{name}"], base[f"logits/{name}"])


# ---------------------------------------------------------------- training
@pytest.mark.parametrize("weighting", ["fixed", "separation", "learned"])
def test_four_levels_train_and_report_every_level(weighting):
    disc = four_levels(weighting=weighting)

    def noisy(rng):
        states = chunked_windows(rng, 32)
        states[..., 7:] += rng.normal(scale=0.3, size=states[..., 7:].shape).astype(np.float32)
        return states

    history = train(disc, lambda rng: chunked_windows(rng, 32), noisy, steps=25)
    last = history[-1]
    for name in NAMES:
        assert {f"d_{name}_ref", f"d_{name}_policy", f"weight_{name}"} <= set(last)
    assert sum(last[f"weight_{name}"] for name in NAMES) == pytest.approx(1.0)
    assert np.mean([h["disc_loss"] for h in history[-5:]]) < np.mean([h["disc_loss"] for h in history[:5]])
    assert last["d_ref"] > last["d_policy"]
    twin = TempoDiscriminator(**disc.config())
    twin.load_state_dict(disc.state_dict())
    assert twin.current_weights() == pytest.approx(disc.current_weights())


def test_separation_weights_find_the_time_scale_that_still_differs():
    """Policy windows that are right over any 15 frames but not over 30: w30 and the 60-frame level get the weight."""
    disc = four_levels(weighting="separation")
    history = train(disc, lambda rng: chunked_windows(rng, 48), lambda rng: chunked_windows(rng, 48, chunk=15), steps=50)
    gaps = {name: np.mean([h[f"d_{name}_ref"] - h[f"d_{name}_policy"] for h in history[-10:]]) for name in NAMES}
    assert gaps["w30"] > 0.3 and gaps["global"] > 0.3
    assert abs(gaps["local"]) < 0.15 and abs(gaps["w15"]) < 0.15
    weights = dict(zip(NAMES, disc.current_weights()))
    assert weights["w30"] + weights["global"] > 0.7
    assert min(weights.values()) >= disc.level_weighting.floor - 1e-6
    assert sum(weights.values()) == pytest.approx(1.0)


def test_four_levels_on_the_real_walk():
    """60-frame windows of the retargeted walk at 30 Hz through all four levels, a few training steps."""
    clip = load_motion("walk")
    dt = 1.0 / FPS

    def reference(rng):
        return clip.window_states(rng.random(16) * clip.duration, 60, dt).astype(np.float32)

    def faster(rng):
        states = clip.window_states(rng.random(16) * clip.duration, 60, 1.5 * dt)
        states[..., NQ:] *= 1.5
        return states.astype(np.float32)

    disc = four_levels(weighting="separation")
    history = train(disc, reference, faster, steps=5)
    assert all(np.isfinite(h["disc_loss"]) for h in history)
    assert sum(disc.current_weights()) == pytest.approx(1.0)
