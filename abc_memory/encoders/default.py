"""The weight-free default encoder: a pyramid of oriented gradients plus a centre-weighted HSV histogram.

Why this descriptor. Robo-ABC retrieves, for a new object, memories of objects
that are *held the same way*: similar outline and parts (handle, blade, rim), and
secondarily similar colour. Without learned features the classical answer for
"shape at several scales" is PHOG (Bosch, Zisserman & Munoz 2007: HOG histograms
over a spatial pyramid), and for colour a joint HSV histogram (hue separated from
shading). Details:

* the crop is padded to a square by edge replication (so aspect ratio survives and
  padding adds no gradients), resized to ``size`` x ``size``;
* shape: unsigned gradient orientations of the strongest colour channel (so an
  object as bright as the table still has edges), magnitudes minus a noise floor,
  ``orientations`` bins with linear interpolation, over a 4x4 / 2x2 / 1x1 pyramid
  (each level L2-normalised so coarse and fine count equally), plus the crop's log
  aspect ratio softly binned (``aspect_bins``) because padding hides elongation;
* colour: joint H x S x V histogram (``hsv_bins``), each pixel weighted by a
  centred Gaussian so the table around the object counts less;
* the colour block is square-rooted (Hellinger kernel: histograms compare by
  Bhattacharyya similarity, robust to a few dominant bins; the shape block keeps its
  magnitudes, which separated shapes better in our tests); each block is L2-normalised and scaled by the square
  root of its weight, so the cosine of two vectors is the weighted mean of the block
  cosines. Dimension: 12 x 21 + 4 + 16 x 4 x 4 = 512.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import asdict, dataclass

import numpy as np

from abc_memory.encoders.base import Encoder

DESCRIPTOR = "phog-hsv"
VERSION = "v1"


@dataclass(frozen=True)
class DefaultEncoderConfig:
    size: int = 64
    orientations: int = 12
    pyramid: tuple[int, ...] = (4, 2, 1)
    aspect_bins: int = 4
    hsv_bins: tuple[int, int, int] = (16, 4, 4)
    shape_weight: float = 0.6
    colour_weight: float = 0.4
    #: std of the centre weighting of colour pixels, as a fraction of the crop side
    centre_sigma: float = 0.35
    #: gradient magnitudes (Sobel, intensities in [0, 1]) below this are sensor noise, not shape
    gradient_floor: float = 0.1
    #: power applied to each block before its L2 norm: 1 keeps HOG's magnitudes, 0.5 is Hellinger
    shape_power: float = 1.0
    colour_power: float = 0.5

    @property
    def dim(self) -> int:
        cells = sum(g * g for g in self.pyramid)
        h, s, v = self.hsv_bins
        return self.orientations * cells + self.aspect_bins + h * s * v


class DefaultEncoder(Encoder):
    def __init__(self, config: DefaultEncoderConfig = DefaultEncoderConfig(), batch_size: int = 32):
        self.config = config
        self.batch_size = int(batch_size)
        self.dim = config.dim
        if config.size % max(config.pyramid) != 0:
            raise ValueError(
                f"size {config.size} must be a multiple of the finest pyramid grid {max(config.pyramid)}"
            )
        base = f"default-{DESCRIPTOR}-{VERSION}"
        if config != DefaultEncoderConfig():
            digest = hashlib.sha256(json.dumps(asdict(config), sort_keys=True).encode()).hexdigest()[:8]
            base = f"{base}:{digest}"
        self.id = base
        s = config.size
        yy, xx = np.mgrid[0:s, 0:s].astype(np.float32)
        c = (s - 1) / 2
        sig = config.centre_sigma * s
        self._centre_w = np.exp(-((xx - c) ** 2 + (yy - c) ** 2) / (2 * sig * sig)).ravel()
        finest = max(config.pyramid)
        cell = s // finest
        self._cell_index = ((yy // cell) * finest + (xx // cell)).astype(np.int64).ravel()

    def _prepare(self, rgb: np.ndarray) -> np.ndarray:
        import cv2

        h, w = rgb.shape[:2]
        side = max(h, w)
        top, left = (side - h) // 2, (side - w) // 2
        sq = cv2.copyMakeBorder(rgb, top, side - h - top, left, side - w - left, cv2.BORDER_REPLICATE)
        interp = cv2.INTER_AREA if side > self.config.size else cv2.INTER_LINEAR
        return cv2.resize(sq, (self.config.size, self.config.size), interpolation=interp)

    def _shape(self, img: np.ndarray, aspect: float) -> np.ndarray:
        import cv2

        cfg = self.config
        f = img.astype(np.float32) / 255.0
        gx = cv2.Sobel(f, cv2.CV_32F, 1, 0, ksize=3)
        gy = cv2.Sobel(f, cv2.CV_32F, 0, 1, ksize=3)
        # per pixel, the colour channel with the strongest gradient (Dalal & Triggs): an object of the
        # table's brightness but another hue still has edges
        k = np.argmax(gx * gx + gy * gy, axis=2)[..., None]
        gx = np.take_along_axis(gx, k, 2)[..., 0]
        gy = np.take_along_axis(gy, k, 2)[..., 0]
        mag = np.maximum(np.sqrt(gx * gx + gy * gy) - cfg.gradient_floor, 0.0).ravel()
        theta = np.mod(np.arctan2(gy, gx), np.pi).ravel()
        nb = cfg.orientations
        pos = theta / np.pi * nb - 0.5
        lo = np.floor(pos)
        frac = (pos - lo).astype(np.float32)
        lo = lo.astype(np.int64) % nb
        hi = (lo + 1) % nb
        finest = max(cfg.pyramid)
        ncell = finest * finest
        hist = np.bincount(self._cell_index * nb + lo, weights=mag * (1 - frac), minlength=ncell * nb)
        hist += np.bincount(self._cell_index * nb + hi, weights=mag * frac, minlength=ncell * nb)
        grid = hist.reshape(finest, finest, nb)
        levels = []
        for g in cfg.pyramid:
            f = finest // g
            lvl = grid.reshape(g, f, g, f, nb).sum(axis=(1, 3)).ravel()
            levels.append(lvl / max(np.linalg.norm(lvl), 1e-12))
        centres = np.linspace(-1.0, 1.0, cfg.aspect_bins) if cfg.aspect_bins > 1 else np.zeros(1)
        width = (centres[1] - centres[0]) if cfg.aspect_bins > 1 else 1.0
        la = float(np.clip(np.log(aspect), -1.5, 1.5))
        asp = np.exp(-((la - centres) ** 2) / (2 * width * width))
        levels.append(asp / max(np.linalg.norm(asp), 1e-12))
        return np.concatenate(levels)

    def _colour(self, img: np.ndarray) -> np.ndarray:
        import cv2

        hb, sb, vb = self.config.hsv_bins
        hsv = cv2.cvtColor(img, cv2.COLOR_RGB2HSV_FULL).reshape(-1, 3).astype(np.int64)
        idx = ((hsv[:, 0] * hb) >> 8) * (sb * vb) + ((hsv[:, 1] * sb) >> 8) * vb + ((hsv[:, 2] * vb) >> 8)
        return np.bincount(idx, weights=self._centre_w, minlength=hb * sb * vb)

    def describe(self, rgb: np.ndarray) -> np.ndarray:
        """The descriptor of one RGB crop (not yet globally normalised)."""
        h, w = rgb.shape[:2]
        img = self._prepare(rgb)
        blocks = [
            (self._shape(img, w / h), self.config.shape_weight),
            (self._colour(img), self.config.colour_weight),
        ]
        out = []
        for vec, weight in blocks:
            v = np.sqrt(np.maximum(vec, 0.0))
            v = v / max(np.linalg.norm(v), 1e-12)
            out.append(v * np.sqrt(weight))
        return np.concatenate(out).astype(np.float32)

    def _encode_batch(self, images: list[np.ndarray]) -> np.ndarray:
        return np.stack([self.describe(im) for im in images])
