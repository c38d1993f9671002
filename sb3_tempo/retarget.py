"""Backwards-compatible alias of :mod:`sb3_tempo.motion.retarget` (the retargeter moved there)."""

from sb3_tempo.motion.retarget import *  # noqa: F401,F403
from sb3_tempo.motion.retarget import __all__  # noqa: F401
