"""The training layer: the SB3 callback and the parts it adapts.

* :class:`TempoCallback` (:mod:`.callback`): the SB3 adapter;
* :class:`DiscriminatorTrainer` (:mod:`.trainer`): the only discriminator, its optimiser,
  replay buffer, reference library, updates (in line or in a thread) and checkpoint state;
* :class:`RolloutRecorder`, :class:`StepRecord` (:mod:`.recorder`): what each step leaves;
* :class:`RolloutRelabeler`, :class:`StepRelabeler` (:mod:`.relabel`): the two reward paths, and
  :class:`ReplayRescorer`, which gives an off-policy replay buffer fresh rewards;
* :class:`TempoMetrics` (:mod:`.metrics`): the logged rows and the ``add_metric`` hook;
* :mod:`.state_file`: ``tempo.pt`` files (checksummed, atomic), :func:`load_tempo_file`,
  :func:`load_discriminator`, :func:`export_inference_file`;
* :mod:`.checkpoint`: :class:`TempoCheckpointCallback`, :func:`latest_checkpoint`, :func:`resume_training`;
* :class:`PolicyReplayBuffer` (:mod:`.replay_buffer`);
* :class:`TempoReplayBuffer` (:mod:`.tempo_replay`): SB3's replay buffer with each transition's sources;
* :func:`keep_freed_memory` (:mod:`.allocator`): glibc keeps the updates' freed blocks for reuse.
"""

from sb3_tempo.training.allocator import keep_freed_memory
from sb3_tempo.training.callback import TempoCallback
from sb3_tempo.training.checkpoint import Checkpoint, TempoCheckpointCallback, latest_checkpoint, resume_training
from sb3_tempo.training.metrics import LOG_KEYS, TempoMetrics, level_log_keys
from sb3_tempo.training.recorder import RolloutRecorder, StepRecord
from sb3_tempo.training.relabel import ReplayRescorer, RolloutRelabeler, StepRelabeler
from sb3_tempo.training.replay_buffer import PolicyReplayBuffer
from sb3_tempo.training.state_file import CHECKPOINT_FORMAT, export_inference_file, load_discriminator, load_tempo_file
from sb3_tempo.training.tempo_replay import TempoReplayBuffer
from sb3_tempo.training.trainer import DiscriminatorTrainer

__all__ = [
    "CHECKPOINT_FORMAT",
    "Checkpoint",
    "LOG_KEYS",
    "DiscriminatorTrainer",
    "PolicyReplayBuffer",
    "ReplayRescorer",
    "RolloutRecorder",
    "RolloutRelabeler",
    "StepRecord",
    "StepRelabeler",
    "TempoCallback",
    "TempoCheckpointCallback",
    "TempoMetrics",
    "TempoReplayBuffer",
    "export_inference_file",
    "keep_freed_memory",
    "latest_checkpoint",
    "level_log_keys",
    "load_discriminator",
    "load_tempo_file",
    "resume_training",
]
