"""sb3-tempo: Tempo-Match hierarchical adversarial motion priors for Stable-Baselines3."""

from sb3_tempo.motion import MotionClip, MotionLibrary, load_motion
import sb3_tempo.envs  # registers the gymnasium ids
from sb3_tempo.envs import CMUHumanoidEnv

__version__ = "0.1.0"

__all__ = ["MotionClip", "MotionLibrary", "load_motion", "CMUHumanoidEnv", "__version__"]
