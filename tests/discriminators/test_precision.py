"""bfloat16 batched scoring: close to float32, validated, chosen by ``"auto"`` where the hardware
has it; the cached bfloat16 copies follow the weights (after an optimiser step, a load, an
in-place edit) and no import registers a global optimiser hook."""

from __future__ import annotations

import pickle
import subprocess
import sys

import numpy as np
import pytest
import torch

from sb3_tempo.configs import TempoConfig, get_config
from sb3_tempo.discriminators import MultiClipDiscriminator, TempoDiscriminator, has_native_bfloat16, resolve_score_dtype
from sb3_tempo.motion import load_motion

HIDDEN = (64, 64)

pytestmark = pytest.mark.usefixtures("one_torch_thread")


@pytest.fixture(scope="module")
def windows() -> np.ndarray:
    clip = load_motion("walk")
    rng = np.random.default_rng(0)
    return clip.window_states(rng.random(256) * clip.duration, window=30, dt=1 / 30).astype(np.float32)


def fitted(windows: np.ndarray, seed: int = 0) -> TempoDiscriminator:
    torch.manual_seed(seed)
    disc = TempoDiscriminator.tempo(30, hidden_sizes=HIDDEN)
    disc.update_normalizers(windows)
    return disc


def test_bfloat16_scores_are_close_to_float32(windows):
    disc = fitted(windows)
    exact = disc.score(windows)
    fast = disc.score(windows, dtype="bfloat16")
    assert fast["d"].dtype == np.float32
    for key in ("d", "d/local", "d/global"):
        np.testing.assert_allclose(fast[key], exact[key], atol=5e-3)
    # Not identical: the bfloat16 path really ran in reduced precision.
    assert np.abs(fast["logits/global"] - exact["logits/global"]).max() > 0
    # ... and only for scoring: the weights and the loss stay float32
    assert all(p.dtype == torch.float32 for p in disc.parameters())
    loss, _ = disc.loss(windows[:16], windows[16:32])
    assert loss.dtype == torch.float32


def test_score_dtype_is_validated():
    disc = TempoDiscriminator.tempo(2, hidden_sizes=(8,))
    with pytest.raises(ValueError, match="dtype"):
        disc.score(np.zeros((1, 2, 125), dtype=np.float32), dtype="float16")
    with pytest.raises(ValueError, match="dtype"):
        disc.score_sequence(np.zeros((3, 125), dtype=np.float32), [2], dtype="float16")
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
    disc = fitted(windows)
    resolved = resolve_score_dtype("auto", disc.device)
    auto = disc.score(windows, dtype="auto")
    for key, value in disc.score(windows, dtype=resolved).items():
        np.testing.assert_array_equal(auto[key], value)
    _no_native_bfloat16(monkeypatch)
    auto = disc.score(windows, dtype="auto")
    for key, value in disc.score(windows, dtype="float32").items():
        np.testing.assert_array_equal(auto[key], value)


# ---------------------------------------------------------------- the cached bfloat16 copies
def take_a_step(disc: TempoDiscriminator, windows: np.ndarray, optimizer: torch.optim.Optimizer) -> None:
    loss, _ = disc.loss(windows[:32], windows[32:64] + 0.05)
    optimizer.zero_grad()
    loss.backward()
    optimizer.step()  # in-place update of the weights that the bfloat16 copies were cast from


def assert_follows_the_weights(disc: TempoDiscriminator, windows: np.ndarray, before: np.ndarray) -> np.ndarray:
    after = disc.score(windows, dtype="bfloat16")["d"]
    np.testing.assert_allclose(after, disc.score(windows)["d"], atol=5e-3)  # the new weights' scores ...
    assert np.abs(after - before).max() > 1e-2  # ... not the old ones
    return after


# Non-fused optimisers update the weights in place with ops that bump the tensors' versions.
@pytest.mark.parametrize(
    "make_optimizer",
    [lambda params: torch.optim.SGD(params, lr=0.5), lambda params: torch.optim.Adam(params, lr=0.05, foreach=False),
     lambda params: torch.optim.Adam(params, lr=0.05, foreach=True)],
    ids=["sgd", "adam", "adam_foreach"],
)  # fmt: skip
def test_copies_follow_a_non_fused_step_without_invalidation(windows, make_optimizer):
    disc = fitted(windows, seed=1)
    before = disc.score(windows, dtype="bfloat16")["d"]
    take_a_step(disc, windows, make_optimizer(disc.parameters()))
    assert_follows_the_weights(disc, windows, before)


def test_copies_follow_a_fused_adam_step_after_invalidate_scoring_cache(windows):
    """Fused Adam may leave the versions alone: whoever steps the optimiser invalidates the cache."""
    disc = fitted(windows, seed=1)
    before = disc.score(windows, dtype="bfloat16")["d"]
    take_a_step(disc, windows, torch.optim.Adam(disc.parameters(), lr=0.05, fused=True))
    disc.invalidate_scoring_cache()
    after = assert_follows_the_weights(disc, windows, before)
    disc.invalidate_scoring_cache()  # nothing changed: the same numbers again
    np.testing.assert_array_equal(disc.score(windows, dtype="bfloat16")["d"], after)


def test_copies_follow_an_in_place_edit(windows):
    disc = fitted(windows, seed=2)
    before = disc.score(windows, dtype="bfloat16")["d"]
    with torch.no_grad():
        disc.nets["global"].logit_layer.bias.add_(1.0)
    assert_follows_the_weights(disc, windows, before)


def test_load_state_dict_refreshes_the_copies_and_they_are_never_saved(windows):
    disc = fitted(windows, seed=1)
    take_a_step(disc, windows, torch.optim.SGD(disc.parameters(), lr=0.5))
    expected = disc.score(windows, dtype="bfloat16")["d"]
    fresh = TempoDiscriminator.tempo(30, hidden_sizes=HIDDEN)
    stale = fresh.score(windows, dtype="bfloat16")["d"]  # cached copies of its initial weights ...
    fresh.load_state_dict(disc.state_dict())  # ... replaced by loading
    np.testing.assert_array_equal(fresh.score(windows, dtype="bfloat16")["d"], expected)
    assert not np.allclose(stale, expected)
    state = disc.state_dict()
    assert not any("bfloat16" in key for key in state) and all(v.dtype != torch.bfloat16 for v in state.values())
    clone = pickle.loads(pickle.dumps(disc))
    np.testing.assert_array_equal(clone.score(windows, dtype="bfloat16")["d"], expected)


def test_routed_heads_get_their_copies_refreshed_too():
    torch.manual_seed(0)
    disc = MultiClipDiscriminator(clip_windows=(12, 5), hidden_sizes=(16, 16))
    states = np.random.default_rng(0).normal(size=(20, 12, 125)).astype(np.float32)
    states[..., 3], states[..., 4:7] = 1.0, 0.0
    clips = np.arange(20) % 2
    disc.update_normalizers(states, clips)
    before = disc.score(states, clip_indices=clips, dtype="bfloat16")["d"]
    with torch.no_grad():
        disc.nets["global_5"].logit_layer.bias.add_(2.0)  # only clip 1's head
    after = disc.score(states, clip_indices=clips, dtype="bfloat16")["d"]
    np.testing.assert_allclose(after, disc.score(states, clip_indices=clips)["d"], atol=5e-3)
    assert np.abs(after[1::2] - before[1::2]).min() > 1e-2
    np.testing.assert_array_equal(after[::2], before[::2])


def test_importing_the_library_registers_no_global_optimizer_hook():
    """0.1 counted every optimiser step in the process with a global hook; nothing is registered now."""
    code = (
        "import torch\n"
        "from torch.optim import optimizer\n"
        "hooks = lambda: (dict(optimizer._global_optimizer_pre_hooks), dict(optimizer._global_optimizer_post_hooks))\n"
        "before = hooks()\n"
        "import sb3_tempo, sb3_tempo.discriminators, sb3_tempo.configs, sb3_tempo.features, sb3_tempo.rewards\n"
        "from sb3_tempo.discriminators import TempoDiscriminator\n"
        "disc = TempoDiscriminator.tempo(2, hidden_sizes=(4,))\n"
        "import numpy as np\n"
        "disc.score(np.zeros((1, 2, 125), dtype=np.float32), dtype='bfloat16')\n"
        "assert hooks() == before, (before, hooks())\n"
    )
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stderr[-2000:]
