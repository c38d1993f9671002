"""Run 2 of the paper: Tempo-Match, 30-frame global window, level weights local 0.7 / global 0.3.

A plain Stable-Baselines3 script: the CMU humanoid env, wrapped with ``TempoRewardWrapper``
(the style reward replaces the env's reward), trained by ``TempoPPO`` (PPO with the paper's
actor/critic learning rates) while ``TempoCallback`` trains the discriminator.

    python examples/run2_weights_07_03.py --motion run --steps 10000 --logdir runs/tb
    tensorboard --logdir runs/tb                      # tempo/reward_mean, tempo/pose_error, ...
    sb3-tempo render --model runs/run2-run-seed0/model.zip -o run2.gif

Writes ``model.zip`` (the policy) and ``tempo.pt`` (the discriminator) to ``--out``.
"""

from __future__ import annotations

import argparse
import importlib.util
from pathlib import Path

import gymnasium as gym
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv

from sb3_tempo import CONFIGS, TempoCallback, TempoPPO, TempoRewardWrapper

CONFIG = "run2"
ENV_IDS = {
    "walk": "sb3_tempo/CMUHumanoid-Walk-v0",
    "jog": "sb3_tempo/CMUHumanoid-Jog-v0",
    "run": "sb3_tempo/CMUHumanoid-Run-v0",
}


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--motion", choices=sorted(ENV_IDS), default="run", help="reference motion (default: run)")
    parser.add_argument("--steps", type=int, default=10_000, help="environment steps (the paper: 10,000)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--n-envs", type=int, default=1, help="parallel envs (make_vec_env when > 1)")
    parser.add_argument("--subproc", action="store_true", help="one process per env (with --n-envs > 1)")
    parser.add_argument("--n-steps", type=int, default=2048, help="PPO rollout length per env")
    parser.add_argument("--logdir", default=None, help="TensorBoard folder (default: none)")
    parser.add_argument("--out", default=None, help="output folder (default: runs/run2-MOTION-seedSEED)")
    parser.add_argument("--disc-hidden", type=int, nargs="+", default=None, help="discriminator hidden sizes (default: 1024 1024)")
    parser.add_argument("--no-progress-bar", action="store_true")
    return parser.parse_args(argv)


def progress_bar_available() -> bool:
    """SB3's progress bar needs both tqdm and rich."""
    missing = [name for name in ("tqdm", "rich") if importlib.util.find_spec(name) is None]
    if missing:
        print(f"(no progress bar: pip install {' '.join(missing)})")
    return not missing


def main(argv: list[str] | None = None) -> Path:
    args = parse_args(argv)
    config = CONFIGS[CONFIG]
    if args.disc_hidden:
        config = config.replace(hidden_sizes=tuple(args.disc_hidden))
    env_id = ENV_IDS[args.motion]
    if args.n_envs == 1:
        # Monitor inside the wrapper: rollout/ep_rew_mean shows the env's own reward, as with make_vec_env.
        env = TempoRewardWrapper(Monitor(gym.make(env_id)), config)
    else:
        env = make_vec_env(
            env_id,
            n_envs=args.n_envs,
            seed=args.seed,
            wrapper_class=TempoRewardWrapper,
            wrapper_kwargs=dict(config=config),
            vec_env_cls=SubprocVecEnv if args.subproc else DummyVecEnv,
        )

    model = TempoPPO(
        "MlpPolicy",
        env,
        actor_lr=2e-4,
        critic_lr=1e-3,
        batch_size=32,
        clip_range=0.2,
        n_steps=args.n_steps,
        seed=args.seed,
        tensorboard_log=args.logdir,
        verbose=1,
    )
    callback = TempoCallback(env, seed=args.seed)
    progress_bar = not args.no_progress_bar and progress_bar_available()
    model.learn(args.steps, callback=callback, tb_log_name=f"{CONFIG}-{args.motion}", progress_bar=progress_bar)

    out = Path(args.out or f"runs/{CONFIG}-{args.motion}-seed{args.seed}")
    out.mkdir(parents=True, exist_ok=True)
    model.save(out / "model.zip")
    callback.save(out / "tempo.pt")
    print(f"saved {out / 'model.zip'} and {out / 'tempo.pt'}")
    env.close()
    return out


if __name__ == "__main__":
    main()
