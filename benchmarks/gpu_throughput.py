"""Samples at GPU scale: steps/s of CMUHumanoidWarpVecEnv alone and of whole PPO + Tempo-Match
training on it, at several batch sizes, with the CPU env in the same run for the ratio (#11).

For each ``--envs`` count ``n`` (default 256 1024 4096 8192):

* ``env_steps_per_s``: ``n * steps / s`` of ``CMUHumanoidWarpVecEnv.step`` with fixed actions
  (after a warm-up that compiles the kernels and captures the CUDA graph);
* ``train_steps_per_s``: env steps per second of ``TempoPPO.learn`` with a ``TempoCallback`` on a
  ``TempoWarpRecorder`` (collection, rollout relabelling, PPO and discriminator updates), policy
  and discriminator on the torch device of the env, timed over the rollouts after the first.
  The callback takes its device path there (``rollout_recorder``: ``DeviceRolloutRecorder``:
  the recorder's batches, scoring and the replay buffer on the device, no ``tempo/*`` infos).

The CPU rows run ``CMUHumanoidEnv`` + ``TempoRewardWrapper`` in SB3's ``DummyVecEnv`` (1 env) and
``SubprocVecEnv`` (2 envs), the same two measures with ``--cpu-steps`` per rollout, everything
on the CPU. PPO: ``n_epochs=2``, 4 minibatches per rollout, 256x256 policy nets, in every row.
``ratio_train`` = best warp ``train_steps_per_s`` / best CPU ``train_steps_per_s``.

Targets (one H100): >= 100k env steps/s alone at 4096 envs, >= 30k steps/s training, >= 50x the CPU
env's training steps/s.

Usage (a GPU): ``python benchmarks/gpu_throughput.py --json --out benchmarks/results/gpu_throughput.json``
Smoke test (a CPU, no GPU): ``python benchmarks/gpu_throughput.py --device cpu --envs 2 4 --steps 4 --json``
(``tests/envs/test_warp_env.py`` adds ``--warmup 1 --cpu-steps 16 --rollouts 2 --disc-hidden 16``). Small rollouts are
dominated by the discriminator's updates, so only the GPU defaults give meaningful training figures.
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
from stable_baselines3.common.callbacks import BaseCallback, CallbackList

TARGETS = {"env_steps_per_s_at_4096": 100_000, "train_steps_per_s": 30_000, "ratio_train": 50}


class RolloutClock(BaseCallback):
    """Records ``(time, num_timesteps)`` at every rollout start and at the end of training."""

    def __init__(self) -> None:
        super().__init__()
        self.marks: list[tuple[float, int]] = []

    def _on_rollout_start(self) -> None:
        self.marks.append((time.perf_counter(), self.num_timesteps))

    def _on_step(self) -> bool:
        return True

    def _on_training_end(self) -> None:
        self.marks.append((time.perf_counter(), self.num_timesteps))


def steps_per_s_after_first_rollout(marks: list[tuple[float, int]]) -> float:
    """Env steps per second from the second rollout start to the end of training."""
    (t0, s0), (t1, s1) = marks[1], marks[-1]
    return (s1 - s0) / max(t1 - t0, 1e-9)


def train(env: Any, n_envs: int, n_steps: int, rollouts: int, device: str) -> tuple[float, str]:
    """Run TempoPPO + TempoCallback for ``rollouts`` rollouts; return the training steps/s after
    the first and the callback's rollout recorder (its path: device or info dicts)."""
    from sb3_tempo.ppo import TempoPPO
    from sb3_tempo.training import TempoCallback

    batch = n_envs * n_steps
    tempo = TempoCallback(env, device=device, seed=0)
    clock = RolloutClock()
    model = TempoPPO(
        "MlpPolicy", env, n_steps=n_steps, batch_size=max(batch // 4, 1), n_epochs=2, seed=0, device=device,
        policy_kwargs=dict(net_arch=[256, 256]),
    )  # fmt: skip
    model.learn(batch * rollouts, callback=CallbackList([tempo, clock]))
    return steps_per_s_after_first_rollout(clock.marks), type(tempo.recorder).__name__


def warp_rows(args: argparse.Namespace) -> list[dict[str, Any]]:
    """Time the warp env alone and the whole training at each ``--envs`` count."""
    import torch

    from sb3_tempo.envs import CMUHumanoidWarpVecEnv, TempoWarpRecorder

    rows = []
    for n_envs in args.envs:
        start = time.perf_counter()
        venv = CMUHumanoidWarpVecEnv(args.motion, n_envs=n_envs, device=args.device, seed=0, infos="minimal")
        venv.reset()
        actions = np.random.default_rng(0).uniform(-0.3, 0.3, size=(n_envs, venv.action_space.shape[0])).astype(np.float32)
        for _ in range(args.warmup):
            venv.step(actions)
        ready_s = time.perf_counter() - start
        if venv.torch_device.type == "cuda":
            torch.cuda.synchronize(venv.torch_device)
        start = time.perf_counter()
        for _ in range(args.steps):
            venv.step(actions)
        env_s = time.perf_counter() - start
        recorder = TempoWarpRecorder(venv, args.tempo_config)
        train_rate, path = train(recorder, n_envs, args.steps, args.rollouts, str(venv.torch_device))
        rows.append(
            {
                "n_envs": n_envs,
                "env_steps_per_s": n_envs * args.steps / env_s,
                "train_steps_per_s": train_rate,
                "rollout_recorder": path,
                "build_and_warmup_s": ready_s,
            }
        )
        venv.close()
        print(f"warp n_envs={n_envs}: env {rows[-1]['env_steps_per_s']:.0f} steps/s, train {train_rate:.0f} steps/s", file=sys.stderr)
    return rows


def cpu_rows(args: argparse.Namespace) -> list[dict[str, Any]]:
    """Time CMUHumanoidEnv (+ TempoRewardWrapper) in DummyVecEnv (1 env) and SubprocVecEnv (2 envs)."""
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv

    from sb3_tempo.envs import CMUHumanoidEnv
    from sb3_tempo.wrapper import TempoRewardWrapper

    rows = []
    for cls, n_envs in ((DummyVecEnv, 1), (SubprocVecEnv, 2)):
        kwargs = dict(start_method="forkserver") if cls is SubprocVecEnv else {}
        venv = make_vec_env(
            CMUHumanoidEnv, n_envs=n_envs, seed=0, env_kwargs=dict(motion=args.motion), wrapper_class=TempoRewardWrapper,
            wrapper_kwargs=dict(config=args.tempo_config), vec_env_cls=cls, vec_env_kwargs=kwargs,
        )  # fmt: skip
        venv.reset()
        actions = np.random.default_rng(0).uniform(-0.3, 0.3, size=(n_envs, venv.action_space.shape[0])).astype(np.float32)
        steps = args.cpu_steps
        start = time.perf_counter()
        for _ in range(steps):
            venv.step(actions)
        env_rate = n_envs * steps / (time.perf_counter() - start)
        train_rate, path = train(venv, n_envs, steps, args.rollouts, "cpu")
        venv.close()
        rows.append({"vec_env": cls.__name__, "n_envs": n_envs, "env_steps_per_s": env_rate, "train_steps_per_s": train_rate,
                     "rollout_recorder": path})  # fmt: skip
        print(f"cpu {cls.__name__}({n_envs}): env {env_rate:.0f} steps/s, train {train_rate:.0f} steps/s", file=sys.stderr)
    return rows


def machine(device: str) -> dict[str, Any]:
    """What ran the benchmark."""
    import mujoco
    import mujoco_warp
    import torch
    import warp as wp

    info: dict[str, Any] = {
        "device": device,
        "python": platform.python_version(),
        "mujoco": mujoco.__version__,
        "mujoco_warp": mujoco_warp.__version__,
        "warp": wp.config.version,
        "torch": torch.__version__,
        "cpu_count": os.cpu_count(),
        "load_average": os.getloadavg() if hasattr(os, "getloadavg") else None,
    }
    if str(device).startswith("cuda"):
        info["gpu"] = torch.cuda.get_device_name(torch.device(device))
    return info


def main(argv: list[str] | None = None) -> dict[str, Any]:
    """Run the benchmark; print a summary (stderr) and the JSON (``--json``, stdout)."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--device", default=None, help="warp/torch device (default: cuda:0 where there is a GPU, else cpu)")
    parser.add_argument("--envs", type=int, nargs="+", default=[256, 1024, 4096, 8192], help="world counts to time")
    parser.add_argument("--steps", type=int, default=100, help="timed control steps per count (also PPO's n_steps)")
    parser.add_argument("--rollouts", type=int, default=3, help="PPO rollouts per training run (the first is not timed)")
    parser.add_argument("--warmup", type=int, default=3, help="untimed control steps before timing the env")
    parser.add_argument("--cpu-steps", type=int, default=512, help="timed control steps (and PPO's n_steps) of the CPU rows")
    parser.add_argument("--motion", default="run", help="packaged clip name or .npz path")
    parser.add_argument("--config", default="run4", help="Tempo-Match configuration")
    parser.add_argument("--disc-hidden", type=int, nargs="+", default=None,
                        help="discriminator hidden sizes for smoke runs (default: the configuration's 1024 1024)")
    parser.add_argument("--no-cpu", action="store_true", help="skip the CPU env rows")
    parser.add_argument("--json", action="store_true", help="print the results as JSON on stdout")
    parser.add_argument("--out", default=None, help="also write the JSON to this file")
    args = parser.parse_args(argv)
    if args.rollouts < 2:
        parser.error("--rollouts: at least 2 (the first rollout is not timed)")
    from sb3_tempo.configs import get_config

    try:  # --config's TempoConfig, with --disc-hidden's layer sizes where given (checked by TempoConfig)
        config = get_config(args.config)
        args.tempo_config = config.replace(hidden_sizes=tuple(args.disc_hidden)) if args.disc_hidden else config
    except ValueError as exc:
        parser.error(f"--config/--disc-hidden: {exc}")

    import warp as wp

    wp.config.log_level = wp.LOG_WARNING  # keep stdout for the JSON
    from sb3_tempo.envs.warp_humanoid import default_device

    args.device = args.device or default_device()
    results: dict[str, Any] = {
        "command": " ".join([os.path.basename(sys.executable), *sys.argv]),
        "machine": machine(args.device),
        "settings": {k: getattr(args, k) for k in ("steps", "rollouts", "warmup", "cpu_steps", "motion", "config", "disc_hidden")},
        "targets": TARGETS,
        "warp": warp_rows(args),
        "cpu": [] if args.no_cpu else cpu_rows(args),
    }
    best_warp = max(row["train_steps_per_s"] for row in results["warp"])
    if results["cpu"]:
        results["ratio_train"] = best_warp / max(row["train_steps_per_s"] for row in results["cpu"])
    if args.out:
        with open(args.out, "w") as fh:
            json.dump(results, fh, indent=2)
    if args.json:
        print(json.dumps(results, indent=2))
    return results


if __name__ == "__main__":
    main()
