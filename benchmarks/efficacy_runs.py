"""Learning runs for issue #16: does a setting teach the CMU humanoid to stay up?

Trains one setting (``tracking``: a dense pose-tracking reward; ``tempo``: Tempo-Match run4;
``amp``: baseline AMP run0; both with gradient penalty 5 and the -log(1 - D) reward) with the
yardstick's PPO settings (facts.md: 2 envs, n_steps 1024, batch 512, 5 epochs, lr 3e-4,
gamma 0.95, lambda 0.95, log_std_init -1, net [512, 256], VecNormalize) on one core, and
evaluates every ``--eval-every`` steps on 10 fixed seeds with deterministic actions. The JSON
curve ``results/efficacy/runs/<name>-seed<k>.json`` is rewritten after every evaluation.

    OMP_NUM_THREADS=1 taskset -c 1 python benchmarks/efficacy_runs.py tracking --servo-scale 5 \\
        --steps 200000 --max-wall 900 --name tracking-kp5
"""

from __future__ import annotations

import argparse
import json
import math
import time
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch
from stable_baselines3 import PPO
from stable_baselines3.common.callbacks import BaseCallback, CallbackList
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

from efficacy import TrackingReward  # the yardstick, one definition (this script runs from benchmarks/)
from sb3_tempo import TempoCallback, TempoRewardWrapper
from sb3_tempo.configs import get_config
from sb3_tempo.envs import CMUHumanoidEnv

RUNS = Path(__file__).resolve().parent / "results" / "efficacy" / "runs"
EVAL_SEEDS = tuple(range(10_000, 10_010))


def env_kwargs(args: argparse.Namespace) -> dict[str, Any]:
    """CMUHumanoidEnv arguments of this run (servo options and the alive pay)."""
    kwargs: dict[str, Any] = dict(motion=args.motion, servo_stiffness_scale=args.servo_scale)
    if args.damping_ratio is not None:
        kwargs["servo_damping_ratio"] = args.damping_ratio
    if args.alive is not None:  # native reward = alive bonus only (the velocity term vanishes)
        kwargs.update(alive_bonus=args.alive, velocity_scale=1e-6)
    return kwargs


def tempo_config(args: argparse.Namespace):
    """The TempoConfig of a ``tempo``/``amp`` run: grad penalty 5, neg_log, plus overrides."""
    base = "run4" if args.setting == "tempo" else "run0"
    overrides: dict[str, Any] = dict(grad_penalty=5.0, reward_transform="neg_log")
    overrides.update(json.loads(args.overrides))
    if args.alive is not None:
        overrides["task_weight"] = 1.0
    return get_config(base).replace(**overrides)


def make_venv(args: argparse.Namespace, seed: int) -> VecNormalize:
    """Two training envs on one core, normalised as the yardstick was."""

    def factory(rank: int):
        def make() -> gym.Env:
            env: gym.Env = CMUHumanoidEnv(**env_kwargs(args))
            env = TrackingReward(env) if args.setting == "tracking" else TempoRewardWrapper(env, config=tempo_config(args))
            env = Monitor(env)
            env.reset(seed=seed * 1000 + rank)
            return env

        return make

    venv = DummyVecEnv([factory(rank) for rank in range(args.n_envs)])
    venv.seed(seed * 1000)
    return VecNormalize(venv, norm_obs=True, norm_reward=args.setting == "tracking", gamma=args.gamma)


class Evaluator(BaseCallback):
    """Evaluate every ``every`` steps (and at 0 and the end); stop at the step budget or wall cap."""

    def __init__(self, args: argparse.Namespace, out: Path, tempo: TempoCallback | None) -> None:
        super().__init__()
        self.args, self.out, self.tempo = args, out, tempo
        self.env = CMUHumanoidEnv(**env_kwargs(args))
        self.start = time.perf_counter()
        self.eval_time = 0.0
        self.next_eval = 0
        self.curve: list[dict[str, float]] = []
        self.rollout_rewards: list[float] = []  # mean per-step reward PPO trained on, each rollout

    def _on_rollout_end(self) -> None:
        # Runs after TempoCallback's own rollout end, which has written the style rewards in.
        if self.tempo is not None:
            self.rollout_rewards.append(float(np.mean(self.model.rollout_buffer.rewards)))

    def _on_training_start(self) -> None:
        self.evaluate()

    def _on_step(self) -> bool:
        if self.num_timesteps >= self.next_eval:
            self.evaluate()
        return time.perf_counter() - self.start < self.args.max_wall

    def _on_training_end(self) -> None:
        if not self.curve or self.curve[-1]["step"] != self.num_timesteps:
            self.evaluate()

    def evaluate(self) -> None:
        """Deterministic episodes on the fixed seeds; append the point and rewrite the JSON."""
        t0 = time.perf_counter()
        venv: VecNormalize = self.model.get_env()
        lengths, early, whole = [], [], []
        for seed in EVAL_SEEDS:
            obs, _ = self.env.reset(seed=seed)
            errors = []
            while True:
                action, _ = self.model.predict(venv.normalize_obs(obs[None]), deterministic=True)
                obs, _, terminated, truncated, info = self.env.step(action[0])
                errors.append(info["pose_error"])
                if terminated or truncated:
                    break
            lengths.append(len(errors) * self.env.control_dt)
            early.append(float(np.mean(errors[: round(self.env.control_freq)])))
            whole.append(float(np.mean(errors)))
        point: dict[str, float] = {
            "step": int(self.num_timesteps),
            "ep_len_mean_s": float(np.mean(lengths)),
            "ep_len_max_s": float(np.max(lengths)),
            "pose_error_1s": float(np.mean(early)),
            "pose_error_episode": float(np.mean(whole)),
            "wall_s": time.perf_counter() - self.start,
        }
        episodes = list(self.model.ep_info_buffer or [])  # the last 100 training episodes (stochastic)
        if episodes:
            point["train_ep_len_mean_s"] = float(np.mean([e["l"] for e in episodes])) * self.env.control_dt
        if self.rollout_rewards:
            point["style_reward_mean"] = float(np.mean(self.rollout_rewards))
            self.rollout_rewards = []
        if self.tempo is not None and self.tempo.history:
            recent = [row for row in self.tempo.history if row["step"] > self.num_timesteps - self.args.eval_every]
            for key in ("tempo/reward_mean", "tempo/d_policy", "tempo/d_ref", "tempo/disc_loss"):
                values = [row[key] for row in recent if key in row and math.isfinite(row[key])]
                point[key.split("/")[1]] = float(np.mean(values)) if values else float("nan")
        std = getattr(self.model.policy, "log_std", None)
        if std is not None:
            point["action_std"] = float(torch.exp(std.detach()).mean())
        self.curve.append(point)
        self.eval_time += time.perf_counter() - t0
        self.next_eval = (self.num_timesteps // self.args.eval_every + 1) * self.args.eval_every
        self.write()
        print(json.dumps(point), flush=True)

    def write(self) -> None:
        train_s = time.perf_counter() - self.start - self.eval_time
        result = {
            "name": self.args.name,
            "setting": self.args.setting,
            "seed": self.args.seed,
            "args": vars(self.args),
            "env_kwargs": env_kwargs(self.args),
            "eval_seeds": list(EVAL_SEEDS),
            "steps": int(self.num_timesteps),
            "wall_s": time.perf_counter() - self.start,
            "train_steps_per_s": self.num_timesteps / train_s if train_s > 0 else float("nan"),
            "curve": self.curve,
        }
        self.out.parent.mkdir(parents=True, exist_ok=True)
        tmp = self.out.with_suffix(".tmp")
        tmp.write_text(json.dumps(result, indent=1) + "\n")
        tmp.replace(self.out)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("setting", choices=("tracking", "tempo", "amp"))
    parser.add_argument("--name", required=True, help="the run's label (JSON file name)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--steps", type=int, default=200_000)
    parser.add_argument("--max-wall", type=float, default=900.0, help="wall-clock cap in seconds")
    parser.add_argument("--eval-every", type=int, default=25_000)
    parser.add_argument("--motion", default="walk")
    parser.add_argument("--servo-scale", type=float, default=1.0, help="CMUHumanoidEnv servo_stiffness_scale")
    parser.add_argument("--damping-ratio", type=float, default=None, help="CMUHumanoidEnv servo_damping_ratio")
    parser.add_argument("--alive", type=float, default=None, help="tempo/amp: pay this much per step alive")
    parser.add_argument("--overrides", default="{}", help='TempoConfig overrides as JSON, e.g. {"style_weight": 2}')
    parser.add_argument("--log-std-init", type=float, default=-1.0)
    parser.add_argument("--n-envs", type=int, default=2)
    parser.add_argument("--gamma", type=float, default=0.95)
    args = parser.parse_args()

    torch.set_num_threads(1)
    venv = make_venv(args, args.seed)
    model = PPO(
        "MlpPolicy", venv, n_steps=1024, batch_size=512, n_epochs=5, learning_rate=3e-4, gamma=args.gamma,
        gae_lambda=0.95, policy_kwargs=dict(log_std_init=args.log_std_init, net_arch=[512, 256]),
        seed=args.seed, device="cpu", verbose=0,
    )  # fmt: skip
    tempo = TempoCallback(venv, seed=args.seed) if args.setting != "tracking" else None
    evaluator = Evaluator(args, RUNS / f"{args.name}-seed{args.seed}.json", tempo)
    callbacks = CallbackList([c for c in (tempo, evaluator) if c is not None])
    model.learn(args.steps, callback=callbacks)
    print(f"done: {evaluator.num_timesteps} steps, {time.perf_counter() - evaluator.start:.0f} s", flush=True)


if __name__ == "__main__":
    main()
