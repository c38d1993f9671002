"""From discriminator outputs to rewards: the one formula every reward path uses.

``reward = task_weight * r_env + style_weight * style_reward(D)``; see
:data:`sb3_tempo.configs.REWARD_TRANSFORMS` for the style rewards.
"""

from __future__ import annotations

import numpy as np
import torch

from sb3_tempo.configs import REWARD_TRANSFORMS, TempoConfig

#: Floor of ``1 - D`` in the ``"neg_log"`` reward, as in AMP's reference implementations.
NEG_LOG_EPSILON = 1e-4


def style_reward(d: np.ndarray | torch.Tensor, transform: str = "d") -> np.ndarray | torch.Tensor:
    """Turn combined discriminator outputs into style rewards (same type as ``d``).

    * ``"d"``: the paper's reward, ``D`` itself, in [0, 1].
    * ``"neg_log"``: ``-log(max(1 - D, 1e-4))``, in [0, 9.21] (GAIL and most AMP code).
    * ``"quadratic"``: ``1 - (1 - D)^2``, in [0, 1] (sb3-tempo 0.1 called it ``"lsgan"``).
    * ``"lsgan"``: AMP's ``max(0, 1 - 0.25 (d - 1)^2)`` on the raw output ``d`` of a
      discriminator trained with the ``"lsgan"`` objective (reference -> +1, policy -> -1).

    :param d: combined discriminator outputs (``"d"`` of ``score``), numpy or torch.
    :param transform: one of :data:`~sb3_tempo.configs.REWARD_TRANSFORMS`.
    """
    if transform not in REWARD_TRANSFORMS:
        raise ValueError(f"transform: unknown style reward transform {transform!r}; expected one of {REWARD_TRANSFORMS}")
    lib = torch if isinstance(d, torch.Tensor) else np
    if transform == "d":
        return d
    if transform == "neg_log":
        return -lib.log(lib.clip(1.0 - d, NEG_LOG_EPSILON, None))
    if transform == "quadratic":
        return 1.0 - (1.0 - d) ** 2
    return lib.clip(1.0 - 0.25 * (d - 1.0) ** 2, 0.0, None)


def combine_rewards(config: TempoConfig, env_rewards: np.ndarray, d: np.ndarray) -> np.ndarray:
    """Return ``task_weight * env_rewards + style_weight * style_reward(d)`` as float32.

    :param config: supplies the weights and the reward transform.
    :param env_rewards: the environment's own rewards.
    :param d: combined discriminator outputs, same shape.
    """
    style = style_reward(np.asarray(d, dtype=np.float32), config.reward_transform)
    env_rewards = np.asarray(env_rewards, dtype=np.float32)
    return (np.float32(config.task_weight) * env_rewards + np.float32(config.style_weight) * style).astype(np.float32)
