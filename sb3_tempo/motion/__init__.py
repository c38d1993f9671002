"""Reference motions: clips of a character (default the CMU humanoid), libraries of clips, and where clips come from.

=====================  ===================================================================
module                 what it holds
=====================  ===================================================================
:mod:`~.clip`          :class:`MotionClip` (one clip, time-based access, ``.npz`` files),
                       :func:`load_motion` and the packaged clips
:mod:`~.library`       :class:`MotionLibrary` (several clips with sampling weights)
:mod:`~.deepmimic`     the DeepMimic ``humanoid3d`` motion and character reader
:mod:`~.periodicity`   cycle lengths from a motion's own periodicity, :func:`auto_window`
:mod:`~.retarget`      DeepMimic -> CMU humanoid retargeting (``sb3-tempo retarget``)
=====================  ===================================================================
"""

from sb3_tempo.motion.clip import PACKAGED_MOTIONS, MotionClip, load_motion, reference_motions_dir
from sb3_tempo.motion.library import MotionLibrary
from sb3_tempo.motion.periodicity import CycleEstimate, auto_window, estimate_cycle
from sb3_tempo.motion.retarget import RetargetReport, retarget_deepmimic, retarget_to_file

__all__ = [
    "PACKAGED_MOTIONS",
    "CycleEstimate",
    "MotionClip",
    "MotionLibrary",
    "RetargetReport",
    "auto_window",
    "estimate_cycle",
    "load_motion",
    "reference_motions_dir",
    "retarget_deepmimic",
    "retarget_to_file",
]
