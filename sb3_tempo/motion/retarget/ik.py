"""Keypoint inverse kinematics on the CMU humanoid: :class:`KeypointIKSolver` and the per-frame loops around it."""

from __future__ import annotations

import mujoco
import numpy as np

from sb3_tempo.humanoid import HINGE_NAMES, NQ, NV, ROOT_QPOS, hinge_limits
from sb3_tempo.motion.retarget.skeleton import (
    FIXED_HINGE_PREFIXES,
    KEYPOINT_BODIES,
    KEYPOINTS,
    ORIENTATION_BODIES,
    body_id,
    neutral_hinges,
)
from sb3_tempo.motion.retarget.targets import KeypointTargets
from sb3_tempo.rotations import quat_conjugate, quat_multiply, quat_to_rotation_vector

_POSITION_WEIGHTS = {
    "root": 4.0, "neck": 4.0, "head": 1.0,
    "lhip": 2.0, "rhip": 2.0, "lknee": 2.0, "rknee": 2.0, "lankle": 4.0, "rankle": 4.0, "ltoe": 2.0, "rtoe": 2.0,
    "lshoulder": 2.0, "rshoulder": 2.0, "lelbow": 0.5, "relbow": 0.5, "lhand": 0.3, "rhand": 0.3,
}  # fmt: skip
_ORIENTATION_WEIGHTS = {"root": 1.0, "thorax": 0.5, "head": 0.2}


class KeypointIKSolver:
    """Damped least squares IK over the CMU humanoid's root and (most) hinges.

    Minimises weighted keypoint position and body orientation errors per frame, Jacobians
    from ``mujoco.mj_jacBody``; hinges are clipped to their ranges after every step, and a
    hinge resting on a limit that the step would push past leaves the step (an active set).

    :param model: the CMU humanoid model.
    :param damping: Levenberg-Marquardt damping added to the normal equations.
    :param posture_weight: pull of the hinges toward the neutral pose (resolves redundancy,
        e.g. along the spine).
    :param smoothness_weight: pull of the hinges toward the previous frame's solution; arms
        get ten times more, since their unreachable targets leave a flat, twist-prone optimum.
    """

    def __init__(
        self,
        model: mujoco.MjModel,
        damping: float = 1e-3,
        posture_weight: float = 2e-4,
        smoothness_weight: float = 2e-3,
    ) -> None:
        self.model = model
        self.data = mujoco.MjData(model)
        self.damping = damping
        self.posture_weight = posture_weight
        self.position_names = KEYPOINTS
        self.position_bodies = np.array([body_id(model, KEYPOINT_BODIES[k]) for k in KEYPOINTS])
        self.orientation_names = tuple(ORIENTATION_BODIES)
        self.orientation_bodies = np.array([body_id(model, b) for b in self.orientation_names])
        self.position_weights = np.sqrt(np.repeat([_POSITION_WEIGHTS[k] for k in KEYPOINTS], 3))
        self.orientation_weights = np.sqrt(np.repeat([_ORIENTATION_WEIGHTS[b] for b in self.orientation_names], 3))
        fixed = [i for i, name in enumerate(HINGE_NAMES) if name.startswith(FIXED_HINGE_PREFIXES)]
        active = np.ones(NV, dtype=bool)
        active[6 + np.array(fixed, dtype=int)] = False
        self.active_dofs = np.flatnonzero(active)
        self.limits = hinge_limits(model)
        self._jacp = np.zeros((3, NV))
        self._jacr = np.zeros((3, NV))
        rows = 3 * (len(self.position_bodies) + len(self.orientation_bodies))
        self._jac = np.zeros((rows, NV))
        self._posture = np.zeros(NV)
        self._posture[6:] = posture_weight
        self._posture[6 + np.array(fixed, dtype=int)] = 0.0
        self.neutral = neutral_hinges(model)
        self._smoothness = np.zeros(NV)
        self._smoothness[6:] = smoothness_weight
        arm = [i for i, name in enumerate(HINGE_NAMES) if name[1:].startswith(("clavicle", "humerus", "radius"))]
        self._smoothness[6 + np.array(arm)] = 10.0 * smoothness_weight
        self._smoothness[6 + np.array(fixed, dtype=int)] = 0.0

    def solve(
        self,
        qpos: np.ndarray,
        positions: np.ndarray,
        orientations: np.ndarray,
        max_iterations: int,
        tolerance: float = 1e-5,
        smooth: bool = True,
    ) -> tuple[np.ndarray, int]:
        """Iterate from ``qpos`` toward one frame's targets.

        :param qpos: (63,) start pose (a warm start: the previous frame's solution).
        :param positions: (K, 3) keypoint targets in :data:`KEYPOINTS` order.
        :param orientations: (B, 4) orientation targets in :data:`ORIENTATION_BODIES` order.
        :param max_iterations: iteration cap.
        :param tolerance: stop when the step's norm falls below this.
        :param smooth: pull the hinges toward ``qpos`` (off for a cold start).
        :return: the solved qpos and the number of iterations used.
        """
        model, data = self.model, self.data
        q = np.array(qpos, dtype=np.float64)
        start = np.zeros(NV)
        start[6:] = q[ROOT_QPOS:]
        smoothness = self._smoothness if smooth else np.zeros(NV)
        regulariser = self._posture + smoothness
        active = self.active_dofs
        step = np.zeros(NV)
        iteration = 0
        for iteration in range(1, max_iterations + 1):
            error, jac = self._linearise(q, positions, orientations)
            hessian_full = jac.T @ jac
            hinges = np.zeros(NV)
            hinges[6:] = q[ROOT_QPOS:]
            gradient_full = jac.T @ error - self._posture * self._hinge_offsets(q) - smoothness * (hinges - start)
            free = active
            for _ in range(3):  # drop hinges pinned at a limit that the step pushes outward
                hessian = hessian_full[np.ix_(free, free)]
                hessian.flat[:: len(free) + 1] += self.damping + regulariser[free]
                step[:] = 0.0
                step[free] = np.linalg.solve(hessian, gradient_full[free])
                pinned = self._pinned(q, step)
                if not pinned.any():
                    break
                free = free[~pinned[free]]
            mujoco.mj_integratePos(model, q, step, 1.0)
            np.clip(q[ROOT_QPOS:], self.limits[:, 0], self.limits[:, 1], out=q[ROOT_QPOS:])
            if np.linalg.norm(step) < tolerance:
                break
        data.qpos[:] = q
        return q, iteration

    def keypoint_positions(self, qpos: np.ndarray) -> np.ndarray:
        """Return (K, 3) keypoint positions of ``qpos`` in :data:`KEYPOINTS` order."""
        self.data.qpos[:] = qpos
        mujoco.mj_kinematics(self.model, self.data)
        return self.data.xpos[self.position_bodies].copy()

    def _pinned(self, q: np.ndarray, step: np.ndarray) -> np.ndarray:
        """(62,) mask of hinge dofs at a limit whose step would push further out of range."""
        hinges = q[ROOT_QPOS:]
        low = (hinges <= self.limits[:, 0] + 1e-9) & (step[6:] < 0)
        high = (hinges >= self.limits[:, 1] - 1e-9) & (step[6:] > 0)
        out = np.zeros(NV, dtype=bool)
        out[6:] = low | high
        return out

    def _hinge_offsets(self, q: np.ndarray) -> np.ndarray:
        out = np.zeros(NV)
        out[6:] = q[ROOT_QPOS:] - self.neutral
        return out

    def _linearise(
        self, q: np.ndarray, positions: np.ndarray, orientations: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        model, data = self.model, self.data
        data.qpos[:] = q
        mujoco.mj_kinematics(model, data)
        mujoco.mj_comPos(model, data)
        jac = self._jac
        count = len(self.position_bodies)
        for k, body in enumerate(self.position_bodies):
            mujoco.mj_jacBody(model, data, self._jacp, None, body)
            jac[3 * k : 3 * k + 3] = self._jacp
        for k, body in enumerate(self.orientation_bodies):
            mujoco.mj_jacBody(model, data, None, self._jacr, body)
            jac[3 * (count + k) : 3 * (count + k) + 3] = self._jacr
        position_error = (positions - data.xpos[self.position_bodies]).reshape(-1)
        current = data.xquat[self.orientation_bodies]
        orientation_error = quat_to_rotation_vector(quat_multiply(orientations, quat_conjugate(current))).reshape(-1)
        weights = np.concatenate([self.position_weights, self.orientation_weights])
        error = np.concatenate([position_error, orientation_error]) * weights
        return error, jac * weights[:, None]


def solve_frames(
    solver: KeypointIKSolver,
    targets: KeypointTargets,
    first_iterations: int = 300,
    warm_iterations: int = 12,
) -> np.ndarray:
    """Solve every target frame, warm-starting each from the previous solution.

    :param solver: the IK solver.
    :param targets: per-frame targets.
    :param first_iterations: iteration cap for the first frame (starts from the zero pose).
    :param warm_iterations: iteration cap for the following frames.
    :return: (N, 63) solved qpos.
    """
    count = targets.num_frames
    positions = np.stack([targets.positions[k] for k in solver.position_names], axis=1)
    orientations = np.stack([targets.orientations[b] for b in solver.orientation_names], axis=1)
    q = np.zeros(NQ)
    q[ROOT_QPOS:] = solver.neutral
    q[:3] = targets.positions["root"][0]
    q[3:7] = targets.orientations["root"][0]
    out = np.empty((count, NQ))
    for frame in range(count):
        cold = frame == 0
        iterations = first_iterations if cold else warm_iterations
        q, _ = solver.solve(q, positions[frame], orientations[frame], iterations, smooth=not cold)
        out[frame] = q
    return out


def refine_frames(
    solver: KeypointIKSolver,
    targets: KeypointTargets,
    qpos: np.ndarray,
    iterations: int = 12,
    frames: np.ndarray | None = None,
) -> np.ndarray:
    """Solve frames again from their previous solutions (after the targets moved a little).

    :param solver: the IK solver.
    :param targets: the new targets.
    :param qpos: (N, 63) earlier solutions, one warm start per frame.
    :param iterations: iteration cap per frame.
    :param frames: the frames to solve (default all); the others keep their solution.
    """
    positions = np.stack([targets.positions[k] for k in solver.position_names], axis=1)
    orientations = np.stack([targets.orientations[b] for b in solver.orientation_names], axis=1)
    out = qpos.copy()
    for frame in range(targets.num_frames) if frames is None else frames:
        out[frame], _ = solver.solve(qpos[frame], positions[frame], orientations[frame], iterations)
    return out
