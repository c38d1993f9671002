"""Feet and floor: foot heights, grounding (:func:`ground_feet`), the source's own contacts
(:func:`source_contacts`), and the feet's contact phases put on the floor (:func:`floor_contact_feet`)
and pinned (:func:`lock_contact_feet`)."""

from __future__ import annotations

import dataclasses

import mujoco
import numpy as np

from sb3_tempo.humanoid import mj_name
from sb3_tempo.motion.clip import advance_cycles
from sb3_tempo.motion.deepmimic import DeepMimicCharacter, DeepMimicMotion, body_lowest_points, forward_kinematics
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
#: m: a source body this close above the source's local floor level is on it (see :func:`source_contacts`).
SOURCE_CONTACT_HEIGHT = 0.02
#: DeepMimic joint of each foot.
SOURCE_FEET = {"left": "left_ankle", "right": "right_ankle"}
#: m: :func:`floor_contact_feet` lowers a foot on the source's floor to at most this height.
FLOOR_TOLERANCE = 0.01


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


#: s: the floor level at a frame is the lowest point of the body within this much time of it ...
FLOOR_WINDOW = 0.5
#: m: ... and a slow part of the body this close above that level is on the floor.
FLOOR_BAND = 0.05


def walker_geoms(model: mujoco.MjModel) -> np.ndarray:
    """Ids of the walker's colliding geoms (every body part that can touch the floor)."""
    collides = (model.geom_contype != 0) | (model.geom_conaffinity != 0)
    return np.flatnonzero((model.geom_bodyid > 0) & collides)


def geom_tracks(model: mujoco.MjModel, qpos: np.ndarray, geoms: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Return the (N, G) height of each geom's lowest point and (N, G, 2) each geom's centre xy per frame."""
    data = mujoco.MjData(model)
    lowest = np.empty((len(qpos), len(geoms)))
    xy = np.empty((len(qpos), len(geoms), 2))
    size = model.geom_size[geoms]
    kind = model.geom_type[geoms]
    capsule = kind == mujoco.mjtGeom.mjGEOM_CAPSULE
    ellipsoid = (kind == mujoco.mjtGeom.mjGEOM_ELLIPSOID) | (kind == mujoco.mjtGeom.mjGEOM_BOX)
    for frame, q in enumerate(qpos):
        data.qpos[:] = q
        mujoco.mj_kinematics(model, data)
        centre = data.geom_xpos[geoms]
        up_row = data.geom_xmat[geoms][:, 6:9]  # the world-z row of each geom's rotation
        reach = size[:, 0] + capsule * size[:, 1] * np.abs(up_row[:, 2])
        reach = np.where(ellipsoid, np.sqrt(np.sum((up_row * size) ** 2, axis=1)), reach)
        lowest[frame] = centre[:, 2] - reach
        xy[frame] = centre[:, :2]
    return lowest, xy


def track_speeds(
    xy: np.ndarray, times: np.ndarray, loop: bool, cycle_offset: np.ndarray, cycle_yaw: float, origin: np.ndarray
) -> np.ndarray:
    """(N, ...) horizontal speeds (m/s) of point tracks ``xy (N, ..., 2)`` at ``times`` (central differences).

    For a loop the frames are one closed cycle (the last is the first moved on by a cycle:
    ``cycle_offset`` and ``cycle_yaw`` about ``origin``), so the ends' neighbours come across the seam.
    """
    if loop and len(xy) > 2:
        cycle = times[-1]
        before = advance_xy(xy[-2], -1, cycle_offset, cycle_yaw, origin)
        after = advance_xy(xy[1], 1, cycle_offset, cycle_yaw, origin)
        padded = np.concatenate([before[None], xy, after[None]])
        padded_t = np.concatenate([[times[-2] - cycle], times, [cycle + times[1]]])
    else:
        padded = np.concatenate([xy[:1], xy, xy[-1:]])
        padded_t = np.concatenate([times[:1], times, times[-1:]])
    span = np.maximum(padded_t[2:] - padded_t[:-2], 1e-9).reshape((-1,) + (1,) * (xy.ndim - 2))
    return np.linalg.norm(padded[2:] - padded[:-2], axis=-1) / span


def floor_contacts(
    lowest: np.ndarray,
    speed: np.ndarray,
    times: np.ndarray,
    loop: bool,
    window: float = FLOOR_WINDOW,
    band: float = FLOOR_BAND,
    slow: float = PLANTED_SPEED,
) -> tuple[np.ndarray, np.ndarray]:
    """Which body parts touch the floor in each frame, and the floor level they give.

    The floor level may drift over a long take: at each frame it is measured locally, as
    the lowest point of the whole body within ``window`` seconds (a jump's apex or a run's
    flight sees the landing). A part touches the floor when it moves slower than ``slow``
    horizontally and is within ``band`` of that level; feet, hands, knees and the back count
    alike. A clip in which no part is ever that slow (a body sliding on the floor) counts
    the lowest part of every frame within 2 cm of the level instead.

    :param lowest: (N, G) lowest point of each part per frame.
    :param speed: (N, G) horizontal speed of each part (m/s).
    :param times: (N,) frame times; for a loop the last frame closes the cycle.
    :return: (N, G) contact masks and the (N,) floor height (NaN where nothing touches).
    """
    envelope = rolling_min(lowest.min(axis=1), times, window, loop)
    near = lowest <= envelope[:, None] + band
    contact = near & (speed < slow)
    if not contact.any():
        contact = (lowest <= lowest.min(axis=1, keepdims=True)) & near & (lowest <= envelope[:, None] + 0.02)
    floor = np.where(contact, lowest, np.inf).min(axis=1)
    return contact, np.where(np.isfinite(floor), floor, np.nan)


def rolling_min(values: np.ndarray, times: np.ndarray, window: float, loop: bool) -> np.ndarray:
    """(N,) minimum of ``values`` within ``window`` seconds of each frame (cyclic for a closed loop)."""
    count = len(values)
    step = float(np.median(np.diff(times))) if count > 1 else 1.0
    half = int(np.clip(np.ceil(window / max(step, 1e-9)), 0, count))
    if half == 0 or count < 2:
        return values.copy()
    if loop:
        unique = values[:-1]
        reps = int(np.ceil(half / len(unique))) + 1
        tiled = np.tile(unique, 2 * reps + 1)
        centre = reps * len(unique)
        padded = tiled[centre - half : centre + len(unique) + half]
        out = np.lib.stride_tricks.sliding_window_view(padded, 2 * half + 1).min(axis=1)
        return np.concatenate([out, out[:1]])
    padded = np.concatenate([np.full(half, values[0]), values, np.full(half, values[-1])])
    return np.lib.stride_tricks.sliding_window_view(padded, 2 * half + 1).min(axis=1)


def ground_contacts(
    model: mujoco.MjModel, qpos: np.ndarray, targets: KeypointTargets, loop: bool
) -> tuple[np.ndarray, np.ndarray]:
    """Shift the root height per frame so that whatever touches the floor is on it, never under it.

    Contacts and the (possibly drifting) floor level come from :func:`floor_contacts` over
    every colliding part of the body. Frames with a contact get their lowest touching point
    exactly on the floor; the other frames (swing, flight) take the shift interpolated
    between them (periodically for loops), raised where needed so that no part of the body
    goes below the floor.

    :param loop: the frames are one closed cycle (the last repeats the first, one cycle on).
    :return: the grounded qpos and the (N,) vertical shift applied.
    """
    geoms = walker_geoms(model)
    lowest, xy = geom_tracks(model, qpos, geoms)
    times = targets.times
    speed = track_speeds(xy, times, loop, targets.cycle_offset, targets.cycle_yaw, qpos[0, :2])
    _, floor = floor_contacts(lowest, speed, times, loop)
    touching = np.isfinite(floor)
    known = touching.copy()
    if loop and known[:-1].any():
        known[-1] = False  # the closing frame repeats frame 0: np.interp's period gives it
    if known.any():
        period = times[-1] if loop else None
        shift = np.interp(times, times[known], -floor[known], period=period)
    else:
        shift = np.zeros(len(qpos))
    shift = np.maximum(shift, -lowest.min(axis=1))
    out = qpos.copy()
    out[:, 2] += shift
    return out, shift


#: The former name of :func:`ground_contacts` (it grounded the feet only).
ground_feet = ground_contacts


def body_track_speed(
    model: mujoco.MjModel,
    qpos: np.ndarray,
    times: np.ndarray,
    body: int,
    loop: bool,
    cycle_offset: np.ndarray,
    cycle_yaw: float = 0.0,
) -> np.ndarray:
    """(N,) horizontal speed (m/s) of a body's origin over frames at ``times`` (central differences).

    For a loop the frames are one closed cycle (the last repeats the first, one cycle on).
    """
    data = mujoco.MjData(model)
    xy = np.empty((len(qpos), 2))
    for frame, q in enumerate(qpos):
        data.qpos[:] = q
        mujoco.mj_kinematics(model, data)
        xy[frame] = data.xpos[body, :2]
    return track_speeds(xy, times, loop, cycle_offset, cycle_yaw, qpos[0, :2])


def advance_xy(xy: np.ndarray, cycles: int, offset: np.ndarray, yaw: float, origin: np.ndarray) -> np.ndarray:
    """Points ``xy (..., 2)`` moved on by ``cycles`` cycles of a loop (see :func:`~sb3_tempo.motion.clip.advance_cycles`)."""
    flat = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
    qpos = np.zeros((len(flat), 7))
    qpos[:, :2] = flat
    qpos[:, 3] = 1.0
    moved = advance_cycles(qpos, cycles, offset, yaw, np.asarray(origin, dtype=np.float64))
    return moved[:, :2].reshape(np.shape(xy))


def source_contacts(
    character: DeepMimicCharacter,
    positions: np.ndarray,
    rotations: np.ndarray,
    times: np.ndarray,
    loop: bool,
    band: float = SOURCE_CONTACT_HEIGHT,
) -> tuple[dict[str, np.ndarray], np.ndarray]:
    """The source's own floor contacts, from its :func:`~sb3_tempo.motion.deepmimic.forward_kinematics`.

    The floor level is local (:func:`rolling_min` over :data:`FLOOR_WINDOW` of the lowest point
    of the whole body), so that a drifting or uneven source floor counts; a body is on it
    within ``band``.

    :param positions: ``(N, J, 3)`` joint positions; ``rotations``: ``(N, J, 4)`` orientations.
    :param times: (N,) frame times; ``loop``: the frames are one cycle of a loop.
    :return: side -> (N,) frames where that source foot is on the floor, and (N,) frames where any body is.
    """
    lowest = body_lowest_points(character, positions, rotations)
    floor = rolling_min(lowest.min(axis=1), times, FLOOR_WINDOW, loop)
    feet = {side: lowest[:, character.index(joint)] <= floor + band for side, joint in SOURCE_FEET.items()}
    return feet, lowest.min(axis=1) <= floor + band


def source_foot_contacts(character: DeepMimicCharacter, motion: DeepMimicMotion) -> dict[str, np.ndarray]:
    """Side -> (N,) frames of ``motion`` where the source's foot is on its floor (:func:`source_contacts`)."""
    positions, rotations = forward_kinematics(character, motion)
    return source_contacts(character, positions, rotations, motion.times, motion.is_loop)[0]


def floating_contacts(
    model: mujoco.MjModel,
    qpos: np.ndarray,
    targets: KeypointTargets,
    feet_down: dict[str, np.ndarray],
    loop: bool,
    tolerance: float = FLOOR_TOLERANCE,
) -> dict[str, np.ndarray]:
    """Side -> (N,) frames of the source's contact phases in which the CMU foot floats.

    One root height per frame cannot put both feet down when the source stands them at
    different levels (an uneven source floor, a toe-down foot that the CMU foot pitches
    lower): grounding (:func:`ground_contacts`) puts the lowest on the floor and the other
    floats. A contact phase (a run of frames where ``feet_down`` says the source's foot is
    down) floats when the grounded CMU foot's median height over it is above ``tolerance``;
    a foot that only lifts at a phase's ends (a heel rising within the source's contact
    band) does not.

    :param qpos: (N, 63) solved frames (not grounded).
    :param feet_down: ``"left"``, ``"right"`` -> (N,) frames where the source's foot is down
        (:func:`source_foot_contacts`).
    :param loop: the frames are one closed cycle (the last repeats the first, one cycle on).
    """
    heights = _grounded_foot_heights(model, qpos, targets, loop)
    unique = _unique_frames(len(qpos), loop)
    out = {}
    for side, down in feet_down.items():
        mask = np.zeros(len(qpos), dtype=bool)
        for phase in _phases(np.asarray(down[:unique], dtype=bool), loop):
            mask[phase] = np.median(heights[side][phase]) > tolerance
        if unique < len(qpos):
            mask[-1] = mask[0]
        out[side] = mask
    return out


def floor_contact_feet(
    model: mujoco.MjModel,
    qpos: np.ndarray,
    targets: KeypointTargets,
    floating: dict[str, np.ndarray],
    skeleton: CMUSkeleton,
    loop: bool,
    tolerance: float = FLOOR_TOLERANCE,
    blend_frames: int = 2,
) -> tuple[KeypointTargets, float]:
    """Lower each foot's targets onto the floor in the frames where it floats (:func:`floating_contacts`).

    With ``qpos`` grounded (:func:`ground_contacts`), a foot more than ``tolerance`` above
    the floor in one of ``floating``'s frames gets its ankle and toe targets lowered by the
    excess, faded in and out over ``blend_frames`` frames; the knee target is recomputed as
    in :func:`lock_contact_feet`, so that solving again bends the legs instead of floating
    a foot. Repeat after solving to take up what the solver did not reach.

    :param qpos: (N, 63) solved frames (not grounded).
    :param floating: ``"left"``, ``"right"`` -> (N,) frames to put the foot down in.
    :param loop: the frames are one closed cycle (the last repeats the first, one cycle on).
    :return: the new targets and the largest vertical move (m) made.
    """
    heights = _grounded_foot_heights(model, qpos, targets, loop)
    positions = {key: value.copy() for key, value in targets.positions.items()}
    unique = _unique_frames(len(qpos), loop)
    largest = 0.0
    for side, s in (("left", "l"), ("right", "r")):
        down = np.asarray(floating[side][:unique], dtype=bool)
        drop = np.where(down, np.maximum(heights[side][:unique] - tolerance, 0.0), 0.0)
        drop = _fade_edges(drop, down, blend_frames, loop)
        if unique < len(qpos):
            drop = np.concatenate([drop, drop[:1]])
        for keypoint in (f"{s}ankle", f"{s}toe"):
            positions[keypoint][:, 2] -= drop
        largest = max(largest, float(drop.max(initial=0.0)))
    _retie_knees(positions, skeleton)
    return dataclasses.replace(targets, positions=positions), largest


def _grounded_foot_heights(
    model: mujoco.MjModel, qpos: np.ndarray, targets: KeypointTargets, loop: bool
) -> dict[str, np.ndarray]:
    """Side -> (N,) lowest point of each foot once ``qpos`` is grounded (:func:`ground_contacts`)."""
    grounded, _ = ground_contacts(model, qpos, targets, loop)
    return foot_heights(model, grounded)


def _unique_frames(count: int, loop: bool) -> int:
    """Frames of a closed cycle before the closing one (all of them for a clip that is not a loop)."""
    return count - 1 if loop and count > 1 else count


def _phases(mask: np.ndarray, loop: bool) -> list[np.ndarray]:
    """Frame indices of each run of ``mask`` (a run may wrap around the ends of a loop)."""
    if not mask.any():
        return []
    if mask.all():
        return [np.arange(len(mask))]
    start = int(np.flatnonzero(~mask)[0]) if loop else 0
    order = (np.arange(len(mask)) + start) % len(mask)
    edges = np.flatnonzero(np.diff(np.concatenate([[0], mask[order].astype(int), [0]])))
    return [order[first:end] for first, end in zip(edges[::2], edges[1::2])]


def contact_phases(
    model: mujoco.MjModel, qpos: np.ndarray, targets: KeypointTargets, loop: bool
) -> dict[str, np.ndarray]:
    """Return ``"lheel"``, ``"ltoes"``, ``"rheel"``, ``"rtoes"`` -> (N,) masks of floor contact.

    A heel or toe touches the floor in a frame when, once the clip is grounded, it is within
    1.5 cm of the floor and its keypoint target (ankle, toe) moves slower than 1 m/s: a
    swinging foot may skim the floor, but fast.
    """
    grounded, _ = ground_contacts(model, qpos, targets, loop)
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
        shift = _pin_shift(positions[keypoint][:, :2], contact[part], targets, loop, blend_frames)
        positions[keypoint][:, :2] += shift
        largest = max(largest, float(np.linalg.norm(shift, axis=1).max()))
    _retie_knees(positions, skeleton)
    return dataclasses.replace(targets, positions=positions), largest


def _retie_knees(positions: dict[str, np.ndarray], skeleton: CMUSkeleton) -> None:
    """Recompute both knee targets in place from hip, ankle and the CMU bone lengths (:func:`_knee_between`)."""
    for s in "lr":
        positions[f"{s}knee"] = _knee_between(
            positions[f"{s}hip"], positions[f"{s}ankle"], positions[f"{s}knee"],
            skeleton.lengths["thigh"], skeleton.lengths["shin"],
        )  # fmt: skip


def _target_speed(targets: KeypointTargets, keypoint: str, loop: bool) -> np.ndarray:
    """(N,) horizontal speed (m/s) of a keypoint target, central differences (cyclic for loops)."""
    origin = targets.positions["root"][0, :2]
    xy = targets.positions[keypoint][:, :2]
    return track_speeds(xy, targets.times, loop, targets.cycle_offset, targets.cycle_yaw, origin)


def _pin_shift(
    xy: np.ndarray, contact: np.ndarray, targets: KeypointTargets, loop: bool, blend_frames: int
) -> np.ndarray:
    """(N, 2) horizontal moves that hold ``xy`` at its phase mean during each contact phase."""
    origin = targets.positions["root"][0, :2]
    offset, yaw = targets.cycle_offset, targets.cycle_yaw
    count = len(xy)
    unique = count - 1 if loop else count
    mask = np.asarray(contact[:unique], dtype=bool)
    if not mask.any() or mask.all():
        return np.zeros((count, 2))
    # Walk the cycle from a free frame so that no contact phase wraps around the seam.
    start = int(np.flatnonzero(~mask)[0]) if loop else 0
    order = (np.arange(unique) + start) % unique
    later = order < start  # frames past the seam: one cycle further on
    walked = xy[order].copy()
    walked[later] = advance_xy(walked[later], 1, offset, yaw, origin)
    in_contact = mask[order]
    shift = np.zeros((unique, 2))
    edges = np.flatnonzero(np.diff(np.concatenate([[0], in_contact.astype(int), [0]])))
    for first, end in zip(edges[::2], edges[1::2]):
        shift[first:end] = walked[first:end].mean(axis=0) - walked[first:end]
    shift = _fade_edges(shift, in_contact, blend_frames, loop)
    shift[later] = _turn(shift[later], -yaw)  # moves made one cycle on, back in the frame's own cycle
    out = np.zeros((unique, 2))
    out[order] = shift
    return np.concatenate([out, _turn(out[:1], yaw)]) if loop else out


def _fade_edges(shift: np.ndarray, in_contact: np.ndarray, blend_frames: int, loop: bool) -> np.ndarray:
    """``shift (N, ...)``, set inside contact phases, faded out over ``blend_frames`` free frames
    on either side of each phase (fades from neighbouring phases add; cyclic for a loop)."""
    out = shift.copy()
    count = len(in_contact)
    starts = np.flatnonzero(in_contact & ~_neighbour(in_contact, -1, loop))
    ends = np.flatnonzero(in_contact & ~_neighbour(in_contact, 1, loop))
    for k in range(1, blend_frames + 1):
        fade = 1.0 - k / (blend_frames + 1)
        for edges, step in ((starts, -k), (ends, k)):
            frames = edges + step
            if loop:
                frames %= count
            keep = (frames >= 0) & (frames < count)
            frames, edges_kept = frames[keep], edges[keep]
            free = ~in_contact[frames]
            np.add.at(out, frames[free], fade * shift[edges_kept[free]])
    return out


def _neighbour(mask: np.ndarray, step: int, loop: bool) -> np.ndarray:
    """``mask`` of each frame's neighbour ``step`` (+-1) frames on (False past the ends unless ``loop``)."""
    rolled = np.roll(mask, -step)
    if not loop:
        rolled[-1 if step > 0 else 0] = False
    return rolled


def _turn(vectors: np.ndarray, yaw: float) -> np.ndarray:
    c, s = np.cos(yaw), np.sin(yaw)
    return np.stack([c * vectors[:, 0] - s * vectors[:, 1], s * vectors[:, 0] + c * vectors[:, 1]], axis=1)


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
