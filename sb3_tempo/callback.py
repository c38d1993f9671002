"""Moved to :mod:`sb3_tempo.training`; this module keeps the old imports working
(``from sb3_tempo.callback import TempoCallback`` and the names below)."""

from sb3_tempo.training.callback import TempoCallback
from sb3_tempo.training.checkpoint import CHECKPOINT_FORMAT, TempoCheckpointCallback, load_discriminator, load_tempo_file
from sb3_tempo.training.metrics import LOG_KEYS, level_log_keys

__all__ = [
    "CHECKPOINT_FORMAT",
    "LOG_KEYS",
    "TempoCallback",
    "TempoCheckpointCallback",
    "level_log_keys",
    "load_discriminator",
    "load_tempo_file",
]
