"""Reference motion clips of a character: :class:`MotionClip` and the packaged clips.

A clip is stored as an ``.npz`` file written by ``sb3-tempo retarget``:

=================  =========  ==============================================================
array              shape      meaning
=================  =========  ==============================================================
``qpos``           (T, nq)    the character's ``qpos`` per frame (the CMU humanoid's: 63, see
                              :mod:`sb3_tempo.humanoid`)
``qvel``           (T, nv)    matching ``qvel`` (finite differences of ``qpos``)
``fps``            ()         frames per second
``loop``           ()         bool; a looping clip is one cycle of ``T`` frames
``cycle_offset``   (3,)       root translation added per cycle (world frame, z = 0)
``cycle_yaw``      ()         root heading change per cycle (rad about world z; optional, 0)
``motion_type``    ()         str, e.g. ``"walk"``, ``"jog"``, ``"run"``
``source``         ()         str, the source file's name
``source_sha256``  ()         str, the source file's sha256
``character``      ()         str, the character's name (optional: ``"cmu_humanoid"``)
=================  =========  ==============================================================

A looping clip covers one cycle of ``T / fps`` seconds: the frame after the last is the
first frame turned by ``cycle_yaw`` about the vertical through frame 0's root and moved by
``cycle_offset`` (:func:`advance_cycles`), so a turning loop keeps turning. Time ``t`` may be
any real number, negative too (the clip extends backwards the same way), so ``qpos_at`` is
defined everywhere. A non-looping clip lasts ``(T - 1) / fps`` seconds and holds its end
frames outside that. Files written before ``cycle_yaw`` existed load with ``cycle_yaw = 0``.
"""

from __future__ import annotations

import dataclasses
import math
import os
import tempfile
from pathlib import Path

import numpy as np

from sb3_tempo.character import CMU_HUMANOID, CharacterSpec, get_character
from sb3_tempo.rotations import quat_from_yaw, quat_multiply, quat_normalize, quat_slerp

_STRING_FIELDS = ("motion_type", "source", "source_sha256")
#: Names of the clips packaged in ``reference_motions/`` (see :func:`load_motion`).
PACKAGED_MOTIONS: tuple[str, ...] = ("walk", "jog", "run")


@dataclasses.dataclass(frozen=True)
class MotionClip:
    """One reference motion of a character (default the CMU humanoid), with time-based access.

    :param qpos: (T, nq) generalized positions per frame (the CMU humanoid: 63).
    :param qvel: (T, nv) generalized velocities per frame (the CMU humanoid: 62).
    :param fps: frame rate in frames per second.
    :param loop: whether the clip is one cycle of a periodic motion.
    :param cycle_offset: (3,) root translation per cycle, applied for cyclic time.
    :param cycle_yaw: root heading change per cycle (rad about world z), applied for cyclic
        time about the vertical through frame 0's root (see :func:`advance_cycles`).
    :param motion_type: a label such as ``"walk"``; selects adaptive windows.
    :param source: where the clip came from (source file name).
    :param source_sha256: sha256 of the source file.
    :param character: the character the clip is for (a spec or a name of
        :data:`~sb3_tempo.character.CHARACTERS`); its ``nq`` and ``nv`` are the clip's widths.
    """

    qpos: np.ndarray
    qvel: np.ndarray
    fps: float
    loop: bool = True
    cycle_offset: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(3))
    motion_type: str = "unknown"
    source: str = ""
    source_sha256: str = ""
    cycle_yaw: float = 0.0
    character: CharacterSpec = CMU_HUMANOID

    def __post_init__(self) -> None:
        character = get_character(self.character)
        nq, nv = character.nq, character.nv
        qpos = np.asarray(self.qpos, dtype=np.float64)
        qvel = np.asarray(self.qvel, dtype=np.float64)
        offset = np.asarray(self.cycle_offset, dtype=np.float64).reshape(-1)
        _require(qpos.ndim == 2 and qpos.shape[1] == nq, "qpos", f"shape (T, {nq}) ({character.name})", qpos.shape)
        _require(qvel.shape == (qpos.shape[0], nv), "qvel", f"shape ({qpos.shape[0]}, {nv}) ({character.name})", qvel.shape)
        _require(qpos.shape[0] >= 2, "qpos", "at least 2 frames", qpos.shape[0])
        _require(offset.shape == (3,), "cycle_offset", "shape (3,)", offset.shape)
        _require(math.isfinite(float(self.fps)) and float(self.fps) > 0, "fps", "a positive frame rate", self.fps)
        _require(math.isfinite(float(self.cycle_yaw)), "cycle_yaw", "a finite angle (rad)", self.cycle_yaw)
        for field, values in (("qpos", qpos), ("qvel", qvel), ("cycle_offset", offset)):
            _require(np.all(np.isfinite(values)), field, "finite values", "NaN or inf")
        quat_norm = np.linalg.norm(qpos[:, 3:7], axis=1)
        _require(np.all(quat_norm > 1e-6), "qpos", "non-zero root quaternions", "a zero quaternion")
        qpos = qpos.copy()
        qpos[:, 3:7] = quat_normalize(qpos[:, 3:7])
        qpos.setflags(write=False)
        qvel = qvel.copy()
        qvel.setflags(write=False)
        offset.setflags(write=False)
        object.__setattr__(self, "character", character)
        object.__setattr__(self, "qpos", qpos)
        object.__setattr__(self, "qvel", qvel)
        object.__setattr__(self, "cycle_offset", offset)
        object.__setattr__(self, "fps", float(self.fps))
        object.__setattr__(self, "loop", bool(self.loop))
        object.__setattr__(self, "cycle_yaw", float(self.cycle_yaw) if self.loop else 0.0)

    # ------------------------------------------------------------------ properties
    @property
    def num_frames(self) -> int:
        """Number of stored frames ``T``."""
        return int(self.qpos.shape[0])

    @property
    def dt(self) -> float:
        """Seconds between frames."""
        return 1.0 / self.fps

    @property
    def duration(self) -> float:
        """Length in seconds: one cycle (``T / fps``) for loops, ``(T - 1) / fps`` otherwise."""
        frames = self.num_frames if self.loop else self.num_frames - 1
        return frames / self.fps

    # ------------------------------------------------------------------ time access
    def _locate(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Return (cycles, frame i0, frame i1, alpha) for times ``t`` (seconds)."""
        t = np.asarray(t, dtype=np.float64)
        if self.loop:
            cycles = np.floor(t / self.duration)
            local = (t - cycles * self.duration) * self.fps
            local = np.clip(local, 0.0, self.num_frames)  # guards float round-off
        else:
            cycles = np.zeros_like(t)
            local = np.clip(t * self.fps, 0.0, self.num_frames - 1)
        i0 = np.minimum(np.floor(local).astype(np.int64), self.num_frames - 1)
        alpha = local - i0
        i1 = i0 + 1
        if not self.loop:
            i1 = np.minimum(i1, self.num_frames - 1)
        return cycles, i0, i1, alpha

    def qpos_at(self, t: float | np.ndarray) -> np.ndarray:
        """Return ``qpos`` at time(s) ``t`` (s): linear for positions and hinges, slerp for the root.

        :param t: a scalar or an array of times; the result has shape ``t.shape + (63,)``.
        """
        cycles, i0, i1, alpha = self._locate(t)
        wrapped = i1 >= self.num_frames  # the frame after the last: frame 0, one cycle on
        i1c = np.where(wrapped, 0, i1)
        q0 = self.qpos[i0]
        q1 = self.qpos[i1c]
        if np.any(wrapped):
            q1 = np.where(wrapped[..., None], self.advance(q1, 1), q1)
        a = alpha[..., None]
        out = (1.0 - a) * q0 + a * q1
        out[..., 3:7] = quat_slerp(q0[..., 3:7], q1[..., 3:7], alpha)
        return self.advance(out, cycles)

    def qvel_at(self, t: float | np.ndarray) -> np.ndarray:
        """Return ``qvel`` at time(s) ``t`` (s), linearly interpolated, cyclic for loops.

        The linear velocity (world frame) turns with ``cycle_yaw`` from cycle to cycle; the
        angular velocity is in the root's own frame and does not.
        """
        cycles, i0, i1, alpha = self._locate(t)
        wrapped = i1 >= self.num_frames
        i1 = np.where(wrapped, 0, i1)
        a = alpha[..., None]
        out = (1.0 - a) * self.qvel[i0] + a * _turn_velocity(self.qvel[i1], wrapped * self.cycle_yaw)
        return _turn_velocity(out, cycles * self.cycle_yaw)

    def advance(self, qpos: np.ndarray, cycles: float | np.ndarray) -> np.ndarray:
        """Return ``qpos`` moved on by ``cycles`` whole cycles (see :func:`advance_cycles`)."""
        if not self.loop:
            return np.array(qpos, dtype=np.float64)
        return advance_cycles(qpos, cycles, self.cycle_offset, self.cycle_yaw, self.qpos[0, :2])

    def state_at(self, t: float | np.ndarray) -> np.ndarray:
        """Return state rows ``qpos ++ qvel`` of shape ``t.shape + (state_size,)`` at time(s) ``t`` (s)."""
        return np.concatenate([self.qpos_at(t), self.qvel_at(t)], axis=-1)

    def window_states(self, end_times: np.ndarray, window: int, dt: float) -> np.ndarray:
        """Return ``(len(end_times), window, state_size)`` states sampled every ``dt`` s, ending at ``end_times``.

        Frame ``k`` of a window is at ``end - (window - 1 - k) * dt``; cyclic time makes
        windows that reach before ``t = 0`` well defined.
        """
        if window < 1:
            raise ValueError(f"window: expected at least 1 frame, got {window}")
        offsets = (np.arange(window) - (window - 1)) * dt
        times = np.asarray(end_times, dtype=np.float64)[:, None] + offsets[None, :]
        return self.state_at(times)

    def resampled(self, fps: float) -> "MotionClip":
        """Return this clip resampled to about ``fps`` (velocities interpolated, not re-derived).

        A loop must hold a whole number of frames per cycle, so its new rate is
        ``round(duration * fps) / duration``: the cycle keeps its exact length and the rate
        moves slightly where the cycle is not a whole number of frames at ``fps`` (time-based
        access, :meth:`qpos_at`, is unaffected). A non-looping clip keeps ``fps`` exactly and
        ends at the last whole frame.
        """
        if not fps > 0:
            raise ValueError(f"fps: expected a positive frame rate, got {fps!r}")
        if self.loop:
            count = max(2, int(round(self.duration * fps)))
            fps = count / self.duration
        else:
            count = int(np.floor(self.duration * fps + 1e-9)) + 1
        times = np.arange(count) / fps
        return dataclasses.replace(self, qpos=self.qpos_at(times), qvel=self.qvel_at(times), fps=fps)

    # ------------------------------------------------------------------ files
    def save(self, path: str | os.PathLike) -> None:
        """Write the clip to ``path`` (``.npz``) atomically: a failed write leaves any old file intact."""
        text = os.fspath(path)
        path = Path(path)
        if path.is_dir() or text.endswith((os.sep, "/")):
            raise IsADirectoryError(f"{text}: output is a folder; give a file name such as {path / 'clip.npz'}")
        path.parent.mkdir(parents=True, exist_ok=True)
        handle, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
        try:
            with os.fdopen(handle, "wb") as fh:
                np.savez(
                    fh,
                    qpos=self.qpos,
                    qvel=self.qvel,
                    fps=np.float64(self.fps),
                    loop=np.bool_(self.loop),
                    cycle_offset=self.cycle_offset,
                    cycle_yaw=np.float64(self.cycle_yaw),
                    motion_type=np.str_(self.motion_type),
                    source=np.str_(self.source),
                    source_sha256=np.str_(self.source_sha256),
                    character=np.str_(self.character.name),
                )
            os.replace(tmp, path)
        except BaseException:
            Path(tmp).unlink(missing_ok=True)
            raise

    @classmethod
    def load(cls, path: str | os.PathLike) -> "MotionClip":
        """Read a clip written by :meth:`save`; errors name the file and the field."""
        path = Path(path)
        if not path.is_file():
            raise FileNotFoundError(f"{path}: no such motion clip file")
        try:
            with np.load(path, allow_pickle=False) as data:
                arrays = {key: data[key] for key in data.files}
        except Exception as exc:  # zipfile.BadZipFile, ValueError, OSError...
            raise ValueError(f"{path}: not a motion clip .npz file ({exc})") from exc
        required = ("qpos", "qvel", "fps", "loop", "cycle_offset", "motion_type")
        missing = [key for key in required if key not in arrays]
        if missing:
            raise ValueError(f"{path}: missing field(s) {', '.join(missing)}")
        for key in ("fps", "loop", "cycle_yaw"):  # scalars: float() of a (2,) array would raise a TypeError
            if key in arrays and np.shape(arrays[key]) != ():
                raise ValueError(f"{path}: {key}: expected a scalar, got an array of shape {np.shape(arrays[key])}")
        kwargs = {key: arrays[key] for key in ("qpos", "qvel", "cycle_offset")}
        kwargs["fps"] = float(arrays["fps"])
        kwargs["loop"] = bool(arrays["loop"])
        kwargs["cycle_yaw"] = float(arrays["cycle_yaw"]) if "cycle_yaw" in arrays else 0.0  # older files: 0
        for key in _STRING_FIELDS:
            if key in arrays:
                kwargs[key] = str(arrays[key])
        try:
            kwargs["character"] = get_character(str(arrays["character"])) if "character" in arrays else CMU_HUMANOID
        except ValueError as exc:
            raise ValueError(f"{path}: {exc}") from exc
        try:
            return cls(**kwargs)
        except ValueError as exc:
            raise ValueError(f"{path}: {exc}") from exc


def reference_motions_dir() -> Path:
    """Return the folder holding the packaged reference clips.

    A source checkout or editable install uses the repository's ``reference_motions/``;
    a regular install finds the copy under ``<prefix>/share/sb3_tempo/reference_motions``.
    """
    import sys

    candidates = [
        Path(__file__).resolve().parents[2] / "reference_motions",
        Path(sys.prefix) / "share" / "sb3_tempo" / "reference_motions",
    ]
    for candidate in candidates:
        if (candidate / "MANIFEST.json").is_file():
            return candidate
    raise FileNotFoundError(
        "sb3-tempo's reference_motions/ folder was not found in: "
        + ", ".join(str(c) for c in candidates)
    )


def load_motion(motion: str | os.PathLike | MotionClip, character: str | CharacterSpec | None = None) -> MotionClip:
    """Return a clip from a packaged name (``"walk"``, ``"jog"``, ``"run"``), a path, or a clip.

    :param motion: a name of the character's ``packaged_motions``, a ``.npz`` path or a clip.
    :param character: whose packaged clip a name means, and the character a path or a clip must
        be for; ``None``: names are the CMU humanoid's, paths and clips are taken as they are.
    """
    spec = None if character is None else get_character(character)
    if isinstance(motion, MotionClip):
        clip = motion
    else:
        text = os.fspath(motion)
        names = (spec or CMU_HUMANOID).packaged_motions
        if text in names:
            clip = (spec or CMU_HUMANOID).load_packaged_motion(text)
        elif text.endswith(".npz") or os.sep in text:
            clip = MotionClip.load(text)
        else:
            raise ValueError(
                f"motion: unknown motion {text!r}; expected one of {', '.join(names)} "
                "or a path to a .npz clip written by `sb3-tempo retarget`"
            )
    if spec is not None and clip.character != spec:
        raise ValueError(f"motion: the clip {clip.source or clip.motion_type!r} is for {clip.character.name}, expected {spec.name}")
    return clip


def load_reference_motion(name: str) -> MotionClip:
    """Return the CMU humanoid's packaged clip ``name`` from ``reference_motions/`` (its ``motion_loader``).

    :param name: one of :data:`PACKAGED_MOTIONS`.
    """
    return MotionClip.load(reference_motions_dir() / f"{name}.npz")


def advance_cycles(
    qpos: np.ndarray,
    cycles: float | np.ndarray,
    cycle_offset: np.ndarray,
    cycle_yaw: float,
    origin_xy: np.ndarray,
) -> np.ndarray:
    """Return ``qpos`` frames moved on by ``cycles`` (whole, possibly negative) cycles of a loop.

    One cycle is the rigid move ``T(p) = o + d + R(psi) (p - o)`` of the root position ``p``
    (``o``: frame 0's root, ``d``: ``cycle_offset``, ``R(psi)``: a turn by ``cycle_yaw`` about
    world z) with the root orientation turned by ``psi`` too; hinges do not change. ``k``
    cycles are ``T`` applied ``k`` times, in closed form:
    ``o + R(k psi) (p - o) + d * sum_{j<k} R(j psi)``.

    :param qpos: ``(..., nq)`` frames.
    :param cycles: number of cycles, broadcast against ``qpos.shape[:-1]``.
    :param cycle_offset: (3,) root translation per cycle.
    :param cycle_yaw: heading change per cycle (rad).
    :param origin_xy: (2,) the root xy of the loop's frame 0.
    """
    out = np.array(qpos, dtype=np.float64)
    k = np.broadcast_to(np.asarray(cycles, dtype=np.float64), out.shape[:-1])
    offset = np.asarray(cycle_offset, dtype=np.float64)
    psi = math.remainder(float(cycle_yaw), 2.0 * math.pi)  # only the turn modulo a full circle moves frames
    if abs(psi) < 1e-12:
        out[..., :3] += k[..., None] * offset
        return out
    turn = k * psi
    c, s = np.cos(turn), np.sin(turn)
    # sum_{j<k} R(j psi) d = R((k - 1) psi / 2) d * sin(k psi / 2) / sin(psi / 2)
    gain = np.sin(0.5 * turn) / math.sin(0.5 * psi)
    mid = 0.5 * (k - 1.0) * psi
    cm, sm = np.cos(mid), np.sin(mid)
    rel = out[..., :2] - origin_xy
    x = origin_xy[0] + c * rel[..., 0] - s * rel[..., 1] + gain * (cm * offset[0] - sm * offset[1])
    y = origin_xy[1] + s * rel[..., 0] + c * rel[..., 1] + gain * (sm * offset[0] + cm * offset[1])
    out[..., 0], out[..., 1] = x, y
    out[..., 2] += k * offset[2]
    out[..., 3:7] = quat_normalize(quat_multiply(quat_from_yaw(turn), out[..., 3:7]))
    return out


def _turn_velocity(qvel: np.ndarray, yaw: np.ndarray) -> np.ndarray:
    """``qvel`` with its world-frame linear velocity turned by ``yaw`` (rad) about z."""
    yaw = np.asarray(yaw, dtype=np.float64)
    out = np.array(qvel, dtype=np.float64)
    if not np.any(yaw):
        return out
    c, s = np.cos(yaw), np.sin(yaw)
    vx, vy = out[..., 0].copy(), out[..., 1].copy()
    out[..., 0], out[..., 1] = c * vx - s * vy, s * vx + c * vy
    return out


def _require(ok: bool, field: str, expected: str, got: object) -> None:
    if not ok:
        raise ValueError(f"{field}: expected {expected}, got {got}")
