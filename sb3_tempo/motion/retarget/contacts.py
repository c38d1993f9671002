"""Feet and floor: foot heights, grounding (:func:`ground_feet`) and pinning contact phases (:func:`lock_contact_feet`)."""

from __future__ import annotations

import dataclasses

import mujoco
import numpy as np

from sb3_tempo.humanoid import mj_name
from sb3_tempo.motion.retarget.skeleton import CMUSkeleton, body_id
from sb3_tempo.motion.retarget.targets import KeypointTargets

#: Geoms of each heel and toe part, whose contact phases :func:`lock_contact_feet` pins.
_FOOT_PART_GEOMS = {
    "lheel": ("lfoot", "lfoot_ch"), "ltoes": ("ltoes0", "ltoes1", "ltoes2"),
    "rheel": ("rfoot", "rfoot_ch"), "rtoes": ("rtoes0", "rtoes1", "rtoes2"),
}  # fmt: skip
#: Keypoint target moved while each foot part is pinned.
_PART_KEYPOINTS = {"lheel": "lankle", "ltoes": "ltoe", "rheel": "rankle", "rtoes": "rtoe"}
#: Geoms (heel capsules, toe spheres) of each whole foot.
FOOT_GEOMS = {
    "left": ("lfoot", "lfoot_ch", "ltoes0", "ltoes1", "ltoes2"),
    "right": ("rfoot", "rfoot_ch", "rtoes0", "rtoes1", "rtoes2"),
}
#: m/s: a foot moving slower than this near the floor is in stance.
PLANTED_SPEED = 0.5
_LOCK_CONTACT_HEIGHT = 0.015  # m: contact phases pinned by lock_contact_feet ...
_LOCK_SPEED = 1.0  # m/s: ... are low and slow (a swinging foot may skim the floor fast)


def foot_heights(
    model: mujoco.MjModel, qpos: np.ndarray, groups: dict[str, tuple[str, ...]] | None = None
) -> dict[str, np.ndarray]:
    """Return side -> (N,) lowest point (m) of each foot's geoms (capsules and spheres) per frame.

    :param groups: name -> geom names to measure instead of whole feet (e.g. heels, toes).
    """
    data = mujoco.MjData(model)
    geoms = {
        side: [mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, mj_name(g)) for g in names]
        for side, names in (groups or FOOT_GEOMS).items()
    }
    out = {side: np.empty(len(qpos)) for side in geoms}
    for frame, q in enumerate(qpos):
        data.qpos[:] = q
        mujoco.mj_kinematics(model, data)
        for side, ids in geoms.items():
            out[side][frame] = min(geom_lowest_point(model, data, g) for g in ids)
    return out


def geom_lowest_point(model: mujoco.MjModel, data: mujoco.MjData, geom: int) -> float:
    """Return the height (m) of the lowest point of a sphere or capsule geom in ``data``'s current kinematics."""
    z = data.geom_xpos[geom, 2] - model.geom_size[geom, 0]
    if model.geom_type[geom] == mujoco.mjtGeom.mjGEOM_CAPSULE:
        z -= model.geom_size[geom, 1] * abs(data.geom_xmat[geom, 8])
    return z


def ground_feet(
    model: mujoco.MjModel,
    qpos: np.ndarray,
    targets: KeypointTargets,
    loop: bool,
    height_band: float = 0.05,
) -> tuple[np.ndarray, np.ndarray]:
    """Shift the root height per frame so planted feet touch the floor without penetrating it.

    A foot is planted in a frame when it moves slower than 0.5 m/s horizontally and is
    within ``height_band`` of the lowest height it reaches over the clip. Frames with a
    planted foot get the lowest planted point on the floor; the other frames (swing,
    flight) take the shift interpolated between them (periodically for loops), raised
    where needed so that no foot goes below the floor.

    :param loop: interpolate the shift periodically (the frames are one closed cycle).
    :param height_band: how far above its lowest height (m) a slow foot still counts as planted.
    :return: the grounded qpos and the (N,) vertical shift applied.
    """
    heights = foot_heights(model, qpos)
    lowest = np.minimum(heights["left"], heights["right"])
    times = targets.times
    planted_height = np.full(len(qpos), np.inf)
    for side, body in (("left", "lfoot"), ("right", "rfoot")):
        speed = body_track_speed(model, qpos, times, body_id(model, body), loop, targets.cycle_offset)
        h = heights[side]
        planted = (speed < PLANTED_SPEED) & (h <= h.min() + height_band)
        if not planted.any():  # e.g. a clip too short to measure speed: the lowest frames
            planted = h <= h.min() + 0.02
        planted_height = np.where(planted, np.minimum(planted_height, h), planted_height)
    stance = np.isfinite(planted_height)
    period = times[-1] if loop else None  # the last frame of a closed loop repeats the first
    shift = np.interp(times, times[stance], -planted_height[stance], period=period)
    shift = np.maximum(shift, -lowest)
    out = qpos.copy()
    out[:, 2] += shift
    return out, shift


def body_track_speed(
    model: mujoco.MjModel, qpos: np.ndarray, times: np.ndarray, body: int, loop: bool, cycle_offset: np.ndarray
) -> np.ndarray:
    """(N,) horizontal speed (m/s) of a body's origin over frames at ``times`` (central differences).

    For a loop the frames are one closed cycle (the last repeats the first, one offset on).
    """
    data = mujoco.MjData(model)
    xy = np.empty((len(qpos), 2))
    for frame, q in enumerate(qpos):
        data.qpos[:] = q
        mujoco.mj_kinematics(model, data)
        xy[frame] = data.xpos[body, :2]
    if loop and len(qpos) > 2:
        cycle = times[-1]
        xy_before = xy[-2] - cycle_offset[:2]
        xy_after = xy[1] + cycle_offset[:2]
        padded_xy = np.concatenate([xy_before[None], xy, xy_after[None]])
        padded_t = np.concatenate([[times[-2] - cycle], times, [cycle + times[1]]])
    else:
        padded_xy = np.concatenate([xy[:1], xy, xy[-1:]])
        padded_t = np.concatenate([times[:1], times, times[-1:]])
    span = np.maximum(padded_t[2:] - padded_t[:-2], 1e-9)
    return np.linalg.norm(padded_xy[2:] - padded_xy[:-2], axis=1) / span


def contact_phases(
    model: mujoco.MjModel, qpos: np.ndarray, targets: KeypointTargets, loop: bool
) -> dict[str, np.ndarray]:
    """Return ``"lheel"``, ``"ltoes"``, ``"rheel"``, ``"rtoes"`` -> (N,) masks of floor contact.

    A heel or toe touches the floor in a frame when, once the clip is grounded, it is within
    1.5 cm of the floor and its keypoint target (ankle, toe) moves slower than 1 m/s: a
    swinging foot may skim the floor, but fast.
    """
    grounded, _ = ground_feet(model, qpos, targets, loop)
    heights = foot_heights(model, grounded, _FOOT_PART_GEOMS)
    return {
        part: (h < _LOCK_CONTACT_HEIGHT) & (_target_speed(targets, _PART_KEYPOINTS[part], loop) < _LOCK_SPEED)
        for part, h in heights.items()
    }


def lock_contact_feet(
    targets: KeypointTargets,
    contact: dict[str, np.ndarray],
    skeleton: CMUSkeleton,
    loop: bool,
    blend_frames: int = 2,
) -> tuple[KeypointTargets, float]:
    """Pin heels and toes to one horizontal spot during each of their contact phases.

    While a heel touches the floor its ankle target moves horizontally to the phase's mean
    ankle position; while the toes touch, the toe target likewise (a rolling foot pivots on
    the part that is down). Pins fade in and out over ``blend_frames`` frames; the knee
    target is recomputed from hip, ankle and the CMU bone lengths, in the source's knee plane.

    :param targets: the targets to adjust.
    :param contact: ``"lheel"``, ``"ltoes"``, ``"rheel"``, ``"rtoes"`` -> (N,) contact masks.
    :param skeleton: CMU bone lengths.
    :param loop: the frames are one closed cycle (the last repeats the first, one offset on).
    :param blend_frames: frames over which a pin fades in before and out after a phase.
    :return: the new targets and the largest horizontal move (m) made.
    """
    positions = {key: value.copy() for key, value in targets.positions.items()}
    largest = 0.0
    for part, keypoint in _PART_KEYPOINTS.items():
        shift = _pin_shift(positions[keypoint][:, :2], contact[part], targets.cycle_offset[:2], loop, blend_frames)
        positions[keypoint][:, :2] += shift
        largest = max(largest, float(np.linalg.norm(shift, axis=1).max()))
    for s in "lr":
        positions[f"{s}knee"] = _knee_between(
            positions[f"{s}hip"], positions[f"{s}ankle"], positions[f"{s}knee"],
            skeleton.lengths["thigh"], skeleton.lengths["shin"],
        )  # fmt: skip
    return dataclasses.replace(targets, positions=positions), largest


def _target_speed(targets: KeypointTargets, keypoint: str, loop: bool) -> np.ndarray:
    """(N,) horizontal speed (m/s) of a keypoint target, central differences (cyclic for loops)."""
    xy = targets.positions[keypoint][:, :2]
    times = targets.times
    if loop and len(xy) > 2:
        cycle = times[-1]
        padded = np.concatenate([[xy[-2] - targets.cycle_offset[:2]], xy, [xy[1] + targets.cycle_offset[:2]]])
        padded_t = np.concatenate([[times[-2] - cycle], times, [cycle + times[1]]])
    else:
        padded = np.concatenate([xy[:1], xy, xy[-1:]])
        padded_t = np.concatenate([times[:1], times, times[-1:]])
    span = np.maximum(padded_t[2:] - padded_t[:-2], 1e-9)
    return np.linalg.norm(padded[2:] - padded[:-2], axis=1) / span


def _pin_shift(
    xy: np.ndarray, contact: np.ndarray, cycle_offset: np.ndarray, loop: bool, blend_frames: int
) -> np.ndarray:
    """(N, 2) horizontal moves that hold ``xy`` at its phase mean during each contact phase."""
    count = len(xy)
    unique = count - 1 if loop else count
    mask = np.asarray(contact[:unique], dtype=bool)
    if not mask.any() or mask.all():
        return np.zeros((count, 2))
    # Walk the cycle from a free frame so that no contact phase wraps around the seam.
    start = int(np.flatnonzero(~mask)[0]) if loop else 0
    order = (np.arange(unique) + start) % unique
    later = (order < start)[:, None]  # frames past the seam: one cycle further on
    walked = xy[order] + later * cycle_offset
    in_contact = mask[order]
    shift = np.zeros((unique, 2))
    edges = np.flatnonzero(np.diff(np.concatenate([[0], in_contact.astype(int), [0]])))
    for first, end in zip(edges[::2], edges[1::2]):
        shift[first:end] = walked[first:end].mean(axis=0) - walked[first:end]
        for k in range(1, blend_frames + 1):
            fade = 1.0 - k / (blend_frames + 1)
            before, after = first - k, end - 1 + k
            if loop:  # fades may cross the ends of the walk, never the phase itself
                before, after = before % unique, after % unique
            if 0 <= before < unique and not in_contact[before]:
                shift[before] += fade * shift[first]
            if 0 <= after < unique and not in_contact[after]:
                shift[after] += fade * shift[end - 1]
    out = np.zeros((unique, 2))
    out[order] = shift
    return np.concatenate([out, out[:1]]) if loop else out


def _knee_between(hip: np.ndarray, ankle: np.ndarray, knee: np.ndarray, thigh: float, shin: float) -> np.ndarray:
    """Knee positions joining ``hip`` and ``ankle`` with the given bone lengths, in the plane
    of the old ``knee`` (two-bone IK; out-of-reach ankles get a straight leg toward them)."""
    reach = ankle - hip
    distance = np.linalg.norm(reach, axis=-1, keepdims=True)
    along = reach / np.maximum(distance, 1e-9)
    distance = np.clip(distance, abs(thigh - shin) + 1e-6, thigh + shin - 1e-9)
    a = (thigh**2 - shin**2 + distance**2) / (2.0 * distance)
    b = np.sqrt(np.maximum(thigh**2 - a**2, 0.0))
    bend = knee - hip
    bend = bend - np.sum(bend * along, axis=-1, keepdims=True) * along
    bend = bend / np.maximum(np.linalg.norm(bend, axis=-1, keepdims=True), 1e-9)
    return hip + a * along + b * bend
