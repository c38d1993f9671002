"""Reference motion clips for the CMU humanoid: :class:`MotionClip` and the packaged clips.

A clip is stored as an ``.npz`` file written by ``sb3-tempo retarget``:

=================  =========  ==============================================================
array              shape      meaning
=================  =========  ==============================================================
``qpos``           (T, 63)    CMU humanoid ``qpos`` per frame (see :mod:`sb3_tempo.humanoid`)
``qvel``           (T, 62)    matching ``qvel`` (finite differences of ``qpos``)
``fps``            ()         frames per second
``loop``           ()         bool; a looping clip is one cycle of ``T`` frames
``cycle_offset``   (3,)       root translation added per cycle (world frame, z = 0)
``motion_type``    ()         str, e.g. ``"walk"``, ``"jog"``, ``"run"``
``source``         ()         str, the source file's name
``source_sha256``  ()         str, the source file's sha256
=================  =========  ==============================================================

A looping clip covers one cycle of ``T / fps`` seconds: the frame after the last is the
first frame moved by ``cycle_offset``. Time ``t`` may be any real number, negative too
(the clip extends backwards the same way), so ``qpos_at`` is defined everywhere. A
non-looping clip lasts ``(T - 1) / fps`` seconds and holds its end frames outside that.
"""

from __future__ import annotations

import dataclasses
import os
from pathlib import Path

import numpy as np

from sb3_tempo.humanoid import NQ, NV
from sb3_tempo.rotations import quat_normalize, quat_slerp

_STRING_FIELDS = ("motion_type", "source", "source_sha256")
#: Names of the clips packaged in ``reference_motions/`` (see :func:`load_motion`).
PACKAGED_MOTIONS: tuple[str, ...] = ("walk", "jog", "run")


@dataclasses.dataclass(frozen=True)
class MotionClip:
    """One reference motion on the CMU humanoid, with time-based access.

    :param qpos: (T, 63) generalized positions per frame.
    :param qvel: (T, 62) generalized velocities per frame.
    :param fps: frame rate in frames per second.
    :param loop: whether the clip is one cycle of a periodic motion.
    :param cycle_offset: (3,) root translation per cycle, applied for cyclic time.
    :param motion_type: a label such as ``"walk"``; selects adaptive windows.
    :param source: where the clip came from (source file name).
    :param source_sha256: sha256 of the source file.
    """

    qpos: np.ndarray
    qvel: np.ndarray
    fps: float
    loop: bool = True
    cycle_offset: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(3))
    motion_type: str = "unknown"
    source: str = ""
    source_sha256: str = ""

    def __post_init__(self) -> None:
        qpos = np.asarray(self.qpos, dtype=np.float64)
        qvel = np.asarray(self.qvel, dtype=np.float64)
        offset = np.asarray(self.cycle_offset, dtype=np.float64).reshape(-1)
        _require(qpos.ndim == 2 and qpos.shape[1] == NQ, "qpos", f"shape (T, {NQ})", qpos.shape)
        _require(qvel.shape == (qpos.shape[0], NV), "qvel", f"shape ({qpos.shape[0]}, {NV})", qvel.shape)
        _require(qpos.shape[0] >= 2, "qpos", "at least 2 frames", qpos.shape[0])
        _require(offset.shape == (3,), "cycle_offset", "shape (3,)", offset.shape)
        _require(float(self.fps) > 0, "fps", "a positive frame rate", self.fps)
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
        object.__setattr__(self, "qpos", qpos)
        object.__setattr__(self, "qvel", qvel)
        object.__setattr__(self, "cycle_offset", offset)
        object.__setattr__(self, "fps", float(self.fps))
        object.__setattr__(self, "loop", bool(self.loop))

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
        q1 = self.qpos[i1c].copy()
        q1[..., :3] += wrapped[..., None] * self.cycle_offset
        a = alpha[..., None]
        out = (1.0 - a) * q0 + a * q1
        out[..., 3:7] = quat_slerp(q0[..., 3:7], q1[..., 3:7], alpha)
        out[..., :3] += cycles[..., None] * self.cycle_offset
        return out

    def qvel_at(self, t: float | np.ndarray) -> np.ndarray:
        """Return ``qvel`` at time(s) ``t`` (s), linearly interpolated, cyclic for loops."""
        _, i0, i1, alpha = self._locate(t)
        i1 = np.where(i1 >= self.num_frames, 0, i1)
        a = alpha[..., None]
        return (1.0 - a) * self.qvel[i0] + a * self.qvel[i1]

    def state_at(self, t: float | np.ndarray) -> np.ndarray:
        """Return state rows ``qpos ++ qvel`` of shape ``t.shape + (125,)`` at time(s) ``t`` (s)."""
        return np.concatenate([self.qpos_at(t), self.qvel_at(t)], axis=-1)

    def window_states(self, end_times: np.ndarray, window: int, dt: float) -> np.ndarray:
        """Return ``(len(end_times), window, 125)`` states sampled every ``dt`` s, ending at ``end_times``.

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
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(path.name + ".tmp")
        with open(tmp, "wb") as fh:
            np.savez(
                fh,
                qpos=self.qpos,
                qvel=self.qvel,
                fps=np.float64(self.fps),
                loop=np.bool_(self.loop),
                cycle_offset=self.cycle_offset,
                motion_type=np.str_(self.motion_type),
                source=np.str_(self.source),
                source_sha256=np.str_(self.source_sha256),
            )
        os.replace(tmp, path)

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
        kwargs = {key: arrays[key] for key in ("qpos", "qvel", "cycle_offset")}
        kwargs["fps"] = float(arrays["fps"])
        kwargs["loop"] = bool(arrays["loop"])
        for key in _STRING_FIELDS:
            if key in arrays:
                kwargs[key] = str(arrays[key])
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


def load_motion(motion: str | os.PathLike | MotionClip) -> MotionClip:
    """Return a clip from a packaged name (``"walk"``, ``"jog"``, ``"run"``), a path, or a clip."""
    if isinstance(motion, MotionClip):
        return motion
    text = os.fspath(motion)
    if text in PACKAGED_MOTIONS:
        return MotionClip.load(reference_motions_dir() / f"{text}.npz")
    if text.endswith(".npz") or os.sep in text:
        return MotionClip.load(text)
    raise ValueError(
        f"motion: unknown motion {text!r}; expected one of {', '.join(PACKAGED_MOTIONS)} "
        "or a path to a .npz clip written by `sb3-tempo retarget`"
    )


def _require(ok: bool, field: str, expected: str, got: object) -> None:
    if not ok:
        raise ValueError(f"{field}: expected {expected}, got {got}")
