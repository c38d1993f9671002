"""A pay for stepping at the clip's cadence: :class:`StridePay`.

Each time a foot comes down (:func:`sb3_tempo.strides.touchdown_step`, the rule that measures
a policy's strides), the env pays ``stride_weight * exp(-((stride - period) / (stride_scale * period))^2)``
with ``stride`` the time since that foot's previous touchdown and ``period`` the episode's clip's
gait period, both measured from the feet as :mod:`sb3_tempo.strides` measures them. A foot's
first touchdown after a reset is not paid (it has no stride yet). The pay needs no clock in the
observation: it looks at the feet only, so it asks for the clip's tempo and leaves the pose to
the motion prior.

One implementation for every env: the state is torch tensors over ``(worlds, feet)``, a single
:class:`~sb3_tempo.envs.HumanoidEnv` is a batch of one.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch

from sb3_tempo.envs.layout import ROOT_OBSERVATION_SIZE
from sb3_tempo.strides import clip_gait, touchdown_step


class StridePay:
    """The stride pay's state and rule for ``n_worlds`` characters following clips of one library.

    :param model: the character's ``mujoco.MjModel`` (its feet are ``end_effectors[2:4]``).
    :param character: its :class:`~sb3_tempo.character.CharacterSpec`.
    :param library: the env's :class:`~sb3_tempo.motion.MotionLibrary`.
    :param control_dt: seconds per control step.
    :param weight: the pay for a stride of exactly the clip's period (> 0).
    :param scale: the tolerance as a fraction of the clip's period.
    :param n_worlds: how many characters.
    :param device: torch device of the state.
    :raises ValueError: a clip whose feet show no stride (it has no cadence to ask for).
    """

    def __init__(self, model: Any, character: Any, library: Any, control_dt: float, weight: float, scale: float, n_worlds: int = 1, device: torch.device | str = "cpu") -> None:
        grounds, periods = [], []
        for index, clip in enumerate(library):
            ground, period = clip_gait(model, character, clip, control_dt)
            if period is None:
                raise ValueError(f"stride_weight: clip {index} ({clip.motion_type!r}) shows no strides to time; use stride_weight=0 for it")
            grounds.append(ground)
            periods.append(period)
        self.device = torch.device(device)
        self.control_dt = float(control_dt)
        self.weight, self.scale = float(weight), float(scale)
        #: ``(clips, feet)`` each clip's flat-foot heights (m) and ``(clips,)`` its gait period (s).
        self.clip_ground = torch.as_tensor(np.asarray(grounds), dtype=torch.float64, device=self.device)
        self.clip_period = torch.as_tensor(periods, dtype=torch.float64, device=self.device)
        feet = self.clip_ground.shape[1]
        self._ground = torch.zeros((n_worlds, feet), dtype=torch.float64, device=self.device)
        self._period = torch.ones(n_worlds, dtype=torch.float64, device=self.device)
        self._airborne = torch.zeros((n_worlds, feet), dtype=torch.bool, device=self.device)
        #: ``(worlds, feet)`` each foot's last touchdown, in control steps since the reset (-1: none yet).
        self.last_touchdown = torch.full((n_worlds, feet), -1, dtype=torch.int64, device=self.device)

    def start(self, worlds: Any, clip_indices: torch.Tensor, heights: torch.Tensor) -> None:
        """Begin new episodes in ``worlds`` (an index or slice) on clips ``clip_indices`` with feet at ``heights``."""
        clip_indices = torch.as_tensor(clip_indices, dtype=torch.int64, device=self.device)
        heights = torch.as_tensor(heights, dtype=torch.float64, device=self.device)
        ground = self.clip_ground[clip_indices]
        self._ground[worlds] = ground
        self._period[worlds] = self.clip_period[clip_indices]
        _, self._airborne[worlds] = touchdown_step(heights, ground, torch.zeros_like(heights, dtype=torch.bool))
        self.last_touchdown[worlds] = -1

    def pay(self, heights: torch.Tensor, step_counts: torch.Tensor) -> torch.Tensor:
        """Advance every world one step with its feet at ``heights`` ``(worlds, feet)`` after step
        ``step_counts`` ``(worlds,)`` of its episode; return each world's pay ``(worlds,)`` (float64)."""
        touched, self._airborne = touchdown_step(heights, self._ground, self._airborne)
        steps = step_counts.to(torch.int64).unsqueeze(1).expand_as(touched)
        timed = touched & (self.last_touchdown >= 0)
        stride = (steps - self.last_touchdown).to(torch.float64) * self.control_dt
        error = (stride - self._period.unsqueeze(1)) / (self.scale * self._period.unsqueeze(1))
        pay = torch.where(timed, self.weight * torch.exp(-(error**2)), torch.zeros_like(stride)).sum(dim=1)
        self.last_touchdown = torch.where(touched, steps, self.last_touchdown)
        return pay

    def pay_one(self, heights: np.ndarray, step_count: int) -> float:
        """:meth:`pay` for a batch of one world (a single env): ``heights`` ``(1, feet)``, its step count."""
        return float(self.pay(torch.from_numpy(np.asarray(heights, dtype=np.float64)), torch.tensor([step_count]))[0])


def foot_heights_from_observations(observations: np.ndarray, character: Any) -> np.ndarray:
    """``(..., feet)`` heights (m) of the feet read back from env observations ``(..., obs_size)``:
    the root's height plus each foot's height above the root (the heading frame keeps the vertical),
    e.g. to pay the strides of transitions a replay buffer stored before the pay existed.

    :param observations: :class:`~sb3_tempo.envs.HumanoidEnv` observations (not normalised).
    :param character: the env's :class:`~sb3_tempo.character.CharacterSpec`.
    """
    end_effectors = ROOT_OBSERVATION_SIZE + 2 * character.num_hinges
    columns = [end_effectors + 3 * foot + character.up_axis for foot in (2, 3)]
    observations = np.asarray(observations, dtype=np.float64)
    return observations[..., :1] + observations[..., columns]


__all__ = ["StridePay", "foot_heights_from_observations"]
