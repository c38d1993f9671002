"""Backwards-compatible alias of :mod:`sb3_tempo.motion.deepmimic` (the DeepMimic reader moved there)."""

from sb3_tempo.motion.deepmimic import (  # noqa: F401
    FRAME_JOINTS,
    FRAME_SIZE,
    DeepMimicCharacter,
    DeepMimicFormatError,
    DeepMimicJoint,
    DeepMimicMotion,
    forward_kinematics,
    load_character,
    load_motion_file,
)
