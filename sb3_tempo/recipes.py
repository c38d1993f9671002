"""Training recipes: named presets of everything around the discriminator, as data.

A :class:`Recipe` bundles the PPO settings, the policy's action noise and network, observation
normalisation, the discriminator's regularisation, batches and reward, and environment options.
``"paper"`` is the paper's settings, unchanged (the study reproduces with it); ``"practical"``
is the best recipe measured so far for the CMU humanoid, each choice backed by a run in
``benchmarks/results/efficacy/`` (see ``FINDINGS.md`` there and the README's "Efficacy" section).

Use one from Python (``recipe = get_recipe("practical")``; ``recipe.tempo_config("run4")``,
``recipe.ppo_kwargs()``, ``recipe.env_kwargs``), from ``sb3-tempo train --recipe practical``
or from ``examples/train.py --recipe practical``. This module imports nothing above
:mod:`sb3_tempo.configs`.
"""

from __future__ import annotations

import dataclasses
from typing import Any

from sb3_tempo.configs import PAPER_PPO, TempoConfig, get_config


@dataclasses.dataclass(frozen=True)
class PPOSettings:
    """PPO's settings in a recipe (SB3 names).

    :param n_steps: rollout steps per env.
    :param batch_size: PPO minibatch size.
    :param n_epochs: optimisation epochs per rollout.
    :param actor_lr: actor learning rate.
    :param critic_lr: critic learning rate.
    :param gamma: discount.
    :param gae_lambda: GAE lambda.
    :param clip_range: PPO clip range.
    :param ent_coef: entropy bonus.
    :param net_arch: hidden layers of the policy and value nets.
    :param log_std_init: initial log standard deviation of the actions (SB3 default 0: std 1).
    :param n_envs: parallel envs.
    :param subprocess_envs: with more than one env, step each in its own process (SB3's
        ``SubprocVecEnv``); ``False`` steps them all in the training process (``DummyVecEnv``),
        which is faster where the cores are few and the policy's forward pass is shared by many envs.
    :param normalize_observations: wrap the envs in ``VecNormalize(norm_obs=True, norm_reward=False)``.
    :param batched_env: train on one :class:`~sb3_tempo.envs.CMUHumanoidVecEnv` (all envs' physics
        in threads, Tempo-Match recorded and scored in batch) instead of SB3's VecEnv of
        :class:`~sb3_tempo.envs.CMUHumanoidEnv` (see :func:`sb3_tempo.recipe_env.make_recipe_vec_env`).
    """

    n_steps: int = 2048
    batch_size: int = 32
    n_epochs: int = 10
    actor_lr: float = 2e-4
    critic_lr: float = 1e-3
    gamma: float = 0.99
    gae_lambda: float = 0.95
    clip_range: float = 0.2
    ent_coef: float = 0.0
    net_arch: tuple[int, ...] = (64, 64)
    log_std_init: float = 0.0
    n_envs: int = 1
    subprocess_envs: bool = True
    normalize_observations: bool = False
    batched_env: bool = False

    def __post_init__(self) -> None:
        for field in ("n_steps", "batch_size", "n_epochs", "n_envs"):
            if int(getattr(self, field)) != getattr(self, field) or getattr(self, field) < 1:
                raise ValueError(f"PPOSettings: {field}: expected a positive int, got {getattr(self, field)!r}")
        for field in ("actor_lr", "critic_lr", "clip_range"):
            if not getattr(self, field) > 0:
                raise ValueError(f"PPOSettings: {field}: expected a positive number, got {getattr(self, field)!r}")
        for field in ("gamma", "gae_lambda"):
            if not 0 < getattr(self, field) <= 1:
                raise ValueError(f"PPOSettings: {field}: expected a value in (0, 1], got {getattr(self, field)!r}")
        for field in ("subprocess_envs", "normalize_observations", "batched_env"):
            if not isinstance(getattr(self, field), bool):
                raise ValueError(f"PPOSettings: {field}: expected True or False, got {getattr(self, field)!r}")
        object.__setattr__(self, "net_arch", tuple(int(h) for h in self.net_arch))

    def vec_env_class(self, n_envs: int | None = None) -> type:
        """SB3's vectorised env class for ``n_envs`` envs (default :attr:`n_envs`): ``SubprocVecEnv``
        for several envs with :attr:`subprocess_envs`, else ``DummyVecEnv``."""
        from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv

        n_envs = self.n_envs if n_envs is None else n_envs
        return SubprocVecEnv if n_envs > 1 and self.subprocess_envs else DummyVecEnv

    def ppo_kwargs(self) -> dict[str, Any]:
        """Keyword arguments for :class:`sb3_tempo.ppo.TempoPPO` (``policy_kwargs`` included)."""
        return dict(
            n_steps=self.n_steps,
            batch_size=self.batch_size,
            n_epochs=self.n_epochs,
            actor_lr=self.actor_lr,
            critic_lr=self.critic_lr,
            gamma=self.gamma,
            gae_lambda=self.gae_lambda,
            clip_range=self.clip_range,
            ent_coef=self.ent_coef,
            policy_kwargs=dict(net_arch=list(self.net_arch), log_std_init=self.log_std_init),
        )


@dataclasses.dataclass(frozen=True)
class Recipe:
    """A named training preset (see the module docstring).

    :param name: the label (``"paper"``, ``"practical"``).
    :param description: one line on what it is for.
    :param ppo: the PPO settings.
    :param tempo: :class:`~sb3_tempo.configs.TempoConfig` fields this recipe sets on top of a
        configuration (regularisation, reward, discriminator batches...).
    :param env_kwargs: keyword arguments for :class:`~sb3_tempo.envs.CMUHumanoidEnv`.
    """

    name: str
    description: str
    ppo: PPOSettings
    tempo: tuple[tuple[str, Any], ...] = ()
    env_kwargs: dict[str, Any] = dataclasses.field(default_factory=dict)

    def tempo_config(self, config: str | TempoConfig) -> TempoConfig:
        """Return ``config`` (a name or a config) with this recipe's discriminator settings applied."""
        base = get_config(config)
        return base.replace(**dict(self.tempo)) if self.tempo else base

    def ppo_kwargs(self) -> dict[str, Any]:
        """Keyword arguments for :class:`sb3_tempo.ppo.TempoPPO`."""
        return self.ppo.ppo_kwargs()

    def replace(
        self,
        *,
        name: str | None = None,
        ppo: dict[str, Any] | None = None,
        tempo: dict[str, Any] | None = None,
        env_kwargs: dict[str, Any] | None = None,
    ) -> "Recipe":
        """Return a copy with some settings changed (the others kept).

        :param name: the new label (default: this one's name with ``+`` and the changes).
        :param ppo: :class:`PPOSettings` fields to change, e.g. ``{"gamma": 0.99}``.
        :param tempo: :class:`~sb3_tempo.configs.TempoConfig` fields to set on top of this recipe's.
        :param env_kwargs: env keyword arguments to add or change.
        """
        ppo, tempo, env_kwargs = dict(ppo or {}), dict(tempo or {}), dict(env_kwargs or {})
        known = {f.name for f in dataclasses.fields(PPOSettings)}
        unknown = sorted(set(ppo) - known)
        if unknown:
            raise ValueError(f"Recipe.replace: ppo: unknown field(s) {', '.join(unknown)}; expected some of {', '.join(sorted(known))}")
        changes = {**ppo, **tempo, **env_kwargs}
        label = name or (self.name + "".join(f"+{key}={value}" for key, value in changes.items()))
        return dataclasses.replace(
            self,
            name=label,
            ppo=dataclasses.replace(self.ppo, **ppo),
            tempo=tuple({**dict(self.tempo), **tempo}.items()),
            env_kwargs={**self.env_kwargs, **env_kwargs},
        )

    def to_dict(self) -> dict[str, Any]:
        """Plain-data form (for run folders and provenance)."""
        return {
            "name": self.name,
            "description": self.description,
            "ppo": dataclasses.asdict(self.ppo),
            "tempo": dict(self.tempo),
            "env_kwargs": dict(self.env_kwargs),
        }


PAPER = Recipe(
    name="paper",
    description="the paper's settings: PPO batch 32, actor/critic lr 2e-4/1e-3, reward D, no discriminator regularisation",
    ppo=PPOSettings(
        n_steps=2048,
        batch_size=PAPER_PPO.batch_size,
        actor_lr=PAPER_PPO.actor_lr,
        critic_lr=PAPER_PPO.critic_lr,
        clip_range=PAPER_PPO.clip_range,
    ),
)

PRACTICAL = Recipe(
    name="practical",
    description=(
        "ordinary PPO settings (16 envs batched in one process, rollouts of 16 x 128 steps, batch 512, 5 epochs, lr 3e-4, gamma 0.99, action std 0.37, "
        "observation normalisation) with AMP's discriminator regularisation (gradient penalty 5, logit "
        "regularisation 0.05, weight decay 1e-4), the reward -log(max(1 - D, 1e-4)), a task reward "
        "of 0.2 per step for staying up, and actions centred on the clip's mean pose"
    ),
    ppo=PPOSettings(
        n_steps=128,
        batch_size=512,
        n_epochs=5,
        actor_lr=3e-4,
        critic_lr=3e-4,
        gamma=0.99,
        gae_lambda=0.95,
        net_arch=(512, 256),
        log_std_init=-1.0,
        n_envs=16,  # 16 x 128 = the 8 x 256 rollout it had; the batched env's per-step cost shared by twice the envs
        subprocess_envs=False,  # on 2 cores envs in-process train 2x faster than 2 SubprocVecEnv workers
        normalize_observations=True,
        batched_env=True,  # the envs' physics in threads, Tempo-Match in batch (benchmarks/recipe_speed.py)
    ),
    tempo=(
        ("grad_penalty", 5.0),
        ("logit_reg", 0.05),
        ("weight_decay", 1e-4),
        ("reward_transform", "neg_log"),
        ("task_weight", 1.0),
        # a cheaper update with the same samples: matrix products in bfloat16 where the CPU has
        # them, the penalty on every 4th update weighted by 4 (benchmarks/results/speed/disc_update.json)
        ("disc_train_dtype", "auto"),
        ("grad_penalty_every", 4),
    ),
    # the env's own reward as the task term: 0.2 per step standing, no velocity term; action 0
    # holds the clips' mean pose instead of the servos' mid-range crouch (FINDINGS.md section 10)
    env_kwargs={"alive_bonus": 0.2, "velocity_weight": 0.0, "action_center": "clip_mean"},
)

#: The recipes known by name.
RECIPES: dict[str, Recipe] = {PAPER.name: PAPER, PRACTICAL.name: PRACTICAL}


def get_recipe(recipe: str | Recipe) -> Recipe:
    """Return the recipe named ``recipe`` (:data:`RECIPES`, case-insensitive); a recipe passes through."""
    if isinstance(recipe, Recipe):
        return recipe
    key = str(recipe).lower()
    if key not in RECIPES:
        raise ValueError(f"recipe: unknown recipe {recipe!r}; expected one of {', '.join(RECIPES)}")
    return RECIPES[key]
