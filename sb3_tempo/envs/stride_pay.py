"""A pay for stepping at the clip's cadence: :class:`StridePay`.

Each time a foot comes down (:func:`sb3_tempo.strides.touchdown_step`, the rule that measures
a policy's strides), the env pays ``stride_weight * exp(-((stride - period) / (stride_scale * period))^2)``
with ``stride`` the time since that foot's previous touchdown and ``period`` the episode's clip's
gait period, both measured from the feet as :mod:`sb3_tempo.strides` measures them. A foot's
first touchdown after a reset is not paid (it has no stride yet). The pay looks at the feet
only, so it asks for the clip's tempo and leaves the pose to the motion prior.

Paid per touchdown, it pays per second ``feet / stride`` times that Gaussian: quicker strides
come down more often, so the pay per second peaks a little short of the clip's period, the
more so the wider the tolerance (``stride_scale`` 0.2: at 0.98 of the period; 0.35: 0.93; 0.5:
0.85), while a wider tolerance still pays a gait far from the clip's (at two thirds of the
period: 6 % of a touchdown's most at 0.2, 40 % at 0.35).

The same touchdown state is the **stride clock** (:meth:`StridePay.clock`), which the env appends
to the observation with ``observe_stride_clock``: each foot's time since its last touchdown (since
the reset before its first), in clip periods, capped at :data:`CLOCK_CAP`. Without it a policy and
its critics cannot see how long ago a foot came down, so they cannot tell a swing the pay will
reward from one it will not (``benchmarks/results/efficacy/FINDINGS.md`` §21).

One implementation for every env: the state is arrays over ``(worlds, feet)``, numpy for a single
:class:`~sb3_tempo.envs.HumanoidEnv` (a batch of one) and torch tensors on the simulator's
device for the batched envs.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch

from sb3_tempo.envs.layout import end_effector_observation_index
from sb3_tempo.strides import clip_gait, touchdown_step

#: The stride clock's largest value, in clip periods (a foot that stays down longer reads this).
CLOCK_CAP = 2.0


class StridePay:
    """The stride pay's state and rule for ``n_worlds`` characters following clips of one library.

    The state lives in numpy arrays (``device=None``: a single env, where torch's per-call cost
    would exceed the physics') or torch tensors on ``device`` (the batched envs); the same code
    runs on both.

    :param model: the character's ``mujoco.MjModel`` (its feet are ``end_effectors[2:4]``).
    :param character: its :class:`~sb3_tempo.character.CharacterSpec`.
    :param library: the env's :class:`~sb3_tempo.motion.MotionLibrary`.
    :param control_dt: seconds per control step.
    :param weight: the pay for a stride of exactly the clip's period (0: the clock alone, no pay).
    :param scale: the tolerance as a fraction of the clip's period.
    :param n_worlds: how many characters.
    :param device: ``None`` for numpy arrays, else the torch device of the state.
    :raises ValueError: a clip whose feet show no stride (it has no cadence to ask for).
    """

    def __init__(
        self, model: Any, character: Any, library: Any, control_dt: float, weight: float, scale: float, n_worlds: int = 1, device: Any = None
    ) -> None:
        grounds, periods = [], []
        for index, clip in enumerate(library):
            ground, period = clip_gait(model, character, clip, control_dt)
            if period is None:
                raise ValueError(
                    f"stride_weight / observe_stride_clock: clip {index} ({clip.motion_type!r}) shows no strides to time; "
                    "use neither for it"
                )
            grounds.append(ground)
            periods.append(period)
        self._configure(np.asarray(grounds), np.asarray(periods), control_dt, weight, scale, n_worlds, device)

    def for_worlds(self, n_worlds: int, device: Any = None) -> "StridePay":
        """The same pay (clips, weight, tolerance) for ``n_worlds`` new characters on ``device``
        (``None``: numpy), without measuring the clips' gait again."""
        pay = object.__new__(StridePay)
        host = lambda values: values.cpu().numpy() if isinstance(values, torch.Tensor) else values  # noqa: E731
        pay._configure(host(self.clip_ground), host(self.clip_period), self.control_dt, self.weight, self.scale, n_worlds, device)
        return pay

    def _configure(self, grounds: np.ndarray, periods: np.ndarray, control_dt: float, weight: float, scale: float, n_worlds: int, device: Any) -> None:
        self.device = None if device is None else torch.device(device)
        self._xp = np if self.device is None else torch
        self.control_dt = float(control_dt)
        self.weight, self.scale = float(weight), float(scale)
        #: ``(clips, feet)`` each clip's flat-foot heights (m) and ``(clips,)`` its gait period (s).
        self.clip_ground = self._floats(grounds)
        self.clip_period = self._floats(periods)
        feet = self.clip_ground.shape[1]
        self._ground = self._floats(np.zeros((n_worlds, feet)))
        self._period = self._floats(np.ones(n_worlds))
        self._airborne = self._floats(np.zeros((n_worlds, feet))) > 0
        #: ``(worlds, feet)`` each foot's last touchdown, in control steps since the reset (-1: none yet).
        self.last_touchdown = self._floats(np.full((n_worlds, feet), -1.0))

    def _floats(self, values: Any) -> Any:
        """``values`` as float64 in the state's kind (numpy, or torch on :attr:`device`)."""
        if self.device is None:
            return np.asarray(values, dtype=np.float64)
        return torch.as_tensor(values, dtype=torch.float64, device=self.device)

    def _indices(self, values: Any) -> Any:
        if self.device is None:
            return np.asarray(values, dtype=np.int64)
        return torch.as_tensor(values, dtype=torch.int64, device=self.device)

    def start(self, worlds: Any, clip_indices: Any, heights: Any) -> None:
        """Begin new episodes in ``worlds`` (indices or a slice) on clips ``clip_indices`` with feet at ``heights``."""
        clip_indices, heights = self._indices(clip_indices), self._floats(heights)
        ground = self.clip_ground[clip_indices]
        self._ground[worlds] = ground
        self._period[worlds] = self.clip_period[clip_indices]
        _, self._airborne[worlds] = touchdown_step(heights, ground, heights < -np.inf)
        self.last_touchdown[worlds] = -1.0

    def pay(self, heights: Any, step_counts: Any) -> Any:
        """Advance every world one step with its feet at ``heights`` ``(worlds, feet)`` after step
        ``step_counts`` ``(worlds,)`` of its episode; return each world's pay ``(worlds,)`` (float64)."""
        xp = self._xp
        touched, self._airborne = touchdown_step(self._floats(heights), self._ground, self._airborne)
        steps = self._floats(step_counts)[:, None]
        timed = touched & (self.last_touchdown >= 0)
        period = self._period[:, None]
        error = ((steps - self.last_touchdown) * self.control_dt - period) / (self.scale * period)
        pay = xp.where(timed, self.weight * xp.exp(-(error**2)), 0.0).sum(axis=1)
        self.last_touchdown = xp.where(touched, steps, self.last_touchdown)
        return pay

    def pay_one(self, heights: Any, step_count: int) -> float:
        """:meth:`pay` for a batch of one world (a single env): ``heights`` ``(1, feet)``, its step count."""
        return float(self.pay(heights, [step_count])[0])

    def episode_pays(self, heights: np.ndarray, fell: bool = False) -> np.ndarray:
        """The pay of each step ``(T - 1,)`` (float64) of one episode whose feet pass ``heights``
        ``(T, feet)`` (row 0: the reset) on clip 0, as the env pays it: nothing on a step that falls.

        :param heights: the feet's heights, one row for the reset and one per step (one world).
        :param fell: whether the episode's last step fell.
        """
        self.start(slice(None), np.array([0]), heights[:1])
        pays = np.array([self.pay_one(heights[step : step + 1], step) for step in range(1, len(heights))])
        if fell and len(pays):
            pays[-1] = 0.0
        return pays

    def clock(self, step_counts: Any, worlds: Any = slice(None)) -> Any:
        """``(w, feet)`` float64 stride clock of ``worlds`` at ``step_counts`` ``(w,)`` (after the
        :meth:`pay` of that step, or the :meth:`start` of the episode): each foot's time since its
        last touchdown, or since the reset before its first, over the clip's period, at most
        :data:`CLOCK_CAP`."""
        xp = self._xp
        last = self.last_touchdown[worlds]
        since = self._floats(step_counts)[:, None] - xp.where(last >= 0, last, xp.zeros_like(last))
        return xp.clip(since * self.control_dt / self._period[worlds][:, None], 0.0, CLOCK_CAP)


def foot_heights_from_observations(observations: np.ndarray, character: Any) -> np.ndarray:
    """``(..., feet)`` heights (m) of the feet read back from env observations ``(..., obs_size)``:
    the root's height plus each foot's height above the root (the heading frame keeps the vertical),
    e.g. to pay the strides of transitions a replay buffer stored before the pay existed.

    :param observations: :class:`~sb3_tempo.envs.HumanoidEnv` observations (not normalised).
    :param character: the env's :class:`~sb3_tempo.character.CharacterSpec`.
    """
    columns = [end_effector_observation_index(character, foot, character.up_axis) for foot in (2, 3)]
    observations = np.asarray(observations, dtype=np.float64)
    return observations[..., :1] + observations[..., columns]


__all__ = ["CLOCK_CAP", "StridePay", "foot_heights_from_observations"]
