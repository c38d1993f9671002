"""Backwards-compatible alias of :mod:`sb3_tempo.motion.periodicity` (cycle estimation moved there)."""

from sb3_tempo.motion.periodicity import (  # noqa: F401
    LOOP_REPEATS,
    CycleEstimate,
    MotionSource,
    auto_window,
    estimate_cycle,
)
