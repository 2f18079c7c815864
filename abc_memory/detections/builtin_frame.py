"""The built-in detector's per-frame pieces: skin and smoothness masks, hand and object regions."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from abc_memory.detections.builtin_config import BuiltinDetectorConfig


def disk(px: int):
    import cv2

    px = max(1, int(px))
    return cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (px, px))


def skin_mask(bgr: np.ndarray, config: BuiltinDetectorConfig = BuiltinDetectorConfig()) -> np.ndarray:
    """Boolean skin mask by the explicit YCrCb (+ HSV) rules, before morphology."""
    import cv2

    from abc_memory.contact.skin import ycrcb_rule

    ycrcb = cv2.cvtColor(bgr, cv2.COLOR_BGR2YCrCb)
    m = ycrcb_rule(ycrcb, config.skin_cr, config.skin_cb, config.skin_min_luma)
    if config.use_hsv_rule:
        hsv = cv2.cvtColor(bgr, cv2.COLOR_BGR2HSV_FULL)
        hue = hsv[..., 0].astype(np.float32) * (360.0 / 256.0)
        sat = hsv[..., 1].astype(np.float32) / 255.0
        m &= ((hue <= config.skin_hue_max) | (hue >= config.skin_hue_wrap_min)) & (
            (sat >= config.skin_sat[0]) & (sat <= config.skin_sat[1])
        )
    return m


def smooth_mask(bgr: np.ndarray, config: BuiltinDetectorConfig = BuiltinDetectorConfig()) -> np.ndarray:
    """Boolean mask of low-texture neighbourhoods (candidate object surfaces)."""
    import cv2

    f = bgr.astype(np.float32) / 255.0
    gx = cv2.Sobel(f, cv2.CV_32F, 1, 0, ksize=3)
    gy = cv2.Sobel(f, cv2.CV_32F, 0, 1, ksize=3)
    mag = np.sqrt((gx * gx + gy * gy).max(axis=2))
    k = max(3, int(config.texture_window) | 1)
    energy = cv2.blur(mag, (k, k))
    return energy < config.smooth_threshold


@dataclass
class HandRegion:
    mask: np.ndarray
    box: tuple[int, int, int, int]  # work-resolution x1, y1, x2, y2 (exclusive)
    area: int
    fill: float
    side: str = "right"


@dataclass
class ObjectRegion:
    mask: np.ndarray
    box: tuple[int, int, int, int]
    area: int
    score: float


def box_of(mask: np.ndarray) -> tuple[int, int, int, int]:
    ys, xs = np.nonzero(mask)
    return int(xs.min()), int(ys.min()), int(xs.max()) + 1, int(ys.max()) + 1


@dataclass(frozen=True)
class PreparedFrame:
    """A frame at work resolution: its original shape, the small image, scale, skin mask and hands."""

    shape: tuple
    small: np.ndarray
    scale: float
    skin: np.ndarray
    hands: list
