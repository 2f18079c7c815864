"""The encoder interface: RGB crops in, L2-normalised float32 rows out, with an id naming model + weights."""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Sequence

import numpy as np

from abc_memory.errors import InputError


class Encoder(ABC):
    #: stable string naming the model and its weights; vectors of different ids are never compared
    id: str
    dim: int
    batch_size: int = 32

    def encode(self, images: Sequence[np.ndarray]) -> np.ndarray:
        """``float32 [N, dim]``, rows L2-normalised; images are RGB uint8 of any size, processed in batches."""
        arrays = [as_rgb(im, k) for k, im in enumerate(images)]
        if not arrays:
            return np.zeros((0, self.dim), np.float32)
        out = np.concatenate(
            [
                self._encode_batch(arrays[i : i + self.batch_size])
                for i in range(0, len(arrays), self.batch_size)
            ]
        ).astype(np.float32, copy=False)
        norms = np.linalg.norm(out, axis=1, keepdims=True)
        return out / np.maximum(norms, 1e-12)

    @abstractmethod
    def _encode_batch(self, images: list[np.ndarray]) -> np.ndarray: ...

    def __repr__(self) -> str:
        return f"{type(self).__name__}(id={self.id!r}, dim={self.dim})"


def as_rgb(image: np.ndarray, k: int = 0) -> np.ndarray:
    """Check and normalise one input image to ``uint8 [H, W, 3]`` (grey and RGBA are converted)."""
    a = np.asarray(image)
    if a.ndim == 2:
        a = np.repeat(a[:, :, None], 3, axis=2)
    if a.ndim != 3 or a.shape[2] not in (3, 4) or a.shape[0] < 1 or a.shape[1] < 1:
        raise InputError(f"image {k}: expected an RGB array [H, W, 3], got shape {a.shape}")
    if a.shape[2] == 4:
        a = a[:, :, :3]
    if a.dtype != np.uint8:
        if np.issubdtype(a.dtype, np.floating) and a.size and float(np.nanmax(a)) <= 1.0:
            a = a * 255.0
        a = np.clip(np.nan_to_num(a), 0, 255).astype(np.uint8)
    return np.ascontiguousarray(a)
