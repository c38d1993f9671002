"""The one batched core of the vector envs (any character: :class:`~sb3_tempo.envs.HumanoidEnv`'s template): :class:`BatchedHumanoidVecEnv`.

Episode bookkeeping (:class:`~sb3_tempo.envs.warp_episodes.WorldEpisodes`), the reference
clips as tensors (:class:`~sb3_tempo.envs.warp_reference.DeviceClips`), the per-step quantities
(:mod:`~sb3_tempo.envs.warp_quantities`: observations, pose errors, falls, reward), SB3's
auto-reset and info dicts (:mod:`~sb3_tempo.envs.warp_host`) live here once; a simulator
steps the physics: C MuJoCo in threads (:class:`~sb3_tempo.envs.cpu_simulation.ThreadedSimulation`,
for :class:`~sb3_tempo.envs.CMUHumanoidVecEnv`) or MuJoCo Warp
(:class:`~sb3_tempo.envs.warp_simulation.WarpSimulation`, for :class:`~sb3_tempo.envs.CMUHumanoidWarpVecEnv`).
"""

from __future__ import annotations

import numbers
from typing import Any, Callable, Iterable, Sequence

import numpy as np
import torch
from stable_baselines3.common.vec_env import VecEnv
from stable_baselines3.common.vec_env.base_vec_env import VecEnvIndices, VecEnvObs, VecEnvStepReturn

from sb3_tempo.character import CharacterSpec
from sb3_tempo.envs import warp_quantities as quantities
from sb3_tempo.envs.cmu_humanoid import HumanoidEnv
from sb3_tempo.envs.reference import anchor_steps
from sb3_tempo.envs.servo_power import WATTS_PER_KW
from sb3_tempo.envs.warp_episodes import WorldEpisodes
from sb3_tempo.envs.warp_host import checked_actions, info_dicts, pack
from sb3_tempo.envs.warp_reference import DeviceClips

#: CMUHumanoidEnv options a batched env does not take (it does not render).
RENDER_OPTIONS = ("render_mode", "render_width", "render_height", "render_reference", "reference_offset")


def check_no_rendering(env_kwargs: dict[str, Any], env_name: str) -> dict[str, Any]:
    """Return ``env_kwargs``, or raise a ValueError naming the first rendering option in them.

    :param env_kwargs: the :class:`CMUHumanoidEnv` options of a batched env.
    :param env_name: the batched env's class name, for the message.
    """
    unsupported = sorted(set(env_kwargs) & set(RENDER_OPTIONS))
    if unsupported:
        raise ValueError(f"{unsupported[0]}: {env_name} does not render; render one CMUHumanoidEnv instead")
    return env_kwargs


class BatchedHumanoidVecEnv(VecEnv):
    """``n_envs`` CMU humanoids following reference clips, stepped as one batch by a simulator.

    The one batched core of :class:`~sb3_tempo.envs.CMUHumanoidVecEnv` (C MuJoCo, a pool of
    threads) and :class:`~sb3_tempo.envs.CMUHumanoidWarpVecEnv` (MuJoCo Warp): each env behaves
    as one :class:`~sb3_tempo.envs.CMUHumanoidEnv` with the same options (see there for
    observations, actions, reset, episode end, reward and pose error, re-anchored every
    :attr:`pose_anchor_period` seconds), and the VecEnv auto-resets as SB3's ``DummyVecEnv``
    does: an ended env's ``obs`` row is its new episode's first observation, its info holds
    ``terminal_observation`` and ``TimeLimit.truncated`` (truncated and not terminated).
    Everything per step (observations, reference states, pose errors, falls, rewards, reset
    draws) is computed for all envs at once with torch on the simulator's device; the
    simulator (the ``simulation`` argument) only steps physics and resets chosen envs.

    Infos (``infos="full"``): ``qpos``, ``qvel`` (float64 rows), ``pose_error`` and its three
    parts, ``ref_time``, ``clip_index``; ``infos="minimal"`` keeps ``pose_error`` and
    ``clip_index`` only. For a batched consumer (:class:`~sb3_tempo.envs.TempoWarpRecorder`)
    the same step is also kept as tensors (:meth:`states`, :meth:`step_states`,
    :attr:`clip_indices`, :attr:`step_clip_indices`, :attr:`step_pose_errors`,
    :attr:`episode_starts`, :meth:`reference_states`).

    Randomness comes from one torch generator on the device (``seed``, :meth:`seed`): the
    same seed, ``n_envs`` and actions give the same episodes (not the same draws as
    ``CMUHumanoidEnv``'s ``np_random``). :meth:`reset_worlds` starts chosen envs at given
    clips, times and headings.

    :param template: one :class:`HumanoidEnv` with the options; it holds the model (servos
        scaled), servo map and layout, and checks the options.
    :param simulation: a function ``(template, n_envs) -> simulator`` with the interface of
        :class:`~sb3_tempo.envs.cpu_simulation.ThreadedSimulation`.
    :param torch_device: the torch device of the simulator's tensors.
    :param n_envs: number of envs.
    :param seed: seed of the reset draws (default: random).
    :param infos: ``"full"`` or ``"minimal"`` (see above).
    """

    def __init__(
        self,
        template: HumanoidEnv,
        simulation: Callable[[HumanoidEnv, int], Any],
        torch_device: torch.device,
        n_envs: int = 16,
        seed: int | None = None,
        infos: str = "full",
    ) -> None:
        if isinstance(n_envs, bool) or not isinstance(n_envs, numbers.Integral) or n_envs < 1:
            raise ValueError(f"n_envs: expected a positive int, got {n_envs!r}")
        if infos not in ("full", "minimal"):
            raise ValueError(f"infos: expected 'full' or 'minimal', got {infos!r}")
        self.template = template
        self.infos_mode = infos
        self.render_mode = None
        self.torch_device = dev = torch.device(torch_device)
        super().__init__(int(n_envs), self.template.observation_space, self.template.action_space)
        n, env = self.num_envs, self.template
        #: The simulator: the envs' physics state as tensors on the device, stepped and reset in batch.
        self.sim = simulation(env, n)
        self.character: CharacterSpec = env.character
        self.clips = DeviceClips(env.motion_library, dev)
        #: Each world's episode (clip, start time, yaw, offset, step count) and the reset draws.
        self.episodes = WorldEpisodes(self.clips, n, env.control_dt, dev, seed)
        servos, layout = env.servos, env.layout
        self._actuator_hinge = torch.as_tensor(servos.actuator_hinge, dtype=torch.int64, device=dev)
        self._ctrl_scale = torch.as_tensor(servos.ctrl_scale, dtype=torch.float64, device=dev)
        self._ctrl_shift = torch.as_tensor(servos.ctrl_shift, dtype=torch.float64, device=dev)
        ctrl_dtype = self.sim.ctrl.dtype  # float64 for C MuJoCo: the same sums as CMUHumanoidEnv's
        self._ctrl_center = torch.as_tensor(servos.ctrl_center, dtype=ctrl_dtype, device=dev) if servos.ctrl_center.any() else None
        self._end_effectors = torch.as_tensor(layout.end_effector_bodies, dtype=torch.int64, device=dev)
        self._feet = self._end_effectors[2:4]
        #: The feet's touchdown pay and clock of every world (the template's for ``n_envs`` on the
        #: device; ``None`` without ``stride_weight`` and ``observe_stride_clock``).
        self.stride_pay = env.stride_pay.for_worlds(n, dev) if env.stride_pay is not None else None
        fall = torch.zeros(layout.ngeom * layout.ngeom, dtype=torch.bool)
        if layout.fall_pairs:
            fall[torch.tensor(sorted(layout.fall_pairs))] = True
        self._fall_pairs = fall.reshape(layout.ngeom, layout.ngeom).to(dev)
        self._obs_size = int(env.observation_space.shape[0])
        #: Whether each world's episode began at the end of the last step (or at :meth:`reset`).
        self.episode_starts = torch.ones(n, dtype=torch.bool, device=dev)
        #: The clip of the episode each world's last step belonged to (before any auto-reset).
        self.step_clip_indices = torch.zeros(n, dtype=torch.int64, device=dev)
        self._step_states = torch.zeros((n, self.character.state_size), dtype=torch.float32, device=dev)
        #: ``(n_envs,)`` float64 ``pose_error`` of each world after the last step (what ``info["pose_error"]`` holds).
        self.step_pose_errors = torch.zeros(n, dtype=torch.float64, device=dev)
        self._actions: np.ndarray | None = None

    # ------------------------------------------------------------------ the template's facts
    motion_library = property(lambda self: self.template.motion_library, doc="All clips the worlds draw their episodes from.")
    motion_clip = property(lambda self: self.template.motion_library[0], doc="The library's first clip.")
    motion_type = property(lambda self: self.template.motion_library[0].motion_type, doc="The first clip's label.")
    control_freq = property(lambda self: self.template.control_freq, doc="Control steps per second (Hz).")
    control_dt = property(lambda self: self.template.control_dt, doc="Seconds per control step.")

    @property
    def pose_anchor_period(self) -> float | None:
        """Seconds between re-anchorings of the pose error's root path (as :attr:`CMUHumanoidEnv.pose_anchor_period`; read at each reset)."""
        return self.template.pose_anchor_period

    @pose_anchor_period.setter
    def pose_anchor_period(self, period: float | None) -> None:
        self.template.pose_anchor_period = period

    physics_substeps = property(lambda self: self.template.physics_substeps, doc="MuJoCo steps per control step.")
    max_episode_steps = property(lambda self: self.template.max_episode_steps, doc="Control steps before truncation (None: no limit).")
    actuator_names = property(lambda self: self.template.actuator_names, doc="Actuator names in action order.")
    # Each world's episode (device tensors of :attr:`episodes`).
    clip_indices = property(lambda self: self.episodes.clip_indices, doc="``(n_envs,)`` int64 clip of each world's episode.")
    start_times = property(lambda self: self.episodes.start_times, doc="``(n_envs,)`` clip time (s) of each world's reset.")
    yaws = property(lambda self: self.episodes.yaws, doc="``(n_envs,)`` heading turn (rad) of each world's episode.")
    offsets = property(lambda self: self.episodes.offsets, doc="``(n_envs, 3)`` position offset (m) of each world's episode.")
    step_counts = property(lambda self: self.episodes.step_counts, doc="``(n_envs,)`` control steps since each world's reset.")

    def hinge_pose_to_action(self, hinge_angles: np.ndarray) -> np.ndarray:
        """Return the actions whose servo targets are ``hinge_angles`` (see :meth:`CMUHumanoidEnv.hinge_pose_to_action`)."""
        return self.template.hinge_pose_to_action(hinge_angles)

    def action_to_hinge_pose(self, action: np.ndarray) -> np.ndarray:
        """Return the servo target angles of ``action`` (see :meth:`CMUHumanoidEnv.action_to_hinge_pose`)."""
        return self.template.action_to_hinge_pose(action)

    # ------------------------------------------------------------------ batched device views
    def states(self) -> torch.Tensor:
        """``(n_envs, state_size)`` float32 ``qpos ++ qvel`` of every world now (after auto-resets), on the device."""
        return self.sim.states()

    def observations(self) -> torch.Tensor:
        """``(n_envs, obs_size)`` float32 observations of every world now (after auto-resets), on the device."""
        return self._observations()

    def step_states(self) -> torch.Tensor:
        """``(n_envs, state_size)`` the states the last step ended in (an ended world's terminal state), on the device."""
        return self._step_states

    def reference_states(self, times_since_reset: torch.Tensor | np.ndarray | float, worlds: torch.Tensor | None = None) -> torch.Tensor:
        """Return reference states in each world's episode frame, float64 on the device.

        :param times_since_reset: ``(k,)`` seconds relative to each world's reset (negative allowed).
        :param worlds: int64 world indices ``(w,)`` (default: all).
        :return: ``(w, k, state_size)`` rows ``qpos ++ qvel`` (as :meth:`CMUHumanoidEnv.reference_state`).
        """
        worlds = torch.arange(self.num_envs, device=self.torch_device) if worlds is None else worlds.to(self.torch_device)
        times = torch.as_tensor(times_since_reset, dtype=torch.float64, device=self.torch_device).reshape(1, -1)
        qpos, qvel = self.episodes.reference(worlds, times)
        return torch.cat([qpos, qvel], dim=-1)

    # ------------------------------------------------------------------ seeding and resets
    def seed_generator(self, seed: int | None = None) -> None:
        """Seed the device generator of the reset draws (``None``: from the OS)."""
        self.episodes.seed(seed)

    def seed(self, seed: int | None = None) -> Sequence[int | None]:
        """Seed the next :meth:`reset` (SB3's convention: world ``i`` is named ``seed + i``)."""
        if seed is None:
            seed = int(np.random.randint(0, 2**31 - 1))
        self._seeds = [seed + index for index in range(self.num_envs)]
        return self._seeds

    def reset(self) -> VecEnvObs:
        """Start a new episode in every world (after :meth:`seed`: from that seed) and return the observations."""
        if self._seeds[0] is not None:
            self.seed_generator(self._seeds[0])
        forced = [options.get("clip_index") for options in self._options]
        clips = None
        if any(value is not None for value in forced):
            drawn = self.episodes.draw_clips(self.num_envs)
            for index, value in enumerate(forced):
                if value is not None:
                    drawn[index] = self.episodes.check_clip_index(value, f"options[{index}]['clip_index']")
            clips = drawn
        self._reset_seeds()
        self._reset_options()
        self.reset_worlds(torch.arange(self.num_envs, device=self.torch_device), clip_indices=clips)
        obs = self._observations()
        self._step_states = self.states()
        self.step_clip_indices = self.clip_indices.clone()
        zeros = torch.zeros(self.num_envs, device=self.torch_device)
        pose = self._pose_error()
        self.step_pose_errors = pose[0]
        host = pack(obs, (zeros, zeros, zeros, *pose), self.sim.qpos, self.sim.qvel).cpu().numpy()
        self.reset_infos = info_dicts(host[:, self._obs_size + 3 :], self.character.nq, self.infos_mode)
        return host[:, : self._obs_size].astype(np.float32)

    def reset_worlds(
        self,
        worlds: torch.Tensor | Sequence[int],
        clip_indices: torch.Tensor | Sequence[int] | None = None,
        start_times: torch.Tensor | Sequence[float] | None = None,
        yaws: torch.Tensor | Sequence[float] | None = None,
        xy_noise: torch.Tensor | Sequence[Sequence[float]] | None = None,
    ) -> torch.Tensor:
        """Start new episodes in ``worlds`` on the device and return their first observations
        ``(k, obs_size)`` (float32, on the device); what is not given is drawn as at an auto-reset.

        :param worlds: world indices.
        :param clip_indices: each world's clip (default: drawn by the library's weights).
        :param start_times: clip times (s) to start at (default: uniform, or 0 without ``random_start``).
        :param yaws: heading turns (rad) (default: uniform in [-pi, pi), or 0 without ``randomize_heading``).
        :param xy_noise: ``(k, 2)`` start offsets (m) (default: uniform in ``±position_noise``).
        """
        dev, env = self.torch_device, self.template
        worlds = torch.as_tensor(worlds, dtype=torch.int64, device=dev).reshape(-1)
        if len(worlds) == 0:
            return torch.zeros((0, self._obs_size), dtype=torch.float32, device=dev)
        qpos, qvel = self.episodes.start(
            worlds, env.random_start, env.randomize_heading, env.position_noise, clip_indices, start_times, yaws, xy_noise,
            anchor_steps(env.pose_anchor_period, env.control_freq),
        )  # fmt: skip
        ctrl = quantities.servo_controls(qpos[:, self.character.root_qpos :], self._actuator_hinge, self._ctrl_scale, self._ctrl_shift)
        self.sim.reset_worlds(worlds, qpos, qvel, ctrl)
        if self.stride_pay is not None:
            self.stride_pay.start(worlds, self.clip_indices[worlds], self._foot_heights(worlds))
        self.episode_starts[worlds] = True
        return self._observations(worlds)

    # ------------------------------------------------------------------ stepping
    def step_async(self, actions: np.ndarray) -> None:
        """Remember the ``(n_envs, 56)`` actions for :meth:`step_wait`."""
        self._actions = actions

    def step_wait(self) -> VecEnvStepReturn:
        """Run one control step in every world, auto-reset the ended ones; return SB3's ``(obs, rewards, dones, infos)``."""
        if self._actions is None:
            raise RuntimeError("step_wait: call step_async(actions) first")
        host_actions = checked_actions(self._actions, self.num_envs, self.sim.ctrl.shape[1])
        actions = torch.as_tensor(host_actions, device=self.torch_device).to(self.sim.ctrl.dtype)
        self._actions = None
        if self._ctrl_center is not None:
            actions = actions + self._ctrl_center
        self.sim.ctrl.copy_(actions)  # MuJoCo clamps ctrl to the actuators' ctrlrange [-1, 1]
        self.sim.physics()
        self.episodes.step_counts += 1
        self.episode_starts.zero_()
        self.step_clip_indices = self.clip_indices.clone()
        # before the observations, which read the stride clock this step's touchdowns set
        stride_pays = self.stride_pay.pay(self._foot_heights(), self.step_counts) if self.stride_pay is not None else None
        obs = self._observations()
        ref_qpos, _ = self.episodes.current_reference()
        pose = self._pose_error(ref_qpos)  # against the anchor before this step's, as CMUHumanoidEnv
        self.episodes.anchor_if_due(self.sim.qpos, ref_qpos, self.character.forward_axis)
        self.step_pose_errors = pose[0]
        terminated = self._has_fallen(obs)
        limit = self.max_episode_steps
        truncated = self.step_counts >= limit if limit is not None else torch.zeros_like(terminated)
        rewards = self._reward(obs)
        if stride_pays is not None:
            rewards = rewards + stride_pays.to(rewards.dtype)
        if self.template.energy_weight > 0:
            rewards = rewards - (self.template.energy_weight / WATTS_PER_KW) * self.power().to(rewards.dtype)
        rewards = torch.where(terminated, torch.zeros_like(obs[:, 0]), rewards)
        self._step_states = self.states()
        host = pack(obs, (rewards, terminated.float(), truncated.float(), *pose), self.sim.qpos, self.sim.qvel).cpu().numpy()
        obs_host = host[:, : self._obs_size].astype(np.float32)
        o = self._obs_size
        rewards_host = host[:, o].astype(np.float32)
        terminated_host, truncated_host = host[:, o + 1] > 0.5, host[:, o + 2] > 0.5
        dones = terminated_host | truncated_host
        infos = info_dicts(host[:, o + 3 :], self.character.nq, self.infos_mode)
        if dones.any():
            ended = np.flatnonzero(dones)
            for index in ended.tolist():
                infos[index]["terminal_observation"] = obs_host[index]
                infos[index]["TimeLimit.truncated"] = bool(truncated_host[index] and not terminated_host[index])
            first = self.reset_worlds(torch.as_tensor(ended, device=self.torch_device))
            obs_host = obs_host.copy()
            obs_host[ended] = first.cpu().numpy()
        return obs_host, rewards_host, dones, infos

    # ------------------------------------------------------------------ per-step quantities (device)
    def _observations(self, worlds: torch.Tensor | None = None) -> torch.Tensor:
        """``(w, obs_size)`` observations (float32) of ``worlds`` (default: all)."""
        sel = slice(None) if worlds is None else worlds
        phase = self.episodes.clip_phase(sel) if self.template.observe_phase else None
        sim = self.sim
        obs = quantities.observations(
            sim.qpos[sel], sim.qvel[sel], sim.xpos[sel], sim.xmat[sel], self.template.layout.root_body, self._end_effectors, phase,
            self.character.forward_axis,
        )
        if not self.template.observe_stride_clock:
            return obs
        clock = self.stride_pay.clock(self.step_counts[sel], sel)
        return torch.cat([obs, clock.to(obs.dtype)], dim=1)

    def _pose_error(self, ref_qpos: torch.Tensor | None = None) -> tuple[torch.Tensor, ...]:
        """``pose_error``, its root_pos, root_rot, joints parts, ``ref_time`` and the clip (each ``(n,)``, float64).

        :param ref_qpos: the worlds' current references (default: computed), before re-anchoring.
        """
        if ref_qpos is None:
            ref_qpos, _ = self.episodes.current_reference()
        parts = quantities.pose_errors(self.sim.qpos, self.episodes.anchored_reference(ref_qpos))
        return *parts, self.episodes.ref_times(), self.step_clip_indices.to(torch.float64)

    def _foot_heights(self, worlds: torch.Tensor | None = None) -> torch.Tensor:
        """``(w, feet)`` float64 heights of the feet of ``worlds`` (default: all)."""
        sel = slice(None) if worlds is None else worlds
        return self.sim.xpos[sel][:, self._feet, self.character.up_axis].to(torch.float64)

    def power(self) -> torch.Tensor:
        """``(n_envs,)`` the servos' mechanical power of every world now, in watts (as :meth:`CMUHumanoidEnv.power`)."""
        sim, servo_power, root = self.sim, self.template.servo_power, self.character
        drive = sim.act if servo_power.filtered else sim.ctrl
        return servo_power.power(drive, sim.qpos[:, root.root_qpos :], sim.qvel[:, root.root_qvel :])

    def _has_fallen(self, obs: torch.Tensor) -> torch.Tensor:
        env, sim = self.template, self.sim
        contacts = (sim.contact_geom, sim.contact_world, sim.nacon) if env.terminate_on_contact else None
        return quantities.fallen(obs, env.layout.head_z_index, env.min_head_height, contacts, self._fall_pairs)

    def _reward(self, obs: torch.Tensor) -> torch.Tensor:
        env = self.template
        ref_qpos, ref_qvel = self.episodes.current_reference()
        return quantities.velocity_reward(obs, ref_qpos, ref_qvel, self.character.forward_axis, env.alive_bonus, env.velocity_scale, env.velocity_weight)

    # ------------------------------------------------------------------ VecEnv plumbing
    def close(self) -> None:
        """Release the captured graph and the template env."""
        self.sim.close()
        self.template.close()

    def get_attr(self, attr_name: str, indices: VecEnvIndices = None) -> list[Any]:
        """Return an attribute for each world: ``clip_index`` per world, anything else shared."""
        worlds = list(self._get_indices(indices))
        if attr_name == "clip_index":
            clips = self.clip_indices.tolist()
            return [clips[i] for i in worlds]
        value = getattr(self, attr_name)
        return [value for _ in worlds]

    def set_attr(self, attr_name: str, value: Any, indices: VecEnvIndices = None) -> None:
        """Set a shared attribute (the worlds share one set of options)."""
        setattr(self, attr_name, value)

    def env_method(self, method_name: str, *method_args: Any, indices: VecEnvIndices = None, **method_kwargs: Any) -> list[Any]:
        """Call a method of this (shared) env once per requested world."""
        method = getattr(self, method_name)
        return [method(*method_args, **method_kwargs) for _ in self._get_indices(indices)]

    def env_is_wrapped(self, wrapper_class: type, indices: VecEnvIndices = None) -> list[bool]:
        """No world is wrapped by a gymnasium wrapper."""
        return [False for _ in self._get_indices(indices)]

    def _get_indices(self, indices: VecEnvIndices) -> Iterable[int]:
        if indices is None:
            return range(self.num_envs)
        if isinstance(indices, int):
            return [indices]
        return indices


__all__ = ["BatchedHumanoidVecEnv", "RENDER_OPTIONS", "check_no_rendering"]
