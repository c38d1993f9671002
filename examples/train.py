"""Train PPO under Tempo-Match with one of the package's configurations: a plain SB3 program.

The CMU humanoid env (``gym.make``), wrapped with ``TempoRewardWrapper`` (the style reward
replaces the env's reward), trained by ``TempoPPO`` with a recipe's PPO settings (``--recipe
paper``, the default: ``sb3_tempo.recipes.PAPER``, actor lr 2e-4, critic lr 1e-3, batch 32,
clip 0.2, n_steps 2048; ``--recipe practical``: batch 512, 16 envs batched in one
``CMUHumanoidVecEnv``, VecNormalize, ...) or, with
``--recipe sac``, by SB3's SAC with the recipe's settings (rl-zoo3's Humanoid settings, the
style reward scored each step before SAC stores it; torch threads as many as the free cores)
while
``TempoCallback`` trains the discriminator; then ``sb3_tempo.save_run`` writes the run folder
(``model.zip``, ``tempo.pt``, ``vecnormalize.pkl`` when normalising, ``run.json``).

    python examples/train.py --config run4 --motion run --steps 10000 --logdir runs/tb
    tensorboard --logdir runs/tb                      # tempo/ep_style_reward_mean, tempo/reward_mean, ...
    sb3-tempo evaluate --model runs/run4-run-seed0
    sb3-tempo render --model runs/run4-run-seed0 -o run4.gif

``examples/run0_baseline_amp.py`` ... ``run4_adaptive.py`` are this script with ``--config`` set.
"""

from __future__ import annotations

import argparse
import importlib.util
from pathlib import Path
from typing import Any

import gymnasium as gym
import torch
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.vec_env import SubprocVecEnv

from sb3_tempo import PAPER_PPO, TempoCallback, TempoPPO, TempoRewardWrapper, save_run
from sb3_tempo.configs import ALL_CONFIGS
from sb3_tempo.envs import ENV_IDS
from sb3_tempo.recipe_env import make_recipe_vec_env
from sb3_tempo.recipes import RECIPES, free_cores, get_recipe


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
    parser.add_argument("--recipe", choices=sorted(RECIPES), default="paper", help="algorithm/discriminator preset: paper, practical (PPO), sac, tqc, crossq (off-policy) (default: paper)")
    parser.add_argument("--steps", type=int, default=PAPER_PPO.total_timesteps, help="environment steps (the paper: 10,000)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--n-envs", type=int, default=None, help="parallel envs (default: the recipe's, 1 paper / 16 practical)")
    parser.add_argument("--subproc", action="store_true", help="one process per wrapped env (with --n-envs > 1) instead of the recipe's VecEnv")
    parser.add_argument("--n-steps", type=int, default=None, help="PPO rollout length per env (default: the recipe's, 2048 paper / 128 practical)")
    parser.add_argument("--learning-starts", type=int, default=None, help="off-policy: steps before SAC's first update (default: the recipe's, 10,000)")
    parser.add_argument("--logdir", default=None, help="TensorBoard folder (default: none)")
    parser.add_argument("--out", default=None, help="output folder (default: runs/CONFIG-MOTION-seedSEED)")
    parser.add_argument("--disc-hidden", type=int, nargs="+", default=None, help="discriminator hidden sizes (default: 1024 1024)")
    parser.add_argument("--no-progress-bar", action="store_true")
    args = parser.parse_args(argv)
    if config is not None:
        args.config = config
    recipe = get_recipe(args.recipe)
    settings = recipe.algorithm  # PPOSettings or OffPolicySettings
    args.n_envs = args.n_envs or settings.n_envs
    args.n_steps = args.n_steps or getattr(settings, "n_steps", None)
    args.subproc = args.subproc or settings.vec_env_class(args.n_envs) is SubprocVecEnv  # the recipe's choice
    args.out = Path(args.out or f"runs/{args.config}-{args.motion}-seed{args.seed}")
    args.progress_bar = not args.no_progress_bar and progress_bar_available()
    return args


def progress_bar_available() -> bool:
    """SB3's progress bar needs both tqdm and rich (``pip install sb3-tempo[progress]``). It counts
    env steps during collection, stands still while PPO updates the policy and ends at the whole
    rollouts trained (10,240 of 10,000 at n_steps 2048)."""
    missing = [name for name in ("tqdm", "rich") if importlib.util.find_spec(name) is None]
    if missing:
        print(f"(no progress bar: pip install {' '.join(missing)})")
    return not missing


def train(args: argparse.Namespace) -> Path:
    """Train ``args.config`` on ``args.motion`` and save the run folder (``sb3_tempo.save_run``) to ``args.out``."""
    recipe = get_recipe(args.recipe)
    config = recipe.tempo_config(args.config)  # the configuration with the recipe's discriminator settings
    if args.disc_hidden:
        config = config.replace(hidden_sizes=tuple(args.disc_hidden))
    env: Any
    if args.n_envs == 1 and not recipe.env_kwargs:
        # Monitor inside the wrapper: rollout/ep_rew_mean shows the env's own reward, as with make_vec_env.
        env = TempoRewardWrapper(Monitor(gym.make(ENV_IDS[args.motion])), config)
    else:
        if args.subproc:  # one process per wrapped env instead of the recipe's choice
            recipe = recipe.replace(name=recipe.name, algorithm={"batched_env": False, "subprocess_envs": True})
        # the recipe's VecEnv: the practical recipe's batched CMUHumanoidVecEnv (Tempo-Match recorded
        # in batch), else make_vec_env of TempoRewardWrapper-wrapped envs; VecNormalize if it normalises
        env = make_recipe_vec_env(recipe, args.motion, config, n_envs=args.n_envs, seed=args.seed)
    if recipe.off_policy is not None:
        if args.learning_starts is not None:
            recipe = recipe.replace(algorithm={"learning_starts": args.learning_starts})
        torch.set_num_threads(free_cores())  # one env steps serially; the updates use the cores free now
        algorithm = recipe.algorithm.algorithm_class()  # stable_baselines3.SAC
        model = algorithm("MlpPolicy", env, seed=args.seed, tensorboard_log=args.logdir, verbose=1, **recipe.model_kwargs())
    else:
        ppo_kwargs = recipe.ppo_kwargs()
        ppo_kwargs["n_steps"] = args.n_steps
        # verbose=1: SB3's table after each rollout, with tempo/ep_style_reward_mean beside rollout/ep_rew_mean
        model = TempoPPO("MlpPolicy", env, seed=args.seed, tensorboard_log=args.logdir, verbose=1, **ppo_kwargs)
    # trains the discriminator after each rollout (PPO) or every 1,000 steps (SAC; each step's reward is scored before SAC stores it)
    callback = TempoCallback(env, seed=args.seed)
    model.learn(args.steps, callback=callback, tb_log_name=f"{args.config}-{args.motion}", progress_bar=args.progress_bar)
    save_run(args.out, model, callback, metadata={"recipe": recipe.to_dict(), "env_kwargs": dict(recipe.env_kwargs), "seed": args.seed})
    print(f"saved {args.out}/ (model.zip, tempo.pt, run.json); sb3-tempo evaluate --model {args.out}")
    env.close()
    return args.out


def main(argv: list[str] | None = None, config: str | None = None, description: str | None = None) -> Path:
    """Parse ``argv`` and train (see :func:`parse_args`)."""
    return train(parse_args(argv, config, description))


if __name__ == "__main__":
    main()
