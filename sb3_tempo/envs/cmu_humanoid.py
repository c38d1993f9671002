"""A fast gymnasium environment of a character imitating a reference clip (or a library of clips):
:class:`HumanoidEnv` runs any :class:`~sb3_tempo.character.CharacterSpec`, and
:class:`CMUHumanoidEnv` is its CMU humanoid.

The simulator is the plain ``mujoco`` bindings on the character's model
(:meth:`~sb3_tempo.character.CharacterSpec.make_model`: for the CMU humanoid
:func:`sb3_tempo.humanoid.make_model`, dm_control only used once per machine to build the model
XML, :mod:`sb3_tempo.cache`; for DeepMimic's ``humanoid3d`` a model built from its character file). :class:`HumanoidEnv`
is the gymnasium API over one-job components: :mod:`~sb3_tempo.envs.options` (argument checks),
:mod:`~sb3_tempo.envs.servos` (the servo map), :mod:`~sb3_tempo.envs.layout` (model and
observation indices), :mod:`~sb3_tempo.envs.reference` (the episode's reference and pose error),
:mod:`~sb3_tempo.envs.observation` (observations and falls) and :mod:`~sb3_tempo.envs.rendering`.
Everything that differs between characters is a field of the spec: the model factory, the
packaged clips, the root body and its forward axis, the end effectors, the head body, the
contact presets and the control rate. The figures below are the CMU humanoid's
(dm_control's position-controlled 2020 walker: 56 hinges); ``humanoid3d`` has 28.

**Actions** (one per actuator: 56 for the CMU humanoid), in actuator order (see :attr:`HumanoidEnv.actuator_names`):
the actuators' ``ctrl`` relative to a centre, ``ctrl = action + center`` (clamped to [-1, 1]).
With ``action_center="range"`` (default) the centre is 0, actions lie in [-1, 1] and are the
controls themselves: action 0 targets the middle of each servo's range, a crouch that falls in
0.4 s. ``"clip_mean"`` centres them on the clips' mean pose (action 0 holds it); the action
space is then ``[-1 - center, 1 - center]`` per actuator, the same reach in the same units
(algorithms that squash actions into the box, as SAC does, rescale it: their action 0 is the
box's middle, control 0, whatever the centre).
Each actuator is a position servo whose target angle is ``(gain * ctrl + bias0) / kp``; :meth:`HumanoidEnv.hinge_pose_to_action` converts 56 target angles
(the character's ``hinge_names`` order) to an action and
:meth:`HumanoidEnv.action_to_hinge_pose` goes back. Each control step runs ``physics_substeps``
MuJoCo steps of ``physics_timestep`` (default 1/240 s: 8 substeps at 30 Hz, 4 at 60 Hz).

**Observations** (flat float32): root height (1, m); gravity direction in the root frame
(3); root linear (3, m/s) and angular (3, rad/s) velocity in the heading frame; hinge
angles (56, rad) and velocities (56, rad/s); the character's ``end_effectors`` positions
(the CMU humanoid's lhand, rhand, lfoot, rfoot, head) relative to the root in the heading frame
(15, m); with ``observe_phase=True`` also sin and cos of the clip's cycle phase (2); with
``observe_stride_clock=True`` last the feet's stride clock (2: left, right; see ``stride_weight``). The heading
frame is the yaw of the root body's forward axis (the character's ``forward_axis``: the CMU
root's local +z, humanoid3d's +x): x forward, y left, z up.
Nothing global (no absolute x/y or yaw) is observed.

**Many clips**: ``motion`` may also be a :class:`~sb3_tempo.motion.MotionLibrary` or a
list of motions (names, paths, clips) with ``motion_weights``. Each reset then first draws
the episode's clip by weight (from the env's ``np_random``, so seeded resets repeat) and
the rest of the reset follows that clip; :attr:`HumanoidEnv.motion_clip`, :attr:`HumanoidEnv.motion_type`,
:meth:`HumanoidEnv.reference_state` and ``info["clip_index"]`` (the clip's index in
:attr:`HumanoidEnv.motion_library`) follow it for the whole episode. A single motion is a library of
one (``clip_index`` 0) and draws nothing, so its resets are as before.

**Reset** (reference state initialisation): a clip time uniform in ``[0, duration)``
(``random_start=False``: 0); ``qpos``/``qvel`` from the clip at that time, turned by a
uniform random yaw (``randomize_heading``) about the root and moved so the root starts at
x = y = 0 plus a uniform offset in ``[-position_noise, position_noise]`` per axis; the
servos start holding the reset pose.

**Episode end**: ``terminated`` when the character falls: a body other than the feet (or
the ``allowed_contacts``) touches the floor (``terminate_on_contact=True``) or the head is below
``min_head_height`` (0.8 m; the character's ``head_body``), or the state is no longer finite. ``truncated`` when
``time_limit`` seconds (10) have passed since reset (``None``: never); a fall on the
last step reports both, as gymnasium's ``TimeLimit`` does.

**Reward** (native task reward, replaced or mixed by ``TempoRewardWrapper``):
``alive_bonus + velocity_weight * exp(-|v - v_ref|^2 / velocity_scale^2)`` with ``v`` the root's
horizontal velocity in its heading frame and ``v_ref`` the reference's horizontal root
velocity in the reference's heading frame at the same time (m/s). Defaults
``alive_bonus=0.5``, ``velocity_weight=1``, ``velocity_scale=0.5`` m/s: a step's reward is in
[0.5, 1.5], and 0 on the step that terminates (a fall). ``velocity_weight=0`` leaves a pay for
staying up alone (the practical recipe's task reward). ``stride_weight > 0`` adds a pay at each
touchdown of a foot for a stride as long as the clip's gait period
(:class:`~sb3_tempo.envs.stride_pay.StridePay`: ``stride_weight * exp(-((stride - period) /
(stride_scale * period))^2)``, the strides timed from the feet as :mod:`sb3_tempo.strides` times a
policy's), a signal for the clip's cadence. It adds nothing to the observation:
``observe_stride_clock`` appends the clock it pays on (each foot's time since its last
touchdown, in clip periods) as the observation's last two values. ``energy_weight > 0``
charges each step ``energy_weight`` per kilowatt of the servos' mechanical power at the step's
end (:meth:`HumanoidEnv.power`, :class:`~sb3_tempo.envs.servo_power.ServoPower`: ``sum |force *
velocity|`` over the actuators), a pay for moving with less effort.

**Interface other code builds on** (reset info has the same keys):

* ``info["qpos"]`` (nq: 63), ``info["qvel"]`` (nv: 62): float64 copies of the raw simulator
  state after the step, unaffected by observation normalisation;
* ``info["pose_error"]`` = 0.1 * root_pos + 0.2 * root_rot + 0.7 * joints against the
  reference at the same time since reset (the clip played from the reset time, cyclic
  with its cycle offset, in the episode's randomised frame), with
  ``info["pose_error/root_pos"]`` (m, Euclidean distance of the root positions; after the
  first :attr:`HumanoidEnv.pose_anchor_period` seconds, to a re-anchored reference: see below),
  ``info["pose_error/root_rot"]`` (rad, geodesic angle between the root orientations)
  and ``info["pose_error/joints"]`` (rad, mean absolute hinge angle error);
* root position on long episodes: a reference that keeps travelling while the agent
  drifts would make ``root_pos`` a runaway distance (281 after 20,000 steps). Every
  :attr:`HumanoidEnv.pose_anchor_period` seconds (10: a whole default episode) the reference's root
  path is re-anchored: translated onto the agent's root and turned into the agent's heading
  at that moment, so ``root_pos`` measures the drift since the last anchor, in the heading
  frame of the agent there (height stays absolute). The first period is as before;
  ``pose_anchor_period = None`` never re-anchors;
* ``info["clip_index"]``: the index in :attr:`HumanoidEnv.motion_library` of the episode's clip;
* ``info["ref_time"]``: the clip time (s) the episode's reference is at now, i.e. the
  reset's clip time plus :attr:`HumanoidEnv.time_since_reset` (not wrapped: a looping clip repeats);
* :attr:`HumanoidEnv.motion_clip`, :attr:`HumanoidEnv.motion_type` (the episode's clip), :attr:`HumanoidEnv.motion_library`,
  :attr:`HumanoidEnv.clip_index`, :attr:`HumanoidEnv.control_freq` (Hz),
  :attr:`HumanoidEnv.control_dt` (s), :attr:`HumanoidEnv.time_since_reset` (s);
* :meth:`HumanoidEnv.reference_state` ``(time_since_reset) -> (qpos, qvel)``: the reference in the
  episode's frame at any time relative to the reset (vectorised, negative times too).

The class attribute :attr:`HumanoidEnv.pose_anchor_period` (seconds between re-anchorings,
read at each reset) sets the re-anchoring period.
"""

from __future__ import annotations

import math
import os
from typing import Any, Sequence

import gymnasium as gym
import mujoco
import numpy as np
from gymnasium import spaces

from sb3_tempo.character import CMU_HUMANOID, CharacterSpec, get_character
from sb3_tempo.envs.layout import CONTACT_PRESETS, END_EFFECTORS, FLOOR_GEOM, FOOT_BODIES, BodyLayout, observation_size
from sb3_tempo.envs.observation import StateObserver
from sb3_tempo.envs.options import (
    MAX_PHYSICS_TIMESTEP,
    action_center_pose,
    check_reset_state,
    checked_action,
    contact_bodies,
    control_schedule,
    env_character,
    forced_clip_index,
    load_library,
    max_steps,
    non_negative,
    positive,
)
from sb3_tempo.envs.reference import POSE_ERROR_WEIGHTS, EpisodeReference, anchor_steps, draw_start
from sb3_tempo.envs.rendering import GHOST_VIEW_TURN, EpisodeView
from sb3_tempo.envs.servo_power import WATTS_PER_KW, ServoPower
from sb3_tempo.envs.servos import ServoMap, scale_servos
from sb3_tempo.motion import MotionClip, MotionLibrary
from sb3_tempo.render import check_image_size


class HumanoidEnv(gym.Env[np.ndarray, np.ndarray]):
    """A character (a :class:`~sb3_tempo.character.CharacterSpec`) following a reference clip.

    Actions, observations, many clips, reset, episode end, reward and the ``info`` interface
    are described in the module docstring (:mod:`sb3_tempo.envs.cmu_humanoid`).

    :param motion: a name of the character's packaged clips (``"walk"``, ``"jog"``, ``"run"``), a
        path to a clip ``.npz`` or a :class:`MotionClip`; or several: a :class:`MotionLibrary` or a
        list of those (see "Many clips" in the module docstring).
    :param control_freq: control steps per second (Hz); ``1 / control_freq`` must be an
        integer number of ``physics_timestep``; ``None``: the character's ``control_freq`` (30).
    :param physics_timestep: MuJoCo timestep in seconds (at most 5 ms).
    :param time_limit: episode length in seconds before ``truncated``; ``None`` for no limit.
    :param random_start: start at a uniform random clip time (else at t = 0).
    :param randomize_heading: turn each episode's start (and its reference) by a uniform random yaw.
    :param position_noise: half-width in metres of the uniform random xy start offset.
    :param observe_phase: append sin/cos of the clip's cycle phase to the observation.
    :param observe_stride_clock: append the feet's stride clock to the observation: each foot's
        time since its last touchdown (since the reset before its first) in clip gait periods, at
        most 2 (:meth:`~sb3_tempo.envs.stride_pay.StridePay.clock`); what ``stride_weight`` pays on.
    :param min_head_height: head height (m) below which the episode terminates; ``None`` disables.
    :param terminate_on_contact: terminate when a body other than the feet/toes touches the floor.
    :param alive_bonus: reward per step for not having fallen.
    :param velocity_weight: weight of the velocity-following reward (0: the reward is ``alive_bonus`` alone).
    :param velocity_scale: tolerance (m/s) of the velocity-following reward.
    :param stride_weight: pay at each touchdown for a stride of the clip's gait period (0: none).
    :param stride_scale: tolerance of that pay, a fraction of the clip's period.
    :param energy_weight: cost per step and kilowatt of the servos' mechanical power at the
        step's end (:class:`~sb3_tempo.envs.servo_power.ServoPower`; 0: none).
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
    :param action_center: the pose action 0 targets: ``"range"`` (default: the middle of each
        servo's range, actions in [-1, 1]), ``"clip_mean"`` (the clips' mean hinge pose) or one
        angle per hinge (rad, the character's ``hinge_names`` order); see "Actions" in the module docstring.
    :param character: the character: a name of :data:`~sb3_tempo.character.CHARACTERS`
        (``"cmu_humanoid"``, ``"humanoid3d"``) or a spec; ``None``: the character of the clips
        ``motion`` holds, else the CMU humanoid. Motion names are the character's packaged clips,
        and every clip must be for it.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 30}
    #: Seconds between re-anchorings of the pose error's root-position reference (``None``:
    #: never); read at each reset. See "Interface" in the module docstring.
    pose_anchor_period: float | None = 10.0

    def __init__(
        self,
        motion: str | os.PathLike | MotionClip = "walk",
        control_freq: float | None = None,
        physics_timestep: float = 1.0 / 240.0,
        time_limit: float | None = 10.0,
        random_start: bool = True,
        randomize_heading: bool = True,
        position_noise: float = 0.0,
        observe_phase: bool = False,
        observe_stride_clock: bool = False,
        min_head_height: float | None = 0.8,
        terminate_on_contact: bool = True,
        alive_bonus: float = 0.5,
        velocity_scale: float = 0.5,
        velocity_weight: float = 1.0,
        stride_weight: float = 0.0,
        stride_scale: float = 0.2,
        energy_weight: float = 0.0,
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
        action_center: str | Sequence[float] = "range",
        character: str | CharacterSpec | None = None,
    ) -> None:
        super().__init__()
        #: The character's facts (:class:`~sb3_tempo.character.CharacterSpec`), read by features,
        #: discriminators and wrappers.
        self.character: CharacterSpec = env_character(character, motion)
        self.allowed_contacts = contact_bodies(allowed_contacts, self.character)
        self._library = load_library(motion, motion_weights, self.character)
        self._clip_index = 0
        rate = self.character.control_freq if control_freq is None else control_freq
        self._control_freq, self._substeps = control_schedule(rate, physics_timestep)
        self._control_dt = 1.0 / self._control_freq
        self._max_steps = max_steps(time_limit, self._control_freq)
        self.time_limit = time_limit
        self.random_start = bool(random_start)
        self.randomize_heading = bool(randomize_heading)
        self.position_noise = non_negative(position_noise, "position_noise")
        self.observe_phase = bool(observe_phase)
        self.observe_stride_clock = bool(observe_stride_clock)
        self.min_head_height = None if min_head_height is None else float(min_head_height)
        self.terminate_on_contact = bool(terminate_on_contact)
        self.alive_bonus = float(alive_bonus)
        self.velocity_scale = positive(velocity_scale, "velocity_scale")
        self.velocity_weight = non_negative(velocity_weight, "velocity_weight")
        self.stride_weight = non_negative(stride_weight, "stride_weight")
        self.stride_scale = positive(stride_scale, "stride_scale")
        self.energy_weight = non_negative(energy_weight, "energy_weight")
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode: expected None or 'rgb_array', got {render_mode!r}")
        self.render_mode = render_mode
        check_image_size(render_width, render_height, names=("render_width", "render_height"))
        self.render_width = render_width
        self.render_height = render_height
        self.render_reference = bool(render_reference)
        self.reference_offset = float(reference_offset)
        self.metadata = {**self.metadata, "render_fps": self._control_freq}

        self.model = self.character.make_model(timestep=physics_timestep)
        self.servo_stiffness_scale = positive(servo_stiffness_scale, "servo_stiffness_scale")
        self.servo_damping_ratio = None if servo_damping_ratio is None else non_negative(servo_damping_ratio, "servo_damping_ratio")
        self.force_limit_scale = self.servo_stiffness_scale if force_limit_scale is None else positive(force_limit_scale, "force_limit_scale")
        scale_servos(self.model, self.servo_stiffness_scale, self.servo_damping_ratio, self.force_limit_scale)
        self.data = mujoco.MjData(self.model)
        #: Model and observation indices (root body, end effectors, head height, fall contacts).
        self.layout = BodyLayout.from_model(self.model, self.character, self.allowed_contacts)
        #: The affine map between hinge target angles and actuator controls.
        center_pose = action_center_pose(action_center, self._library, self.character.root_qpos, self.character.num_hinges)
        self.action_center = action_center if isinstance(action_center, str) else center_pose
        self.servos = ServoMap.from_model(self.model, self.character).centred_on(center_pose)
        self.actuator_names = self.servos.actuator_names
        self._observer = StateObserver(self.data, self.layout, self.character, self.observe_phase, self.observe_stride_clock)

        obs_size = observation_size(self.character, self.observe_phase, self.observe_stride_clock)
        self.observation_space = spaces.Box(-np.inf, np.inf, shape=(obs_size,), dtype=np.float32)
        self.action_space = spaces.Box(self.servos.action_low, self.servos.action_high, dtype=np.float32)

        #: The feet's touchdown state, pay and clock (:class:`~sb3_tempo.envs.stride_pay.StridePay`;
        #: ``None`` without ``stride_weight`` and ``observe_stride_clock``).
        self.stride_pay = None
        if self.stride_weight > 0 or self.observe_stride_clock:  # imported here: it needs torch, which the env otherwise does not load
            from sb3_tempo.envs.stride_pay import StridePay

            self.stride_pay = StridePay(self.model, self.character, self._library, self._control_dt, self.stride_weight, self.stride_scale)
        self._feet = np.asarray(self.layout.end_effector_bodies[2:4])
        #: The servos' mechanical power (:class:`~sb3_tempo.envs.servo_power.ServoPower`), which
        #: ``energy_weight`` charges for.
        self.servo_power = ServoPower(self.model, self.character, self._substeps)

        # Episode state.
        self._step_count = 0
        self._reference = EpisodeReference(self.character, self._control_dt, self._library[0])
        self._view = EpisodeView(self.model, self.character)

    # ------------------------------------------------------------------ properties
    @property
    def motion_clip(self) -> MotionClip:
        """The reference clip of the current episode (before the first reset: the library's first)."""
        return self._reference.clip

    @property
    def motion_type(self) -> str:
        """The current clip's label, e.g. ``"walk"``."""
        return self._reference.clip.motion_type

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

    # ------------------------------------------------------------------ servos and reference
    def hinge_pose_to_action(self, hinge_angles: np.ndarray) -> np.ndarray:
        """Return the action (float32, inside the action space) whose servo targets are ``hinge_angles``.

        :param hinge_angles: ``(..., num_hinges)`` target angles in rad, the character's ``hinge_names`` order.
        """
        return self.servos.hinge_pose_to_action(hinge_angles)

    def action_to_hinge_pose(self, action: np.ndarray) -> np.ndarray:
        """Return the ``(..., num_hinges)`` servo target angles (rad, ``hinge_names`` order) of ``action``.

        :param action: ``(..., nu)`` actions; values outside the action space are clipped first.
        """
        return self.servos.action_to_hinge_pose(action)

    def reference_action(self, lookahead: float | None = None) -> np.ndarray:
        """Return the action targeting the reference hinge pose ``lookahead`` s from now.

        :param lookahead: seconds ahead of :attr:`time_since_reset`; default one control step.
        """
        ahead = self._control_dt if lookahead is None else float(lookahead)
        qpos, _ = self.reference_state(self.time_since_reset + ahead)
        return self.hinge_pose_to_action(qpos[self.character.root_qpos:])

    def reference_state(self, time_since_reset: float | np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Return the reference ``(qpos, qvel)`` in this episode's frame at times relative to the reset.

        :param time_since_reset: scalar or array of seconds since reset (negative allowed).
        :return: ``qpos`` of shape ``t.shape + (nq,)`` and ``qvel`` of shape ``t.shape + (nv,)``.
        """
        return self._reference.state(time_since_reset)

    # ------------------------------------------------------------------ gym API
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        """Reset to the reference at a (random) clip time; see "Reset" in the module docstring.

        :param seed: seeds the env's ``np_random`` (as gymnasium's ``reset``).
        :param options: ``{"clip_index": i}`` follows clip ``i`` of :attr:`motion_library` this
            episode instead of drawing one (e.g. to evaluate or render one clip).
        """
        super().reset(seed=seed)
        rng = self.np_random
        forced = forced_clip_index(options, len(self._library))
        if forced is not None:
            self._clip_index = forced
        elif len(self._library) > 1:  # a single clip draws nothing: its resets stay as they were
            self._clip_index = int(rng.choice(len(self._library), p=self._library.weights))
        clip = self._library[self._clip_index]
        start_time, yaw, noise = draw_start(rng, clip, self.random_start, self.randomize_heading, self.position_noise)
        self._step_count = 0
        reference = self._reference
        reference.start(clip, start_time, yaw, noise, anchor_steps(self.pose_anchor_period, self._control_freq))
        qpos, qvel = reference.chunk_qpos[0], reference.chunk_qvel[0]
        check_reset_state(qpos, qvel, clip, self._clip_index, start_time)

        model, data = self.model, self.data
        mujoco.mj_resetData(model, data)
        data.qpos[:] = qpos
        data.qvel[:] = qvel
        ctrl = self.servos.hinge_pose_to_ctrl(qpos[self.character.root_qpos:])
        data.ctrl[:] = ctrl
        if model.na:
            data.act[:] = ctrl  # the servos' filter starts settled on the reset pose
        # mj_forward leaves positions, contacts and velocities current; step() keeps it so
        # by ending with mj_step1 (dm_control's scheme).
        mujoco.mj_forward(model, data)
        if self.stride_pay is not None:
            self.stride_pay.start(slice(None), np.array([self._clip_index]), self._foot_heights())
        self._view.new_episode()
        return self._observation(), self._info()

    def step(self, action: np.ndarray):
        """Apply ``action`` for one control step; see the module docstring for the outputs.

        :param action: exactly shape ``(nu,)`` (no batch axis, no broadcasting) and finite;
            values outside the action space are clipped to it (the actuators' ctrlrange), as a
            policy's unbounded Gaussian actions are.
        :raises ValueError: any other shape (a scalar, ``(1, nu)``, ``None``...) or a NaN/inf entry.
        """
        model, data = self.model, self.data
        data.ctrl[:] = checked_action(action, model.nu) + self.servos.ctrl_center  # MuJoCo clamps ctrl to the ctrlrange [-1, 1]
        # ``substeps`` full steps, split so that the state ends with mj_step1 done: positions,
        # contacts and velocities of the new state are current for the observation.
        mujoco.mj_step2(model, data)
        if self._substeps > 1:
            mujoco.mj_step(model, data, self._substeps - 1)
        mujoco.mj_step1(model, data)
        self._step_count += 1
        self._reference.advance(self._step_count)
        # before the observation, which reads the stride clock this step's touchdowns set
        stride_pay = 0.0 if self.stride_pay is None else self.stride_pay.pay_one(self._foot_heights(), self._step_count)

        observation = self._observation()
        info = self._info()
        self._reference.anchor_if_due(self._step_count, self._observer.root_qpos)
        terminated = self._observer.fallen(self.min_head_height, self.terminate_on_contact)
        truncated = self._max_steps is not None and self._step_count >= self._max_steps
        reward = 0.0 if terminated else self._reward() + stride_pay
        if self.energy_weight > 0 and not terminated:  # the power only where it is charged
            reward -= self.energy_weight * self.power() / WATTS_PER_KW
        return observation, reward, terminated, truncated, info

    def power(self) -> float:
        """The servos' mechanical power now, in watts (what ``energy_weight`` charges for per kW)."""
        data, root = self.data, self.character
        drive = data.act if self.servo_power.filtered else data.ctrl
        return float(self.servo_power.power(drive, data.qpos[root.root_qpos :], data.qvel[root.root_qvel :]))

    def fall_cause(self) -> str | None:
        """Why the current state is a fall (what the last step's ``terminated`` says), else ``None``.

        :return: ``"head"`` (below ``min_head_height``), ``"contact:<bodies>"`` (the bodies touching
            the floor that may not, sorted, without the character's name prefix) or ``"non-finite"``.
        """
        cause = self._observer.fall_cause(self.min_head_height, self.terminate_on_contact)
        if cause != "contact":
            return cause
        prefix = len(self.character.body_prefix)
        bodies = {int(self.model.geom_bodyid[geom]) for pair in self._observer.fall_contacts() for geom in pair}
        names = sorted(mujoco.mj_id2name(self.model, mujoco.mjtObj.mjOBJ_BODY, body)[prefix:] for body in bodies if body)
        return "contact:" + ",".join(names)

    def _observation(self) -> np.ndarray:
        """Fill the observer's buffer (which :meth:`_reward` reads) and return a float32 copy."""
        phase = self._reference.phase(self.time_since_reset) if self.observe_phase else None
        clock = self.stride_pay.clock([self._step_count])[0] if self.observe_stride_clock else None
        return self._observer.observe(phase, clock)

    def _info(self) -> dict[str, Any]:
        observer = self._observer
        pose_error, root_pos, root_rot, joints = self._reference.pose_error(self._step_count, observer.root_qpos, observer.hinge_qpos)
        return {
            "qpos": self.data.qpos.copy(),
            "qvel": self.data.qvel.copy(),
            "pose_error": pose_error,
            "pose_error/root_pos": root_pos,
            "pose_error/root_rot": root_rot,
            "pose_error/joints": joints,
            "ref_time": self._reference.start_time + self.time_since_reset,
            "clip_index": self._clip_index,
        }

    def _foot_heights(self) -> np.ndarray:
        """``(1, feet)`` float64 heights of the feet (the character's ``end_effectors[2:4]``)."""
        return self.data.xpos[self._feet, self.character.up_axis].reshape(1, -1)

    def _reward(self) -> float:
        """Return the native reward (reads this step's observation buffer)."""
        obs = self._observer.obs  # obs[4:6]: the root's horizontal velocity in its heading frame
        ref_vx, ref_vy = self._reference.velocity(self._step_count)
        error_sq = (obs[4] - ref_vx) ** 2 + (obs[5] - ref_vy) ** 2
        return self.alive_bonus + self.velocity_weight * math.exp(-error_sq / self.velocity_scale**2)

    # ------------------------------------------------------------------ rendering
    def render(self) -> np.ndarray | None:
        """Return an ``(render_height, render_width, 3)`` uint8 image (``render_mode="rgb_array"``)."""
        if self.render_mode is None:
            gym.logger.warn("render() called without render_mode; create the env with render_mode='rgb_array'")
            return None
        ghost_offset = self.reference_offset if self.render_reference else None
        root = self.data.xpos[self.layout.root_body]
        return self._view.render(self.data, self._reference, self.time_since_reset, root, self.render_width, self.render_height, ghost_offset)

    def close(self) -> None:
        """Free the renderer, if any."""
        self._view.close()


class CMUHumanoidEnv(HumanoidEnv):
    """:class:`HumanoidEnv` of the CMU humanoid (dm_control's position-controlled 2020 walker).

    Takes :class:`HumanoidEnv`'s arguments; ``character``, if given, must be the CMU humanoid.
    """

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        character = get_character(kwargs.pop("character", None))
        if character != CMU_HUMANOID:
            raise ValueError(f"character: CMUHumanoidEnv is the CMU humanoid, got {character.name!r}; use HumanoidEnv(character=...)")
        super().__init__(*args, character=CMU_HUMANOID, **kwargs)


__all__ = [
    "CMUHumanoidEnv",
    "HumanoidEnv",
    "CONTACT_PRESETS",
    "END_EFFECTORS",
    "FLOOR_GEOM",
    "FOOT_BODIES",
    "GHOST_VIEW_TURN",
    "MAX_PHYSICS_TIMESTEP",
    "POSE_ERROR_WEIGHTS",
]
