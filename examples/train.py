"""Train PPO under Tempo-Match with one of the package's configurations: a plain SB3 program.

The CMU humanoid env (``gym.make``), wrapped with ``TempoRewardWrapper`` (the style reward
replaces the env's reward), trained by ``TempoPPO`` with the paper's PPO settings
(``sb3_tempo.PAPER_PPO``: actor lr 2e-4, critic lr 1e-3, batch 32, clip 0.2) while
``TempoCallback`` trains the discriminator; then ``model.zip`` and ``tempo.pt`` are saved.

    python examples/train.py --config run4 --motion run --steps 10000 --logdir runs/tb
    tensorboard --logdir runs/tb                      # tempo/reward_mean, tempo/pose_error, ...
    sb3-tempo render --model runs/run4-run-seed0/model.zip -o run4.gif

``examples/run0_baseline_amp.py`` ... ``run4_adaptive.py`` are this script with ``--config`` set.
"""

from __future__ import annotations

import argparse
import importlib.util
from pathlib import Path
from typing import Any

import gymnasium as gym
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv

from sb3_tempo import PAPER_PPO, TempoCallback, TempoPPO, TempoRewardWrapper, get_config
from sb3_tempo.configs import ALL_CONFIGS
from sb3_tempo.envs import ENV_IDS


def parse_args(argv: list[str] | None = None, config: str | None = None, description: str | None = None) -> argparse.Namespace:
    """Parse the flags; ``args.out`` becomes a Path and ``args.progress_bar`` a bool.

    :param argv: the arguments (default: ``sys.argv[1:]``).
    :param config: fixes the configuration (the per-run scripts); ``None`` takes ``--config``.
    :param description: the help text's first line.
    """
    parser = argparse.ArgumentParser(description=(description or __doc__).splitlines()[0])
    if config is None:
        parser.add_argument("--config", choices=list(ALL_CONFIGS), default="run4", help="configuration (default: run4)")
    parser.add_argument("--motion", choices=sorted(ENV_IDS), default="run", help="reference motion (default: run)")
    parser.add_argument("--steps", type=int, default=PAPER_PPO.total_timesteps, help="environment steps (the paper: 10,000)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--n-envs", type=int, default=1, help="parallel envs (make_vec_env when > 1)")
    parser.add_argument("--subproc", action="store_true", help="one process per env (with --n-envs > 1)")
    parser.add_argument("--n-steps", type=int, default=2048, help="PPO rollout length per env")
    parser.add_argument("--logdir", default=None, help="TensorBoard folder (default: none)")
    parser.add_argument("--out", default=None, help="output folder (default: runs/CONFIG-MOTION-seedSEED)")
    parser.add_argument("--disc-hidden", type=int, nargs="+", default=None, help="discriminator hidden sizes (default: 1024 1024)")
    parser.add_argument("--no-progress-bar", action="store_true")
    args = parser.parse_args(argv)
    if config is not None:
        args.config = config
    args.out = Path(args.out or f"runs/{args.config}-{args.motion}-seed{args.seed}")
    args.progress_bar = not args.no_progress_bar and progress_bar_available()
    return args


def progress_bar_available() -> bool:
    """SB3's progress bar needs both tqdm and rich (``pip install sb3-tempo[progress]``)."""
    missing = [name for name in ("tqdm", "rich") if importlib.util.find_spec(name) is None]
    if missing:
        print(f"(no progress bar: pip install {' '.join(missing)})")
    return not missing


def train(args: argparse.Namespace) -> Path:
    """Train ``args.config`` on ``args.motion`` and save ``model.zip`` and ``tempo.pt`` to ``args.out``."""
    config = get_config(args.config)
    if args.disc_hidden:
        config = config.replace(hidden_sizes=tuple(args.disc_hidden))
    env: Any
    if args.n_envs == 1:
        # Monitor inside the wrapper: rollout/ep_rew_mean shows the env's own reward, as with make_vec_env.
        env = TempoRewardWrapper(Monitor(gym.make(ENV_IDS[args.motion])), config)
    else:
        vec_env_cls = SubprocVecEnv if args.subproc else DummyVecEnv
        env = make_vec_env(
            ENV_IDS[args.motion], n_envs=args.n_envs, seed=args.seed, vec_env_cls=vec_env_cls,
            wrapper_class=TempoRewardWrapper, wrapper_kwargs=dict(config=config),
        )  # fmt: skip
    model = TempoPPO(
        "MlpPolicy", env, n_steps=args.n_steps, seed=args.seed, tensorboard_log=args.logdir, verbose=1, **PAPER_PPO.ppo_kwargs()
    )
    callback = TempoCallback(env, seed=args.seed)  # trains the discriminator after each rollout
    model.learn(args.steps, callback=callback, tb_log_name=f"{args.config}-{args.motion}", progress_bar=args.progress_bar)
    args.out.mkdir(parents=True, exist_ok=True)
    model.save(args.out / "model.zip")
    callback.save(args.out / "tempo.pt")
    print(f"saved {args.out / 'model.zip'} and {args.out / 'tempo.pt'}")
    env.close()
    return args.out


def main(argv: list[str] | None = None, config: str | None = None, description: str | None = None) -> Path:
    """Parse ``argv`` and train (see :func:`parse_args`)."""
    return train(parse_args(argv, config, description))


if __name__ == "__main__":
    main()
