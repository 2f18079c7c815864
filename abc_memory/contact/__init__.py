"""Contact extraction (Robo-ABC Sec. 3.1): events, skin points, clear frame, homography, post-processing."""

from abc_memory.contact.config import (
    BuildConfig,
    ClearFrameConfig,
    EventConfig,
    HomographyConfig,
    PostprocessConfig,
    SkinConfig,
    config_hash,
)

__all__ = [
    "BuildConfig",
    "ClearFrameConfig",
    "EventConfig",
    "HomographyConfig",
    "PostprocessConfig",
    "SkinConfig",
    "config_hash",
]
