"""Training recipes: named presets of everything around the discriminator, as data.

A :class:`Recipe` bundles the algorithm and its settings (:attr:`Recipe.algorithm`: PPO's
:class:`PPOSettings` or an SB3 off-policy algorithm's :class:`OffPolicySettings`), the policy's
network, observation normalisation, the discriminator's regularisation, batches and reward, and
environment options. ``"paper"`` is the paper's settings, unchanged (the study reproduces with
it); ``"practical"`` is the best PPO recipe measured so far for the CMU humanoid, each choice
backed by a run in ``benchmarks/results/efficacy/`` (see ``FINDINGS.md`` there and the README's
"Efficacy" section); ``"sac"`` trains SB3's SAC with rl-zoo3's Humanoid settings on the
practical recipe's env and discriminator settings (its rewards scored each step before SAC
stores them); ``"tqc"`` is the same with sb3-contrib's TQC and ``"crossq"`` with its CrossQ
(``pip install sb3-contrib``, or the ``offpolicy`` extra). Another SB3-compatible off-policy
algorithm takes the same settings: ``get_recipe("sac").replace(algorithm={"algorithm": "module:Class"})``.

Use one from Python (``recipe = get_recipe("practical")``; ``recipe.tempo_config("run4")``,
``recipe.algorithm.algorithm_class()``, ``recipe.model_kwargs()``, ``recipe.env_kwargs``), from
``sb3-tempo train --recipe practical`` or from ``examples/train.py --recipe practical``. This
module imports nothing above :mod:`sb3_tempo.configs` at load time; the algorithm classes load
when asked for.
"""

from __future__ import annotations

import dataclasses
import inspect
import os
from typing import Any, Union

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

    @property
    def collection_steps(self) -> int:
        """Steps each env collects between updates (training lengths round up to whole collections)."""
        return self.n_steps

    def algorithm_class(self) -> type:
        """The SB3 algorithm these settings are for: :class:`sb3_tempo.ppo.TempoPPO`."""
        from sb3_tempo.ppo import TempoPPO

        return TempoPPO

    def model_kwargs(self) -> dict[str, Any]:
        """Keyword arguments for :meth:`algorithm_class` (the same as :meth:`ppo_kwargs`)."""
        return self.ppo_kwargs()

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
class OffPolicySettings:
    """An SB3 off-policy algorithm and its settings in a recipe (SB3 names; the defaults are
    rl-zoo3's Humanoid settings for SAC: one gradient step per env step).

    :param algorithm: the algorithm class as ``"module:Class"``, e.g. ``"stable_baselines3:SAC"``
        or ``"sb3_contrib:TQC"``.
    :param learning_rate: actor, critic and entropy learning rate.
    :param buffer_size: transitions SB3's replay buffer keeps.
    :param batch_size: minibatch size of each gradient step.
    :param learning_starts: env steps collected before the first gradient step.
    :param tau: soft update rate of the target critics.
    :param gamma: discount.
    :param train_freq: env steps between updates.
    :param gradient_steps: gradient steps per update.
    :param net_arch: hidden layers of the actor and the critics.
    :param n_envs: parallel envs (the style reward is scored for all of them each step).
    :param subprocess_envs: with several envs, step each in its own process (``SubprocVecEnv``).
    :param normalize_observations: wrap the envs in ``VecNormalize(norm_obs=True, norm_reward=False)``.
    :param batched_env: train on one batched env (:func:`~sb3_tempo.recipe_env.make_recipe_vec_env`);
        off (the default): SB3's VecEnv of wrapped envs, each step scored before it is stored.
    :param algorithm_kwargs: further keyword arguments of the algorithm, as ``((name, value), ...)``.
    :param policy_kwargs: further ``policy_kwargs`` beside ``net_arch`` (e.g. TQC's ``n_critics``).
    """

    algorithm: str = "stable_baselines3:SAC"
    learning_rate: float = 3e-4
    buffer_size: int = 1_000_000
    batch_size: int = 256
    learning_starts: int = 10_000
    tau: float = 0.005
    gamma: float = 0.99
    train_freq: int = 1
    gradient_steps: int = 1
    net_arch: tuple[int, ...] = (256, 256)
    n_envs: int = 1
    subprocess_envs: bool = False
    normalize_observations: bool = True
    batched_env: bool = False
    algorithm_kwargs: tuple[tuple[str, Any], ...] = ()
    policy_kwargs: tuple[tuple[str, Any], ...] = ()

    def __post_init__(self) -> None:
        module, _, name = str(self.algorithm).partition(":")
        if not module or not name:
            raise ValueError(f"OffPolicySettings: algorithm: expected 'module:Class', e.g. 'stable_baselines3:SAC', got {self.algorithm!r}")
        for field in ("buffer_size", "batch_size", "train_freq", "gradient_steps", "n_envs"):
            value = getattr(self, field)
            if isinstance(value, bool) or int(value) != value or value < 1:
                raise ValueError(f"OffPolicySettings: {field}: expected a positive int, got {value!r}")
        if isinstance(self.learning_starts, bool) or int(self.learning_starts) != self.learning_starts or self.learning_starts < 0:
            raise ValueError(f"OffPolicySettings: learning_starts: expected an int >= 0, got {self.learning_starts!r}")
        if not self.learning_rate > 0:
            raise ValueError(f"OffPolicySettings: learning_rate: expected a positive number, got {self.learning_rate!r}")
        for field in ("tau", "gamma"):
            if not 0 < getattr(self, field) <= 1:
                raise ValueError(f"OffPolicySettings: {field}: expected a value in (0, 1], got {getattr(self, field)!r}")
        object.__setattr__(self, "net_arch", tuple(int(h) for h in self.net_arch))
        for field in ("algorithm_kwargs", "policy_kwargs"):
            pairs = getattr(self, field)
            pairs = pairs.items() if isinstance(pairs, dict) else pairs
            object.__setattr__(self, field, tuple((str(key), value) for key, value in pairs))

    @property
    def collection_steps(self) -> int:
        """Steps each env collects between updates (:attr:`train_freq`)."""
        return self.train_freq

    def vec_env_class(self, n_envs: int | None = None) -> type:
        """SB3's vectorised env class for ``n_envs`` envs (as :meth:`PPOSettings.vec_env_class`)."""
        return PPOSettings.vec_env_class(self, n_envs)  # type: ignore[arg-type]

    def algorithm_class(self) -> type:
        """Import :attr:`algorithm`; a missing optional package raises a one-line ``ValueError``."""
        from sb3_tempo.algorithms import import_algorithm

        try:
            return import_algorithm(self.algorithm)
        except ValueError as error:
            raise ValueError(f"algorithm: {error}") from None

    def model_kwargs(self) -> dict[str, Any]:
        """Keyword arguments for :meth:`algorithm_class` (``policy_kwargs`` included; the replay
        buffer is a :class:`~sb3_tempo.training.TempoReplayBuffer`, which the TempoCallback's
        ``rescore`` option reads; otherwise it is SB3's own). A field the algorithm has no
        argument for (CrossQ's ``tau``) is left out at its default and an error otherwise."""
        from sb3_tempo.training.tempo_replay import TempoReplayBuffer

        algorithm = self.algorithm_class()
        accepted = inspect.signature(algorithm.__init__).parameters
        defaults = {field.name: field.default for field in dataclasses.fields(OffPolicySettings)}
        kwargs: dict[str, Any] = {}
        for key in SB3_OFF_POLICY_FIELDS:
            value = getattr(self, key)
            if key in accepted:
                kwargs[key] = value
            elif value != defaults[key]:  # e.g. tau for CrossQ, which has no target critics
                raise ValueError(f"OffPolicySettings: {key}: {self.algorithm} takes no {key}; leave it at {defaults[key]!r}, got {value!r}")
        kwargs.update(dict(self.algorithm_kwargs))
        kwargs["policy_kwargs"] = {"net_arch": list(self.net_arch), **dict(self.policy_kwargs)}
        kwargs["replay_buffer_class"] = TempoReplayBuffer
        return kwargs

    def sb3_settings(self) -> dict[str, Any]:
        """The SB3 settings as plain values (:data:`SB3_OFF_POLICY_FIELDS` and ``net_arch``)."""
        return {**{key: getattr(self, key) for key in SB3_OFF_POLICY_FIELDS}, "net_arch": list(self.net_arch)}


#: The :class:`OffPolicySettings` fields that are SB3 keyword arguments of the same name.
SB3_OFF_POLICY_FIELDS = ("learning_rate", "buffer_size", "batch_size", "learning_starts", "tau", "gamma", "train_freq", "gradient_steps")

#: The algorithm settings a recipe may hold.
AlgorithmSettings = Union[PPOSettings, OffPolicySettings]


@dataclasses.dataclass(frozen=True)
class Recipe:
    """A named training preset (see the module docstring).

    :param name: the label (``"paper"``, ``"practical"``, ``"sac"``).
    :param description: one line on what it is for.
    :param ppo: the PPO settings (a PPO recipe).
    :param tempo: :class:`~sb3_tempo.configs.TempoConfig` fields this recipe sets on top of a
        configuration (regularisation, reward, discriminator batches...).
    :param env_kwargs: keyword arguments for :class:`~sb3_tempo.envs.CMUHumanoidEnv`.
    :param off_policy: the off-policy algorithm and its settings (an off-policy recipe, instead of ``ppo``).
    """

    name: str
    description: str
    ppo: PPOSettings | None = None
    tempo: tuple[tuple[str, Any], ...] = ()
    env_kwargs: dict[str, Any] = dataclasses.field(default_factory=dict)
    off_policy: OffPolicySettings | None = None

    def __post_init__(self) -> None:
        if (self.ppo is None) == (self.off_policy is None):
            raise ValueError(f"Recipe {self.name!r}: expected exactly one of ppo and off_policy settings")

    @property
    def algorithm(self) -> AlgorithmSettings:
        """The algorithm's settings (:class:`PPOSettings` or :class:`OffPolicySettings`): the
        algorithm class, its keyword arguments, env count, vectorisation and normalisation."""
        return self.ppo if self.ppo is not None else self.off_policy  # type: ignore[return-value]

    def tempo_config(self, config: str | TempoConfig) -> TempoConfig:
        """Return ``config`` (a name or a config) with this recipe's discriminator settings applied."""
        base = get_config(config)
        return base.replace(**dict(self.tempo)) if self.tempo else base

    def model_kwargs(self) -> dict[str, Any]:
        """Keyword arguments for ``recipe.algorithm.algorithm_class()`` (policy and env aside)."""
        return self.algorithm.model_kwargs()

    def ppo_kwargs(self) -> dict[str, Any]:
        """Keyword arguments for :class:`sb3_tempo.ppo.TempoPPO` (a PPO recipe)."""
        if self.ppo is None:
            raise ValueError(f"recipe {self.name}: an off-policy recipe ({self.off_policy.algorithm}) has no PPO settings; use model_kwargs()")
        return self.ppo.ppo_kwargs()

    def replace(
        self,
        *,
        name: str | None = None,
        ppo: dict[str, Any] | None = None,
        tempo: dict[str, Any] | None = None,
        env_kwargs: dict[str, Any] | None = None,
        algorithm: dict[str, Any] | None = None,
    ) -> "Recipe":
        """Return a copy with some settings changed (the others kept).

        :param name: the new label (default: this one's name with ``+`` and the changes).
        :param ppo: :class:`PPOSettings` fields to change, e.g. ``{"gamma": 0.99}`` (a PPO recipe).
        :param tempo: :class:`~sb3_tempo.configs.TempoConfig` fields to set on top of this recipe's.
        :param env_kwargs: env keyword arguments to add or change.
        :param algorithm: fields of this recipe's algorithm settings to change (:class:`PPOSettings`
            or :class:`OffPolicySettings`), e.g. ``{"learning_starts": 1000}``.
        """
        ppo, tempo, env_kwargs, algorithm = dict(ppo or {}), dict(tempo or {}), dict(env_kwargs or {}), dict(algorithm or {})
        if ppo and self.ppo is None:
            raise ValueError(f"Recipe.replace: ppo: recipe {self.name} is off-policy ({self.off_policy.algorithm}); change its settings with algorithm=")
        settings = {**ppo, **algorithm}
        known = {f.name for f in dataclasses.fields(self.algorithm)}
        unknown = sorted(set(settings) - known)
        if unknown:
            what = "ppo" if ppo and set(unknown) & set(ppo) else "algorithm"
            raise ValueError(f"Recipe.replace: {what}: unknown field(s) {', '.join(unknown)}; expected some of {', '.join(sorted(known))}")
        changes = {**settings, **tempo, **env_kwargs}
        label = name or (self.name + "".join(f"+{key}={value}" for key, value in changes.items()))
        field = "ppo" if self.ppo is not None else "off_policy"
        return dataclasses.replace(
            self,
            name=label,
            tempo=tuple({**dict(self.tempo), **tempo}.items()),
            env_kwargs={**self.env_kwargs, **env_kwargs},
            **{field: dataclasses.replace(self.algorithm, **settings)},
        )

    def to_dict(self) -> dict[str, Any]:
        """Plain-data form (for run folders and provenance)."""
        data = {
            "name": self.name,
            "description": self.description,
            "ppo": None if self.ppo is None else dataclasses.asdict(self.ppo),
            "tempo": dict(self.tempo),
            "env_kwargs": dict(self.env_kwargs),
        }
        if self.off_policy is not None:
            data["off_policy"] = {**dataclasses.asdict(self.off_policy), "algorithm_kwargs": dict(self.off_policy.algorithm_kwargs),
                                  "policy_kwargs": dict(self.off_policy.policy_kwargs)}  # fmt: skip
        return data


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

SAC = Recipe(
    name="sac",
    description=(
        "SB3's SAC with rl-zoo3's Humanoid settings (lr 3e-4, buffer 1e6, batch 256, 10,000 steps before learning, tau 0.005, "
        "gamma 0.99, one gradient step per env step, 256 x 256 nets), 1 env, observation normalisation, each step's style "
        "reward scored before SAC stores it; the practical recipe's discriminator, reward and env settings"
    ),
    off_policy=OffPolicySettings(),
    tempo=PRACTICAL.tempo,
    env_kwargs=PRACTICAL.env_kwargs,
)

TQC = Recipe(
    name="tqc",
    description=(
        "sb3-contrib's TQC with rl-zoo3's Humanoid settings (those of the sac recipe; 2 critics of 25 quantiles, "
        "the top 2 of each dropped), 1 env, observation normalisation, each step's style reward scored before TQC "
        "stores it; the practical recipe's discriminator, reward and env settings (needs sb3-contrib)"
    ),
    off_policy=OffPolicySettings(algorithm="sb3_contrib:TQC"),
    tempo=PRACTICAL.tempo,
    env_kwargs=PRACTICAL.env_kwargs,
)

CROSSQ = Recipe(
    name="crossq",
    description=(
        "sb3-contrib's CrossQ (batch-normalised critics, no target critics, policy delay 3) at its learning rate of 1e-3 "
        "with 256 x 256 actor and critics (its default critics are 1024 wide, 4.5x slower per step on a CPU), the sac "
        "recipe's buffer, batch and 10,000 steps before learning, 1 env, observation normalisation, each step's style "
        "reward scored before CrossQ stores it; the practical recipe's discriminator, reward and env settings (needs sb3-contrib)"
    ),
    off_policy=OffPolicySettings(algorithm="sb3_contrib:CrossQ", learning_rate=1e-3),
    tempo=PRACTICAL.tempo,
    env_kwargs=PRACTICAL.env_kwargs,
)


def free_cores() -> int:
    """CPU cores this process may use that are not busy now: the cores it may run on less the
    one-minute load average (rounded), at least 1 (the torch threads an off-policy recipe trains with:
    its one env and the discriminator scoring are serial, its updates use the free cores)."""
    usable = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
    try:
        busy = int(os.getloadavg()[0] + 0.5)
    except OSError:  # no load average on this platform
        busy = 0
    return max(1, usable - busy)


#: The recipes known by name.
RECIPES: dict[str, Recipe] = {recipe.name: recipe for recipe in (PAPER, PRACTICAL, SAC, TQC, CROSSQ)}


def get_recipe(recipe: str | Recipe) -> Recipe:
    """Return the recipe named ``recipe`` (:data:`RECIPES`, case-insensitive); a recipe passes through."""
    if isinstance(recipe, Recipe):
        return recipe
    key = str(recipe).lower()
    if key not in RECIPES:
        raise ValueError(f"recipe: unknown recipe {recipe!r}; expected one of {', '.join(RECIPES)}")
    return RECIPES[key]
