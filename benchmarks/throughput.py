"""How much does Tempo-Match cost in training throughput? Side by side, in one run, on the run motion:

* whole-training env steps/s (rollouts + PPO updates + discriminator updates) of
  ``TempoPPO`` on the bare env, + baseline AMP (run0), + Tempo-Match per-step path (run4:
  ``TempoCallback(batched=False)``, each step scored in the main process before SB3 stores it),
  + Tempo-Match batched path (run4); discriminators at the paper's 2x1024 sizes, PPO at the
  paper's settings (clip 0.2, actor 2e-4, critic 1e-3, batch 32), SB3's default policy net;
  the batched variants score in the library's default precision (``score_dtype="auto"``:
  bfloat16 where the CPU multiplies it in hardware, else float32), and once more in float32;
* discriminator scoring time: per step of a real rollout as the batched path scores it
  (``TempoCallback.score_rollout`` on the batched run's last rollout, default precision and
  float32), and per window of ``Discriminator.score`` at batch 1 (the per-step path with one
  env: one call per vectorised step) and batched (default,
  float32 and bfloat16), vs one bare env step; and the float32 floor: the nets'
  multiply-adds at this core's measured float32 matrix-product rate;
* what bfloat16 scoring costs in accuracy: |D_bfloat16 - D_float32| on the trained
  discriminator of the batched run, over its policy windows and reference windows;
* replay-buffer bytes per frame for global windows of 30 and 60 frames.

Targets (library defaults): tempo_batched / amp steps/s >= 0.87; scoring per rollout step and
per batched window / env step <= 10 %; bytes per frame w60 / w30 = 1.0.

``--device cuda`` puts the callback's discriminator (training and scoring, both paths) on a GPU;
the batch-1 figures are measured on the CPU.

Usage: ``python benchmarks/throughput.py [--json] [--quick] [--steps N] [--repeats R] [--device cuda] [--threads T]``
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from typing import Any

import numpy as np
import torch

from sb3_tempo.configs import CONFIGS, PAPER_PPO, TempoConfig
from sb3_tempo.discriminators import Discriminator, build_discriminator, resolve_score_dtype
from sb3_tempo.envs import CMUHumanoidEnv
from sb3_tempo.motion import load_motion
from sb3_tempo.ppo import TempoPPO
from sb3_tempo.training import PolicyReplayBuffer, TempoCallback
from sb3_tempo.wrapper import TempoRewardWrapper

TARGET_BATCHED_OVER_AMP = 0.87
TARGET_SCORE_OVER_STEP = 0.10
TARGET_BYTES_RATIO = 1.0
MOTION = "run"
VARIANTS = ("bare", "amp", "tempo_per_step", "tempo_batched", "amp_float32", "tempo_batched_float32")
PRECISION_WINDOWS = 1024  # of each kind, policy and reference


def make_variant(variant: str, n_steps: int, seed: int, device: str = "cpu") -> tuple[TempoPPO, TempoCallback | None]:
    """Build the model (and callback) of one variant on a fresh env; ``device`` holds the trained discriminator."""
    env: Any = CMUHumanoidEnv(MOTION)
    callback = None
    if variant != "bare":
        config: TempoConfig = CONFIGS["run0" if variant.startswith("amp") else "run4"]
        if variant.endswith("_float32"):
            config = config.replace(score_dtype="float32")
        env = TempoRewardWrapper(env, config)
        callback = TempoCallback(env, batched=variant != "tempo_per_step", seed=seed, device=device)
    model = TempoPPO("MlpPolicy", env, n_steps=n_steps, seed=seed, device="cpu", **PAPER_PPO.ppo_kwargs())
    return model, callback


def time_training(
    variant: str, steps: int, n_steps: int, seed: int, device: str = "cpu"
) -> tuple[dict[str, Any], TempoCallback | None]:
    """Return steps/s of ``model.learn(steps)`` for one variant (construction not timed), and its callback."""
    model, callback = make_variant(variant, n_steps, seed, device)
    start = time.perf_counter()
    model.learn(steps, callback=callback)
    seconds = time.perf_counter() - start
    result: dict[str, Any] = {"steps_per_s": steps / seconds, "seconds": seconds}
    if callback is not None:
        result["disc_updates"] = callback.disc_updates_done
        result["score_dtype"] = callback.score_dtype if callback.batched else "float32"
    return result, callback


def bfloat16_error(callback: TempoCallback, windows: int = PRECISION_WINDOWS) -> dict[str, float]:
    """Compare bfloat16 with float32 scores of the callback's trained discriminator on its
    replay buffer's policy windows and its library's reference windows."""
    rng = np.random.default_rng(0)
    policy = callback.replay.sample_windows(windows, rng)
    _, reference = callback.library.sample_windows(windows, callback.max_window, callback.control_dt, rng)
    disc = callback.discriminator
    result: dict[str, float] = {"windows": 2 * windows, "disc_updates": callback.disc_updates_done}
    exact_d = []
    for kind, states in (("policy", policy), ("reference", reference)):
        exact = disc.score(states, batch_size=windows, dtype="float32")
        fast = disc.score(states, batch_size=windows, dtype="bfloat16")
        result[f"max_abs_d_error_{kind}"] = float(np.abs(fast["d"] - exact["d"]).max())
        result[f"mean_abs_d_error_{kind}"] = float(np.abs(fast["d"] - exact["d"]).mean())
        result[f"max_abs_logit_error_{kind}"] = max(
            float(np.abs(fast[f"logits/{name}"] - exact[f"logits/{name}"]).max()) for name in disc.level_names
        )
        result[f"mean_d_{kind}"] = float(exact["d"].mean())
        exact_d.append(exact["d"])
    result["d_std_over_windows"] = float(np.concatenate(exact_d).std())  # the spread the reward signal has
    return result


def time_rollout_scoring(callback: TempoCallback, dtype: str, repeats: int = 3) -> float:
    """Return microseconds per step of ``callback.score_rollout()`` on its last rollout in ``dtype``:
    the batched path's real scoring (the envs' frames in, every step's D out), each time
    after a discriminator update (not timed), as in training: the bfloat16 copies of the
    nets are refreshed inside the timed call."""
    steps = callback.recorder.n_steps * callback.n_envs
    resolved, callback.score_dtype = callback.score_dtype, dtype
    try:
        callback.score_rollout()  # warm up (and build the bfloat16 copies)
        total = 0.0
        for _ in range(repeats):
            callback.train_discriminator(1)
            start = time.perf_counter()
            callback.score_rollout()
            total += time.perf_counter() - start
        return 1e6 * total / (repeats * steps)
    finally:
        callback.score_dtype = resolved


def float32_matmul_rate(size: int = 1024, repeats: int = 10) -> float:
    """Return this process's float32 matrix-product rate in multiply-adds per second (square ``size`` GEMM)."""
    a, b = torch.randn(size, size), torch.randn(size, size)
    a @ b  # warm up
    start = time.perf_counter()
    for _ in range(repeats):
        a @ b
    return repeats * size**3 / (time.perf_counter() - start)


def multiply_adds_per_window(disc: Discriminator) -> int:
    """Return the multiply-adds of one window through every level's MLP (the linear layers)."""
    return sum(m.in_features * m.out_features for m in disc.modules() if isinstance(m, torch.nn.Linear))


def motion_discriminator(config: TempoConfig) -> Discriminator:
    """A fresh discriminator of ``config`` for the benchmark's motion at 30 Hz."""
    return build_discriminator(config, [load_motion(MOTION)], 30.0)


def time_env_step(steps: int) -> float:
    """Return the mean microseconds of one bare env step under random actions (resets excluded)."""
    env = CMUHumanoidEnv(MOTION)
    env.reset(seed=0)
    env.action_space.seed(0)
    actions = [env.action_space.sample() for _ in range(steps)]
    total = 0.0
    for action in actions:
        start = time.perf_counter()
        _, _, terminated, truncated, _ = env.step(action)
        total += time.perf_counter() - start
        if terminated or truncated:
            env.reset()
    return 1e6 * total / steps


def time_scoring(config: TempoConfig, batch: int, repeats: int, device: str = "cpu", dtype: str = "auto") -> float:
    """Return microseconds per sample of ``Discriminator.score`` at ``batch`` windows per call (numpy in, numpy out).

    ``dtype`` as :meth:`Discriminator.score` (default: the library's ``"auto"``).
    """
    disc = motion_discriminator(config).to(device).eval()
    rng = np.random.default_rng(0)
    windows = rng.normal(size=(batch, disc.max_window, 125)).astype(np.float32)
    windows[..., 3] = 1.0  # a valid root quaternion
    disc.score(windows, batch_size=batch, dtype=dtype)  # warm up
    start = time.perf_counter()
    for _ in range(repeats):
        disc.score(windows, batch_size=batch, dtype=dtype)
    return 1e6 * (time.perf_counter() - start) / (repeats * batch)


def replay_bytes_per_frame(window: int) -> float:
    """Return ``PolicyReplayBuffer.bytes_per_frame`` at the paper's capacity for ``window``."""
    return PolicyReplayBuffer(capacity=CONFIGS["run4"].replay_capacity, max_window=window).bytes_per_frame


def run(quick: bool, steps: int | None, repeats: int | None, device: str = "cpu", threads: int = 1) -> dict[str, Any]:
    torch.set_num_threads(threads)  # default 1: a shared machine, one thread for every variant alike
    steps = steps or (384 if quick else 4096)
    n_steps = 128 if quick else 1024
    repeats = repeats or (1 if quick else 2)
    if steps % n_steps:
        raise ValueError(f"--steps: expected a multiple of n_steps={n_steps}, got {steps}")
    training: dict[str, list[dict[str, Any]]] = {variant: [] for variant in VARIANTS}
    precision: dict[str, float] = {}
    rollout_scoring: dict[str, float] = {}
    for repeat in range(repeats):
        order = VARIANTS if repeat % 2 == 0 else VARIANTS[::-1]  # alternate so drift hits all alike
        for variant in order:
            result, callback = time_training(variant, steps, n_steps, seed=repeat, device=device)
            training[variant].append(result)
            if variant == "tempo_batched" and repeat == 0:
                precision = bfloat16_error(callback)
                rollout_scoring = {
                    "tempo_w30_rollout_us": time_rollout_scoring(callback, callback.score_dtype),
                    "tempo_w30_rollout_float32_us": time_rollout_scoring(callback, "float32"),
                }
    best = {variant: max(runs, key=lambda r: r["steps_per_s"]) for variant, runs in training.items()}

    env_step_us = time_env_step(300 if quick else 2000)
    score_repeats = 20 if quick else 200
    batched_repeats = 1 if quick else score_repeats // 20
    batch = 256 if quick else 1024  # windows per batched scoring call
    default_dtype = resolve_score_dtype(CONFIGS["run4"].score_dtype, device)
    run4 = CONFIGS["run4"]
    scoring = {
        **rollout_scoring,
        # batch 1 is the per-step path with one env (float32, one call per step)
        "tempo_w30_batch1_us": time_scoring(run4, 1, score_repeats * 5, dtype="float32"),
        "tempo_w30_batched_us": time_scoring(run4, batch, batched_repeats, device),
        "tempo_w30_batched_float32_us": time_scoring(run4, batch, batched_repeats, device, "float32"),
        "tempo_w30_batched_bf16_us": time_scoring(run4, batch, batched_repeats, device, "bfloat16"),
        "tempo_w60_batched_us": time_scoring(CONFIGS["run3"], batch, batched_repeats, device),
        "tempo_w60_batched_float32_us": time_scoring(CONFIGS["run3"], batch, batched_repeats, device, "float32"),
        "amp_batch1_us": time_scoring(CONFIGS["run0"], 1, score_repeats * 5, dtype="float32"),
        "amp_batched_us": time_scoring(CONFIGS["run0"], batch, batched_repeats, device),
    }
    # The least float32 can take on this core: the MLPs' multiply-adds at the rate of a large
    # matrix product (features, normalisation and the small output layers come on top).
    macs = multiply_adds_per_window(motion_discriminator(run4))
    matmul_rate = float32_matmul_rate()
    float32_floor = {"multiply_adds_per_window": macs, "gemm_macs_per_s": matmul_rate, "us": 1e6 * macs / matmul_rate}
    # At rollout end nothing else runs (background updates are joined first, the envs wait),
    # so the batched scoring may use every core, as torch does by default; the targets keep
    # the stricter one-thread figures.
    torch.set_num_threads(os.cpu_count() or 1)
    scoring["tempo_w30_batched_all_cores_us"] = time_scoring(run4, batch, batched_repeats, device)
    scoring["tempo_w30_batched_float32_all_cores_us"] = time_scoring(run4, batch, batched_repeats, device, "float32")
    torch.set_num_threads(threads)
    bytes_per_frame = {"w30": replay_bytes_per_frame(30), "w60": replay_bytes_per_frame(60)}

    def speed(variant: str, over: str) -> float:
        return best[variant]["steps_per_s"] / best[over]["steps_per_s"]

    ratios = {
        "tempo_batched_over_amp": speed("tempo_batched", "amp"),
        "tempo_batched_float32_over_amp_float32": speed("tempo_batched_float32", "amp_float32"),
        "tempo_batched_over_tempo_batched_float32": speed("tempo_batched", "tempo_batched_float32"),
        "tempo_per_step_over_amp": speed("tempo_per_step", "amp"),
        "amp_over_bare": speed("amp", "bare"),
        "tempo_batched_over_bare": speed("tempo_batched", "bare"),
        "rollout_score_over_env_step": scoring["tempo_w30_rollout_us"] / env_step_us,
        "rollout_float32_score_over_env_step": scoring["tempo_w30_rollout_float32_us"] / env_step_us,
        "batched_score_over_env_step": scoring["tempo_w30_batched_us"] / env_step_us,
        "batched_float32_score_over_env_step": scoring["tempo_w30_batched_float32_us"] / env_step_us,
        "batched_bf16_score_over_env_step": scoring["tempo_w30_batched_bf16_us"] / env_step_us,
        "float32_floor_over_env_step": float32_floor["us"] / env_step_us,
        "batched_score_all_cores_over_env_step": scoring["tempo_w30_batched_all_cores_us"] / env_step_us,
        "batched_float32_score_all_cores_over_env_step": scoring["tempo_w30_batched_float32_all_cores_us"] / env_step_us,
        "batch1_score_over_env_step": scoring["tempo_w30_batch1_us"] / env_step_us,
        "bytes_per_frame_w60_over_w30": bytes_per_frame["w60"] / bytes_per_frame["w30"],
    }

    def target(key: str, op: str, value: float) -> list[Any]:
        ok = {">=": ratios[key] >= value, "<=": ratios[key] <= value, "==": abs(ratios[key] - value) < 1e-9}[op]
        return [op, value, ok]

    targets = {
        "tempo_batched_over_amp": target("tempo_batched_over_amp", ">=", TARGET_BATCHED_OVER_AMP),
        "rollout_score_over_env_step": target("rollout_score_over_env_step", "<=", TARGET_SCORE_OVER_STEP),
        "batched_score_over_env_step": target("batched_score_over_env_step", "<=", TARGET_SCORE_OVER_STEP),
        "bytes_per_frame_w60_over_w30": target("bytes_per_frame_w60_over_w30", "==", TARGET_BYTES_RATIO),
    }
    return {
        "benchmark": "throughput",
        "motion": MOTION,
        "quick": quick,
        "settings": {
            "timesteps_per_variant": steps,
            "n_steps": n_steps,
            "repeats": repeats,
            "scoring_batch": batch,
            "ppo": PAPER_PPO.ppo_kwargs(),
            "disc_hidden_sizes": list(run4.hidden_sizes),
            "disc_updates_per_rollout": run4.disc_updates,
            "default_score_dtype": f"{run4.score_dtype} -> {default_dtype}",
            "torch_threads": torch.get_num_threads(),
            "discriminator_device": device,
            "gpu": torch.cuda.get_device_name(0) if device.startswith("cuda") else None,
            "cpu_count": os.cpu_count(),
            "python": platform.python_version(),
        },
        "training_steps_per_s": {variant: best[variant]["steps_per_s"] for variant in VARIANTS},
        "training_runs": training,
        "env_step_us": env_step_us,
        "scoring_us_per_sample": scoring,
        "float32_floor": float32_floor,
        "bfloat16_error": precision,
        "replay_bytes_per_frame": bytes_per_frame,
        "ratios": ratios,
        "targets": targets,
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--json", action="store_true", help="print the results as JSON")
    parser.add_argument("--quick", action="store_true", help="a short run (for tests)")
    parser.add_argument("--steps", type=int, default=None, help="timesteps per variant (a multiple of n_steps)")
    parser.add_argument("--repeats", type=int, default=None, help="runs per variant (the best is reported)")
    parser.add_argument("--device", default="cpu", help="torch device of the trained discriminator (e.g. cuda)")
    parser.add_argument("--threads", type=int, default=1, help="torch CPU threads")
    args = parser.parse_args(argv)
    results = run(args.quick, args.steps, args.repeats, args.device, args.threads)
    if args.json:
        print(json.dumps(results, indent=2))
    else:
        for variant, value in results["training_steps_per_s"].items():
            print(f"{variant:>16}: {value:8.1f} env steps/s")
        print(f"{'env step':>16}: {results['env_step_us']:8.1f} us")
        for key, value in results["scoring_us_per_sample"].items():
            print(f"{key:>24}: {value:8.2f} us/sample")
        print(f"{'float32 floor':>24}: {results['float32_floor']['us']:8.2f} us/sample")
        for key, value in results["bfloat16_error"].items():
            print(f"{'bf16 ' + key:>30}: {value:.3g}")
        for key, value in results["ratios"].items():
            print(f"{key:>30}: {value:.3f}")
        for key, (op, target, ok) in results["targets"].items():
            print(f"target {key} {op} {target}: {'met' if ok else 'MISSED'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
