"""Run 1 of the paper: Tempo-Match with a fixed 30-frame global window (weights 0.5 / 0.5).

A plain Stable-Baselines3 script: the CMU humanoid env, wrapped with ``TempoRewardWrapper``
(the style reward replaces the env's reward), trained by ``TempoPPO`` (PPO with the paper's
actor/critic learning rates) while ``TempoCallback`` trains the discriminator.

    python examples/run1_fixed30.py --motion run --steps 10000 --logdir runs/tb
    tensorboard --logdir runs/tb                      # tempo/reward_mean, tempo/pose_error, ...
    sb3-tempo render --model runs/run1-run-seed0/model.zip -o run1.gif

Writes ``model.zip`` (the policy) and ``tempo.pt`` (the discriminator) to ``--out``.
"""

from __future__ import annotations

from pathlib import Path

import gymnasium as gym
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv

from _common import ENV_IDS, parse_args
from sb3_tempo import CONFIGS, TempoCallback, TempoPPO, TempoRewardWrapper

CONFIG = "run1"


def main(argv: list[str] | None = None) -> Path:
    args = parse_args(__doc__, CONFIG, argv)
    config = CONFIGS[CONFIG]
    if args.disc_hidden:
        config = config.replace(hidden_sizes=tuple(args.disc_hidden))

    if args.n_envs == 1:
        # Monitor inside the wrapper: rollout/ep_rew_mean shows the env's own reward, as with make_vec_env.
        env = TempoRewardWrapper(Monitor(gym.make(ENV_IDS[args.motion])), config)
    else:
        vec_env_cls = SubprocVecEnv if args.subproc else DummyVecEnv
        env = make_vec_env(
            ENV_IDS[args.motion], n_envs=args.n_envs, seed=args.seed, vec_env_cls=vec_env_cls,
            wrapper_class=TempoRewardWrapper, wrapper_kwargs=dict(config=config),
        )  # fmt: skip

    # The paper's PPO: actor lr 2e-4, critic lr 1e-3, batch 32, clip 0.2.
    model = TempoPPO(
        "MlpPolicy", env, actor_lr=2e-4, critic_lr=1e-3, batch_size=32, clip_range=0.2,
        n_steps=args.n_steps, seed=args.seed, tensorboard_log=args.logdir, verbose=1,
    )  # fmt: skip
    callback = TempoCallback(env, seed=args.seed)  # trains the discriminator after each rollout
    model.learn(args.steps, callback=callback, tb_log_name=f"{CONFIG}-{args.motion}", progress_bar=args.progress_bar)

    args.out.mkdir(parents=True, exist_ok=True)
    model.save(args.out / "model.zip")
    callback.save(args.out / "tempo.pt")
    print(f"saved {args.out / 'model.zip'} and {args.out / 'tempo.pt'}")
    env.close()
    return args.out


if __name__ == "__main__":
    main()
