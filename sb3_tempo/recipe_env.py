"""The training env a recipe names: the one builder of the vectorised env that PPO trains on.

:attr:`PPOSettings.batched_env <sb3_tempo.recipes.PPOSettings.batched_env>` picks the stack:

- batched (the practical recipe): one :class:`~sb3_tempo.envs.CMUHumanoidVecEnv` (C MuJoCo
  stepped in threads, observations, rewards and resets for all envs at once), a ``VecMonitor``
  for the episode statistics (the env's own reward), and a
  :class:`~sb3_tempo.envs.TempoWarpRecorder` that records the states the discriminator judges in
  batch; :class:`~sb3_tempo.training.TempoCallback` then scores each rollout in one batch.
- per env (the paper recipe, and what a user's script does): SB3's ``make_vec_env`` of
  :class:`~sb3_tempo.wrapper.TempoRewardWrapper`-wrapped :class:`~sb3_tempo.envs.HumanoidEnv`
  (in subprocesses or in line, as :attr:`~sb3_tempo.recipes.PPOSettings.subprocess_envs` says).

Then ``VecNormalize`` on the observations where the recipe normalises them.
"""

from __future__ import annotations

import os
from typing import Any

from sb3_tempo.configs import TempoConfig, get_config
from sb3_tempo.motion import MotionClip
from sb3_tempo.recipes import Recipe, get_recipe


def make_recipe_vec_env(
    recipe: str | Recipe,
    motion: str | os.PathLike | MotionClip = "walk",
    config: str | TempoConfig | None = None,
    n_envs: int | None = None,
    seed: int | None = None,
    batched: bool | None = None,
    n_threads: int | None = None,
    env_kwargs: dict[str, Any] | None = None,
    normalize: bool = True,
) -> Any:
    """Return the vectorised env ``recipe`` trains on, ready for ``TempoPPO`` and ``TempoCallback``.

    :param recipe: a recipe or its name.
    :param motion: the clip (a name, a file or a :class:`~sb3_tempo.motion.MotionClip`).
    :param config: the discriminator configuration as it is used (pass
        ``recipe.tempo_config(name)`` for the recipe's settings); ``None``: no Tempo-Match, the
        env's own reward.
    :param n_envs: parallel envs (default: the recipe's).
    :param seed: seed of the envs' reset draws.
    :param batched: one batched env instead of SB3's VecEnv of envs (default: the recipe's
        :attr:`~sb3_tempo.recipes.PPOSettings.batched_env`).
    :param n_threads: threads stepping the batched env's physics (default: the cores this process may use).
    :param env_kwargs: env options on top of the recipe's (``character`` among them: the CMU humanoid by default).
    :param normalize: wrap in ``VecNormalize`` where the recipe normalises (``False``: the bare env,
        e.g. for :func:`~sb3_tempo.training.resume_training`, which wraps it in the saved statistics).
    """
    from stable_baselines3.common.vec_env import VecNormalize

    recipe = get_recipe(recipe)
    tempo_config = None if config is None else get_config(config)
    settings = recipe.algorithm  # PPO's or an off-policy algorithm's settings
    n_envs = settings.n_envs if n_envs is None else int(n_envs)
    if n_envs < 1:
        raise ValueError(f"n_envs: expected a positive int, got {n_envs!r}")
    options = {**recipe.env_kwargs, **(env_kwargs or {})}
    batched = settings.batched_env if batched is None else bool(batched)
    build = _batched_env if batched else _per_env_vec_env
    venv = build(recipe, motion, tempo_config, n_envs, seed, n_threads, options)
    if normalize and settings.normalize_observations:
        venv = VecNormalize(venv, norm_obs=True, norm_reward=False)
    return venv


def _batched_env(recipe: Recipe, motion: Any, config: TempoConfig | None, n_envs: int, seed: int | None, n_threads: int | None, options: dict) -> Any:
    from stable_baselines3.common.vec_env import VecMonitor

    from sb3_tempo.envs import CMUHumanoidVecEnv, TempoWarpRecorder

    venv = VecMonitor(CMUHumanoidVecEnv(motion, n_envs=n_envs, seed=seed, n_threads=n_threads, infos="minimal", **options))
    return venv if config is None else TempoWarpRecorder(venv, config)


def _per_env_vec_env(recipe: Recipe, motion: Any, config: TempoConfig | None, n_envs: int, seed: int | None, n_threads: int | None, options: dict) -> Any:
    from stable_baselines3.common.env_util import make_vec_env

    from sb3_tempo.envs import HumanoidEnv
    from sb3_tempo.wrapper import TempoRewardWrapper

    return make_vec_env(
        HumanoidEnv,
        n_envs=n_envs,
        seed=seed,
        env_kwargs={"motion": motion, **options},
        wrapper_class=None if config is None else TempoRewardWrapper,
        wrapper_kwargs=None if config is None else {"config": config},
        vec_env_cls=recipe.algorithm.vec_env_class(n_envs),
    )


__all__ = ["make_recipe_vec_env"]
