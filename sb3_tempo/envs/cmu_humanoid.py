"""A fast gymnasium environment of the CMU humanoid imitating a reference clip (or a library of clips).

The simulator is the plain ``mujoco`` bindings on :func:`sb3_tempo.humanoid.make_model`;
dm_control is only used once per process to build the model XML.
"""

from __future__ import annotations

import math
import numbers
import os
from typing import Any, Sequence

import gymnasium as gym
import mujoco
import numpy as np
from gymnasium import spaces

from sb3_tempo.character import CMU_HUMANOID, CharacterSpec
from sb3_tempo.humanoid import make_model
from sb3_tempo.motion import MotionClip, MotionLibrary, load_motion
from sb3_tempo.render import check_image_size
from sb3_tempo.rotations import heading_angle, quat_from_yaw, quat_multiply

END_EFFECTORS = ("lhand", "rhand", "lfoot", "rfoot", "head")
FOOT_BODIES = ("lfoot", "rfoot", "ltoes", "rtoes")  # the bodies allowed to touch the floor
_HAND_BODIES = ("lwrist", "rwrist", "lhand", "rhand", "lfingers", "rfingers", "lthumb", "rthumb")
#: ``allowed_contacts`` presets: the bodies that may touch the floor without ending the episode.
CONTACT_PRESETS = {
    "feet": FOOT_BODIES,
    "feet+hands": FOOT_BODIES + _HAND_BODIES,
    "limbs": FOOT_BODIES + _HAND_BODIES + ("ltibia", "rtibia", "lradius", "rradius"),  # + shins/knees, forearms/elbows
    "all": None,  # every body: only the head height (or a non-finite state) ends the episode
}
FLOOR_GEOM = "groundplane"
MAX_PHYSICS_TIMESTEP = 0.005  # s
POSE_ERROR_WEIGHTS = (0.1, 0.2, 0.7)  # root position, root rotation, joints
_REFERENCE_CHUNK = 64  # control steps of the reference computed at once
GHOST_VIEW_TURN = 35.0  # degrees the camera turns towards the front when a ghost is drawn


class CMUHumanoidEnv(gym.Env[np.ndarray, np.ndarray]):
    """The CMU humanoid (dm_control's position-controlled 2020 walker) following a reference clip.

    **Actions** (56,) in [-1, 1], in actuator order (alphabetical, see :attr:`actuator_names`):
    the actuators' ``ctrl``. Each is a position servo whose target angle is
    ``(gain * ctrl + bias0) / kp``; :meth:`hinge_pose_to_action` converts 56 target angles
    (:data:`~sb3_tempo.humanoid.HINGE_NAMES` order) to an action and
    :meth:`action_to_hinge_pose` goes back. Each control step runs ``physics_substeps``
    MuJoCo steps of ``physics_timestep`` (default 1/240 s: 8 substeps at 30 Hz, 4 at 60 Hz).

    **Observations** (flat float32): root height (1, m); gravity direction in the root frame
    (3); root linear (3, m/s) and angular (3, rad/s) velocity in the heading frame; hinge
    angles (56, rad) and velocities (56, rad/s); end-effector positions (lhand, rhand,
    lfoot, rfoot, head) relative to the root in the heading frame (15, m); with
    ``observe_phase=True`` also sin and cos of the clip's cycle phase (2). The heading frame
    is the yaw of the root body's forward axis (its local +z): x forward, y left, z up.
    Nothing global (no absolute x/y or yaw) is observed.

    **Many clips**: ``motion`` may also be a :class:`~sb3_tempo.motion.MotionLibrary` or a
    list of motions (names, paths, clips) with ``motion_weights``. Each reset then first draws
    the episode's clip by weight (from the env's ``np_random``, so seeded resets repeat) and
    the rest of the reset follows that clip; :attr:`motion_clip`, :attr:`motion_type`,
    :meth:`reference_state` and ``info["clip_index"]`` (the clip's index in
    :attr:`motion_library`) follow it for the whole episode. A single motion is a library of
    one (``clip_index`` 0) and draws nothing, so its resets are as before.

    **Reset** (reference state initialisation): a clip time uniform in ``[0, duration)``
    (``random_start=False``: 0); ``qpos``/``qvel`` from the clip at that time, turned by a
    uniform random yaw (``randomize_heading``) about the root and moved so the root starts at
    x = y = 0 plus a uniform offset in ``[-position_noise, position_noise]`` per axis; the
    servos start holding the reset pose.

    **Episode end**: ``terminated`` when the humanoid falls: a body other than the feet/toes (or
    the ``allowed_contacts``) touches the floor (``terminate_on_contact=True``) or the head is below
    ``min_head_height`` (0.8 m), or the state is no longer finite. ``truncated`` when
    ``time_limit`` seconds (10) have passed since reset (``None``: never); a fall on the
    last step reports both, as gymnasium's ``TimeLimit`` does.

    **Reward** (native task reward, replaced or mixed by ``TempoRewardWrapper``):
    ``alive_bonus + exp(-|v - v_ref|^2 / velocity_scale^2)`` with ``v`` the root's
    horizontal velocity in its heading frame and ``v_ref`` the reference's horizontal root
    velocity in the reference's heading frame at the same time (m/s). Defaults
    ``alive_bonus=0.5``, ``velocity_scale=0.5`` m/s: a step's reward is in [0.5, 1.5], and 0
    on the step that terminates (a fall).

    **Interface other code builds on** (reset info has the same keys):

    * ``info["qpos"]`` (63,), ``info["qvel"]`` (62,): float64 copies of the raw simulator
      state after the step, unaffected by observation normalisation;
    * ``info["pose_error"]`` = 0.1 * root_pos + 0.2 * root_rot + 0.7 * joints against the
      reference at the same time since reset (the clip played from the reset time, cyclic
      with its cycle offset, in the episode's randomised frame), with
      ``info["pose_error/root_pos"]`` (m, Euclidean distance of the root positions; after the
      first :attr:`pose_anchor_period` seconds, to a re-anchored reference: see below),
      ``info["pose_error/root_rot"]`` (rad, geodesic angle between the root orientations)
      and ``info["pose_error/joints"]`` (rad, mean absolute hinge angle error);
    * root position on long episodes: a reference that keeps travelling while the agent
      drifts would make ``root_pos`` a runaway distance (281 after 20,000 steps). Every
      :attr:`pose_anchor_period` seconds (10: a whole default episode) the reference's root
      path is re-anchored: translated onto the agent's root and turned into the agent's heading
      at that moment, so ``root_pos`` measures the drift since the last anchor, in the heading
      frame of the agent there (height stays absolute). The first period is as before;
      ``pose_anchor_period = None`` never re-anchors;
    * ``info["clip_index"]``: the index in :attr:`motion_library` of the episode's clip;
    * ``info["ref_time"]``: the clip time (s) the episode's reference is at now, i.e. the
      reset's clip time plus :attr:`time_since_reset` (not wrapped: a looping clip repeats);
    * :attr:`motion_clip`, :attr:`motion_type` (the episode's clip), :attr:`motion_library`,
      :attr:`clip_index`, :attr:`control_freq` (Hz),
      :attr:`control_dt` (s), :attr:`time_since_reset` (s);
    * :meth:`reference_state` ``(time_since_reset) -> (qpos, qvel)``: the reference in the
      episode's frame at any time relative to the reset (vectorised, negative times too).

    :param motion: ``"walk"``, ``"jog"``, ``"run"``, a path to a clip ``.npz`` or a :class:`MotionClip`;
        or several: a :class:`MotionLibrary` or a list of those (see "Many clips").
    :param control_freq: control steps per second (Hz); ``1 / control_freq`` must be an
        integer number of ``physics_timestep``.
    :param physics_timestep: MuJoCo timestep in seconds (at most 5 ms).
    :param time_limit: episode length in seconds before ``truncated``; ``None`` for no limit.
    :param random_start: start at a uniform random clip time (else at t = 0).
    :param randomize_heading: turn each episode's start (and its reference) by a uniform random yaw.
    :param position_noise: half-width in metres of the uniform random xy start offset.
    :param observe_phase: append sin/cos of the clip's cycle phase to the observation.
    :param min_head_height: head height (m) below which the episode terminates; ``None`` disables.
    :param terminate_on_contact: terminate when a body other than the feet/toes touches the floor.
    :param alive_bonus: reward per step for not having fallen.
    :param velocity_scale: tolerance (m/s) of the velocity-following reward.
    :param render_mode: ``None`` or ``"rgb_array"``.
    :param render_width: width of rendered images (pixels).
    :param render_height: height of rendered images (pixels).
    :param render_reference: draw the reference pose as a translucent ghost beside the agent.
    :param reference_offset: sideways distance (m) of the ghost, to the reference's left.
    :param motion_weights: sampling weights of the clips when ``motion`` is a list (default
        uniform); a :class:`MotionLibrary` brings its own weights.
    :param servo_stiffness_scale: multiplies every servo's stiffness ``kp`` (and its gain and
        offset, so an action still targets the same angles); 1 keeps the walker's 20–300 N·m/rad.
    :param servo_damping_ratio: ``None`` (default) keeps the model's joint damping only; a
        number ``r`` adds a servo damping force ``-r * kp * qdot`` (the actuator's velocity
        bias, inside its force limit). MuJoCo's Euler integrator treats it explicitly: ``r = 0.1``
        with ``servo_stiffness_scale >= 5`` diverges (``benchmarks/efficacy_probes.py``).
    :param force_limit_scale: multiplies the servos' force limits (±20–300 N·m);
        ``None`` (default) follows ``servo_stiffness_scale``, so a servo saturates at the same
        angle error as in the walker.
    :param allowed_contacts: which bodies may touch the floor without terminating (with
        ``terminate_on_contact``): a preset of :data:`CONTACT_PRESETS`, ``"feet"`` (default),
        ``"feet+hands"``, ``"limbs"`` (+ shins, knees, forearms) or ``"all"``, or a tuple of
        body names such as ``("lfoot", "rfoot", "ltibia")``; for crawls, get-ups and rolls.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 30}
    #: Seconds between re-anchorings of the pose error's root-position reference (``None``:
    #: never); read at each reset. See "Interface" above.
    pose_anchor_period: float | None = 10.0

    def __init__(
        self,
        motion: str | os.PathLike | MotionClip = "walk",
        control_freq: float = 30.0,
        physics_timestep: float = 1.0 / 240.0,
        time_limit: float | None = 10.0,
        random_start: bool = True,
        randomize_heading: bool = True,
        position_noise: float = 0.0,
        observe_phase: bool = False,
        min_head_height: float | None = 0.8,
        terminate_on_contact: bool = True,
        alive_bonus: float = 0.5,
        velocity_scale: float = 0.5,
        render_mode: str | None = None,
        render_width: int = 320,
        render_height: int = 240,
        render_reference: bool = False,
        reference_offset: float = 1.0,
        motion_weights: Sequence[float] | None = None,
        servo_stiffness_scale: float = 1.0,
        servo_damping_ratio: float | None = None,
        force_limit_scale: float | None = None,
        allowed_contacts: str | Sequence[str] = "feet",
    ) -> None:
        super().__init__()
        self.allowed_contacts = _contact_bodies(allowed_contacts)
        self._library = _load_library(motion, motion_weights)
        self._clip_index = 0
        self._clip = self._library[0]
        self._control_freq, self._substeps = _control_schedule(control_freq, physics_timestep)
        self._control_dt = 1.0 / self._control_freq
        self._max_steps = _max_steps(time_limit, self._control_freq)
        self.time_limit = time_limit
        self.random_start = bool(random_start)
        self.randomize_heading = bool(randomize_heading)
        self.position_noise = _non_negative(position_noise, "position_noise")
        self.observe_phase = bool(observe_phase)
        self.min_head_height = None if min_head_height is None else float(min_head_height)
        self.terminate_on_contact = bool(terminate_on_contact)
        self.alive_bonus = float(alive_bonus)
        self.velocity_scale = _positive(velocity_scale, "velocity_scale")
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode: expected None or 'rgb_array', got {render_mode!r}")
        self.render_mode = render_mode
        check_image_size(render_width, render_height, names=("render_width", "render_height"))
        self.render_width = render_width
        self.render_height = render_height
        self.render_reference = bool(render_reference)
        self.reference_offset = float(reference_offset)
        self.metadata = {**self.metadata, "render_fps": self._control_freq}

        #: The character's facts (:class:`~sb3_tempo.character.CharacterSpec`), read by features,
        #: discriminators and wrappers.
        self.character: CharacterSpec = CMU_HUMANOID
        self._root_forward = np.eye(3)[self.character.forward_axis]
        self.model = make_model(timestep=physics_timestep)
        self.servo_stiffness_scale = _positive(servo_stiffness_scale, "servo_stiffness_scale")
        self.servo_damping_ratio = (
            None if servo_damping_ratio is None else _non_negative(servo_damping_ratio, "servo_damping_ratio")
        )
        self.force_limit_scale = (
            self.servo_stiffness_scale if force_limit_scale is None else _positive(force_limit_scale, "force_limit_scale")
        )
        _scale_servos(self.model, self.servo_stiffness_scale, self.servo_damping_ratio, self.force_limit_scale)
        self.data = mujoco.MjData(self.model)
        self._index_model()
        self._init_servo_mapping()

        obs_size = 1 + 3 + 3 + 3 + self.character.num_hinges + self.character.num_hinges + 3 * len(END_EFFECTORS)
        obs_size += 2 if self.observe_phase else 0
        self.observation_space = spaces.Box(-np.inf, np.inf, shape=(obs_size,), dtype=np.float32)
        self.action_space = spaces.Box(-1.0, 1.0, shape=(self.model.nu,), dtype=np.float32)
        self._obs = np.zeros(obs_size, dtype=np.float64)
        self._hinge_error = np.zeros(self.character.num_hinges)
        # obs[0] is the root height and the end effectors' z are relative to the root
        head = END_EFFECTORS.index("head")
        self._head_z_index = 10 + 2 * self.character.num_hinges + 3 * head + 2

        # Episode state.
        self._step_count = 0
        self._start_time = 0.0
        self._yaw = 0.0
        self._offset = np.zeros(3)
        self._frame_quat = np.array([1.0, 0.0, 0.0, 0.0])
        self._chunk_start = 0
        self._ref_qpos = np.zeros((0, self.character.nq))
        self._ref_qvel = np.zeros((0, self.character.nv))
        self._ref_root: list[list[float]] = []
        self._ref_velocity: list[list[float]] = []
        self._renderer = None
        self._camera_azimuth: float | None = None

    # ------------------------------------------------------------------ setup
    def _index_model(self) -> None:
        model = self.model
        body = lambda name: mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, self.character.mj_name(name))  # noqa: E731
        self._root_body = body("root")
        self._end_effector_bodies = np.array([body(name) for name in END_EFFECTORS])
        floor = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, FLOOR_GEOM)
        if floor < 0:
            raise RuntimeError(f"the humanoid model has no floor geom named {FLOOR_GEOM!r}")
        is_floor = np.zeros(model.ngeom, dtype=bool)
        is_floor[floor] = True
        on_walker = model.geom_bodyid > 0
        names = self.allowed_contacts
        ids = list(range(model.nbody)) if names is None else [body(name) for name in names]
        if -1 in ids:
            raise ValueError(f"allowed_contacts: the humanoid has no body {names[ids.index(-1)]!r}")
        allowed = np.isin(model.geom_bodyid, ids)
        may_not_touch = on_walker & ~allowed
        ngeom = model.ngeom
        # codes g1 * ngeom + g2 of the geom pairs whose contact counts as a fall
        fall_pairs = set()
        for floor_geom in np.flatnonzero(is_floor).tolist():
            for body_geom in np.flatnonzero(may_not_touch).tolist():
                fall_pairs.update((floor_geom * ngeom + body_geom, body_geom * ngeom + floor_geom))
        self._fall_pairs = frozenset(fall_pairs)
        self._ngeom = ngeom
        # Cached views into the simulator state (they stay valid for the MjData's lifetime).
        data = self.data
        self._qpos = data.qpos
        self._qvel = data.qvel
        self._xpos = data.xpos
        self._root_xmat = data.xmat[self._root_body]  # (9,) body-to-world, row-major
        self._hinge_qpos = data.qpos[self.character.root_qpos:]
        self._hinge_qvel = data.qvel[self.character.root_qvel:]
        self._root_qpos = data.qpos[:self.character.root_qpos]
        self._root_qvel = data.qvel[:self.character.root_qvel]

    def _init_servo_mapping(self) -> None:
        """Precompute the affine map between hinge target angles and actuator controls."""
        model = self.model
        joint_ids = model.actuator_trnid[:, 0]
        if np.any(model.jnt_type[joint_ids] != mujoco.mjtJoint.mjJNT_HINGE):
            raise RuntimeError("every CMU humanoid actuator should drive one hinge")
        # hinge index (HINGE_NAMES order) driven by each actuator
        self._actuator_hinge = model.jnt_qposadr[joint_ids] - self.character.root_qpos
        gain = model.actuator_gainprm[:, 0].copy()
        kp = -model.actuator_biasprm[:, 1].copy()
        bias0 = model.actuator_biasprm[:, 0].copy()
        if np.any(gain <= 0) or np.any(kp <= 0):
            raise RuntimeError("the CMU humanoid actuators are not position servos with positive gains")
        # target = (gain * ctrl + bias0) / kp  =>  ctrl = target * kp / gain - bias0 / gain
        self._ctrl_scale = kp / gain
        self._ctrl_shift = -bias0 / gain
        self.actuator_names = tuple(
            mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_ACTUATOR, i)[len(self.character.body_prefix):] for i in range(model.nu)
        )

    # ------------------------------------------------------------------ properties
    @property
    def motion_clip(self) -> MotionClip:
        """The reference clip of the current episode (before the first reset: the library's first)."""
        return self._clip

    @property
    def motion_type(self) -> str:
        """The current clip's label, e.g. ``"walk"``."""
        return self._clip.motion_type

    @property
    def motion_library(self) -> MotionLibrary:
        """All clips the env draws its episodes from, with their weights (one clip: a library of one)."""
        return self._library

    @property
    def clip_index(self) -> int:
        """Index in :attr:`motion_library` of the current episode's clip."""
        return self._clip_index

    @property
    def control_freq(self) -> float:
        """Control steps per second (Hz)."""
        return self._control_freq

    @property
    def control_dt(self) -> float:
        """Seconds per control step."""
        return self._control_dt

    @property
    def physics_substeps(self) -> int:
        """MuJoCo steps per control step."""
        return self._substeps

    @property
    def time_since_reset(self) -> float:
        """Simulated seconds since the last reset."""
        return self._step_count * self._control_dt

    @property
    def max_episode_steps(self) -> int | None:
        """Control steps before ``truncated`` (``None``: no time limit)."""
        return self._max_steps

    # ------------------------------------------------------------------ servo mapping
    def hinge_pose_to_action(self, hinge_angles: np.ndarray) -> np.ndarray:
        """Return the action (float32, clipped to [-1, 1]) whose servo targets are ``hinge_angles``.

        :param hinge_angles: ``(..., 56)`` target angles in rad, :data:`HINGE_NAMES` order.
        """
        angles = np.asarray(hinge_angles, dtype=np.float64)
        if angles.shape[-1:] != (self.character.num_hinges,):
            raise ValueError(f"hinge_angles: expected shape (..., {self.character.num_hinges}), got {angles.shape}")
        ctrl = angles[..., self._actuator_hinge] * self._ctrl_scale + self._ctrl_shift
        return np.clip(ctrl, -1.0, 1.0).astype(np.float32)

    def action_to_hinge_pose(self, action: np.ndarray) -> np.ndarray:
        """Return the ``(..., 56)`` servo target angles (rad, :data:`HINGE_NAMES` order) of ``action``."""
        ctrl = np.clip(np.asarray(action, dtype=np.float64), -1.0, 1.0)
        if ctrl.shape[-1:] != (self.model.nu,):
            raise ValueError(f"action: expected shape (..., {self.model.nu}), got {ctrl.shape}")
        angles = np.empty_like(ctrl)
        angles[..., self._actuator_hinge] = (ctrl - self._ctrl_shift) / self._ctrl_scale
        return angles

    def reference_action(self, lookahead: float | None = None) -> np.ndarray:
        """Return the action targeting the reference hinge pose ``lookahead`` s from now.

        :param lookahead: seconds ahead of :attr:`time_since_reset`; default one control step.
        """
        ahead = self._control_dt if lookahead is None else float(lookahead)
        qpos, _ = self.reference_state(self.time_since_reset + ahead)
        return self.hinge_pose_to_action(qpos[self.character.root_qpos:])

    # ------------------------------------------------------------------ reference
    def reference_state(self, time_since_reset: float | np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Return the reference ``(qpos, qvel)`` in this episode's frame at times relative to the reset.

        :param time_since_reset: scalar or array of seconds since reset (negative allowed).
        :return: ``qpos`` of shape ``t.shape + (63,)`` and ``qvel`` of shape ``t.shape + (62,)``.
        """
        t = np.asarray(time_since_reset, dtype=np.float64) + self._start_time
        qpos = self._clip.qpos_at(t)
        qvel = self._clip.qvel_at(t)
        return self._to_episode_frame(qpos, qvel)

    def _to_episode_frame(self, qpos: np.ndarray, qvel: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        c, s = math.cos(self._yaw), math.sin(self._yaw)
        x, y = qpos[..., 0].copy(), qpos[..., 1].copy()
        qpos[..., 0] = c * x - s * y + self._offset[0]
        qpos[..., 1] = s * x + c * y + self._offset[1]
        qpos[..., 2] += self._offset[2]
        qpos[..., 3:7] = quat_multiply(self._frame_quat, qpos[..., 3:7])
        vx, vy = qvel[..., 0].copy(), qvel[..., 1].copy()
        qvel[..., 0] = c * vx - s * vy
        qvel[..., 1] = s * vx + c * vy
        # qvel[3:6] is the body-frame angular velocity: a change of world frame leaves it as it is.
        return qpos, qvel

    def _fill_reference_chunk(self, first_step: int) -> None:
        """Precompute the reference pose and heading-frame velocity for the next control steps."""
        times = (first_step + np.arange(_REFERENCE_CHUNK)) * self._control_dt
        qpos, qvel = self.reference_state(times)
        yaw = heading_angle(qpos[:, 3:7], self._root_forward)
        c, s = np.cos(yaw), np.sin(yaw)
        velocity = np.stack([c * qvel[:, 0] + s * qvel[:, 1], -s * qvel[:, 0] + c * qvel[:, 1]], axis=1)
        self._chunk_start = first_step
        self._ref_qpos = qpos
        self._ref_qvel = qvel
        self._ref_root = qpos[:, :self.character.root_qpos].tolist()  # Python floats for the per-step pose error
        self._ref_velocity = velocity.tolist()

    # ------------------------------------------------------------------ gym API
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        """Reset to the reference at a (random) clip time; see the class docstring.

        :param options: ``{"clip_index": i}`` follows clip ``i`` of :attr:`motion_library` this
            episode instead of drawing one (e.g. to evaluate or render one clip).
        """
        super().reset(seed=seed)
        rng = self.np_random
        forced = None if options is None else options.get("clip_index")
        if forced is not None:
            if isinstance(forced, bool) or not isinstance(forced, numbers.Integral) or not 0 <= forced < len(self._library):
                raise ValueError(f"options['clip_index']: expected an int in [0, {len(self._library)}), got {forced!r}")
            self._clip_index = int(forced)
        elif len(self._library) > 1:  # a single clip draws nothing: its resets stay as they were
            self._clip_index = int(rng.choice(len(self._library), p=self._library.weights))
        self._clip = self._library[self._clip_index]
        clip = self._clip
        self._start_time = float(rng.uniform(0.0, clip.duration)) if self.random_start else 0.0
        self._yaw = float(rng.uniform(-math.pi, math.pi)) if self.randomize_heading else 0.0
        self._frame_quat = quat_from_yaw(self._yaw)
        start_xy = clip.qpos_at(self._start_time)[:2]
        c, s = math.cos(self._yaw), math.sin(self._yaw)
        noise = rng.uniform(-self.position_noise, self.position_noise, size=2) if self.position_noise else (0.0, 0.0)
        self._offset = np.array(
            [-(c * start_xy[0] - s * start_xy[1]) + noise[0], -(s * start_xy[0] + c * start_xy[1]) + noise[1], 0.0]
        )
        self._step_count = 0
        self._fill_reference_chunk(0)
        _check_reset_state(self._ref_qpos[0], self._ref_qvel[0], clip, self._clip_index, self._start_time)
        period = self.pose_anchor_period
        self._anchor_steps = None if period is None else max(1, int(round(float(period) * self._control_freq)))
        self._anchor: tuple[float, ...] | None = None  # (agent x, y, reference x, y, cos, sin) of the last anchor

        model, data = self.model, self.data
        mujoco.mj_resetData(model, data)
        data.qpos[:] = self._ref_qpos[0]
        data.qvel[:] = self._ref_qvel[0]
        ctrl = self.hinge_pose_to_action(self._ref_qpos[0, self.character.root_qpos:])
        data.ctrl[:] = ctrl
        if model.na:
            data.act[:] = ctrl  # the servos' filter starts settled on the reset pose
        # mj_forward leaves positions, contacts and velocities current; step() keeps it so
        # by ending with mj_step1 (dm_control's scheme).
        mujoco.mj_forward(model, data)
        self._camera_azimuth = None
        return self._observation(), self._info()

    def step(self, action: np.ndarray):
        """Apply ``action`` for one control step; see the class docstring for the outputs.

        :param action: exactly shape ``(56,)`` (no batch axis, no broadcasting) and finite;
            values outside [-1, 1] are clipped to it (the actuators' ctrlrange), as a
            policy's unbounded Gaussian actions are.
        :raises ValueError: any other shape (a scalar, ``(1, 56)``, ``None``...) or a NaN/inf entry.
        """
        model, data = self.model, self.data
        data.ctrl[:] = _checked_action(action, model.nu)  # MuJoCo clamps ctrl to the ctrlrange [-1, 1]
        # ``substeps`` full steps, split so that the state ends with mj_step1 done: positions,
        # contacts and velocities of the new state are current for the observation.
        mujoco.mj_step2(model, data)
        if self._substeps > 1:
            mujoco.mj_step(model, data, self._substeps - 1)
        mujoco.mj_step1(model, data)
        self._step_count += 1
        if self._step_count - self._chunk_start >= _REFERENCE_CHUNK:
            self._fill_reference_chunk(self._step_count)

        observation = self._observation()
        info = self._info()
        if self._anchor_steps is not None and self._step_count % self._anchor_steps == 0:
            self._set_pose_anchor()
        terminated = self._has_fallen()
        truncated = self._max_steps is not None and self._step_count >= self._max_steps
        reward = 0.0 if terminated else self._reward()
        return observation, reward, terminated, truncated, info

    # The hot path below reads small vectors as Python floats (``tolist``) and does the
    # 3-D maths in plain Python: a handful of numpy calls per step instead of dozens.
    def _observation(self) -> np.ndarray:
        """Fill the observation buffer (which :meth:`_has_fallen` and :meth:`_reward` read) and return a copy."""
        obs, n = self._obs, self.character.num_hinges
        r00, r01, r02, r10, r11, r12, r20, r21, r22 = self._root_xmat.tolist()
        vx, vy, vz, wx, wy, wz = self._root_qvel.tolist()
        norm = math.hypot(r02, r12)  # the root's forward axis (local +z) in world x, y
        c, s = (r02 / norm, r12 / norm) if norm > 1e-9 else (1.0, 0.0)
        # body-frame angular velocity to world
        ax, ay, az = r00 * wx + r01 * wy + r02 * wz, r10 * wx + r11 * wy + r12 * wz, r20 * wx + r21 * wy + r22 * wz
        obs[:10] = (
            self._root_qpos[2],
            -r20, -r21, -r22,  # world gravity direction (0, 0, -1) in the root frame
            c * vx + s * vy, -s * vx + c * vy, vz,
            c * ax + s * ay, -s * ax + c * ay, az,
        )  # fmt: skip
        obs[10 : 10 + n] = self._hinge_qpos
        obs[10 + n : 10 + 2 * n] = self._hinge_qvel
        xpos = self._xpos
        rx, ry, rz = xpos[self._root_body].tolist()
        end = 10 + 2 * n + 3 * len(END_EFFECTORS)
        obs[10 + 2 * n : end] = [
            value
            for x, y, z in xpos[self._end_effector_bodies].tolist()
            for value in (c * (x - rx) + s * (y - ry), -s * (x - rx) + c * (y - ry), z - rz)
        ]
        if self.observe_phase:
            phase = 2.0 * math.pi * self._clip_phase()
            obs[end : end + 2] = (math.sin(phase), math.cos(phase))
        return obs.astype(np.float32)

    def _clip_phase(self) -> float:
        """Return the clip's cycle phase in [0, 1) at the reference time."""
        clip = self._clip
        t = self._start_time + self.time_since_reset
        if clip.loop:
            return (t / clip.duration) % 1.0
        return min(max(t / clip.duration, 0.0), 1.0)

    def _info(self) -> dict[str, Any]:
        k = self._step_count - self._chunk_start
        x, y, z, qw, qx, qy, qz = self._root_qpos.tolist()
        rx, ry, rz, rw, rqx, rqy, rqz = self._ref_root[k]
        if self._anchor is not None:  # the reference's root path since the anchor, from the agent's root there
            ax, ay, bx, by, c, s = self._anchor
            rx, ry = ax + c * (rx - bx) - s * (ry - by), ay + s * (rx - bx) + c * (ry - by)
        root_pos = math.sqrt((x - rx) ** 2 + (y - ry) ** 2 + (z - rz) ** 2)
        # geodesic angle from the chord between the unit quaternions (acos of the dot
        # product loses precision near 0): |q - r| = 2 sin(angle / 4), with r's sign matched
        sign = 1.0 if qw * rw + qx * rqx + qy * rqy + qz * rqz >= 0.0 else -1.0
        chord = math.sqrt((qw - sign * rw) ** 2 + (qx - sign * rqx) ** 2 + (qy - sign * rqy) ** 2 + (qz - sign * rqz) ** 2)
        root_rot = 4.0 * math.asin(min(0.5 * chord, 1.0))
        error = self._hinge_error
        np.subtract(self._hinge_qpos, self._ref_qpos[k, self.character.root_qpos:], out=error)
        joints = float(np.abs(error, out=error).sum()) / self.character.num_hinges
        w_pos, w_rot, w_joints = POSE_ERROR_WEIGHTS
        return {
            "qpos": self._qpos.copy(),
            "qvel": self._qvel.copy(),
            "pose_error": w_pos * root_pos + w_rot * root_rot + w_joints * joints,
            "pose_error/root_pos": root_pos,
            "pose_error/root_rot": root_rot,
            "pose_error/joints": joints,
            "ref_time": self._start_time + self.time_since_reset,
            "clip_index": self._clip_index,
        }

    def _set_pose_anchor(self) -> None:
        """Re-anchor the pose error's reference root path on the agent's root and heading now."""
        k = self._step_count - self._chunk_start
        reference = np.asarray(self._ref_root[k])
        turn = float(heading_angle(self._root_qpos[3:7], self._root_forward) - heading_angle(reference[3:7], self._root_forward))
        x, y = self._root_qpos[:2].tolist()
        self._anchor = (x, y, float(reference[0]), float(reference[1]), math.cos(turn), math.sin(turn))

    def _has_fallen(self) -> bool:
        obs = self._obs  # filled by _observation for this step
        if self.min_head_height is not None and obs[0] + obs[self._head_z_index] < self.min_head_height:
            return True
        if self.terminate_on_contact and self.data.ncon:
            ngeom, fall_pairs = self._ngeom, self._fall_pairs
            for g1, g2 in self.data.contact.geom.tolist():
                if g1 * ngeom + g2 in fall_pairs:
                    return True
        # MuJoCo resets a diverging simulation itself; this catches what slips through.
        return not math.isfinite(obs[:10].sum())

    def _reward(self) -> float:
        """Return the native reward (reads this step's observation buffer)."""
        obs = self._obs  # obs[4:6]: the root's horizontal velocity in its heading frame
        ref_vx, ref_vy = self._ref_velocity[self._step_count - self._chunk_start]
        error_sq = (obs[4] - ref_vx) ** 2 + (obs[5] - ref_vy) ** 2
        return self.alive_bonus + math.exp(-error_sq / self.velocity_scale**2)

    # ------------------------------------------------------------------ rendering
    def render(self) -> np.ndarray | None:
        """Return an ``(render_height, render_width, 3)`` uint8 image (``render_mode="rgb_array"``)."""
        if self.render_mode is None:
            gym.logger.warn("render() called without render_mode; create the env with render_mode='rgb_array'")
            return None
        from sb3_tempo.render import HumanoidRenderer, side_azimuth

        if self._renderer is None:
            self._renderer = HumanoidRenderer(self.model, self.render_width, self.render_height)
        ref_qpos, _ = self.reference_state(self.time_since_reset)
        if self._camera_azimuth is None:  # side view of the episode's walking direction
            self._camera_azimuth = side_azimuth(self.reference_state(0.0)[0][3:7])
            if self.render_reference:  # a quarter view, so the ghost on the left is not hidden
                self._camera_azimuth += GHOST_VIEW_TURN
        root = self._xpos[self._root_body]
        lookat = np.array([root[0], root[1], 0.9])
        ghost = None
        if self.render_reference:
            yaw = float(heading_angle(ref_qpos[3:7], self._root_forward))
            left = self.reference_offset * np.array([-math.sin(yaw), math.cos(yaw), 0.0])
            ghost = ref_qpos.copy()
            ghost[:3] += left
            lookat[:2] += 0.5 * left[:2]
        return self._renderer.render(self.data, self._camera_azimuth, ghost_qpos=ghost, lookat=lookat)

    def close(self) -> None:
        """Free the renderer, if any."""
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None


# ---------------------------------------------------------------------- argument checks
def _load_library(
    motion: str | os.PathLike | MotionClip | MotionLibrary | Sequence[str | os.PathLike | MotionClip],
    weights: Sequence[float] | None,
) -> MotionLibrary:
    """Return the env's clips as a library: one motion, a list of motions, or a library."""
    if isinstance(motion, MotionLibrary):
        if weights is not None:
            raise ValueError("motion_weights: a MotionLibrary brings its own weights; pass motion_weights only with a list")
        return motion
    if isinstance(motion, (list, tuple)):
        if len(motion) == 0:
            raise ValueError("motion: expected at least one motion, got an empty list")
        clips = []
        for index, item in enumerate(motion):
            try:
                clips.append(_load_clip(item))
            except (TypeError, ValueError, FileNotFoundError) as exc:
                raise type(exc)(f"motion[{index}]: {exc}") from exc
        try:
            return MotionLibrary(clips, weights)
        except ValueError as exc:
            raise ValueError(f"motion_weights: {exc}") from exc
    if weights is not None and len(weights) != 1:
        raise ValueError(f"motion_weights: expected one weight for a single motion, got {len(weights)}")
    return MotionLibrary([_load_clip(motion)])


def _load_clip(motion: str | os.PathLike | MotionClip) -> MotionClip:
    if isinstance(motion, MotionClip):
        return motion
    if not isinstance(motion, (str, os.PathLike)):
        raise TypeError(f"motion: expected 'walk', 'jog', 'run', a .npz path or a MotionClip, got {type(motion).__name__}")
    try:
        return load_motion(motion)
    except (ValueError, FileNotFoundError) as exc:
        message = str(exc)
        if not message.startswith("motion"):
            message = f"motion: {message}"
        raise type(exc)(message) from exc


def _control_schedule(control_freq: float, physics_timestep: float) -> tuple[float, int]:
    """Return (control_freq, substeps) or raise a ValueError naming the bad argument."""
    if isinstance(control_freq, bool) or not isinstance(control_freq, numbers.Real):
        raise ValueError(f"control_freq: expected a positive rate in Hz (e.g. 30 or 60), got {control_freq!r}")
    if isinstance(physics_timestep, bool) or not isinstance(physics_timestep, numbers.Real):
        raise ValueError(f"physics_timestep: expected seconds, got {physics_timestep!r}")
    freq, dt = float(control_freq), float(physics_timestep)
    if not (math.isfinite(freq) and freq > 0):
        raise ValueError(f"control_freq: expected a positive rate in Hz (e.g. 30 or 60), got {control_freq!r}")
    if not (math.isfinite(dt) and 0 < dt <= MAX_PHYSICS_TIMESTEP + 1e-12):
        raise ValueError(f"physics_timestep: expected 0 < dt <= {MAX_PHYSICS_TIMESTEP} s, got {physics_timestep!r}")
    ratio = 1.0 / (freq * dt)
    substeps = int(round(ratio))
    if substeps < 1 or abs(ratio - substeps) > 1e-6 * max(1.0, ratio):
        raise ValueError(
            f"control_freq: {control_freq!r} Hz is not an integer number of physics steps of "
            f"{dt:.6g} s ({ratio:.4g} substeps); use a rate dividing {1.0 / dt:.6g} Hz (e.g. 30 or 60) "
            "or change physics_timestep"
        )
    return freq, substeps


def _checked_action(action: Any, nu: int) -> np.ndarray:
    """``action`` as float64 of shape ``(nu,)``; a ``ValueError`` naming ``action`` for another shape or NaN/inf."""
    try:
        values = np.asarray(action, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"action: expected a float array of shape ({nu},), got {type(action).__name__}") from exc
    if values.shape != (nu,):
        got = "None" if action is None else f"shape {values.shape}"
        raise ValueError(f"action: expected shape ({nu},), got {got}; actions are not broadcast")
    if not math.isfinite(values.sum()) and not np.all(np.isfinite(values)):  # the sum is the fast path
        raise ValueError(f"action: expected finite values, got NaN or inf at index {int(np.flatnonzero(~np.isfinite(values))[0])}")
    return values


#: Largest |qpos| (m, rad) and |qvel| a reset state may have: beyond, the clip's units are wrong.
_MAX_RESET_VALUE = 1e4


def _check_reset_state(qpos: np.ndarray, qvel: np.ndarray, clip: MotionClip, clip_index: int, time: float) -> None:
    """Raise a ``ValueError`` when the reference state a reset starts from is not a usable pose."""
    largest = max(float(np.max(np.abs(qpos))), float(np.max(np.abs(qvel))))
    if not largest <= _MAX_RESET_VALUE:  # also NaN
        name = clip.source or clip.motion_type
        raise ValueError(
            f"reset: clip {clip_index} ({name!r}) at t={time:.3f} s gives a state with values up to {largest:.3g} "
            f"(expected |qpos|, |qvel| <= {_MAX_RESET_VALUE:g}); check the clip's units"
        )


def _max_steps(time_limit: float | None, control_freq: float) -> int | None:
    if time_limit is None:
        return None
    if isinstance(time_limit, bool) or not isinstance(time_limit, numbers.Real) or not time_limit > 0:
        raise ValueError(f"time_limit: expected positive seconds or None, got {time_limit!r}")
    return max(1, int(round(float(time_limit) * control_freq)))


def _scale_servos(model: mujoco.MjModel, stiffness: float, damping_ratio: float | None, force: float) -> None:
    """Scale the position servos of ``model`` in place; the ctrl -> target angle map stays the same."""
    if stiffness != 1.0:  # target = (gain * ctrl + bias0) / kp: scale all three together
        model.actuator_gainprm[:, 0] *= stiffness
        model.actuator_biasprm[:, :2] *= stiffness
    if damping_ratio is not None:
        model.actuator_biasprm[:, 2] = damping_ratio * model.actuator_biasprm[:, 1]  # -ratio * kp
    if force != 1.0:
        model.actuator_forcerange[:] *= force


def _contact_bodies(allowed: str | Sequence[str]) -> tuple[str, ...] | None:
    """The body names of ``allowed_contacts`` (``None``: every body), or a ValueError naming it."""
    if isinstance(allowed, str):
        if allowed not in CONTACT_PRESETS:
            raise ValueError(f"allowed_contacts: expected one of {sorted(CONTACT_PRESETS)} or body names, got {allowed!r}")
        return CONTACT_PRESETS[allowed]
    names = tuple(allowed)
    if not names or not all(isinstance(name, str) for name in names):
        raise ValueError(f"allowed_contacts: expected a preset or a non-empty tuple of body names, got {allowed!r}")
    return names


def _non_negative(value: float, name: str) -> float:
    if isinstance(value, bool) or not isinstance(value, numbers.Real) or not value >= 0:
        raise ValueError(f"{name}: expected a non-negative number, got {value!r}")
    return float(value)


def _positive(value: float, name: str) -> float:
    if isinstance(value, bool) or not isinstance(value, numbers.Real) or not value > 0:
        raise ValueError(f"{name}: expected a positive number, got {value!r}")
    return float(value)


__all__ = ["CMUHumanoidEnv"]
