"""Flat drawn objects (a disc, a bar, a mug outline) on a table colour: crops an image encoder must tell apart.

For checking encoders without the renderer (``tests/encoders``, ``benchmarks/encoders.py``).
"""

from __future__ import annotations

import cv2
import numpy as np


def shape_crop(kind: str, colour, size=(90, 120), seed=0, bg=(200, 190, 170)) -> np.ndarray:
    """An RGB crop of one object on a table-coloured background, with a little noise."""
    rng = np.random.default_rng(seed)
    h, w = size
    img = np.zeros((h, w, 3), np.uint8) + np.array(bg, np.uint8)
    jitter = int(rng.integers(-4, 5))
    if kind == "disc":
        cv2.circle(img, (w // 2 + jitter, h // 2), min(h, w) // 3, colour, -1)
    elif kind == "bar":  # a knife-like elongated object
        cv2.rectangle(img, (8, h // 2 - 6 + jitter), (w - 8, h // 2 + 6 + jitter), colour, -1)
    elif kind == "mug":  # a box with a handle ring
        cv2.rectangle(img, (w // 4, h // 4 + jitter), (w // 2 + 10, 3 * h // 4 + jitter), colour, -1)
        cv2.ellipse(img, (w // 2 + 14, h // 2 + jitter), (12, 16), 0, -90, 90, colour, 5)
    noise = rng.normal(0, 4, img.shape)
    return np.clip(img + noise, 0, 255).astype(np.uint8)
