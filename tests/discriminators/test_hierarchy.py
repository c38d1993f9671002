"""TempoDiscriminator as a hierarchy: validation, outputs, loss, training, saving, level weights,
the LSGAN objective and the style rewards."""

from __future__ import annotations

import pickle

import numpy as np
import pytest
import torch

from helpers import mean_stat, train_discriminator
from sb3_tempo import rotations as rot
from sb3_tempo.character import CMU_HUMANOID, CharacterSpec
from sb3_tempo.configs import TempoConfig
from sb3_tempo.discriminators import (
    WINDOWS_BY_MOTION,
    GlobalDiscriminator,
    LocalDiscriminator,
    MLPDiscriminator,
    RunningNormalizer,
    TempoDiscriminator,
    build_discriminator,
    discriminator_from_config,
    style_reward,
    window_for_motion,
)
from sb3_tempo.motion import load_motion
from sb3_tempo.rewards import combine_rewards

SMALL = (64, 64)
FPS = 30.0
NQ = CMU_HUMANOID.nq
STATE_SIZE = CMU_HUMANOID.state_size
FEATURES = CMU_HUMANOID.frame_feature_size

pytestmark = pytest.mark.usefixtures("one_torch_thread")


def synthetic_windows(
    rng: np.random.Generator, count: int, window: int, tempo: float = 1.0, shuffle: bool = False
) -> np.ndarray:
    """Windows of a smooth periodic "walk": hinges swing at 1 Hz * tempo, the root moves forward.

    Each window gets a random phase, heading and position. ``shuffle`` draws every frame at
    an independent phase instead: single frames look exactly like the reference, windows don't.
    """
    t = np.arange(window) / FPS
    phase = rng.random((count, window if shuffle else 1)) * 2 * np.pi
    angle = 2 * np.pi * tempo * t[None, :] + phase  # (count, window)
    amplitude = np.linspace(0.2, 0.8, 56)
    offsets = np.linspace(0.0, np.pi, 56)
    states = np.zeros((count, window, STATE_SIZE))
    states[..., 7:NQ] = amplitude * np.sin(angle[..., None] + offsets)
    states[..., NQ + 6 :] = amplitude * 2 * np.pi * tempo * np.cos(angle[..., None] + offsets)
    yaw = rng.uniform(-np.pi, np.pi, count)
    upright = rot.quat_from_axis_angle([1.0, 0.0, 0.0], -np.pi / 2)  # root +z forward, +y up
    quat = rot.quat_multiply(rot.quat_from_yaw(yaw), upright)
    states[..., 3:7] = quat[:, None, :]
    direction = np.stack([np.cos(yaw), np.sin(yaw)], axis=-1)  # world heading of the root's +z
    speed = 1.0 * tempo
    start = rng.uniform(-5, 5, (count, 2))
    states[..., 0:2] = start[:, None, :] + speed * t[None, :, None] * direction[:, None, :]
    states[..., 2] = 0.9 + 0.02 * np.sin(2 * angle)
    states[..., NQ : NQ + 2] = speed * direction[:, None, :]
    return states.astype(np.float32)


# ---------------------------------------------------------------- construction
def test_level_names_and_windows():
    tempo = TempoDiscriminator.tempo(30, hidden_sizes=SMALL)
    assert tempo.level_names == ["local", "global"] and tempo.windows == (1, 30) and tempo.max_window == 30
    assert tempo.weights == (0.5, 0.5) and tempo.num_clips is None and tempo.window_for_clip(0) == 30
    amp = TempoDiscriminator.amp(hidden_sizes=SMALL)
    assert amp.level_names == ["amp"] and amp.windows == (2,) and amp.weights == (1.0,) and amp.max_window == 2
    three = TempoDiscriminator(windows=(1, 10, 45), weights=(0.2, 0.3, 0.5), hidden_sizes=SMALL)
    assert three.level_names == ["local", "w10", "global"]
    assert TempoDiscriminator(windows=(1,), weights=(1.0,), hidden_sizes=SMALL).level_names == ["local"]
    assert TempoDiscriminator(windows=(30,), weights=(1.0,), hidden_sizes=SMALL).level_names == ["global"]
    assert isinstance(tempo.nets["local"], LocalDiscriminator) and tempo.nets["local"].in_features == FEATURES
    assert isinstance(tempo.nets["global"], GlobalDiscriminator) and tempo.nets["global"].in_features == 30 * FEATURES
    assert tempo.character is CMU_HUMANOID


def test_validation_names_the_argument():
    with pytest.raises(ValueError, match="weights"):
        TempoDiscriminator(windows=(1, 30), weights=(0.5, 0.6))
    with pytest.raises(ValueError, match="weights"):
        TempoDiscriminator(windows=(1, 30), weights=(1.5, -0.5))
    with pytest.raises(ValueError, match="weights"):
        TempoDiscriminator(windows=(1, 30), weights=(1.0,))
    with pytest.raises(ValueError, match="windows"):
        TempoDiscriminator(windows=(0, 30))
    with pytest.raises(ValueError, match="windows"):
        TempoDiscriminator(windows=(30, 30))
    with pytest.raises(ValueError, match="windows"):
        TempoDiscriminator(windows=())
    with pytest.raises(ValueError, match="grad_penalty"):
        TempoDiscriminator(grad_penalty=-1.0)
    with pytest.raises(ValueError, match="objective: expected one of bce, lsgan"):
        TempoDiscriminator(objective="wgan", hidden_sizes=SMALL)
    with pytest.raises(ValueError, match="window"):
        TempoDiscriminator.tempo(1)
    disc = TempoDiscriminator.tempo(4, hidden_sizes=SMALL)
    with pytest.raises(ValueError, match="states"):
        disc(np.zeros((2, 3, STATE_SIZE)))  # shorter than max_window
    with pytest.raises(ValueError, match="policy_states"):
        disc.loss(np.zeros((2, 4, STATE_SIZE)), np.zeros((2, 4, 12)))
    with pytest.raises(ValueError, match="in_features"):
        MLPDiscriminator(0)


def test_window_for_motion():
    assert WINDOWS_BY_MOTION == {"walk": 60, "jog": 45, "run": 30}
    assert [window_for_motion(m) for m in ("walk", "jog", "run")] == [60, 45, 30]
    with pytest.raises(ValueError, match="'dance'.*'walk'"):
        window_for_motion("dance")


def test_a_character_spec_sizes_the_nets_and_the_state_rows():
    """A 3-hinge character: 21 features per frame, 19 numbers per state row; nothing CMU-sized."""
    tiny = CharacterSpec(name="tiny", hinge_names=("hip", "knee", "ankle"), forward_axis=0)
    disc = TempoDiscriminator.tempo(4, hidden_sizes=(8,), character=tiny)
    assert disc.nets["local"].in_features == 21 and disc.nets["global"].in_features == 4 * 21
    states = np.zeros((5, 4, tiny.state_size), dtype=np.float32)
    states[..., 3] = 1.0  # identity root quaternions
    states[..., 7:10] = np.linspace(-0.5, 0.5, 3)
    disc.update_normalizers(states)
    out = disc.score(states)
    assert out["d"].shape == (5,) and np.all(np.isfinite(out["d"]))
    _, stats = disc.loss(states, states + 0.1)
    assert np.isfinite(stats["disc_loss"])
    with pytest.raises(ValueError, match=r"states: expected shape \(\.\.\., window, 19\)"):
        disc.score(np.zeros((5, 4, STATE_SIZE), dtype=np.float32))  # CMU rows do not fit the tiny character
    assert disc.config()["character"] == "tiny"


# ---------------------------------------------------------------- outputs
def test_forward_outputs_and_score_match():
    rng = np.random.default_rng(0)
    disc = TempoDiscriminator(windows=(1, 3, 6), weights=(0.25, 0.25, 0.5), hidden_sizes=SMALL)
    states = synthetic_windows(rng, 37, 6)
    disc.update_normalizers(states)
    out = disc(torch.as_tensor(states))
    assert set(out) == {f"{k}/{n}" for n in disc.level_names for k in ("logits", "d")} | {"d"}
    assert all(v.shape == (37,) for v in out.values())
    expected = 0.25 * out["d/local"] + 0.25 * out["d/w3"] + 0.5 * out["d/global"]
    torch.testing.assert_close(out["d"], expected)
    torch.testing.assert_close(out["d/w3"], torch.sigmoid(out["logits/w3"]))
    scored = disc.score(states, batch_size=8)  # chunked, numpy in and out
    for key, value in out.items():
        assert scored[key].dtype == np.float32 and scored[key].shape == (37,)
        np.testing.assert_allclose(scored[key], value.detach().numpy(), atol=1e-6)
    # clip indices are accepted (and ignored) by an unrouted discriminator
    np.testing.assert_array_equal(disc.score(states, clip_indices=np.zeros(37, dtype=int), batch_size=8)["d"], scored["d"])


@pytest.mark.parametrize("dtype", ["float32", "bfloat16"])
def test_score_sequence_equals_scoring_the_gathered_windows(dtype):
    rng = np.random.default_rng(3)
    disc = TempoDiscriminator(windows=(1, 3, 6), weights=(0.25, 0.25, 0.5), hidden_sizes=SMALL)
    sequence = synthetic_windows(rng, 1, 50)[0]  # one 50-frame walk that moves across the floor
    disc.update_normalizers(synthetic_windows(rng, 64, 6))
    ends = np.concatenate([[5, 49], rng.integers(5, 50, size=30)])
    windows = np.stack([sequence[end - 5 : end + 1] for end in ends])
    expected = disc.score(windows, batch_size=7, dtype=dtype)
    got = disc.score_sequence(sequence, ends, batch_size=7, dtype=dtype)
    assert set(got) == set(expected)
    for key, value in expected.items():
        assert got[key].dtype == np.float32 and got[key].shape == (len(ends),)
        np.testing.assert_array_equal(got[key], value)  # the same features, so the same numbers
    assert all(value.shape == (0,) for value in disc.score_sequence(sequence, np.zeros(0, dtype=np.int64)).values())
    with pytest.raises(ValueError, match="ends: every scored frame needs 5 frames before it, got end 4"):
        disc.score_sequence(sequence, [4, 10])
    with pytest.raises(ValueError, match="batch_size"):
        disc.score_sequence(sequence, [10], batch_size=0)


def test_levels_read_the_last_frames():
    """Changing frames before the last w_i leaves level i unchanged; the last row is the scored frame."""
    rng = np.random.default_rng(1)
    disc = TempoDiscriminator.tempo(5, hidden_sizes=SMALL)
    states = torch.as_tensor(synthetic_windows(rng, 4, 5))
    changed = states.clone()
    changed[:, :4, 7:NQ] += 1.0
    a, b = disc(states), disc(changed)
    torch.testing.assert_close(a["logits/local"], b["logits/local"])
    assert not torch.allclose(a["logits/global"], b["logits/global"])
    longer = torch.cat([states[:, :2] * 3.0, states], dim=1)  # extra leading frames are ignored
    torch.testing.assert_close(disc(longer)["d"], a["d"])


def test_level_inputs_are_each_heads_normalised_features():
    rng = np.random.default_rng(5)
    disc = TempoDiscriminator.tempo(5, hidden_sizes=SMALL)
    states = synthetic_windows(rng, 6, 5)
    disc.update_normalizers(states * 1.5)
    inputs = disc.level_inputs(states)
    assert sorted(inputs) == ["global", "local"]
    assert inputs["local"].shape == (6, FEATURES) and inputs["global"].shape == (6, 5 * FEATURES)
    with torch.no_grad():
        logits = disc.nets["global"](inputs["global"])
    np.testing.assert_allclose(disc.score(states)["logits/global"], logits.numpy(), atol=1e-6)


def test_state_dict_config_and_pickle_round_trip():
    rng = np.random.default_rng(2)
    disc = TempoDiscriminator.tempo(4, hidden_sizes=SMALL, grad_penalty=5.0, logit_reg=0.05, weight_decay=1e-4)
    states = synthetic_windows(rng, 10, 4)
    disc.update_normalizers(states * 2.0)
    for twin in (TempoDiscriminator(**disc.config()), discriminator_from_config(disc.config())):
        assert twin.config() == disc.config()
        assert not np.allclose(twin.score(states)["d"], disc.score(states)["d"])
        twin.load_state_dict(disc.state_dict())
        for key, value in disc.score(states).items():
            np.testing.assert_array_equal(twin.score(states)[key], value)
    assert "normalizers.local.mean" in disc.state_dict() and "nets.global.logit_layer.weight" in disc.state_dict()
    copy = pickle.loads(pickle.dumps(disc))
    np.testing.assert_array_equal(copy.score(states)["d"], disc.score(states)["d"])


def test_a_0_1_separation_state_dict_loads():
    """0.1 kept the level-weight buffers at the top level of the state_dict (separation_ema, ...)."""
    rng = np.random.default_rng(4)
    disc = TempoDiscriminator.tempo(4, hidden_sizes=(8,), weighting="separation")
    for _ in range(3):
        disc.update_level_weights(rng.normal(size=2))
    old = {key.removeprefix("level_weighting."): value for key, value in disc.state_dict().items()}
    assert {"separation_ema", "separation_updates", "level_weights"} <= set(old)  # 0.1's keys
    twin = TempoDiscriminator.tempo(4, hidden_sizes=(8,), weighting="separation")
    twin.load_state_dict(old)
    assert twin.current_weights() == pytest.approx(disc.current_weights())
    assert float(twin.level_weighting.separation_updates) == 3
    # 0.1 named a level by its window: "global" is the largest, wherever it is listed
    unsorted = TempoDiscriminator(windows=(60, 1, 30, 15), weights=(0.1, 0.2, 0.3, 0.4), hidden_sizes=(8,))
    assert unsorted.level_names == ["global", "local", "w30", "w15"]
    assert "nets.global.trunk.0.weight" in unsorted.state_dict()


# ---------------------------------------------------------------- normaliser
def test_running_normalizer_matches_batch_statistics():
    rng = np.random.default_rng(3)
    data = rng.normal(loc=3.0, scale=[0.5, 2.0, 10.0], size=(1000, 3))
    norm = RunningNormalizer(3, clip=5.0, epsilon=0.0)
    for chunk in np.array_split(data, 7):
        norm.update(torch.as_tensor(chunk))
    np.testing.assert_allclose(norm.mean.numpy(), data.mean(axis=0), rtol=1e-10)
    np.testing.assert_allclose(norm.var.numpy(), data.var(axis=0), rtol=1e-10)
    out = norm(torch.as_tensor(data, dtype=torch.float32))
    np.testing.assert_allclose(out.mean(dim=0).numpy(), 0.0, atol=1e-4)
    assert float(norm(torch.full((1, 3), 1e6)).max()) == 5.0  # clipped
    assert set(norm.state_dict()) == {"mean", "var", "count"}
    with pytest.raises(ValueError, match="x"):
        norm.update(torch.zeros(4, 2))


def test_update_normalizers_fits_every_level_on_one_batch():
    rng = np.random.default_rng(6)
    disc = TempoDiscriminator.tempo(3, hidden_sizes=(8,))
    ref, pol = synthetic_windows(rng, 20, 3), synthetic_windows(rng, 12, 3, tempo=2.0)
    disc.update_normalizers(np.concatenate([ref, pol]))
    state = disc.state_dict()
    assert float(state["normalizers.local.count"]) == 32 and float(state["normalizers.global.count"]) == 32
    inputs = disc.level_inputs(np.concatenate([ref, pol]))  # normalised with the batch's own statistics
    np.testing.assert_allclose(inputs["local"].mean(dim=0).numpy(), 0.0, atol=1e-3)


# ---------------------------------------------------------------- loss
def test_loss_is_stable_bce_with_optional_regularisers():
    rng = np.random.default_rng(4)
    ref, pol = synthetic_windows(rng, 16, 3), synthetic_windows(rng, 16, 3, tempo=2.0)
    disc = TempoDiscriminator.tempo(3, hidden_sizes=SMALL)
    loss, stats = disc.loss(ref, pol)
    out_ref, out_pol = disc(ref), disc(pol)
    expected = -torch.log(out_ref["d"]).mean() - torch.log(1 - out_pol["d"]).mean()
    torch.testing.assert_close(loss, expected, rtol=1e-5, atol=1e-6)
    assert {"disc_loss", "bce", "d_ref", "d_policy", "d_local_ref", "d_local_policy", "d_global_ref", "d_global_policy", "accuracy"} <= set(stats)
    assert all(isinstance(v, float) for v in stats.values())
    assert "grad_penalty" not in stats  # off by default (the paper's configuration)
    # Saturated logits: the exact log-sum form stays finite where log(sigmoid) would give -inf.
    with torch.no_grad():
        for net in disc.nets.values():
            net.logit_layer.bias.fill_(-200.0)
    loss, _ = disc.loss(ref, pol)
    assert torch.isfinite(loss) and 190 < loss.item() < 210
    regularised = TempoDiscriminator.tempo(3, hidden_sizes=SMALL, grad_penalty=5.0, logit_reg=0.05, weight_decay=1e-4)
    loss, stats = regularised.loss(ref, pol)
    assert stats["grad_penalty"] > 0 and stats["logit_reg"] > 0 and stats["weight_decay"] > 0
    assert loss.item() > stats["bce"]
    loss.backward()  # the gradient penalty is differentiable (create_graph)
    assert all(p.grad is not None for p in regularised.parameters())
    # A level with weight 0 (log weight -inf) leaves the loss and every gradient finite.
    local_only = TempoDiscriminator(windows=(1, 3), weights=(1.0, 0.0), hidden_sizes=SMALL, grad_penalty=1.0)
    loss, stats = local_only.loss(ref, pol)
    loss.backward()
    assert stats["d_ref"] == pytest.approx(stats["d_local_ref"])
    assert all(torch.isfinite(p.grad).all() for p in local_only.parameters() if p.grad is not None)


def test_gradient_penalty_is_the_reference_input_gradient_norm():
    rng = np.random.default_rng(3)
    ref, pol = synthetic_windows(rng, 6, 3), synthetic_windows(rng, 5, 3) + 0.1
    disc = TempoDiscriminator.tempo(3, hidden_sizes=SMALL, grad_penalty=2.0)
    _, stats = disc.loss(ref, pol)
    expected = 0.0
    for name, x in disc.level_inputs(torch.as_tensor(ref)).items():
        x = x.detach().requires_grad_(True)
        (grad,) = torch.autograd.grad(disc.nets[name](x).sum(), x)
        expected += float(grad.square().sum(dim=-1).mean())
    assert stats["grad_penalty"] == pytest.approx(expected, rel=1e-5)


def test_separates_reference_from_noise_and_loss_decreases():
    disc = TempoDiscriminator.tempo(8, hidden_sizes=SMALL)

    def noisy(rng):
        states = synthetic_windows(rng, 64, 8)
        states[..., 7:] += rng.normal(scale=0.3, size=states[..., 7:].shape).astype(np.float32)
        return states

    history = train_discriminator(disc, lambda rng: synthetic_windows(rng, 64, 8), noisy, steps=100)
    assert mean_stat(history, "disc_loss", last=10) < 0.6 * mean_stat(history[:10], "disc_loss", last=10)
    assert mean_stat(history, "d_ref", last=10) - mean_stat(history, "d_policy", last=10) > 0.4
    assert mean_stat(history, "accuracy", last=10) > 0.95


def test_global_level_sees_what_a_single_frame_cannot():
    """Frames drawn at independent phases look real one by one: only the global level can tell."""
    disc = TempoDiscriminator.tempo(8, hidden_sizes=SMALL)
    history = train_discriminator(
        disc,
        lambda rng: synthetic_windows(rng, 64, 8),
        lambda rng: synthetic_windows(rng, 64, 8, shuffle=True),
        steps=80,
    )
    global_gap = mean_stat(history, "d_global_ref") - mean_stat(history, "d_global_policy")
    local_gap = mean_stat(history, "d_local_ref") - mean_stat(history, "d_local_policy")
    assert global_gap > 0.6
    assert abs(local_gap) < 0.15


@pytest.mark.slow
def test_separates_real_walk_from_perturbed_walk():
    """On the retargeted walk: reference windows vs the same clip played 1.5x faster with joint noise."""
    clip = load_motion("walk")
    window, dt = 10, 1.0 / 30.0

    def reference(rng):
        return clip.window_states(rng.random(64) * clip.duration, window, dt).astype(np.float32)

    def perturbed(rng):
        states = clip.window_states(rng.random(64) * clip.duration, window, 1.5 * dt)
        states[..., NQ:] *= 1.5  # consistent velocities for the faster tempo
        states[..., 7:NQ] += rng.normal(scale=0.05, size=states[..., 7:NQ].shape)
        return states.astype(np.float32)

    disc = TempoDiscriminator.tempo(window, hidden_sizes=SMALL)
    history = train_discriminator(disc, reference, perturbed, steps=100)
    assert mean_stat(history, "accuracy") > 0.9
    assert mean_stat(history, "d_ref") - mean_stat(history, "d_policy") > 0.6


# ---------------------------------------------------------------- the LSGAN objective (AMP's)
def constant_logits(disc: TempoDiscriminator, logits: dict[str, float]) -> None:
    """Make every net output a constant logit, whatever its input."""
    with torch.no_grad():
        for name, value in logits.items():
            disc.nets[name].logit_layer.weight.zero_()
            disc.nets[name].logit_layer.bias.fill_(value)


def test_lsgan_outputs_are_the_weighted_raw_logits():
    rng = np.random.default_rng(8)
    disc = TempoDiscriminator.tempo(3, weights=(0.75, 0.25), hidden_sizes=(8,), objective="lsgan")
    states = synthetic_windows(rng, 7, 3)
    out = disc(states)
    torch.testing.assert_close(out["d/local"], out["logits/local"])  # no sigmoid: d is unbounded
    torch.testing.assert_close(out["d"], 0.75 * out["logits/local"] + 0.25 * out["logits/global"])
    constant_logits(disc, {"local": 3.0, "global": -2.0})
    np.testing.assert_allclose(disc.score(states)["d"], 0.75 * 3.0 + 0.25 * -2.0, rtol=1e-6)  # 1.75, outside [0, 1]


def test_lsgan_loss_on_a_hand_computed_case():
    """0.5 (E_ref (d - 1)^2 + E_policy (d + 1)^2), d = 0.75 l_L + 0.25 l_G."""
    rng = np.random.default_rng(9)
    disc = TempoDiscriminator.tempo(3, weights=(0.75, 0.25), hidden_sizes=(8,), objective="lsgan")
    ref, pol = synthetic_windows(rng, 4, 3), synthetic_windows(rng, 6, 3, tempo=2.0)
    constant_logits(disc, {"local": 0.4, "global": -1.0})  # d = 0.3 - 0.25 = 0.05 for every window
    loss, stats = disc.loss(ref, pol)
    expected = 0.5 * ((0.05 - 1.0) ** 2 + (0.05 + 1.0) ** 2)  # 1.0025
    assert loss.item() == pytest.approx(expected, rel=1e-6) and stats["lsq"] == pytest.approx(expected, rel=1e-6)
    assert "bce" not in stats and stats["disc_loss"] == pytest.approx(expected, rel=1e-6)
    assert stats["d_ref"] == pytest.approx(0.05) and stats["d_local_ref"] == pytest.approx(0.4)
    assert stats["accuracy"] == pytest.approx(4 / 10)  # threshold 0: every reference right, every policy wrong
    # a general batch: the loss is the formula on the outputs of forward()
    fresh = TempoDiscriminator.tempo(3, weights=(0.75, 0.25), hidden_sizes=(8,), objective="lsgan")
    loss, _ = fresh.loss(ref, pol)
    d_ref, d_pol = fresh(ref)["d"], fresh(pol)["d"]
    torch.testing.assert_close(loss, 0.5 * ((d_ref - 1).square().mean() + (d_pol + 1).square().mean()))


def test_lsgan_trains_towards_plus_and_minus_one():
    disc = TempoDiscriminator.tempo(8, hidden_sizes=SMALL, objective="lsgan")

    def noisy(rng):
        states = synthetic_windows(rng, 64, 8)
        states[..., 7:] += rng.normal(scale=0.3, size=states[..., 7:].shape).astype(np.float32)
        return states

    history = train_discriminator(disc, lambda rng: synthetic_windows(rng, 64, 8), noisy, steps=60)
    assert mean_stat(history, "lsq", last=5) < 0.3 * mean_stat(history[:5], "lsq", last=5)
    assert mean_stat(history, "d_ref", last=5) > 0.4 and mean_stat(history, "d_policy", last=5) < -0.4
    assert mean_stat(history, "accuracy", last=5) > 0.95


def test_lsgan_from_config_and_only_fixed_weights():
    config = TempoConfig.hierarchy("amp_lsgan", 4, hidden_sizes=(8,), objective="lsgan", reward_transform="lsgan")
    disc = build_discriminator(config, load_motion("run"))
    assert disc.config()["objective"] == "lsgan"
    assert discriminator_from_config(disc.config()).config()["objective"] == "lsgan"
    constant_logits(disc, {"local": 2.0, "global": 1.0})
    d = disc.score(np.zeros((2, 4, STATE_SIZE), dtype=np.float32))["d"]
    np.testing.assert_allclose(combine_rewards(config, np.zeros(2), d), 1 - 0.25 * (1.5 - 1) ** 2, rtol=1e-6)
    with pytest.raises(ValueError, match="weighting: the 'lsgan' objective supports only 'fixed'"):
        TempoDiscriminator.tempo(4, hidden_sizes=(8,), objective="lsgan", weighting="separation")


# ---------------------------------------------------------------- rewards
def test_style_reward_transforms():
    d = np.array([0.0, 0.5, 0.9, 1.0], dtype=np.float32)
    np.testing.assert_array_equal(style_reward(d), d)
    np.testing.assert_allclose(style_reward(d, "neg_log"), [0.0, np.log(2), -np.log(0.1), -np.log(1e-4)], rtol=1e-5)
    # "quadratic" is 1 - (1 - D)^2 (sb3-tempo 0.1's "lsgan")
    np.testing.assert_allclose(style_reward(d, "quadratic"), [0.0, 0.75, 0.99, 1.0], rtol=1e-5, atol=1e-7)
    # "lsgan" is AMP's max(0, 1 - 0.25 (d - 1)^2) on the raw output of the lsgan objective
    raw = np.array([-3.0, -1.0, 0.0, 0.5, 1.0, 2.0, 3.0], dtype=np.float32)
    np.testing.assert_allclose(style_reward(raw, "lsgan"), [0.0, 0.0, 0.75, 0.9375, 1.0, 0.75, 0.0], rtol=1e-6)
    for transform, values in (("d", d), ("neg_log", d), ("quadratic", d), ("lsgan", raw)):
        tensor = style_reward(torch.as_tensor(values), transform)
        assert isinstance(tensor, torch.Tensor)
        np.testing.assert_allclose(tensor.numpy(), style_reward(values, transform), rtol=1e-6)
    assert isinstance(style_reward(d, "neg_log"), np.ndarray)
    with pytest.raises(ValueError, match="transform"):
        style_reward(d, "log")


def test_combine_rewards_weights_task_and_style():
    config = TempoConfig.hierarchy("mix", 30, task_weight=0.5, style_weight=2.0, reward_transform="quadratic")
    out = combine_rewards(config, np.array([1.0, -2.0]), np.array([0.5, 1.0]))
    assert out.dtype == np.float32
    np.testing.assert_allclose(out, [0.5 + 2.0 * 0.75, -1.0 + 2.0 * 1.0], rtol=1e-6)


# ---------------------------------------------------------------- motion-aware level weights
def shuffled_policy_history(weighting: str, steps: int = 80, **kwargs) -> tuple[TempoDiscriminator, list[dict]]:
    """Train against frames drawn at independent phases: only the global level can separate them."""
    disc = TempoDiscriminator.tempo(8, hidden_sizes=SMALL, weighting=weighting, **kwargs)
    history = train_discriminator(
        disc,
        lambda rng: synthetic_windows(rng, 64, 8),
        lambda rng: synthetic_windows(rng, 64, 8, shuffle=True),
        steps=steps,
    )
    return disc, history


def test_fixed_weighting_is_the_default_and_unchanged():
    disc = TempoDiscriminator.tempo(4, weights=(0.7, 0.3), hidden_sizes=SMALL)
    assert disc.weighting == "fixed" and disc.current_weights() == pytest.approx((0.7, 0.3))
    assert not any(key.startswith(("level_weights", "separation", "weight_scores", "level_weighting")) for key in disc.state_dict())
    rng = np.random.default_rng(6)
    ref, pol = synthetic_windows(rng, 8, 4), synthetic_windows(rng, 8, 4, tempo=2.0)
    _, stats = disc.loss(ref, pol)
    assert stats["weight_local"] == pytest.approx(0.7) and stats["weight_global"] == pytest.approx(0.3)
    assert disc.config()["weighting"] == "fixed"
    with pytest.raises(ValueError, match="weighting"):
        disc.update_level_weights([0.1, 0.2])


def test_weighting_validation_names_the_argument():
    for kwargs, field in (
        (dict(weighting="adaptive"), "weighting"),
        (dict(weighting="separation", weight_temperature=0.0), "weight_temperature"),
        (dict(weighting="separation", weight_floor=0.5), "weight_floor"),
        (dict(weighting="learned", weight_floor=-0.1), "weight_floor"),
        (dict(weighting="separation", weight_momentum=1.0), "weight_momentum"),
    ):
        with pytest.raises(ValueError, match=field):
            TempoDiscriminator.tempo(4, hidden_sizes=SMALL, **kwargs)
    disc = TempoDiscriminator.tempo(4, hidden_sizes=SMALL, weighting="separation")
    with pytest.raises(ValueError, match="separations"):
        disc.update_level_weights([0.1, 0.2, 0.3])
    with pytest.raises(ValueError, match="separations"):
        disc.update_level_weights([0.1, float("nan")])


def test_separation_weights_follow_the_formula():
    """lambda = f + (1 - L f) softmax(log p + EMA(separation) / tau), the EMA bias-corrected."""
    disc = TempoDiscriminator(
        windows=(1, 4, 8), weights=(0.5, 0.25, 0.25), hidden_sizes=SMALL,
        weighting="separation", weight_temperature=0.5, weight_floor=0.1, weight_momentum=0.5,
    )  # fmt: skip
    prior = np.array([0.5, 0.25, 0.25])
    np.testing.assert_allclose(disc.current_weights(), 0.1 + 0.7 * prior, rtol=1e-6)  # no batch yet: the prior
    first = np.array([0.6, 0.0, -0.4])
    weights = np.array(disc.update_level_weights(first))
    expected = 0.1 + 0.7 * np.exp(np.log(prior) + first / 0.5) / np.exp(np.log(prior) + first / 0.5).sum()
    np.testing.assert_allclose(weights, expected, rtol=1e-5)  # bias correction: the first EMA is the batch
    second = np.array([0.0, 0.0, 0.8])
    weights = np.array(disc.update_level_weights(second))
    ema = (0.5 * 0.5 * first + 0.5 * second) / (1 - 0.25)
    logits = np.log(prior) + ema / 0.5
    np.testing.assert_allclose(weights, 0.1 + 0.7 * np.exp(logits) / np.exp(logits).sum(), rtol=1e-5)
    assert sum(weights) == pytest.approx(1.0) and min(weights) >= 0.1
    disc.update_level_weights([-1.0, -1.0, 1.0])
    for _ in range(30):
        weights = disc.update_level_weights([-1.0, -1.0, 1.0])
    assert 0.1 <= min(weights[:2]) and max(weights[:2]) < 0.13 and weights[2] > 0.75  # near the floor, not below
    one_level = TempoDiscriminator(windows=(4,), weights=(1.0,), hidden_sizes=SMALL, weighting="separation")
    assert one_level.update_level_weights([0.7]) == pytest.approx((1.0,))


def test_separation_weight_goes_to_the_level_that_separates():
    """Shuffled frames: the global level separates, the local one cannot; the global level gets the weight."""
    disc, history = shuffled_policy_history("separation")
    weights = dict(zip(disc.level_names, disc.current_weights()))
    assert sum(weights.values()) == pytest.approx(1.0)
    assert weights["global"] > 0.75 and weights["local"] >= disc.level_weighting.floor - 1e-6
    assert history[-1]["weight_global"] == pytest.approx(weights["global"])
    assert history[0]["weight_global"] < history[-1]["weight_global"]
    # The reward follows the weights: D is the weighted mix of the level outputs.
    rng = np.random.default_rng(9)
    out = disc(synthetic_windows(rng, 5, 8))
    expected = weights["local"] * out["d/local"] + weights["global"] * out["d/global"]
    torch.testing.assert_close(out["d"], expected)


def test_separation_weights_do_not_move_outside_training():
    disc = TempoDiscriminator.tempo(4, hidden_sizes=SMALL, weighting="separation")
    updates = lambda: float(disc.level_weighting.separation_updates)  # noqa: E731
    rng = np.random.default_rng(7)
    ref, pol = synthetic_windows(rng, 16, 4), synthetic_windows(rng, 16, 4, tempo=2.0)
    with torch.no_grad():
        disc.loss(ref, pol)  # evaluation statistics
    disc.eval()
    disc.loss(ref, pol)
    disc.score(ref)
    assert updates() == 0
    disc.loss(ref, pol, update_weights=True)
    assert updates() == 1
    disc.train()
    loss, _ = disc.loss(ref, pol)
    loss.backward()  # the in-place weight update does not break the graph
    assert updates() == 2


def test_learned_weights_move_towards_the_informative_level():
    disc, history = shuffled_policy_history("learned", weight_temperature=0.05)
    weights = dict(zip(disc.level_names, disc.current_weights()))
    scores = disc.level_weighting.weight_scores
    assert sum(weights.values()) == pytest.approx(1.0)
    assert weights["global"] > 0.6 and weights["local"] >= disc.level_weighting.floor - 1e-6
    assert scores.grad is not None and scores[1] > scores[0]
    assert history[-1]["weight_global"] > history[0]["weight_global"]
    assert "level_weighting.weight_scores" in dict(disc.named_parameters())
    # With no floor the log-weights come from log_softmax: exact and finite.
    no_floor = TempoDiscriminator.tempo(4, hidden_sizes=SMALL, weighting="learned", weight_floor=0.0)
    rng = np.random.default_rng(8)
    loss, stats = no_floor.loss(synthetic_windows(rng, 8, 4), synthetic_windows(rng, 8, 4, tempo=2.0))
    loss.backward()
    assert torch.isfinite(no_floor.level_weighting.weight_scores.grad).all()
    assert stats["weight_local"] + stats["weight_global"] == pytest.approx(1.0)


@pytest.mark.parametrize("weighting", ["separation", "learned"])
def test_adaptive_weights_round_trip(weighting):
    disc, _ = shuffled_policy_history(weighting, steps=15, weight_temperature=0.05)
    weights = disc.current_weights()
    assert weights != pytest.approx((0.5, 0.5))
    twin = discriminator_from_config(disc.config())
    assert twin.config() == disc.config() and twin.config()["weighting"] == weighting
    assert twin.current_weights() == pytest.approx((0.5, 0.5))
    twin.load_state_dict(disc.state_dict())
    assert twin.current_weights() == pytest.approx(weights)
    states = synthetic_windows(np.random.default_rng(3), 6, 8)
    np.testing.assert_array_equal(twin.score(states)["d"], disc.score(states)["d"])
    copy = pickle.loads(pickle.dumps(disc))
    assert copy.current_weights() == pytest.approx(weights)


def test_loss_with_a_gradient_penalty_gives_statistics_without_gradients():
    # the callback reports statistics under torch.no_grad before the replay buffer is warm
    from sb3_tempo.discriminators import TempoDiscriminator

    disc = TempoDiscriminator(windows=(1, 4), hidden_sizes=(16, 16), grad_penalty=5.0)
    rng = np.random.default_rng(0)
    windows = rng.normal(size=(8, 4, 125)).astype(np.float32)
    windows[..., 3:7] = (1.0, 0.0, 0.0, 0.0)
    with torch.no_grad():
        loss, stats = disc.loss(windows, windows)
    assert torch.isfinite(loss) and "grad_penalty" not in stats and "bce" in stats
    _, trained = disc.loss(windows, windows)
    assert trained["grad_penalty"] >= 0
