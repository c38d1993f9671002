"""Clip routing: a level whose window differs by clip has one head per window, each window is
judged by the head of its clip, training moves only the heads of the clips in the batch, and
0.1's MultiClipDiscriminator files (state_dict keys, ``{"kind": "multiclip"}`` configs) still load."""

from __future__ import annotations

import pickle

import numpy as np
import pytest
import torch

from helpers import train_discriminator
from sb3_tempo.character import CMU_HUMANOID
from sb3_tempo.configs import get_config
from sb3_tempo.discriminators import (
    MultiClipDiscriminator,
    TempoDiscriminator,
    build_discriminator,
    canonical_discriminator_config,
    clip_windows,
    discriminator_from_config,
    level_windows,
)
from sb3_tempo.features import window_features
from sb3_tempo.motion import MotionLibrary, load_motion

STATE_SIZE = CMU_HUMANOID.state_size
TINY = (16, 16)

pytestmark = pytest.mark.usefixtures("one_torch_thread")


@pytest.fixture(scope="module")
def walk_run():
    return load_motion("walk"), load_motion("run")


def tiny_config(config: str, **changes):
    return get_config(config).replace(hidden_sizes=TINY, **changes)


def random_windows(count: int, frames: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    states = rng.normal(size=(count, frames, STATE_SIZE)).astype(np.float32)
    states[..., 3] = 1.0  # unit root quaternions
    states[..., 4:7] = 0.0
    return states


# ---------------------------------------------------------------------- windows and heads
def test_each_clip_gets_its_own_window_and_head(walk_run):
    walk, run = walk_run
    disc = build_discriminator(tiny_config("run4"), [walk, run, walk])
    assert disc.num_clips == 3 and disc.windows == (1, (60, 30, 60)) and disc.max_window == 60
    assert [disc.window_for_clip(i) for i in range(3)] == [60, 30, 60] == clip_windows("run4", [walk, run, walk])
    assert disc.level_names == ["local", "global"]  # still two levels; the global one has two heads
    assert sorted(disc.nets) == ["global_30", "global_60", "local"]
    assert disc.nets["global_60"].window == 60 and disc.nets["global_30"].window == 30
    # routing: the local head judges every window, each global head its clips' windows
    inputs = disc.level_inputs(random_windows(5, 60), clip_indices=[0, 1, 2, 1, 1])
    assert {name: len(value) for name, value in inputs.items()} == {"local": 5, "global_60": 2, "global_30": 3}
    assert inputs["global_30"].shape[1] == 30 * CMU_HUMANOID.frame_feature_size
    with pytest.raises(ValueError, match=r"clip_index: expected a clip in \[0, 3\)"):
        disc.window_for_clip(3)
    # a MotionLibrary is the same as its clips
    library = build_discriminator(tiny_config("run4"), MotionLibrary([walk, run], [3, 1]))
    assert library.windows == (1, (60, 30))
    auto = build_discriminator(tiny_config("run5_auto"), [walk, run])
    assert auto.num_clips == 2 and auto.window_for_clip(0) > auto.window_for_clip(1)
    assert level_windows("run5_auto", walk) == [1, auto.window_for_clip(0)]


def test_clips_sharing_a_window_get_one_unrouted_head(walk_run):
    fixed = build_discriminator(tiny_config("run1"), list(walk_run))
    assert fixed.windows == (1, 30) and fixed.num_clips is None and sorted(fixed.nets) == ["global", "local"]
    walk_only = build_discriminator(tiny_config("run4"), [walk_run[0], walk_run[0]])
    assert walk_only.windows == (1, 60) and walk_only.num_clips is None
    states = random_windows(4, 30)
    np.testing.assert_array_equal(fixed.score(states, clip_indices=[0, 1, 1, 0])["d"], fixed.score(states)["d"])


def test_multiclip_constructor_and_validation():
    disc = MultiClipDiscriminator(clip_windows=(60, 30, 60), hidden_sizes=TINY)
    assert isinstance(disc, TempoDiscriminator) and disc.clip_windows == (60, 30, 60) and disc.windows == (1, (60, 30, 60))
    assert disc.weights == (0.5, 0.5) and disc.num_clips == 3
    with pytest.raises(ValueError, match="clip_windows"):
        MultiClipDiscriminator(clip_windows=(60, 1))
    with pytest.raises(ValueError, match="clip_windows"):
        MultiClipDiscriminator(clip_windows=())
    with pytest.raises(ValueError, match="weights"):
        MultiClipDiscriminator(clip_windows=(60, 30), weights=(0.5, 0.6))
    with pytest.raises(ValueError, match="windows: per-clip windows must list the same clips"):
        TempoDiscriminator(windows=(1, [10, 20], [30, 40, 50]), weights=(0.4, 0.3, 0.3), hidden_sizes=TINY)


def test_a_window_is_scored_by_its_clips_global_net():
    torch.manual_seed(0)
    disc = MultiClipDiscriminator(clip_windows=(60, 30), hidden_sizes=TINY)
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
    # a mixed batch runs each net on fewer rows, so float32 matmuls may round differently in the last bit
    assert np.min(np.abs(as_a["d"] - as_b["d"])) > 1e-4  # the two nets disagree far beyond that
    np.testing.assert_allclose(mixed["d"][::2], as_a["d"][::2], rtol=1e-6, atol=0)
    np.testing.assert_allclose(mixed["d"][1::2], as_b["d"][1::2], rtol=1e-6, atol=0)
    # a 30-frame clip does not look at the frames before its window
    changed = windows.clone()
    changed[:, :30] += 1.0
    np.testing.assert_array_equal(disc.score(changed, clip_indices=np.ones(6, dtype=int))["d"], as_b["d"])
    assert not np.allclose(disc.score(changed, clip_indices=np.zeros(6, dtype=int))["d"], as_a["d"])
    with pytest.raises(ValueError, match="clip index"):
        disc.score(windows)
    with pytest.raises(ValueError, match=r"clip indices in \[0, 2\)"):
        disc.score(windows, clip_indices=np.full(6, 2))
    with pytest.raises(ValueError, match="clip_indices: expected 6 integer clip indices"):
        disc.score(windows, clip_indices=np.zeros(5, dtype=int))


def test_update_normalizers_fits_each_head_on_its_clips_windows():
    disc = MultiClipDiscriminator(clip_windows=(12, 5), hidden_sizes=TINY)
    windows = random_windows(10, 12, seed=2)
    windows[:3] += 4.0  # clip 0's windows sit far from clip 1's
    disc.update_normalizers(windows, [0, 0, 0, 1, 1, 1, 1, 1, 1, 1])
    state = disc.state_dict()
    counts = {name: float(state[f"normalizers.{name}.count"]) for name in ("local", "global_12", "global_5")}
    assert counts == {"local": 10, "global_12": 3, "global_5": 7}
    expected = window_features(windows[3:, -5:]).mean(dim=0).double()
    torch.testing.assert_close(state["normalizers.global_5.mean"], expected, rtol=1e-5, atol=1e-5)
    with pytest.raises(ValueError, match="clip index"):
        disc.update_normalizers(windows)


@pytest.mark.parametrize("dtype", ["float32", "bfloat16"])
def test_score_sequence_equals_scoring_the_gathered_windows_by_clip(dtype):
    torch.manual_seed(0)
    disc = MultiClipDiscriminator(clip_windows=(12, 5, 12), hidden_sizes=TINY)
    sequence = random_windows(1, 40, seed=3)[0]
    disc.update_normalizers(random_windows(30, 12, seed=4), np.arange(30) % 3)
    rng = np.random.default_rng(5)
    ends = np.concatenate([[11, 39], rng.integers(11, 40, size=25)])
    clips = rng.integers(0, 3, size=len(ends))
    windows = np.stack([sequence[end - 11 : end + 1] for end in ends])
    pickled = len(pickle.dumps(disc))
    expected = disc.score(windows, batch_size=6, dtype=dtype, clip_indices=clips)
    got = disc.score_sequence(sequence, ends, batch_size=6, dtype=dtype, clip_indices=clips)
    for key, value in expected.items():
        np.testing.assert_array_equal(got[key], value)
    if dtype == "bfloat16":  # on cached bfloat16 copies, close to float32 and never pickled
        exact = disc.score_sequence(sequence, ends, clip_indices=clips)
        np.testing.assert_allclose(got["d"], exact["d"], atol=5e-3)
        assert len(pickle.dumps(disc)) == pickled
        clone = pickle.loads(pickle.dumps(disc))
        np.testing.assert_array_equal(clone.score_sequence(sequence, ends, batch_size=6, dtype=dtype, clip_indices=clips)["d"], got["d"])
    with pytest.raises(ValueError, match="clip index"):
        disc.score_sequence(sequence, ends)
    with pytest.raises(ValueError, match="ends: every scored frame needs 11 frames before it, got end 10"):
        disc.score_sequence(sequence, [10], clip_indices=[1])


# ---------------------------------------------------------------------- training
def test_training_moves_only_the_global_nets_of_the_clips_in_the_batch():
    torch.manual_seed(0)
    disc = MultiClipDiscriminator(clip_windows=(60, 30), hidden_sizes=TINY, grad_penalty=1.0)
    before = {name: [p.detach().clone() for p in net.parameters()] for name, net in disc.nets.items()}
    ref, policy = random_windows(8, 60, seed=1), random_windows(8, 60, seed=2)
    loss, stats = disc.loss(ref, policy, np.zeros(8, dtype=int), np.zeros(8, dtype=int))
    loss.backward()
    torch.optim.SGD(disc.parameters(), lr=0.1).step()
    moved = {name: any(not torch.equal(a, b) for a, b in zip(before[name], net.parameters())) for name, net in disc.nets.items()}
    assert moved == {"local": True, "global_60": True, "global_30": False}
    assert {"clip_0_d_ref", "clip_0_d_policy", "grad_penalty"} <= set(stats) and "clip_1_d_ref" not in stats
    with pytest.raises(ValueError, match="ref_clips, policy_clips: pass clip indices for both batches or for neither"):
        disc.loss(ref, policy, np.zeros(8, dtype=int))
    with pytest.raises(ValueError, match="clip index"):
        disc.loss(ref, policy)


def test_per_clip_statistics_are_the_means_over_each_clips_windows():
    disc = MultiClipDiscriminator(clip_windows=(12, 5), hidden_sizes=TINY)
    ref, pol = random_windows(6, 12, seed=1), random_windows(4, 12, seed=2)
    ref_clips, pol_clips = np.array([0, 1, 1, 0, 1, 1]), np.array([1, 1, 1, 1])
    _, stats = disc.loss(ref, pol, ref_clips, pol_clips)
    d_ref = disc.score(ref, clip_indices=ref_clips)["d"]
    assert stats["clip_0_d_ref"] == pytest.approx(float(d_ref[[0, 3]].mean()), rel=1e-5)
    assert stats["clip_1_d_ref"] == pytest.approx(float(d_ref[[1, 2, 4, 5]].mean()), rel=1e-5)
    assert stats["clip_1_d_policy"] == pytest.approx(float(disc.score(pol, clip_indices=pol_clips)["d"].mean()), rel=1e-5)
    assert "clip_0_d_policy" not in stats


def test_gradient_penalty_of_routed_heads():
    """Each reference window's penalty is the gradient norm of the head that scored it: the
    mean over reference windows of ||d logit / d x||^2, summed over levels."""
    torch.manual_seed(1)
    disc = MultiClipDiscriminator(clip_windows=(12, 5), hidden_sizes=TINY, grad_penalty=2.0)
    ref, pol = random_windows(7, 12, seed=3), random_windows(5, 12, seed=4)
    ref_clips, pol_clips = np.array([0, 1, 1, 0, 1, 1, 1]), np.array([0, 0, 1, 0, 1])
    disc.update_normalizers(np.concatenate([ref, pol]), np.concatenate([ref_clips, pol_clips]))
    _, stats = disc.loss(ref, pol, ref_clips, pol_clips)
    total = 0.0
    for name, x in disc.level_inputs(ref, clip_indices=ref_clips).items():
        x = x.detach().requires_grad_(True)
        (grad,) = torch.autograd.grad(disc.nets[name](x).sum(), x)
        total += float(grad.square().sum())
    assert stats["grad_penalty"] == pytest.approx(total / len(ref), rel=1e-5)
    # the policy windows add nothing: the same reference batch with other policy windows
    _, other = disc.loss(ref, pol[::-1] + 1.0, ref_clips, pol_clips[::-1])
    assert other["grad_penalty"] == pytest.approx(stats["grad_penalty"], rel=1e-5)


def test_each_clip_is_trained_on_its_own_window_only():
    """Policy windows that differ from the reference only before their last 5 frames: clip 0's
    12-frame head learns to tell them apart, clip 1's 5-frame head (and the local level) cannot."""
    disc = MultiClipDiscriminator(clip_windows=(12, 5), hidden_sizes=(32, 32))

    def batch(rng, policy: bool):
        states = random_windows(64, 12, seed=int(rng.integers(1 << 30)))
        if policy:
            states[:, :7, 7:] += 1.0  # shifted joints and velocities, then the reference's last 5 frames
        return states, rng.integers(0, 2, size=64)

    history = train_discriminator(disc, lambda rng: batch(rng, False), lambda rng: batch(rng, True), steps=30)
    gaps = {clip: np.mean([h[f"clip_{clip}_d_ref"] - h[f"clip_{clip}_d_policy"] for h in history[-10:]]) for clip in (0, 1)}
    assert gaps[0] > 0.25 and abs(gaps[1]) < 0.1, gaps  # D = 0.5 D_L + 0.5 D_G: at most 0.5
    local_gap = np.mean([h["d_local_ref"] - h["d_local_policy"] for h in history[-10:]])
    assert abs(local_gap) < 0.1


def test_separation_weighting_works_with_routed_heads(walk_run):
    """0.1 refused adaptive weights over many windows; the routed levels now report and adapt like any other."""
    disc = build_discriminator(tiny_config("run4", weighting="separation"), list(walk_run))
    assert disc.num_clips == 2 and disc.weighting == "separation"
    ref, pol = random_windows(8, 60, seed=1), random_windows(8, 60, seed=2) * 1.5
    loss, stats = disc.loss(ref, pol, [0, 1] * 4, [1, 0] * 4)
    loss.backward()
    assert float(disc.level_weighting.separation_updates) == 1
    assert stats["weight_local"] + stats["weight_global"] == pytest.approx(1.0)


# ---------------------------------------------------------------------- 0.1 files
#: state_dict keys and shapes of sb3-tempo 0.1's ``MultiClipDiscriminator(clip_windows=(12, 5, 12),
#: hidden_sizes=(8, 8))`` (recorded from the 0.1 tree): a checkpoint of it must load unchanged.
V01_MULTICLIP_KEYS = {
    **{f"normalizers.{name}.{stat}": shape for name, size in (("local", 127), ("global_5", 635), ("global_12", 1524))
       for stat, shape in (("mean", (size,)), ("var", (size,)), ("count", ()))},
    **{f"nets.{name}.{layer}": shape for name, size in (("local", 127), ("global_5", 635), ("global_12", 1524))
       for layer, shape in (("trunk.0.weight", (8, size)), ("trunk.0.bias", (8,)), ("trunk.2.weight", (8, 8)),
                            ("trunk.2.bias", (8,)), ("logit_layer.weight", (1, 8)), ("logit_layer.bias", (1,)))},
}  # fmt: skip
#: ``config()`` of that 0.1 discriminator, as its checkpoints store it.
V01_MULTICLIP_CONFIG = {
    "kind": "multiclip", "clip_windows": [12, 5, 12], "weights": [0.5, 0.5], "hidden_sizes": [8, 8],
    "grad_penalty": 0.0, "logit_reg": 0.0, "weight_decay": 0.0,
}  # fmt: skip
#: What 0.1 scored for :func:`formula_windows` ``(6, 12)`` with clips ``[0, 1, 2, 1, 0, 1]`` after
#: loading :func:`formula_state` (recorded from the 0.1 tree).
V01_CLIPS = [0, 1, 2, 1, 0, 1]
V01_SCORES = {
    "logits/local": [1.228992, 1.161742, 1.089038, 1.069283, 1.126579, 1.220369],
    "logits/global": [5.528549, 3.187018, 5.509736, 3.213453, 5.541753, 3.176406],
    "d": [0.884843, 0.860996, 0.872085, 0.852899, 0.875651, 0.866033],
}


def formula_windows(count: int, frames: int) -> np.ndarray:
    b, t, j = np.arange(count)[:, None, None], np.arange(frames)[None, :, None], np.arange(STATE_SIZE)[None, None, :]
    states = 0.5 * np.sin(0.05 * (b + 1) * (t + 1) + 0.1 * j)
    angle = 0.3 * np.arange(count)[:, None]
    states[..., 3], states[..., 4], states[..., 5], states[..., 6] = np.cos(angle), 0.0, 0.0, np.sin(angle)
    return states.astype(np.float32)


def formula_state(keys_shapes: dict[str, tuple[int, ...]]) -> dict[str, torch.Tensor]:
    """Deterministic values for every entry (in sorted key order), standing in for trained weights."""
    out = {}
    for i, (key, shape) in enumerate(sorted(keys_shapes.items())):
        n = int(np.prod(shape)) if shape else 1
        value = 0.3 * torch.sin(torch.arange(n, dtype=torch.float64) * 0.37 + i).reshape(shape)
        if key.endswith(".var"):
            value = 1.0 + value.abs() * 10
        if key.endswith(".count"):
            value = torch.tensor(100.0, dtype=torch.float64)
        out[key] = value
    return out


def test_state_dict_keys_are_the_0_1_keys():
    disc = MultiClipDiscriminator(clip_windows=(12, 5, 12), hidden_sizes=(8, 8))
    assert {key: tuple(value.shape) for key, value in disc.state_dict().items()} == V01_MULTICLIP_KEYS
    # the builder's routed discriminator has the same layout
    assert set(TempoDiscriminator(windows=(1, [12, 5, 12]), hidden_sizes=(8, 8)).state_dict()) == set(V01_MULTICLIP_KEYS)


def test_a_0_1_multiclip_checkpoint_loads_and_scores_as_in_0_1():
    disc = discriminator_from_config(V01_MULTICLIP_CONFIG)
    assert disc.windows == (1, (12, 5, 12)) and disc.hidden_sizes == (8, 8) and disc.objective.name == "bce"
    state = disc.state_dict()
    disc.load_state_dict({key: value.to(state[key].dtype) for key, value in formula_state(V01_MULTICLIP_KEYS).items()})
    out = disc.score(formula_windows(6, 12), clip_indices=V01_CLIPS)
    for key, expected in V01_SCORES.items():
        np.testing.assert_allclose(out[key], expected, atol=2e-6, err_msg=key)


def test_0_1_multiclip_configs_are_canonical_like_todays():
    today = MultiClipDiscriminator(clip_windows=(12, 5, 12), hidden_sizes=(8, 8)).config()
    assert canonical_discriminator_config(V01_MULTICLIP_CONFIG) == canonical_discriminator_config(today)
    assert discriminator_from_config(V01_MULTICLIP_CONFIG).config() == discriminator_from_config(today).config()
    other = dict(V01_MULTICLIP_CONFIG, clip_windows=[12, 5])
    assert canonical_discriminator_config(other) != canonical_discriminator_config(today)
    # 0.1's plain TempoDiscriminator config lacked objective/character: the defaults fill them
    v01_plain = {"windows": [1, 4], "weights": [0.5, 0.5], "hidden_sizes": [8], "grad_penalty": 0.0,
                 "logit_reg": 0.0, "weight_decay": 0.0, "weighting": "separation", "weight_temperature": 0.25,
                 "weight_floor": 0.05, "weight_momentum": 0.9}  # fmt: skip
    rebuilt = discriminator_from_config(v01_plain)
    assert rebuilt.config() == {**v01_plain, "objective": "bce", "character": "cmu_humanoid"}
