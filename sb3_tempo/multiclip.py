"""Moved to :mod:`sb3_tempo.discriminators.multiclip` (this module keeps 0.1 imports working)."""

from sb3_tempo.discriminators.builder import discriminator_from_config as build_discriminator_from_config
from sb3_tempo.discriminators.multiclip import MULTICLIP_KIND, MultiClipDiscriminator

__all__ = ["MULTICLIP_KIND", "MultiClipDiscriminator", "build_discriminator_from_config"]
