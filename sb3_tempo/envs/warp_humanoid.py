"""``CMUHumanoidWarpVecEnv``: many CMU humanoids in one MuJoCo Warp batch, as an SB3 ``VecEnv``.

The semantics are :class:`~sb3_tempo.envs.CMUHumanoidEnv`'s (observations, actions and the
servo mapping, control and physics rates, reference state initialisation with random heading,
falls, time limit, pose error, native reward, ``info`` keys); the simulator is
``mujoco_warp`` (``pip install -e ".[gpu]"``) on one warp device, and everything per step
(observations, reference states, pose errors, falls, rewards, auto-resets) is computed there
with torch on the same memory. The host receives one packed array per step (plus the reset
observations on steps where an episode ended) and builds SB3's list of info dicts from it.

MuJoCo Warp computes in float32 (C MuJoCo in float64), so trajectories from the same state and
actions agree closely for tens of steps and then drift apart as any chaotic simulation does;
``tests/envs/test_warp_env.py`` states the tolerance.
"""

from __future__ import annotations

import math
import numbers
import os
import warnings
from typing import Any, Iterable, Sequence

import numpy as np
import torch
from stable_baselines3.common.vec_env import VecEnv
from stable_baselines3.common.vec_env.base_vec_env import VecEnvIndices, VecEnvObs, VecEnvStepReturn

from sb3_tempo.character import CharacterSpec
from sb3_tempo.envs import warp_quantities as quantities
from sb3_tempo.envs.cmu_humanoid import CMUHumanoidEnv
from sb3_tempo.envs.warp_reference import DeviceClips, to_episode_frame
from sb3_tempo.motion import MotionClip, MotionLibrary

#: What ``pip`` installs for this env.
WARP_REQUIREMENT = 'mujoco-warp>=4.0 (pip install -e ".[gpu]")'
#: Info keys of ``infos="full"`` (besides SB3's ``terminal_observation``/``TimeLimit.truncated``).
FULL_INFO_KEYS = ("qpos", "qvel", "pose_error", "pose_error/root_pos", "pose_error/root_rot", "pose_error/joints", "ref_time", "clip_index")
MINIMAL_INFO_KEYS = ("pose_error", "clip_index")


def import_warp() -> tuple[Any, Any]:
    """Return the ``(warp, mujoco_warp)`` modules, or raise an ImportError naming the extra to install."""
    try:
        import mujoco_warp
        import warp
    except ImportError as exc:
        raise ImportError(f"CMUHumanoidWarpVecEnv needs {WARP_REQUIREMENT}: {exc}") from exc
    return warp, mujoco_warp


def default_device() -> str:
    """``"cuda:0"`` where warp sees a GPU, else ``"cpu"``."""
    wp, _ = import_warp()
    return "cuda:0" if wp.is_cuda_available() else "cpu"


class CMUHumanoidWarpVecEnv(VecEnv):
    """``n_envs`` CMU humanoids following reference clips, simulated together by MuJoCo Warp.

    Each world behaves as one :class:`~sb3_tempo.envs.CMUHumanoidEnv` with the same options
    (see there for observations, actions, reset, episode end, reward and pose error), and the
    VecEnv auto-resets as SB3's ``DummyVecEnv`` does: an ended world's ``obs`` row is its new
    episode's first observation, its info holds ``terminal_observation`` and
    ``TimeLimit.truncated`` (truncated and not terminated). Resets run on the device for all
    ending worlds at once (reference states drawn, written and forwarded there).

    Infos (``infos="full"``): ``qpos``, ``qvel`` (float64 rows), ``pose_error`` and its three
    parts, ``ref_time``, ``clip_index``; ``infos="minimal"`` keeps ``pose_error`` and
    ``clip_index`` only. For a device-side consumer the same step is also kept batched on the
    device (:meth:`states`, :meth:`step_states`, :attr:`clip_indices`, :attr:`step_clip_indices`,
    :attr:`episode_starts`, :meth:`reference_states`).

    Randomness comes from one torch generator on the device (``seed``, :meth:`seed`): the
    same seed, ``n_envs`` and actions give the same episodes (not the same draws as
    ``CMUHumanoidEnv``'s ``np_random``). :meth:`reset_worlds` starts chosen worlds at given
    clips, times and headings.

    :param motion: as :class:`CMUHumanoidEnv` (a name, path, clip, list or MotionLibrary).
    :param n_envs: number of worlds.
    :param device: warp device (``"cpu"``, ``"cuda:0"``, ...); default: the GPU if there is one.
    :param seed: seed of the reset draws (default: random).
    :param infos: ``"full"`` or ``"minimal"`` (see above).
    :param nconmax: contacts allocated per world (default: mujoco_warp's for the model).
    :param njmax: constraint rows allocated per world (default: mujoco_warp's for the model).
    :param cuda_graph: on CUDA, replay one control step's physics as a captured CUDA graph.
    :param env_kwargs: the :class:`CMUHumanoidEnv` options ``control_freq``, ``physics_timestep``,
        ``time_limit``, ``random_start``, ``randomize_heading``, ``position_noise``,
        ``observe_phase``, ``min_head_height``, ``terminate_on_contact``, ``alive_bonus``,
        ``velocity_scale``, ``motion_weights``, ``servo_stiffness_scale``,
        ``servo_damping_ratio``, ``force_limit_scale`` (rendering is not supported).
    """

    def __init__(
        self,
        motion: str | os.PathLike | MotionClip | MotionLibrary | Sequence[str | os.PathLike | MotionClip] = "walk",
        n_envs: int = 16,
        device: str | None = None,
        seed: int | None = None,
        infos: str = "full",
        nconmax: int | None = None,
        njmax: int | None = None,
        cuda_graph: bool = True,
        **env_kwargs: Any,
    ) -> None:
        wp, mjw = import_warp()
        self._wp, self._mjw = wp, mjw
        if isinstance(n_envs, bool) or not isinstance(n_envs, numbers.Integral) or n_envs < 1:
            raise ValueError(f"n_envs: expected a positive int, got {n_envs!r}")
        if infos not in ("full", "minimal"):
            raise ValueError(f"infos: expected 'full' or 'minimal', got {infos!r}")
        unsupported = sorted(set(env_kwargs) & {"render_mode", "render_width", "render_height", "render_reference", "reference_offset"})
        if unsupported:
            raise ValueError(f"{unsupported[0]}: CMUHumanoidWarpVecEnv does not render; render one CMUHumanoidEnv instead")
        # One host CMUHumanoidEnv checks the options alike and holds the model, servo map and layout.
        self.template = CMUHumanoidEnv(motion=motion, **env_kwargs)
        self.infos_mode = infos
        self.render_mode = None
        self.device = str(wp.get_device(device if device is not None else default_device()))
        self.torch_device = torch.device(wp.device_to_torch(self.device))
        super().__init__(int(n_envs), self.template.observation_space, self.template.action_space)
        self._build_simulation(nconmax, njmax, cuda_graph)
        self._build_constants()
        n, dev = self.num_envs, self.torch_device
        self._generator = torch.Generator(device=dev)
        self.seed_generator(seed)
        # Episode state of each world (device).
        self.clip_indices = torch.zeros(n, dtype=torch.int64, device=dev)
        self.start_times = torch.zeros(n, dtype=torch.float64, device=dev)
        self.yaws = torch.zeros(n, dtype=torch.float64, device=dev)
        self.offsets = torch.zeros((n, 3), dtype=torch.float64, device=dev)
        self.step_counts = torch.zeros(n, dtype=torch.int64, device=dev)
        #: Whether each world's episode began at the end of the last step (or at :meth:`reset`).
        self.episode_starts = torch.ones(n, dtype=torch.bool, device=dev)
        #: The clip of the episode each world's last step belonged to (before any auto-reset).
        self.step_clip_indices = torch.zeros(n, dtype=torch.int64, device=dev)
        self._step_states = torch.zeros((n, self.character.state_size), dtype=torch.float32, device=dev)
        self._actions: np.ndarray | None = None

    # ------------------------------------------------------------------ construction
    def _build_simulation(self, nconmax: int | None, njmax: int | None, cuda_graph: bool) -> None:
        wp, mjw = self._wp, self._mjw
        model = self.template.model
        with wp.ScopedDevice(self.device):
            self.mjw_model = mjw.put_model(model)
            self.mjw_data = mjw.make_data(model, nworld=self.num_envs, nconmax=nconmax, njmax=njmax)
        data = self.mjw_data
        # torch views of the warp arrays (same memory)
        self._qpos, self._qvel = wp.to_torch(data.qpos), wp.to_torch(data.qvel)
        self._ctrl, self._act = wp.to_torch(data.ctrl), wp.to_torch(data.act) if model.na else None
        self._xpos, self._xmat = wp.to_torch(data.xpos), wp.to_torch(data.xmat)
        self._contact_geom = wp.to_torch(data.contact.geom)
        self._contact_world = wp.to_torch(data.contact.worldid)
        self._nacon = wp.to_torch(data.nacon)
        self._reset_mask = torch.zeros(self.num_envs, dtype=torch.bool, device=self.torch_device)
        self._reset_mask_wp = wp.from_torch(self._reset_mask, dtype=wp.bool)
        self._stream = wp.stream_from_torch(torch.cuda.current_stream(self.torch_device)) if self.torch_device.type == "cuda" else None
        self._use_graph = bool(cuda_graph) and self.torch_device.type == "cuda"
        self._graph = None

    def _build_constants(self) -> None:
        env, dev = self.template, self.torch_device
        self.character: CharacterSpec = env.character
        self.clips = DeviceClips(env.motion_library, dev)
        # The template's servo map and layout (see CMUHumanoidEnv._index_model/_init_servo_mapping).
        self._actuator_hinge = torch.as_tensor(env._actuator_hinge, dtype=torch.int64, device=dev)
        self._ctrl_scale = torch.as_tensor(env._ctrl_scale, dtype=torch.float64, device=dev)
        self._ctrl_shift = torch.as_tensor(env._ctrl_shift, dtype=torch.float64, device=dev)
        self._root_body = int(env._root_body)
        self._end_effectors = torch.as_tensor(env._end_effector_bodies, dtype=torch.int64, device=dev)
        self._head_z_index = int(env._head_z_index)
        ngeom = int(env._ngeom)
        fall = torch.zeros(ngeom * ngeom, dtype=torch.bool)
        if env._fall_pairs:
            fall[torch.tensor(sorted(env._fall_pairs))] = True
        self._fall_pairs = fall.reshape(ngeom, ngeom).to(dev)
        self._obs_size = int(env.observation_space.shape[0])

    # ------------------------------------------------------------------ the template's facts
    motion_library = property(lambda self: self.template.motion_library, doc="All clips the worlds draw their episodes from.")
    motion_clip = property(lambda self: self.template.motion_library[0], doc="The library's first clip.")
    motion_type = property(lambda self: self.template.motion_library[0].motion_type, doc="The first clip's label.")
    control_freq = property(lambda self: self.template.control_freq, doc="Control steps per second (Hz).")
    control_dt = property(lambda self: self.template.control_dt, doc="Seconds per control step.")
    physics_substeps = property(lambda self: self.template.physics_substeps, doc="MuJoCo steps per control step.")
    max_episode_steps = property(lambda self: self.template.max_episode_steps, doc="Control steps before truncation (None: no limit).")
    actuator_names = property(lambda self: self.template.actuator_names, doc="Actuator names in action order.")

    def hinge_pose_to_action(self, hinge_angles: np.ndarray) -> np.ndarray:
        """Return the actions whose servo targets are ``hinge_angles`` (see :meth:`CMUHumanoidEnv.hinge_pose_to_action`)."""
        return self.template.hinge_pose_to_action(hinge_angles)

    def action_to_hinge_pose(self, action: np.ndarray) -> np.ndarray:
        """Return the servo target angles of ``action`` (see :meth:`CMUHumanoidEnv.action_to_hinge_pose`)."""
        return self.template.action_to_hinge_pose(action)

    # ------------------------------------------------------------------ batched device views
    def states(self) -> torch.Tensor:
        """``(n_envs, state_size)`` float32 ``qpos ++ qvel`` of every world now (after auto-resets), on the device."""
        return torch.cat([self._qpos, self._qvel], dim=1)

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
        qpos, qvel = self._reference(worlds, times)
        return torch.cat([qpos, qvel], dim=-1)

    def _reference(self, worlds: torch.Tensor, times: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``(w, k)`` times since reset -> reference qpos ``(w, k, nq)``, qvel ``(w, k, nv)`` in the episode frame."""
        shape = (len(worlds), times.shape[-1])
        clip = self.clip_indices[worlds].unsqueeze(1).expand(shape)
        t = (times + self.start_times[worlds].unsqueeze(1)).expand(shape)
        qpos, qvel = self.clips.qpos_qvel_at(clip, t)
        return to_episode_frame(qpos, qvel, self.yaws[worlds].unsqueeze(1), self.offsets[worlds].unsqueeze(1))

    # ------------------------------------------------------------------ seeding and resets
    def seed_generator(self, seed: int | None = None) -> None:
        """Seed the device generator of the reset draws (``None``: from the OS)."""
        if seed is None:
            self._generator.seed()
        else:
            self._generator.manual_seed(int(seed))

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
            drawn = self._draw_clips(self.num_envs)
            for index, value in enumerate(forced):
                if value is not None:
                    drawn[index] = self._check_clip_index(value, f"options[{index}]['clip_index']")
            clips = drawn
        self._reset_seeds()
        self._reset_options()
        self.reset_worlds(torch.arange(self.num_envs, device=self.torch_device), clip_indices=clips)
        obs = self._observations()
        self._step_states = self.states()
        self.step_clip_indices = self.clip_indices.clone()
        zeros = torch.zeros(self.num_envs, device=self.torch_device)
        host = self._pack(obs, zeros, zeros, zeros, *self._pose_error()).cpu().numpy()
        self.reset_infos = self._infos(host[:, self._obs_size + 3 :])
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
        k = len(worlds)
        if k == 0:
            return torch.zeros((0, self._obs_size), dtype=torch.float32, device=dev)
        f64 = dict(dtype=torch.float64, device=dev)
        # Draw in a fixed order (clip, time, yaw, noise), so that a seed repeats its episodes.
        clip = self._draw_clips(k) if clip_indices is None else torch.as_tensor(clip_indices, dtype=torch.int64, device=dev)
        if clip.min() < 0 or clip.max() >= len(self.clips):
            raise ValueError(f"clip_indices: expected ints in [0, {len(self.clips)}), got {clip.tolist()}")
        if start_times is None:
            start = self._uniform(k) * self.clips.duration[clip] if env.random_start else torch.zeros(k, **f64)
        else:
            start = torch.as_tensor(start_times, **f64)
        if yaws is None:
            yaw = (2.0 * self._uniform(k) - 1.0) * math.pi if env.randomize_heading else torch.zeros(k, **f64)
        else:
            yaw = torch.as_tensor(yaws, **f64)
        if xy_noise is None:
            noise = (2.0 * self._uniform(2 * k).reshape(k, 2) - 1.0) * env.position_noise if env.position_noise else torch.zeros((k, 2), **f64)
        else:
            noise = torch.as_tensor(xy_noise, **f64).reshape(k, 2)
        start_qpos, _ = self.clips.qpos_qvel_at(clip, start)
        c, s = torch.cos(yaw), torch.sin(yaw)
        x, y = start_qpos[:, 0], start_qpos[:, 1]
        offset = torch.zeros((k, 3), **f64)
        offset[:, 0] = -(c * x - s * y) + noise[:, 0]
        offset[:, 1] = -(s * x + c * y) + noise[:, 1]
        self.clip_indices[worlds], self.start_times[worlds], self.yaws[worlds], self.offsets[worlds] = clip, start, yaw, offset
        self.step_counts[worlds] = 0
        qpos, qvel = self._reference(worlds, torch.zeros((1, 1), **f64))
        qpos, qvel = qpos[:, 0], qvel[:, 0]
        ctrl = self._hinges_to_ctrl(qpos[:, self.character.root_qpos :])
        # mj_resetData for these worlds, the reference state, the servos settled on it, then
        # positions, velocities and contacts made current (what step() expects to start from).
        self._reset_mask.zero_()
        self._reset_mask[worlds] = True
        with self._warp_scope():
            self._mjw.reset_data(self.mjw_model, self.mjw_data, reset=self._reset_mask_wp)
        self._qpos[worlds] = qpos.to(torch.float32)
        self._qvel[worlds] = qvel.to(torch.float32)
        self._ctrl[worlds] = ctrl
        if self._act is not None:
            self._act[worlds] = ctrl
        with self._warp_scope():
            self._mjw.step1(self.mjw_model, self.mjw_data)
        self.episode_starts[worlds] = True
        return self._observations(worlds)

    def _check_clip_index(self, value: Any, name: str) -> int:
        if isinstance(value, bool) or not isinstance(value, numbers.Integral) or not 0 <= value < len(self.clips):
            raise ValueError(f"{name}: expected an int in [0, {len(self.clips)}), got {value!r}")
        return int(value)

    def _draw_clips(self, k: int) -> torch.Tensor:
        if len(self.clips) == 1:  # a single clip draws nothing, as in CMUHumanoidEnv
            return torch.zeros(k, dtype=torch.int64, device=self.torch_device)
        return torch.multinomial(self.clips.weights, k, replacement=True, generator=self._generator)

    def _uniform(self, k: int) -> torch.Tensor:
        return torch.rand(k, dtype=torch.float64, device=self.torch_device, generator=self._generator)

    def _hinges_to_ctrl(self, hinges: torch.Tensor) -> torch.Tensor:
        """Servo controls (float32, clipped to [-1, 1]) targeting ``(k, 56)`` hinge angles."""
        ctrl = hinges[:, self._actuator_hinge] * self._ctrl_scale + self._ctrl_shift
        return ctrl.clamp(-1.0, 1.0).to(torch.float32)

    # ------------------------------------------------------------------ stepping
    def step_async(self, actions: np.ndarray) -> None:
        """Remember the ``(n_envs, 56)`` actions for :meth:`step_wait`."""
        self._actions = actions

    def step_wait(self) -> VecEnvStepReturn:
        """Run one control step in every world, auto-reset the ended ones; return SB3's ``(obs, rewards, dones, infos)``."""
        if self._actions is None:
            raise RuntimeError("step_wait: call step_async(actions) first")
        host_actions = np.asarray(self._actions, dtype=np.float32)
        if host_actions.shape != (self.num_envs, self._ctrl.shape[1]):
            raise ValueError(f"actions: expected shape ({self.num_envs}, {self._ctrl.shape[1]}), got {host_actions.shape}")
        if not np.isfinite(host_actions).all():
            raise ValueError(f"actions: expected finite values, got NaN or inf for envs {np.flatnonzero(~np.isfinite(host_actions).all(axis=1)).tolist()}")
        actions = torch.as_tensor(host_actions, device=self.torch_device)
        self._actions = None
        self._ctrl.copy_(actions)  # MuJoCo clamps ctrl to the actuators' ctrlrange [-1, 1]
        self._physics()
        self.step_counts += 1
        self.episode_starts.zero_()
        self.step_clip_indices = self.clip_indices.clone()
        obs = self._observations()
        pose = self._pose_error()
        terminated = self._has_fallen(obs)
        limit = self.max_episode_steps
        truncated = self.step_counts >= limit if limit is not None else torch.zeros_like(terminated)
        rewards = torch.where(terminated, torch.zeros_like(obs[:, 0]), self._reward(obs))
        self._step_states = self.states()
        host = self._pack(obs, rewards, terminated.float(), truncated.float(), *pose).cpu().numpy()
        obs_host = host[:, : self._obs_size].astype(np.float32)
        o = self._obs_size
        rewards_host = host[:, o].astype(np.float32)
        terminated_host, truncated_host = host[:, o + 1] > 0.5, host[:, o + 2] > 0.5
        dones = terminated_host | truncated_host
        infos = self._infos(host[:, o + 3 :])
        if dones.any():
            ended = np.flatnonzero(dones)
            for index in ended.tolist():
                infos[index]["terminal_observation"] = obs_host[index]
                infos[index]["TimeLimit.truncated"] = bool(truncated_host[index] and not terminated_host[index])
            first = self.reset_worlds(torch.as_tensor(ended, device=self.torch_device))
            obs_host = obs_host.copy()
            obs_host[ended] = first.cpu().numpy()
        return obs_host, rewards_host, dones, infos

    def _warp_scope(self) -> Any:
        """Run warp on torch's current stream (CUDA) so that both see each other's writes in order."""
        wp = self._wp
        return wp.ScopedStream(self._stream) if self._stream is not None else wp.ScopedDevice(self.device)

    def _physics_body(self) -> None:
        # ``substeps`` full steps, split so that the state ends with step1 done (as CMUHumanoidEnv).
        mjw, model, data = self._mjw, self.mjw_model, self.mjw_data
        mjw.step2(model, data)
        for _ in range(self.physics_substeps - 1):
            mjw.step(model, data)
        mjw.step1(model, data)

    def _physics(self) -> None:
        wp = self._wp
        with self._warp_scope():
            if not self._use_graph:
                self._physics_body()
                return
            if self._graph is None:
                # This step runs plainly (and compiles the kernels); the capture only records
                # the launches for the next steps.
                self._physics_body()
                try:
                    with wp.ScopedCapture(device=self.device, stream=self._stream) as capture:
                        self._physics_body()
                    self._graph = capture.graph
                except Exception as exc:  # noqa: BLE001 - fall back to plain launches
                    warnings.warn(f"CMUHumanoidWarpVecEnv: CUDA graph capture failed ({exc}); stepping without it", stacklevel=3)
                    self._use_graph = False
                return
            wp.capture_launch(self._graph)

    # ------------------------------------------------------------------ per-step quantities (device)
    def _observations(self, worlds: torch.Tensor | None = None) -> torch.Tensor:
        """``(w, obs_size)`` observations (float32) of ``worlds`` (default: all)."""
        sel = slice(None) if worlds is None else worlds
        phase = self._clip_phase(sel) if self.template.observe_phase else None
        return quantities.observations(
            self._qpos[sel], self._qvel[sel], self._xpos[sel], self._xmat[sel], self._root_body, self._end_effectors, phase
        )

    def _ref_times(self, sel: Any = slice(None)) -> torch.Tensor:
        """Clip time (s) of each world's reference now: reset time + time since reset."""
        return self.start_times[sel] + self.step_counts[sel].to(torch.float64) * self.control_dt

    def _clip_phase(self, sel: Any) -> torch.Tensor:
        clip = self.clip_indices[sel]
        t = self._ref_times(sel)
        duration = self.clips.duration[clip]
        looped = torch.remainder(t / duration, 1.0)
        held = (t / duration).clamp(0.0, 1.0)
        return torch.where(self.clips.loop[clip], looped, held)

    def _current_reference(self) -> tuple[torch.Tensor, torch.Tensor]:
        worlds = torch.arange(self.num_envs, device=self.torch_device)
        times = (self.step_counts.to(torch.float64) * self.control_dt).unsqueeze(1)
        qpos, qvel = self._reference(worlds, times)
        return qpos[:, 0], qvel[:, 0]

    def _pose_error(self) -> tuple[torch.Tensor, ...]:
        """``pose_error``, its root_pos, root_rot, joints parts, ``ref_time`` and the clip (each ``(n,)``, float64)."""
        ref_qpos, _ = self._current_reference()
        parts = quantities.pose_errors(self._qpos, ref_qpos)
        return *parts, self._ref_times(), self.step_clip_indices.to(torch.float64)

    def _has_fallen(self, obs: torch.Tensor) -> torch.Tensor:
        env = self.template
        contacts = (self._contact_geom, self._contact_world, self._nacon) if env.terminate_on_contact else None
        return quantities.fallen(obs, self._head_z_index, env.min_head_height, contacts, self._fall_pairs)

    def _reward(self, obs: torch.Tensor) -> torch.Tensor:
        env = self.template
        ref_qpos, ref_qvel = self._current_reference()
        return quantities.velocity_reward(obs, ref_qpos, ref_qvel, self.character.forward_axis, env.alive_bonus, env.velocity_scale)

    # ------------------------------------------------------------------ host side
    def _pack(self, obs: torch.Tensor, *columns: torch.Tensor) -> torch.Tensor:
        """One float64 block per step for one host copy: observations, the ``(n,)`` columns
        (reward, terminated, truncated, the six of :meth:`_pose_error`), then qpos and qvel."""
        parts = [obs.double()] + [column.double().unsqueeze(1) for column in columns]
        parts += [self._qpos.double(), self._qvel.double()]
        return torch.cat(parts, dim=1)

    def _infos(self, block: np.ndarray) -> list[dict[str, Any]]:
        """Build the list of info dicts from the packed host block's columns after obs, reward and flags."""
        nq = self.character.nq
        pose, root_pos, root_rot, joints, ref_time, clip = (block[:, i].tolist() for i in range(6))
        clip = [int(value) for value in clip]
        if self.infos_mode == "minimal":
            return [{"pose_error": pose[i], "clip_index": clip[i]} for i in range(self.num_envs)]
        qpos, qvel = block[:, 6 : 6 + nq], block[:, 6 + nq :]
        return [
            {
                "qpos": qpos[i],
                "qvel": qvel[i],
                "pose_error": pose[i],
                "pose_error/root_pos": root_pos[i],
                "pose_error/root_rot": root_rot[i],
                "pose_error/joints": joints[i],
                "ref_time": ref_time[i],
                "clip_index": clip[i],
            }
            for i in range(self.num_envs)
        ]

    # ------------------------------------------------------------------ VecEnv plumbing
    def close(self) -> None:
        """Release the captured graph and the template env."""
        self._graph = None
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


__all__ = ["CMUHumanoidWarpVecEnv", "WARP_REQUIREMENT", "default_device", "import_warp"]
