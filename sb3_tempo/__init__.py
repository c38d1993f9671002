"""sb3-tempo: Tempo-Match hierarchical adversarial motion priors for Stable-Baselines3."""

from sb3_tempo.motion import MotionClip, MotionLibrary, load_motion
import sb3_tempo.envs  # registers the gymnasium ids
from sb3_tempo.envs import CMUHumanoidEnv
from sb3_tempo.features import window_features
from sb3_tempo.discriminators import TempoDiscriminator, resolve_score_dtype
from sb3_tempo.multiclip import MultiClipDiscriminator
from sb3_tempo.replay_buffer import PolicyReplayBuffer
from sb3_tempo.configs import CONFIGS, PAPER_PPO, TempoConfig, get_config
from sb3_tempo.ppo import TempoPPO
from sb3_tempo.wrapper import TempoRewardWrapper
from sb3_tempo.callback import TempoCallback, TempoCheckpointCallback, load_discriminator

__version__ = "0.1.0"

__all__ = [
    "MotionClip",
    "MotionLibrary",
    "load_motion",
    "CMUHumanoidEnv",
    "window_features",
    "TempoDiscriminator",
    "resolve_score_dtype",
    "MultiClipDiscriminator",
    "PolicyReplayBuffer",
    "CONFIGS",
    "PAPER_PPO",
    "TempoConfig",
    "get_config",
    "TempoPPO",
    "TempoRewardWrapper",
    "TempoCallback",
    "TempoCheckpointCallback",
    "load_discriminator",
    "__version__",
]
