"""Image encoders for memory crops: CLIP ViT-B/32 (offline weights) and a weight-free default.

``get_encoder(name)`` returns an :class:`Encoder` with ``.id`` (model and weights),
``.dim`` and ``.encode(list of RGB uint8) -> float32 [N, dim]``, rows L2-normalised.
"""

from __future__ import annotations

from pathlib import Path

from abc_memory.encoders.base import Encoder
from abc_memory.errors import UserError

__all__ = ["ENCODER_NAMES", "Encoder", "get_encoder"]

ENCODER_NAMES = ("default", "clip")


def get_encoder(
    name: str = "default", path: str | Path | None = None, device: str | None = None, batch_size: int = 32
) -> Encoder:
    """The encoder called ``name``; ``path`` is the CLIP weights folder (default: offline HF cache)."""
    if batch_size < 1:
        raise UserError(f"batch_size must be >= 1, got {batch_size}")
    if name == "default":
        from abc_memory.encoders.default import DefaultEncoder

        return DefaultEncoder(batch_size=batch_size)
    if name in ("clip", "clip-vit-b32"):
        from abc_memory.encoders.clip import ClipEncoder

        return ClipEncoder(path=path, device=device, batch_size=batch_size)
    raise UserError(f"unknown encoder {name!r} (choose one of {', '.join(ENCODER_NAMES)})")
