"""bfloat16 batched scoring: close to float32, validated, chosen by ``"auto"`` where the
hardware has it (the callback's use of it: tests/training/test_callback.py)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from sb3_tempo import discriminators
from sb3_tempo.configs import TempoConfig, get_config
from sb3_tempo.discriminators import TempoDiscriminator, has_native_bfloat16, resolve_score_dtype
from sb3_tempo.motion import load_motion


@pytest.fixture(scope="module")
def windows() -> np.ndarray:
    clip = load_motion("walk")
    rng = np.random.default_rng(0)
    return clip.window_states(rng.random(256) * clip.duration, window=30, dt=1 / 30).astype(np.float32)


def test_bfloat16_scores_are_close_to_float32(windows):
    torch.manual_seed(0)
    disc = TempoDiscriminator.tempo(30, hidden_sizes=(256, 256))
    disc.update_normalizers(windows)
    exact = disc.score(windows)
    fast = disc.score(windows, dtype="bfloat16")
    assert fast["d"].dtype == np.float32
    for key in ("d", "d/local", "d/global"):
        np.testing.assert_allclose(fast[key], exact[key], atol=5e-3)
    # Not identical: the bfloat16 path really ran in reduced precision.
    assert np.abs(fast["logits/global"] - exact["logits/global"]).max() > 0


def test_score_dtype_is_validated():
    disc = TempoDiscriminator.tempo(2, hidden_sizes=(8,))
    with pytest.raises(ValueError, match="dtype"):
        disc.score(np.zeros((1, 2, 125), dtype=np.float32), dtype="float16")
    with pytest.raises(ValueError, match="score_dtype"):
        TempoConfig("bad", score_dtype="int8")
    with pytest.raises(ValueError, match="dtype: expected one of auto, float32, bfloat16"):
        resolve_score_dtype("half")
    assert get_config("run4").score_dtype == "auto"


def _no_native_bfloat16(monkeypatch):
    for name in ("_is_amx_tile_supported", "_is_avx512_bf16_supported"):
        monkeypatch.setattr(torch.cpu, name, lambda: False)


def test_auto_picks_bfloat16_only_where_the_cpu_multiplies_it_in_hardware(monkeypatch):
    assert resolve_score_dtype("float32") == "float32" and resolve_score_dtype("bfloat16") == "bfloat16"
    monkeypatch.setattr(torch.cpu, "_is_amx_tile_supported", lambda: False)
    monkeypatch.setattr(torch.cpu, "_is_avx512_bf16_supported", lambda: True)
    assert has_native_bfloat16("cpu") and resolve_score_dtype("auto", "cpu") == "bfloat16"
    _no_native_bfloat16(monkeypatch)
    assert not has_native_bfloat16("cpu") and resolve_score_dtype("auto", torch.device("cpu")) == "float32"
    monkeypatch.delattr(torch.cpu, "_is_amx_tile_supported")  # an older torch: no way to tell, so float32
    monkeypatch.delattr(torch.cpu, "_is_avx512_bf16_supported")
    assert resolve_score_dtype("auto") == "float32"
    assert resolve_score_dtype("auto", "meta") == "float32"  # neither CPU nor CUDA


@pytest.mark.parametrize("capability, native", [((7, 5), False), ((8, 0), True), ((9, 0), True)])
def test_auto_picks_bfloat16_on_gpus_with_bfloat16_tensor_cores(monkeypatch, capability, native):
    monkeypatch.setattr(torch.cuda, "is_available", lambda: True)
    monkeypatch.setattr(torch.version, "hip", None)
    asked: list[int] = []
    monkeypatch.setattr(torch.cuda, "get_device_capability", lambda index: asked.append(index) or capability)
    assert has_native_bfloat16("cuda:1") is native and asked == [1]  # the scoring GPU's, not GPU 0's
    assert resolve_score_dtype("auto", "cuda:1") == ("bfloat16" if native else "float32")
    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    assert not has_native_bfloat16("cuda:1")


def test_auto_scores_exactly_like_the_dtype_it_resolves_to(windows, monkeypatch):
    torch.manual_seed(0)
    disc = TempoDiscriminator.tempo(30, hidden_sizes=(64, 64))
    disc.update_normalizers(windows)
    resolved = resolve_score_dtype("auto", disc.device)
    auto = disc.score(windows, dtype="auto")
    for key, value in disc.score(windows, dtype=resolved).items():
        np.testing.assert_array_equal(auto[key], value)
    _no_native_bfloat16(monkeypatch)
    auto = disc.score(windows, dtype="auto")
    for key, value in disc.score(windows, dtype="float32").items():
        np.testing.assert_array_equal(auto[key], value)


# Fused Adam (the callback's optimiser) updates the weights without bumping their versions.
@pytest.mark.parametrize(
    "make_optimizer",
    [lambda params: torch.optim.SGD(params, lr=0.5), lambda params: torch.optim.Adam(params, lr=0.05, fused=True)],
    ids=["sgd", "fused_adam"],
)
def test_bfloat16_weight_copies_follow_the_weights_and_stay_out_of_saved_state(windows, make_optimizer):
    import pickle

    torch.manual_seed(1)
    disc = TempoDiscriminator.tempo(30, hidden_sizes=(64, 64))
    disc.update_normalizers(windows)
    before = disc.score(windows, dtype="bfloat16")["d"]
    optimizer = make_optimizer(disc.parameters())
    loss, _ = disc.loss(windows[:32], windows[32:64] + 0.05)
    loss.backward()
    optimizer.step()  # in-place update: the cached bfloat16 copies must be rebuilt
    copies = disc.__dict__["_bfloat16_cache"][1]
    after = disc.score(windows, dtype="bfloat16")["d"]
    np.testing.assert_allclose(after, disc.score(windows)["d"], atol=5e-3)
    assert np.abs(after - before).max() > 1e-2
    assert disc.__dict__["_bfloat16_cache"][1] is copies  # refreshed in place, not rebuilt
    fresh = TempoDiscriminator.tempo(30, hidden_sizes=(64, 64))
    fresh.score(windows, dtype="bfloat16")  # cached copies of its initial weights ...
    fresh.load_state_dict(disc.state_dict())  # ... replaced by loading; no cache keys in the state dict
    assert not any("bfloat16" in key for key in disc.state_dict())
    np.testing.assert_array_equal(fresh.score(windows, dtype="bfloat16")["d"], after)
    clone = pickle.loads(pickle.dumps(disc))
    assert "_bfloat16_cache" not in clone.__dict__
    np.testing.assert_array_equal(clone.score(windows, dtype="bfloat16")["d"], after)
