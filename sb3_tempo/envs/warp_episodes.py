"""Each world's episode in :class:`~sb3_tempo.envs.CMUHumanoidWarpVecEnv`, on the device: its
clip, reset clip time, heading turn, offset and step count; the reset draws (one torch generator,
in a fixed order, so that a seed repeats its episodes); and the reference in each world's
episode frame, with the pose error's re-anchored root path (as
:class:`~sb3_tempo.envs.reference.EpisodeReference` for one env)."""

from __future__ import annotations

import math
import numbers
from typing import Any, Sequence

import torch

from sb3_tempo.envs.warp_reference import DeviceClips, forward_yaw_torch, to_episode_frame


class WorldEpisodes:
    """The episodes of ``n_worlds`` worlds on ``device``.

    :param clips: the library's clips on the device.
    :param n_worlds: number of worlds.
    :param control_dt: seconds per control step.
    :param device: the torch device.
    :param seed: seed of the reset draws (``None``: from the OS).
    """

    def __init__(
        self, clips: DeviceClips, n_worlds: int, control_dt: float, device: torch.device, seed: int | None = None, chunk_steps: int = 32
    ) -> None:
        self.clips, self.control_dt, self.device = clips, control_dt, device
        #: Control steps of reference each world has computed ahead (:meth:`current_reference` reads them).
        self.chunk_steps = int(chunk_steps)
        self._chunk_qpos = torch.zeros((n_worlds, self.chunk_steps, clips.qpos.shape[-1]), dtype=torch.float64, device=device)
        self._chunk_qvel = torch.zeros((n_worlds, self.chunk_steps, clips.qvel.shape[-1]), dtype=torch.float64, device=device)
        #: The step count of each world's first chunk row (-chunk_steps: none computed for this episode).
        self._chunk_first = torch.full((n_worlds,), -self.chunk_steps, dtype=torch.int64, device=device)
        self._all_worlds = torch.arange(n_worlds, device=device)
        self.generator = torch.Generator(device=device)
        self.seed(seed)
        self.clip_indices = torch.zeros(n_worlds, dtype=torch.int64, device=device)
        self.start_times = torch.zeros(n_worlds, dtype=torch.float64, device=device)
        self.yaws = torch.zeros(n_worlds, dtype=torch.float64, device=device)
        self.offsets = torch.zeros((n_worlds, 3), dtype=torch.float64, device=device)
        self.step_counts = torch.zeros(n_worlds, dtype=torch.int64, device=device)
        #: Control steps between re-anchorings of each world's pose error (0: never).
        self.anchor_steps = torch.zeros(n_worlds, dtype=torch.int64, device=device)
        #: Whether each world's episode has been re-anchored, and its last anchor
        #: ``(agent x, y, reference x, y, cos, sin of the turn)``.
        self.anchored = torch.zeros(n_worlds, dtype=torch.bool, device=device)
        self.anchors = torch.zeros((n_worlds, 6), dtype=torch.float64, device=device)

    def seed(self, seed: int | None = None) -> None:
        """Seed the generator of the reset draws (``None``: from the OS)."""
        if seed is None:
            self.generator.seed()
        else:
            self.generator.manual_seed(int(seed))

    def check_clip_index(self, value: Any, name: str) -> int:
        """Return ``value`` as a clip index or raise a ValueError naming ``name``."""
        if isinstance(value, bool) or not isinstance(value, numbers.Integral) or not 0 <= value < len(self.clips):
            raise ValueError(f"{name}: expected an int in [0, {len(self.clips)}), got {value!r}")
        return int(value)

    def draw_clips(self, k: int) -> torch.Tensor:
        """Draw ``k`` clip indices by the library's weights."""
        if len(self.clips) == 1:  # a single clip draws nothing, as in CMUHumanoidEnv
            return torch.zeros(k, dtype=torch.int64, device=self.device)
        return torch.multinomial(self.clips.weights, k, replacement=True, generator=self.generator)

    def _uniform(self, k: int) -> torch.Tensor:
        return torch.rand(k, dtype=torch.float64, device=self.device, generator=self.generator)

    def start(
        self,
        worlds: torch.Tensor,
        random_start: bool,
        randomize_heading: bool,
        position_noise: float,
        clip_indices: torch.Tensor | Sequence[int] | None = None,
        start_times: torch.Tensor | Sequence[float] | None = None,
        yaws: torch.Tensor | Sequence[float] | None = None,
        xy_noise: torch.Tensor | Sequence[Sequence[float]] | None = None,
        anchor_steps: int | None = None,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Begin new episodes in ``worlds`` (non-empty); what is not given is drawn, in the order clip, time, yaw, noise.
        Return their first reference states ``(k, nq)``, ``(k, nv)`` in the episode frame (where they start).

        The clip is evaluated once per reset, for the first :attr:`chunk_steps` steps of each
        new episode together (the start state, the offset that puts it at the origin and the
        reference the next steps read), with the values :meth:`reference` gives.

        :param worlds: int64 world indices ``(k,)`` on the device.
        :param random_start: draw start times uniform in the clip (else 0).
        :param randomize_heading: draw yaws uniform in [-pi, pi) (else 0).
        :param position_noise: half-width (m) of the drawn xy offsets.
        :param clip_indices: each world's clip; :param start_times: clip times (s);
        :param yaws: heading turns (rad); :param xy_noise: ``(k, 2)`` start offsets (m).
        :param anchor_steps: control steps between re-anchorings of the pose error (``None``: never).
        """
        dev, k = self.device, len(worlds)
        f64 = dict(dtype=torch.float64, device=dev)
        clip = self.draw_clips(k) if clip_indices is None else torch.as_tensor(clip_indices, dtype=torch.int64, device=dev)
        if clip.min() < 0 or clip.max() >= len(self.clips):
            raise ValueError(f"clip_indices: expected ints in [0, {len(self.clips)}), got {clip.tolist()}")
        if start_times is None:
            start = self._uniform(k) * self.clips.duration[clip] if random_start else torch.zeros(k, **f64)
        else:
            start = torch.as_tensor(start_times, **f64)
        if yaws is None:
            yaw = (2.0 * self._uniform(k) - 1.0) * math.pi if randomize_heading else torch.zeros(k, **f64)
        else:
            yaw = torch.as_tensor(yaws, **f64)
        if xy_noise is None:
            noise = (2.0 * self._uniform(2 * k).reshape(k, 2) - 1.0) * position_noise if position_noise else torch.zeros((k, 2), **f64)
        else:
            noise = torch.as_tensor(xy_noise, **f64).reshape(k, 2)
        times = torch.arange(self.chunk_steps, device=dev).to(torch.float64).unsqueeze(0) * self.control_dt
        shape = (k, self.chunk_steps)
        # the same sums as reference(): times since reset + start time, row 0 the start itself
        qpos, qvel = self.clips.qpos_qvel_at(clip.unsqueeze(1).expand(shape), (times + start.unsqueeze(1)).expand(shape))
        c, s = torch.cos(yaw), torch.sin(yaw)
        x, y = qpos[:, 0, 0], qpos[:, 0, 1]
        offset = torch.zeros((k, 3), **f64)
        offset[:, 0] = -(c * x - s * y) + noise[:, 0]
        offset[:, 1] = -(s * x + c * y) + noise[:, 1]
        qpos, qvel = to_episode_frame(qpos, qvel, yaw.unsqueeze(1), offset.unsqueeze(1))
        self.clip_indices[worlds], self.start_times[worlds], self.yaws[worlds], self.offsets[worlds] = clip, start, yaw, offset
        self.step_counts[worlds] = 0
        self._chunk_qpos[worlds], self._chunk_qvel[worlds] = qpos, qvel
        self._chunk_first[worlds] = 0
        self.anchor_steps[worlds] = int(anchor_steps or 0)
        self.anchored[worlds] = False
        return qpos[:, 0], qvel[:, 0]

    def reference(self, worlds: torch.Tensor, times: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``(w, k)`` times since reset -> reference qpos ``(w, k, nq)``, qvel ``(w, k, nv)`` in the episode frame.

        :param worlds: int64 world indices ``(w,)``; :param times: seconds since each world's reset.
        """
        shape = (len(worlds), times.shape[-1])
        clip = self.clip_indices[worlds].unsqueeze(1).expand(shape)
        t = (times + self.start_times[worlds].unsqueeze(1)).expand(shape)
        qpos, qvel = self.clips.qpos_qvel_at(clip, t)
        return to_episode_frame(qpos, qvel, self.yaws[worlds].unsqueeze(1), self.offsets[worlds].unsqueeze(1))

    def current_reference(self) -> tuple[torch.Tensor, torch.Tensor]:
        """Every world's reference ``(qpos, qvel)`` now, each ``(n_worlds, nq / nv)``.

        Read from each world's chunk of :attr:`chunk_steps` steps computed ahead (the same values as
        :meth:`reference` at ``step_counts * control_dt``); when a world's chunk runs out, the
        chunks of all worlds past half of theirs are computed anew in one batch, so that worlds
        share their recomputations.
        """
        row = self.step_counts - self._chunk_first
        if bool((row >= self.chunk_steps).any()):
            due = (row >= self.chunk_steps // 2).nonzero().squeeze(1)
            ahead = torch.arange(self.chunk_steps, device=self.device)
            first = self.step_counts[due]
            times = (first.unsqueeze(1) + ahead).to(torch.float64) * self.control_dt
            self._chunk_qpos[due], self._chunk_qvel[due] = self.reference(due, times)
            self._chunk_first[due] = first
            row = self.step_counts - self._chunk_first
        return self._chunk_qpos[self._all_worlds, row], self._chunk_qvel[self._all_worlds, row]

    def anchored_reference(self, ref_qpos: torch.Tensor) -> torch.Tensor:
        """Return a copy of every world's reference qpos ``(n_worlds, nq)`` whose root ``x, y`` follow
        the reference's path since the world's last anchor, from the agent's root there (the pose error's reference)."""
        ax, ay, bx, by, c, s = self.anchors.unbind(1)
        rx, ry = ref_qpos[:, 0] - bx, ref_qpos[:, 1] - by
        out = ref_qpos.clone()
        out[:, 0] = torch.where(self.anchored, ax + c * rx - s * ry, ref_qpos[:, 0])
        out[:, 1] = torch.where(self.anchored, ay + s * rx + c * ry, ref_qpos[:, 1])
        return out

    def anchor_if_due(self, qpos: torch.Tensor, ref_qpos: torch.Tensor, forward_axis: int) -> None:
        """Re-anchor the worlds whose step count is a multiple of their anchor period on their agent's root and heading.

        :param qpos: ``(n_worlds, nq)`` the agents' states; :param ref_qpos: ``(n_worlds, nq)`` their (unanchored) references.
        :param forward_axis: the root body's facing axis (the heading's).
        """
        due = (self.anchor_steps > 0) & (torch.remainder(self.step_counts, self.anchor_steps.clamp(min=1)) == 0)
        if not bool(due.any()):
            return
        root, ref = qpos[:, :7].to(torch.float64), ref_qpos[:, :7].to(torch.float64)
        turn = forward_yaw_torch(root[:, 3:7], forward_axis) - forward_yaw_torch(ref[:, 3:7], forward_axis)
        new = torch.stack([root[:, 0], root[:, 1], ref[:, 0], ref[:, 1], torch.cos(turn), torch.sin(turn)], dim=1)
        self.anchors = torch.where(due.unsqueeze(1), new, self.anchors)
        self.anchored |= due

    def ref_times(self, sel: Any = slice(None)) -> torch.Tensor:
        """Clip time (s) of each world's reference now: reset time + time since reset."""
        return self.start_times[sel] + self.step_counts[sel].to(torch.float64) * self.control_dt

    def clip_phase(self, sel: Any) -> torch.Tensor:
        """Cycle phase in [0, 1) of each selected world's clip now."""
        clip = self.clip_indices[sel]
        t = self.ref_times(sel)
        duration = self.clips.duration[clip]
        looped = torch.remainder(t / duration, 1.0)
        held = (t / duration).clamp(0.0, 1.0)
        return torch.where(self.clips.loop[clip], looped, held)


__all__ = ["WorldEpisodes"]
