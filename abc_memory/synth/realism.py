"""Camera realism for synthetic clips: the illuminant's colour cast, exposure drift, noise, motion blur and
compression, seeded per clip."""

from __future__ import annotations

import math

import numpy as np

from abc_memory.synth.clip_config import RealismConfig


def apply_realism(rgb: np.ndarray, t: int, rng: np.random.Generator, state: dict, cfg: RealismConfig,
                  fps: float) -> np.ndarray:
    """Motion blur (some frames), the scene illuminant's cast (``state["cast"]``: linear RGB gains, as the
    camera records the light after its white balance), exposure drift and jitter, gamma, sensor noise.
    Returns uint8 RGB."""
    import cv2

    from abc_memory.synth.skin_optics import decode_srgb, encode_srgb

    img = rgb
    if t in state["blurred"]:
        L, ang = state["blurred"][t]
        k = np.zeros((L, L), np.float32)
        c = (L - 1) / 2
        for i in range(L):
            u = i - c
            k[int(round(c + u * math.sin(ang))), int(round(c + u * math.cos(ang)))] = 1.0
        img = cv2.filter2D(img, -1, k / k.sum(), borderType=cv2.BORDER_REFLECT)
    # the illuminant's cast (in linear light), exposure gain and gamma as one lookup table per channel,
    # then additive sensor noise
    cast = np.asarray(state.get("cast", (1.0, 1.0, 1.0)), np.float64)
    x = decode_srgb(np.arange(256, dtype=np.float64) / 255.0)
    lut = np.stack([255.0 * encode_srgb(x * c) for c in cast], axis=-1)
    lut = 255.0 * np.power(np.clip(lut * state["gain"][t] / 255.0, 0, 1), state["gamma"])
    lut = np.clip(lut + 0.5, 0, 255).astype(np.uint8).reshape(1, 256, 3)
    img = cv2.LUT(np.ascontiguousarray(img), lut).astype(np.float32)
    img += rng.standard_normal(img.shape, dtype=np.float32) * state["sigma"]
    return np.clip(img + 0.5, 0, 255).astype(np.uint8)


def realism_state(n: int, fps: float, rng: np.random.Generator, cfg: RealismConfig) -> dict:
    blurred = {}
    for t in range(n):
        if rng.uniform() < cfg.motion_blur_prob:
            L = int(rng.integers(cfg.motion_blur_px[0], cfg.motion_blur_px[1] + 1)) | 1
            blurred[t] = (L, float(rng.uniform(0, math.pi)))
    f, ph = rng.uniform(0.1, 0.4), rng.uniform(0, 2 * math.pi)
    gain = [
        float(math.exp(cfg.exposure_drift * math.sin(2 * math.pi * f * t / fps + ph) + cfg.exposure_jitter * rng.normal()))
        for t in range(n)
    ]
    return {
        "blurred": blurred,
        "gain": gain,
        "gamma": float(rng.uniform(*cfg.gamma)),
        "sigma": float(rng.uniform(*cfg.noise_sigma)),
        "jpeg_quality": int(rng.integers(cfg.jpeg_quality[0], cfg.jpeg_quality[1] + 1)),
    }
