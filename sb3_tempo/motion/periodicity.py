"""Cycle length of a motion from its own periodicity, and Tempo-Match windows chosen from it.

:func:`estimate_cycle` finds how long a motion takes to repeat by looking at the motion,
not at a label or at the clip's length: it takes the joint-angle trajectories, removes
their mean (and, for signals that are not loops, their linear trend) and computes the
normalised autocorrelation of the whole joint vector

.. math::

    r(k) = \\frac{\\sum_t \\langle x_t, x_{t+k} \\rangle}
                {\\sqrt{\\sum_t \\lVert x_t \\rVert^2 \\; \\sum_t \\lVert x_{t+k} \\rVert^2}}

over the overlap of the signal with itself shifted by ``k`` samples (``r`` is in [-1, 1] and
1 for an exactly periodic signal at its period). The period is the smallest-lag local
maximum of ``r`` whose value is within ``tolerance`` of the best local maximum (so that
2, 3... periods are not picked for noisy signals), refined to a fraction of a frame by a
parabola through the peak and its two neighbours.

Choices worth knowing:

* **Which signal.** The FULL joint vector, left and right limbs as separate channels, summed
  with their own variance (large leg swings dominate, tiny noisy joints do not). In walking
  the second half of the stride mirrors the first (left does what right did), so a single
  symmetric feature (say, "a knee's flexion, whichever leg") repeats every HALF stride, while
  the full vector only repeats after the FULL stride: at half a stride the left-leg channels
  line up with the anti-phase right-leg ones and ``r`` is low. The estimate is therefore the
  full stride (left and right step), the cycle a DeepMimic loop stores;
  :attr:`CycleEstimate.half_period_score` reports ``r`` at half the period as a diagnostic
  (high for mirror-symmetric gaits only if the halves also match channel by channel).
  The root is left out: its heading and position drift and are not periodic.
* **Loops.** A looping :class:`~sb3_tempo.motion.MotionClip` (or a DeepMimic file with
  ``Loop: wrap``) stores ONE cycle: there is no second period inside it. Such clips are
  evaluated cyclically over several cycles (the motion played on, as
  :meth:`~sb3_tempo.motion.MotionClip.qpos_at` does) and the period is then detected in that
  signal like in any other; a loop that holds two strides yields half its length, a loop at
  another playback speed or frame rate yields the scaled period.
* **Short, non-looping signals.** Lags up to ``len / min_cycles`` samples are searched
  (``min_cycles = 1.5``: a period must be seen one and a half times), so a signal of 1.5
  periods or less cannot be measured (1.6 noisy periods are enough); the error says so. A
  signal whose best peak stays below ``min_score`` (noise, a random walk) is refused too.
* **DeepMimic files** are read directly (no retargeting): each spherical joint's local
  quaternion becomes a rotation vector (log map, hemisphere ``w >= 0``) and each revolute
  joint its angle, resampled linearly onto a uniform grid at the file's frame rate
  (``1 / median duration``). Retargeting first (:func:`sb3_tempo.motion.retarget.retarget_deepmimic`)
  would cost about a second of IK per clip (``benchmarks/periodicity.py`` times the walk:
  0.8 s against ~10 ms for parsing and estimating) and only change the angles'
  parametrisation, not their timing; both give the same cycles (the benchmark shows both
  for walk, jog and run).
"""

from __future__ import annotations

import dataclasses
import logging
import math
import os
import warnings
from pathlib import Path
from typing import Union

import numpy as np

from sb3_tempo.motion.clip import MotionClip, load_motion
from sb3_tempo.motion.deepmimic import FRAME_JOINTS, DeepMimicMotion, load_motion_file
from sb3_tempo.rotations import quat_rotate, quat_to_rotation_vector, z_rotation_angle

#: The logger keeps its name from before the module moved, so logging settings keep applying.
logger = logging.getLogger("sb3_tempo.periodicity")

MotionSource = Union[MotionClip, DeepMimicMotion, np.ndarray, str, os.PathLike]

#: Cycles of a loop that are played back (cyclically) before the autocorrelation.
LOOP_REPEATS: int = 4
#: A loop whose root's up axis gets further than this (rad) from vertical turns over (flip, roll).
TURNED_OVER: float = math.radians(120.0)


@dataclasses.dataclass(frozen=True)
class CycleEstimate:
    """A motion's estimated cycle.

    :param period: cycle length in seconds.
    :param period_frames: cycle length in frames at ``fps`` (fractional).
    :param fps: the frame rate of the analysed signal (the clip's own).
    :param score: normalised autocorrelation ``r`` at the period, in [-1, 1]: 1 for an
        exactly periodic motion, lower for noise, drift or a clip that does not repeat.
    :param half_period_score: ``r`` at half the period (how much the halves repeat channel
        by channel; see the module docstring).
    :param method: how the period was found (``"autocorrelation"``).
    :param signal: what was analysed, e.g. ``"56 hinge angles"``.
    :param cyclic: whether the signal was a loop played over several cycles.
    :param num_samples: samples analysed.
    :param candidates: ``(period seconds, r)`` of every local maximum of ``r`` searched, by lag.
    """

    period: float
    period_frames: float
    fps: float
    score: float
    half_period_score: float
    method: str
    signal: str
    cyclic: bool
    num_samples: int
    candidates: tuple[tuple[float, float], ...]

    def frames_at(self, rate: float) -> float:
        """Return the period in frames at ``rate`` frames per second (fractional)."""
        return self.period * float(rate)

    def to_dict(self) -> dict:
        """Return the fields as plain Python values (for JSON)."""
        data = dataclasses.asdict(self)
        data["candidates"] = [list(c) for c in self.candidates]
        return data


def estimate_cycle(
    clip: MotionSource,
    fps: float | None = None,
    *,
    cyclic: bool | None = None,
    min_period: float = 0.25,
    max_period: float | None = None,
    tolerance: float = 0.15,
    min_cycles: float = 1.5,
    min_score: float = 0.25,
) -> CycleEstimate:
    """Estimate the cycle length of a motion from the periodicity of its joint angles.

    :param clip: a :class:`~sb3_tempo.motion.MotionClip` (its 56 hinge angles), a packaged
        clip name or ``.npz`` path, a DeepMimic motion (:class:`~sb3_tempo.motion.deepmimic.DeepMimicMotion`
        or a ``.txt`` path; joint rotation vectors), or an array ``(T,)`` / ``(T, channels)``
        of signals sampled at ``fps``.
    :param fps: frame rate of an array (required then); for clips, ``None`` uses the clip's
        own (DeepMimic: ``1 / median frame duration``) and a value resamples the clip's
        signal to that rate first.
    :param cyclic: treat the signal as one loop and play it over several cycles; default:
        the clip's ``loop`` flag (DeepMimic: ``Loop == "wrap"``), ``False`` for arrays.
    :param min_period: shortest period searched, seconds.
    :param max_period: longest period searched, seconds; default: half the played loop
        (two loop lengths) for loops, ``len / min_cycles`` for other signals.
    :param tolerance: a shorter-lag peak wins if its ``r`` is within this of the best peak's.
    :param min_cycles: a non-looping signal must hold this many periods (a little more, in
        practice: the peak at the period must have a neighbour on each side).
    :param min_score: the best peak's ``r`` must reach this, or nothing repeats.
    :return: the estimate; the period is also logged at DEBUG level.
    :raises ValueError: bad arguments, a signal that does not move, or no repeating motion
        between ``min_period`` and ``max_period`` (the message names the clip and the range).
    """
    signal, name = _motion_signal(clip, fps)
    cyclic = signal.loops if cyclic is None else bool(cyclic)
    if not (math.isfinite(min_period) and min_period > 0):
        raise ValueError(f"min_period: expected a positive number of seconds, got {min_period!r}")
    if max_period is not None and not (math.isfinite(max_period) and max_period > min_period):
        raise ValueError(f"max_period: expected seconds above min_period={min_period}, got {max_period!r}")
    if not 0 <= tolerance < 1:
        raise ValueError(f"tolerance: expected a value in [0, 1), got {tolerance!r}")
    if not min_cycles >= 1:
        raise ValueError(f"min_cycles: expected at least 1, got {min_cycles!r}")

    rate = signal.rate
    samples = signal.play(LOOP_REPEATS) if cyclic else signal.uniform()
    longest = samples.shape[0] // 2 if cyclic else int(math.floor(samples.shape[0] / min_cycles))
    if max_period is not None:
        longest = min(longest, int(math.floor(max_period * rate)))
    shortest = max(2, int(math.ceil(min_period * rate)))
    if longest < shortest + 1:
        raise ValueError(
            f"{name}: {samples.shape[0]} samples at {rate:g} fps are too short to find a period between "
            f"{min_period:g} s and {longest / rate:.3g} s (a non-looping signal must hold {min_cycles:g} periods)"
        )

    centred = _centred(samples, detrend=not cyclic)
    if not np.sqrt(np.mean(centred**2)) > 1e-9 * max(1.0, float(np.abs(samples).max())):
        raise ValueError(f"{name}: the joint signals do not move (constant{'' if cyclic else ' or a straight ramp'})")
    r = _autocorrelation(centred, max_lag=longest + 1)
    peaks = [k for k in range(shortest, longest + 1) if r[k] >= r[k - 1] and r[k] > r[k + 1]]
    if not peaks:
        raise ValueError(
            f"{name}: no repeating motion found between {shortest / rate:.3g} s and {longest / rate:.3g} s "
            f"(the joint-angle autocorrelation has no peak there)"
        )
    best = max(r[k] for k in peaks)
    if best < min_score:
        raise ValueError(
            f"{name}: no repeating motion found between {shortest / rate:.3g} s and {longest / rate:.3g} s "
            f"(the best autocorrelation peak has r={best:.3f} < min_score={min_score:g})"
        )
    chosen = next(k for k in peaks if r[k] >= best - tolerance)
    lag = chosen + _parabolic_offset(r[chosen - 1], r[chosen], r[chosen + 1])
    half = _interpolate(r, lag / 2.0)
    estimate = CycleEstimate(
        period=lag / rate,
        period_frames=lag,
        fps=rate,
        score=float(r[chosen]),
        half_period_score=float(half),
        method="autocorrelation",
        signal=signal.label,
        cyclic=cyclic,
        num_samples=int(samples.shape[0]),
        candidates=tuple((k / rate, float(r[k])) for k in peaks),
    )
    logger.debug("%s: cycle %.4f s (%.2f frames at %g fps), r=%.3f", name, estimate.period, lag, rate, estimate.score)
    return estimate


def auto_window(
    clip: MotionSource,
    control_freq: float = 30.0,
    cycles: float = 1.0,
    min_window: int = 2,
    max_window: int | None = None,
    verbose: bool = False,
    non_repeating: str = "warn",
    **estimate_kwargs,
) -> int:
    """Return a global window (frames at ``control_freq``) that spans ``cycles`` motion cycles.

    ``w = round(cycles * period * control_freq)``, clipped to ``[min_window, max_window]``;
    the period comes from :func:`estimate_cycle`. What was chosen and why is logged at INFO
    level (logger ``sb3_tempo.periodicity``) and printed when ``verbose``.

    :param clip: anything :func:`estimate_cycle` accepts.
    :param control_freq: the rate the discriminator sees frames at (the env's control rate).
    :param cycles: how many cycles the window spans.
    :param min_window: smallest window returned (at least 1).
    :param max_window: largest window returned, or ``None`` for no limit.
    :param verbose: also print the explanation.
    :param non_repeating: what to do with a loop that does not repeat within itself, one
        whose torso turns over (a flip, a roll: the root's up axis more than
        :data:`TURNED_OVER` from vertical): its only period is the loop's own length, found
        with ``r = 1`` by construction. ``"warn"`` (default) returns that length with a
        :class:`UserWarning`, ``"raise"`` raises a ValueError, ``"ignore"`` says nothing.
    :param estimate_kwargs: passed to :func:`estimate_cycle` (e.g. ``min_period``, ``fps``).
    """
    if not (math.isfinite(control_freq) and control_freq > 0):
        raise ValueError(f"control_freq: expected a positive rate in Hz, got {control_freq!r}")
    if not (math.isfinite(cycles) and cycles > 0):
        raise ValueError(f"cycles: expected a positive number of cycles, got {cycles!r}")
    if int(min_window) < 1:
        raise ValueError(f"min_window: expected at least 1 frame, got {min_window!r}")
    if max_window is not None and int(max_window) < int(min_window):
        raise ValueError(f"max_window: expected at least min_window={min_window}, got {max_window!r}")
    if non_repeating not in ("warn", "raise", "ignore"):
        raise ValueError(f"non_repeating: expected 'warn', 'raise' or 'ignore', got {non_repeating!r}")
    estimate = estimate_cycle(clip, **estimate_kwargs)
    tilt = _largest_tilt(clip) if estimate.cyclic else 0.0
    if tilt > TURNED_OVER and non_repeating != "ignore":
        problem = (
            f"{_source_name(clip)}: the loop turns its torso over ({math.degrees(tilt):.0f} deg from upright: "
            f"a flip or a roll), so it does not repeat within itself; its 'period' of {estimate.period:.3f} s is the "
            f"loop's own length (r={estimate.score:.3f} by construction). Give the window in frames instead"
        )
        if non_repeating == "raise":
            raise ValueError(problem)
        warnings.warn(problem, stacklevel=2)
    exact = cycles * estimate.period * control_freq
    window = max(int(min_window), int(round(exact)))
    if max_window is not None:
        window = min(window, int(max_window))
    message = (
        f"auto window for {_source_name(clip)}: {window} frames at {control_freq:g} Hz = {cycles:g} x cycle of "
        f"{estimate.period:.3f} s ({exact:.2f} frames before rounding/clipping; {estimate.period_frames:.2f} frames "
        f"at the clip's {estimate.fps:g} fps; autocorrelation r={estimate.score:.3f} of {estimate.signal}"
        f"{', played as a loop' if estimate.cyclic else ''})"
    )
    if estimate.score < 0.5:
        message += "; weak periodicity, check the clip"
    logger.info(message)
    if verbose:
        print(message)
    return window


# ------------------------------------------------------------------ signals
@dataclasses.dataclass(frozen=True)
class _Signal:
    """Joint signals ``values (N, C)`` at increasing ``times (N,)`` seconds, sampled uniformly at ``rate``.

    Played as a loop, time ``t`` shows the signal at ``t mod length``; if the last row is
    before ``length``, the first row closes the cycle at ``length`` (a looping clip's frame
    after the last is its first), otherwise the last row does (DeepMimic's closing frame).
    """

    values: np.ndarray
    times: np.ndarray
    length: float
    rate: float
    loops: bool
    label: str

    def uniform(self) -> np.ndarray:
        """The signal once, sampled every ``1 / rate`` s from its first to its last row."""
        count = int(math.floor(self.times[-1] * self.rate + 1e-9)) + 1
        return _interp_rows(np.arange(count) / self.rate, self.times, self.values)

    def play(self, repeats: int) -> np.ndarray:
        """The signal played as a loop for ``repeats`` loop lengths, sampled every ``1 / rate`` s."""
        times, values = self.times, self.values
        if times[-1] < self.length - 1e-12:
            times = np.append(times, self.length)
            values = np.concatenate([values, values[:1]])
        count = int(math.floor(repeats * self.length * self.rate + 1e-9))
        return _interp_rows(np.mod(np.arange(count) / self.rate, self.length), times, values)


def _interp_rows(t: np.ndarray, times: np.ndarray, values: np.ndarray) -> np.ndarray:
    return np.stack([np.interp(t, times, values[:, c]) for c in range(values.shape[1])], axis=1)


def _motion_signal(clip: MotionSource, fps: float | None) -> tuple[_Signal, str]:
    """Return the joint signal of any accepted source and a name for messages."""
    if fps is not None and not (math.isfinite(fps) and fps > 0):
        raise ValueError(f"fps: expected a positive frame rate, got {fps!r}")
    name = _source_name(clip)
    if isinstance(clip, (str, os.PathLike)):
        path = os.fspath(clip)
        clip = load_motion_file(path) if path.endswith(".txt") else load_motion(path)
    if isinstance(clip, MotionClip):
        hinges = clip.qpos[:, 7:]
        times = np.arange(hinges.shape[0]) / clip.fps
        label = f"{hinges.shape[1]} hinge angles"
        return _Signal(hinges, times, clip.duration, fps or clip.fps, clip.loop, label), name
    if isinstance(clip, DeepMimicMotion):
        values = _deepmimic_rotation_vectors(clip)
        rate = fps or 1.0 / float(np.median(clip.durations[:-1]))
        label = f"{values.shape[1]} DeepMimic joint rotation-vector components"
        return _Signal(values, clip.times, clip.cycle_duration, rate, clip.is_loop, label), name
    values = np.asarray(clip, dtype=np.float64)
    if values.ndim == 1:
        values = values[:, None]
    if values.ndim != 2 or values.shape[0] < 4 or values.shape[1] < 1:
        raise ValueError(f"clip: expected an array of shape (T >= 4,) or (T >= 4, channels), got {values.shape}")
    if not np.all(np.isfinite(values)):
        raise ValueError("clip: expected finite signal values, got NaN or inf")
    if fps is None:
        raise ValueError("fps: required for an array of signals (the rate it was sampled at)")
    # Played as a loop, T samples are one cycle of T / fps seconds, like a looping clip's T frames.
    times = np.arange(values.shape[0]) / fps
    return _Signal(values, times, values.shape[0] / fps, float(fps), False, f"{values.shape[1]} signal channel(s)"), name


def _deepmimic_rotation_vectors(motion: DeepMimicMotion) -> np.ndarray:
    """``(N, C)`` joint rotation vectors (spherical joints, 3 each) and angles (revolute joints, 1 each)."""
    channels = []
    sizes = dict(FRAME_JOINTS)
    for name, quats in motion.joint_rotations.items():
        if sizes.get(name) == 1:  # revolute (stored as a rotation about local z): the signed angle
            channels.append(z_rotation_angle(quats)[:, None])
        else:  # hemisphere w >= 0: rotations below pi stay continuous
            channels.append(quat_to_rotation_vector(quats))
    return np.concatenate(channels, axis=1)


def _source_name(clip: MotionSource) -> str:
    if isinstance(clip, MotionClip):
        return f"clip {clip.motion_type!r}" + (f" ({clip.source})" if clip.source else "")
    if isinstance(clip, DeepMimicMotion):
        return Path(clip.path).name or "DeepMimic motion"
    if isinstance(clip, (str, os.PathLike)):
        return os.fspath(clip)
    return "signal array"


def _largest_tilt(clip: MotionSource) -> float:
    """Largest angle (rad) between the root's up axis and the vertical over a clip (0 for arrays)."""
    if isinstance(clip, (str, os.PathLike)):
        path = os.fspath(clip)
        clip = load_motion_file(path) if path.endswith(".txt") else load_motion(path)
    if isinstance(clip, MotionClip):  # the CMU root's up axis is its local +y; world z is up
        up = quat_rotate(clip.qpos[:, 3:7], np.array([0.0, 1.0, 0.0]))[:, 2]
    elif isinstance(clip, DeepMimicMotion):  # DeepMimic: local +y, world y up
        up = quat_rotate(clip.root_rotation, np.array([0.0, 1.0, 0.0]))[:, 1]
    else:
        return 0.0
    return float(np.arccos(np.clip(up.min(), -1.0, 1.0)))


# ------------------------------------------------------------------ maths
def _centred(x: np.ndarray, detrend: bool) -> np.ndarray:
    """``(N, C)`` signals minus their mean and, if ``detrend``, their least-squares linear trend."""
    x = np.asarray(x, dtype=np.float64)
    x = x - x.mean(axis=0)
    if detrend:
        t = np.arange(x.shape[0]) - (x.shape[0] - 1) / 2.0
        x = x - t[:, None] * ((t @ x) / (t @ t))[None, :]
    return x


def _autocorrelation(x: np.ndarray, max_lag: int) -> np.ndarray:
    """Normalised autocorrelation ``r[0..max_lag]`` of centred ``(N, C)`` signals over each lag's overlap."""
    n = x.shape[0]
    size = 1 << int(math.ceil(math.log2(2 * n)))
    spectrum = np.fft.rfft(x, size, axis=0)
    products = np.fft.irfft((spectrum * spectrum.conj()).real, size, axis=0)[: max_lag + 1].sum(axis=1)
    energy = np.concatenate([[0.0], np.cumsum((x * x).sum(axis=1))])  # energy[k] = sum of the first k rows
    lags = np.arange(max_lag + 1)
    head = energy[n - lags]  # rows 0 .. n-k-1
    tail = energy[n] - energy[lags]  # rows k .. n-1
    return products / np.sqrt(np.maximum(head * tail, 1e-300))


def _parabolic_offset(left: float, centre: float, right: float) -> float:
    """Offset in (-0.5, 0.5) of the vertex of the parabola through three equally spaced points."""
    curvature = left - 2.0 * centre + right
    if curvature >= 0:
        return 0.0
    return float(np.clip(0.5 * (left - right) / curvature, -0.5, 0.5))


def _interpolate(r: np.ndarray, lag: float) -> float:
    low = int(math.floor(lag))
    if low + 1 >= r.shape[0]:
        return float(r[-1])
    return float(r[low] + (lag - low) * (r[low + 1] - r[low]))
