"""The reference one :class:`~sb3_tempo.envs.CMUHumanoidEnv` episode follows, and the pose error
against it.

An episode plays its clip from the reset's clip time, turned by the episode's yaw about the
world's vertical axis and moved by its offset (:meth:`EpisodeReference.state`). The per-step
quantities (the reference pose, its horizontal root velocity in its heading frame) are computed
for :data:`REFERENCE_CHUNK` control steps at once and read as Python floats on the hot path.

**Pose error** = 0.1 * root_pos + 0.2 * root_rot + 0.7 * joints (:data:`POSE_ERROR_WEIGHTS`):
root_pos is the Euclidean distance of the root positions (m), root_rot the geodesic angle
between the root orientations (rad), joints the mean absolute hinge angle error (rad). On long
episodes a reference that keeps travelling while the agent drifts would make root_pos a runaway
distance, so every ``anchor_steps`` control steps the reference's root path is re-anchored:
translated onto the agent's root and turned into the agent's heading at that moment; root_pos
then measures the drift since the last anchor (height stays absolute).
"""

from __future__ import annotations

import math

import numpy as np

from sb3_tempo.character import CharacterSpec
from sb3_tempo.motion import MotionClip
from sb3_tempo.rotations import heading_angle, quat_from_yaw, quat_multiply

POSE_ERROR_WEIGHTS = (0.1, 0.2, 0.7)  # root position, root rotation, joints
REFERENCE_CHUNK = 64  # control steps of the reference computed at once


def draw_start(
    rng: np.random.Generator, clip: MotionClip, random_start: bool, randomize_heading: bool, position_noise: float
) -> tuple[float, float, tuple[float, float] | np.ndarray]:
    """Draw an episode's start in a fixed order (so that a seed repeats its episodes): the clip
    time, the heading turn and the xy offset; what is not randomised is 0.

    :param rng: the env's generator.
    :param clip: the episode's clip.
    :param random_start: draw the clip time uniform in ``[0, duration)``.
    :param randomize_heading: draw the yaw uniform in ``[-pi, pi)``.
    :param position_noise: half-width (m) of the uniform xy offset.
    :return: ``(start_time, yaw, noise)``.
    """
    start_time = float(rng.uniform(0.0, clip.duration)) if random_start else 0.0
    yaw = float(rng.uniform(-math.pi, math.pi)) if randomize_heading else 0.0
    noise = rng.uniform(-position_noise, position_noise, size=2) if position_noise else (0.0, 0.0)
    return start_time, yaw, noise


def anchor_steps(period: float | None, control_freq: float) -> int | None:
    """Return the control steps between re-anchorings of the pose error (``None``: never).

    :param period: seconds between re-anchorings, or ``None``.
    :param control_freq: control steps per second (Hz).
    """
    return None if period is None else max(1, int(round(float(period) * control_freq)))


class EpisodeReference:
    """One episode's reference: its clip and frame (start time, yaw, offset), the precomputed
    per-step reference, and the pose error's anchor.

    :param character: the character (state layout, forward axis).
    :param control_dt: seconds per control step.
    :param clip: the clip before the first :meth:`start`.
    """

    def __init__(self, character: CharacterSpec, control_dt: float, clip: MotionClip) -> None:
        self.character = character
        self.control_dt = control_dt
        #: The root body's local forward axis as a vector.
        self.root_forward = np.eye(3)[character.forward_axis]
        self.clip = clip
        self.start_time = 0.0
        self.yaw = 0.0
        self.offset = np.zeros(3)
        self.frame_quat = np.array([1.0, 0.0, 0.0, 0.0])
        #: Step of the first row of :attr:`chunk_qpos` / :attr:`chunk_qvel`.
        self.chunk_start = 0
        self.chunk_qpos = np.zeros((0, character.nq))
        self.chunk_qvel = np.zeros((0, character.nv))
        self._root: list[list[float]] = []
        self._velocity: list[list[float]] = []
        self._hinge_error = np.zeros(character.num_hinges)
        self.anchor_steps: int | None = None
        self._anchor: tuple[float, ...] | None = None  # (agent x, y, reference x, y, cos, sin) of the last anchor

    def start(self, clip: MotionClip, start_time: float, yaw: float, noise: tuple[float, float] | np.ndarray, anchor_steps: int | None) -> None:
        """Begin an episode: ``clip`` from ``start_time``, turned by ``yaw``, its root moved to
        x = y = 0 plus ``noise``; the first chunk is computed (its row 0 is the reset state).

        :param clip: the episode's clip.
        :param start_time: clip time (s) at the reset.
        :param yaw: heading turn (rad).
        :param noise: xy start offset (m).
        :param anchor_steps: control steps between re-anchorings of the pose error (``None``: never).
        """
        self.clip = clip
        self.start_time = start_time
        self.yaw = yaw
        self.frame_quat = quat_from_yaw(yaw)
        start_xy = clip.qpos_at(start_time)[:2]
        c, s = math.cos(yaw), math.sin(yaw)
        self.offset = np.array([-(c * start_xy[0] - s * start_xy[1]) + noise[0], -(s * start_xy[0] + c * start_xy[1]) + noise[1], 0.0])
        self.fill_chunk(0)
        self.anchor_steps = anchor_steps
        self._anchor = None

    def state(self, time_since_reset: float | np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Return the reference ``(qpos, qvel)`` in the episode's frame at times relative to the reset.

        :param time_since_reset: scalar or array of seconds since reset (negative allowed).
        :return: ``qpos`` of shape ``t.shape + (nq,)`` and ``qvel`` of shape ``t.shape + (nv,)``.
        """
        t = np.asarray(time_since_reset, dtype=np.float64) + self.start_time
        qpos = self.clip.qpos_at(t)
        qvel = self.clip.qvel_at(t)
        return self._to_episode_frame(qpos, qvel)

    def _to_episode_frame(self, qpos: np.ndarray, qvel: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        x, y = qpos[..., 0].copy(), qpos[..., 1].copy()
        qpos[..., 0] = c * x - s * y + self.offset[0]
        qpos[..., 1] = s * x + c * y + self.offset[1]
        qpos[..., 2] += self.offset[2]
        qpos[..., 3:7] = quat_multiply(self.frame_quat, qpos[..., 3:7])
        vx, vy = qvel[..., 0].copy(), qvel[..., 1].copy()
        qvel[..., 0] = c * vx - s * vy
        qvel[..., 1] = s * vx + c * vy
        # qvel[3:6] is the body-frame angular velocity: a change of world frame leaves it as it is.
        return qpos, qvel

    def fill_chunk(self, first_step: int) -> None:
        """Precompute the reference pose and heading-frame velocity for the next control steps.

        :param first_step: the first control step (since reset) of the chunk.
        """
        times = (first_step + np.arange(REFERENCE_CHUNK)) * self.control_dt
        qpos, qvel = self.state(times)
        yaw = heading_angle(qpos[:, 3:7], self.root_forward)
        c, s = np.cos(yaw), np.sin(yaw)
        velocity = np.stack([c * qvel[:, 0] + s * qvel[:, 1], -s * qvel[:, 0] + c * qvel[:, 1]], axis=1)
        self.chunk_start = first_step
        self.chunk_qpos = qpos
        self.chunk_qvel = qvel
        self._root = qpos[:, : self.character.root_qpos].tolist()  # Python floats for the per-step pose error
        self._velocity = velocity.tolist()

    def advance(self, step: int) -> None:
        """Make ``step`` (control steps since reset) readable, computing the next chunk when due."""
        if step - self.chunk_start >= REFERENCE_CHUNK:
            self.fill_chunk(step)

    def phase(self, time_since_reset: float) -> float:
        """Return the clip's cycle phase in [0, 1) at the reference time.

        :param time_since_reset: seconds since the reset.
        """
        clip = self.clip
        t = self.start_time + time_since_reset
        if clip.loop:
            return (t / clip.duration) % 1.0
        return min(max(t / clip.duration, 0.0), 1.0)

    def velocity(self, step: int) -> list[float]:
        """The reference's horizontal root velocity ``[vx, vy]`` (m/s) in its heading frame at ``step``."""
        return self._velocity[step - self.chunk_start]

    def pose_error(self, step: int, root_qpos: np.ndarray, hinge_qpos: np.ndarray) -> tuple[float, float, float, float]:
        """Return ``(pose_error, root_pos, root_rot, joints)`` of the agent's pose at ``step``.

        :param step: control steps since reset.
        :param root_qpos: the agent's free-joint qpos (position, quaternion).
        :param hinge_qpos: the agent's hinge angles.
        """
        k = step - self.chunk_start
        x, y, z, qw, qx, qy, qz = root_qpos.tolist()
        rx, ry, rz, rw, rqx, rqy, rqz = self._root[k]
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
        np.subtract(hinge_qpos, self.chunk_qpos[k, self.character.root_qpos :], out=error)
        joints = float(np.abs(error, out=error).sum()) / self.character.num_hinges
        w_pos, w_rot, w_joints = POSE_ERROR_WEIGHTS
        return w_pos * root_pos + w_rot * root_rot + w_joints * joints, root_pos, root_rot, joints

    def anchor_if_due(self, step: int, root_qpos: np.ndarray) -> None:
        """Re-anchor the pose error's reference root path on the agent's root and heading when ``step`` is an anchor step.

        :param step: control steps since reset.
        :param root_qpos: the agent's free-joint qpos.
        """
        if self.anchor_steps is None or step % self.anchor_steps != 0:
            return
        reference = np.asarray(self._root[step - self.chunk_start])
        turn = float(heading_angle(root_qpos[3:7], self.root_forward) - heading_angle(reference[3:7], self.root_forward))
        x, y = root_qpos[:2].tolist()
        self._anchor = (x, y, float(reference[0]), float(reference[1]), math.cos(turn), math.sin(turn))


__all__ = ["EpisodeReference", "POSE_ERROR_WEIGHTS", "REFERENCE_CHUNK", "anchor_steps", "draw_start"]
