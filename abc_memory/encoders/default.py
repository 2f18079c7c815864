"""The weight-free default encoder: image PHOG plus pose-normalised silhouette shape, a little colour.

Why this descriptor. Robo-ABC retrieves, for a new object, memories of objects
that are *held the same way*: similar outline and parts (handle, blade, rim). In
the data this project sees, an object's colour says little about its category (it
varies per instance), while the silhouette (an elongated tool with a handle, a
round container, a stemmed glass) says a lot. v1 (``phog-hsv``) gave colour 40 %
of the similarity, so a hammer pulled cups before the knife. v2 keeps v1's image
PHOG (which also favours memories lying the same way as the target, what the
correspondence step likes) and replaces most of the colour by classical, cheap,
deterministic silhouette measurements. Details:

* the crop is padded to a square by edge replication and resized to ``size`` x
  ``size``;
* ``appearance``: v1's PHOG -- unsigned gradient orientations of the strongest
  colour channel, magnitudes minus a noise floor, ``orientations`` bins over a
  4x4 / 2x2 / 1x1 pyramid, each level L2-normalised, square-rooted;
* foreground: GrabCut (3 iterations, OpenCV's RNG seeded so it is deterministic)
  initialised with the crop's box (the crop carries a margin of table around the
  object), opened, components under a tenth of the largest dropped; a centred
  ellipse stands in when it finds almost nothing;
* pose normalisation: the mask's principal axis is turned horizontal and the mask
  flipped so that its heavier end (third moment) lies to the right and its heavier
  side down, so a hammer lying at any in-plane angle describes like any other
  hammer; the turned mask is cropped to its box and scaled keeping its aspect;
* silhouette blocks: ``hog`` (gradients of the turned, blurred mask, 2x2 / 1x1),
  ``pose`` (the same of the mask as it lies), ``profile`` (thickness, upper and
  lower extent along the major axis, ``profile_bins``: where the handle and the
  head are), ``radial`` (centroid-to-outline distance over ``radial_bins`` angles
  from the major axis, mirror-symmetrised: round vs elongated vs pronged) and
  ``scalars`` (elongation, solidity, extent, ellipse fill, log Hu moments 1-4, the
  crop's log aspect ratio, each softly binned into ``scalar_bins``);
* ``colour``: a joint H x S x V histogram (``hsv_bins``) of the foreground pixels,
  square-rooted (Hellinger), with a small weight;
* each block is L2-normalised and scaled by the square root of its weight, so the
  cosine of two vectors is the weighted mean of the block cosines. Dimension:
  12 x (21 + 5 + 5) + 3 x 16 + 24 + 9 x 4 + 8 x 2 x 2 = 512.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import asdict, dataclass

import numpy as np

from abc_memory.encoders.base import Encoder

DESCRIPTOR = "silhouette"
VERSION = "v2"
N_SCALARS = 9


@dataclass(frozen=True)
class DefaultEncoderConfig:
    size: int = 64
    orientations: int = 12
    #: pyramid of the HOG of the crop's image gradients (appearance, as it lies)
    appearance_pyramid: tuple[int, ...] = (4, 2, 1)
    #: pyramid of the HOG of the turned silhouette
    silhouette_pyramid: tuple[int, ...] = (2, 1)
    #: pyramid of the HOG of the silhouette as it lies in the crop (not turned): its pose
    pose_pyramid: tuple[int, ...] = (2, 1)
    profile_bins: int = 16
    radial_bins: int = 24
    scalar_bins: int = 4
    hsv_bins: tuple[int, int, int] = (8, 2, 2)
    #: zero padding so that the dimension stays a round 512
    pad: int = 0
    appearance_weight: float = 0.45
    hog_weight: float = 0.107
    pose_weight: float = 0.107
    profile_weight: float = 0.09
    radial_weight: float = 0.055
    scalar_weight: float = 0.07
    colour_weight: float = 0.12
    #: gradient magnitudes (Sobel, intensities in [0, 1]) below this are sensor noise, not shape
    gradient_floor: float = 0.1
    #: GrabCut's rectangle: the crop inset by this fraction per side (crops carry a margin around the box)
    rect_inset: float = 0.06
    grabcut_iters: int = 3

    @property
    def dim(self) -> int:
        h, s, v = self.hsv_bins
        cells = sum(g * g for p in (self.appearance_pyramid, self.silhouette_pyramid, self.pose_pyramid) for g in p)
        return (self.orientations * cells + 3 * self.profile_bins + self.radial_bins
                + N_SCALARS * self.scalar_bins + h * s * v + self.pad)


def _unit(v: np.ndarray) -> np.ndarray:
    return v / max(float(np.linalg.norm(v)), 1e-12)


class DefaultEncoder(Encoder):
    def __init__(self, config: DefaultEncoderConfig = DefaultEncoderConfig(), batch_size: int = 32):
        self.config = config
        self.batch_size = int(batch_size)
        self.dim = config.dim
        self._finest = max(max(p) for p in (config.appearance_pyramid, config.silhouette_pyramid,
                                             config.pose_pyramid))
        if config.size % self._finest != 0:
            raise ValueError(f"size {config.size} must be a multiple of the finest pyramid grid {self._finest}")
        base = f"default-{DESCRIPTOR}-{VERSION}"
        if config != DefaultEncoderConfig():
            digest = hashlib.sha256(json.dumps(asdict(config), sort_keys=True).encode()).hexdigest()[:8]
            base = f"{base}:{digest}"
        self.id = base
        s = config.size
        yy, xx = np.mgrid[0:s, 0:s].astype(np.float32)
        finest = self._finest
        cell = s // finest
        self._cell_index = ((yy // cell) * finest + (xx // cell)).astype(np.int64).ravel()
        c = (s - 1) / 2
        self._fallback = ((((xx - c) / (0.4 * s)) ** 2 + ((yy - c) / (0.4 * s)) ** 2) <= 1.0).astype(np.uint8)

    # -- steps ---------------------------------------------------------------------------------
    def _prepare(self, rgb: np.ndarray) -> np.ndarray:
        import cv2

        h, w = rgb.shape[:2]
        side = max(h, w)
        top, left = (side - h) // 2, (side - w) // 2
        sq = cv2.copyMakeBorder(rgb, top, side - h - top, left, side - w - left, cv2.BORDER_REPLICATE)
        interp = cv2.INTER_AREA if side > self.config.size else cv2.INTER_LINEAR
        f = self.config.size / side
        rect = (int(round(left * f)), int(round(top * f)), int(round(w * f)), int(round(h * f)))
        return cv2.resize(sq, (self.config.size, self.config.size), interpolation=interp), rect

    def _mask(self, img: np.ndarray, rect: tuple[int, int, int, int]) -> np.ndarray:
        """Foreground mask (uint8 0/1): GrabCut inside the crop's box (the crop has a margin of table)."""
        import cv2

        cfg = self.config
        s = cfg.size
        x, y, w, h = rect
        inset = cfg.rect_inset
        rx, ry = int(round(x + inset * w)), int(round(y + inset * h))
        rw, rh = max(2, int(round(w * (1 - 2 * inset)))), max(2, int(round(h * (1 - 2 * inset))))
        m = np.zeros((s, s), np.uint8)
        if min(w, h) >= 8:
            gc = np.zeros((s, s), np.uint8)
            bgd, fgd = np.zeros((1, 65), np.float64), np.zeros((1, 65), np.float64)
            cv2.setRNGSeed(0)  # GrabCut's GMM initialisation draws from OpenCV's RNG: keep it deterministic
            try:
                cv2.grabCut(img, gc, (rx, ry, rw, rh), bgd, fgd, cfg.grabcut_iters, cv2.GC_INIT_WITH_RECT)
                m = ((gc == cv2.GC_FGD) | (gc == cv2.GC_PR_FGD)).astype(np.uint8)
            except cv2.error:
                m = np.zeros((s, s), np.uint8)
        m = cv2.morphologyEx(m, cv2.MORPH_OPEN, np.ones((3, 3), np.uint8))
        n, lab_cc, stats, _ = cv2.connectedComponentsWithStats(m, connectivity=8)
        if n > 2:
            # keep the components of at least a tenth of the largest one
            areas = stats[1:, cv2.CC_STAT_AREA]
            keep = np.concatenate([[False], areas >= 0.1 * areas.max()])
            m = keep[lab_cc].astype(np.uint8)
        area = int(m.sum())
        if area < 0.01 * s * s:
            m = np.zeros((s, s), np.uint8)
            cx, cy = x + w / 2, y + h / 2
            cv2.ellipse(m, (int(cx), int(cy)), (max(1, int(rw / 2)), max(1, int(rh / 2))), 0, 0, 360, 1, -1)
        return m

    def _align(self, m: np.ndarray):
        """The mask turned to its principal axis (heavier end right, heavier side down), box-cropped."""
        import cv2

        s = self.config.size
        ys, xs = np.nonzero(m)
        cx, cy = xs.mean(), ys.mean()
        dx, dy = xs - cx, ys - cy
        cov = np.array([[np.mean(dx * dx), np.mean(dx * dy)], [np.mean(dx * dy), np.mean(dy * dy)]])
        evals, evecs = np.linalg.eigh(cov)
        major = evecs[:, 1]
        angle = float(np.degrees(np.arctan2(major[1], major[0])))
        big = 2 * s
        rot = cv2.getRotationMatrix2D((float(cx), float(cy)), angle, 1.0)
        rot[:, 2] += (big / 2 - cx, big / 2 - cy)
        a = cv2.warpAffine(m.astype(np.float32), rot, (big, big), flags=cv2.INTER_LINEAR)
        a = (a > 0.5).astype(np.float32)
        ys2, xs2 = np.nonzero(a)
        if len(xs2) == 0:
            a = np.zeros((big, big), np.float32)
            a[big // 2 - 2:big // 2 + 2, big // 2 - 2:big // 2 + 2] = 1
            ys2, xs2 = np.nonzero(a)
        u = xs2 - xs2.mean()
        v = ys2 - ys2.mean()
        if np.mean(u ** 3) < 0:
            a = a[:, ::-1]
        if np.mean(v ** 3) < 0:
            a = a[::-1, :]
        ys2, xs2 = np.nonzero(a)
        a = a[ys2.min():ys2.max() + 1, xs2.min():xs2.max() + 1]
        elong = float(np.sqrt(max(evals[1], 1e-6) / max(evals[0], 1e-6)))
        return np.ascontiguousarray(a), elong

    def _hog(self, a: np.ndarray, pyramid: tuple[int, ...], fit: bool = True) -> np.ndarray:
        """Oriented gradients of a (blurred) mask over a spatial pyramid; ``fit``: scale it to the frame first."""
        import cv2

        cfg = self.config
        s = cfg.size
        if fit:
            h, w = a.shape
            scale = (s - 4) / max(h, w)
            nh, nw = max(1, round(h * scale)), max(1, round(w * scale))
            small = cv2.resize(a, (nw, nh), interpolation=cv2.INTER_AREA)
            canvas = np.zeros((s, s), np.float32)
            t, left = (s - nh) // 2, (s - nw) // 2
            canvas[t:t + nh, left:left + nw] = small
        else:
            canvas = a.astype(np.float32)
        f = cv2.GaussianBlur(canvas, (5, 5), 1.0)
        gx = cv2.Sobel(f, cv2.CV_32F, 1, 0, ksize=3)
        gy = cv2.Sobel(f, cv2.CV_32F, 0, 1, ksize=3)
        return self._pyramid(np.sqrt(gx * gx + gy * gy).ravel(), np.arctan2(gy, gx).ravel(), pyramid)

    def _appearance(self, img: np.ndarray) -> np.ndarray:
        """PHOG of the image: gradients of the strongest colour channel (Dalal & Triggs) minus a noise floor."""
        import cv2

        f = img.astype(np.float32) / 255.0
        gx = cv2.Sobel(f, cv2.CV_32F, 1, 0, ksize=3)
        gy = cv2.Sobel(f, cv2.CV_32F, 0, 1, ksize=3)
        k = np.argmax(gx * gx + gy * gy, axis=2)[..., None]
        gx = np.take_along_axis(gx, k, 2)[..., 0]
        gy = np.take_along_axis(gy, k, 2)[..., 0]
        mag = np.maximum(np.sqrt(gx * gx + gy * gy) - self.config.gradient_floor, 0.0).ravel()
        return np.sqrt(self._pyramid(mag, np.arctan2(gy, gx).ravel(), self.config.appearance_pyramid))

    def _pyramid(self, mag: np.ndarray, angle: np.ndarray, pyramid: tuple[int, ...]) -> np.ndarray:
        """Unsigned orientation histograms (linear interpolation) over a spatial pyramid, each level L2-normalised."""
        nb = self.config.orientations
        theta = np.mod(angle, np.pi)
        pos = theta / np.pi * nb - 0.5
        lo = np.floor(pos)
        frac = (pos - lo).astype(np.float32)
        lo = lo.astype(np.int64) % nb
        hi = (lo + 1) % nb
        finest = self._finest
        ncell = finest * finest
        hist = np.bincount(self._cell_index * nb + lo, weights=mag * (1 - frac), minlength=ncell * nb)
        hist += np.bincount(self._cell_index * nb + hi, weights=mag * frac, minlength=ncell * nb)
        grid = hist.reshape(finest, finest, nb)
        levels = []
        for g in pyramid:
            k = finest // g
            levels.append(_unit(grid.reshape(g, k, g, k, nb).sum(axis=(1, 3)).ravel()))
        return np.concatenate(levels)

    def _profile(self, a: np.ndarray) -> np.ndarray:
        """Thickness, upper and lower extent along the major axis, relative to the length."""
        import cv2

        nb = self.config.profile_bins
        h, w = a.shape
        r = cv2.resize(a, (nb, max(h, 1)), interpolation=cv2.INTER_AREA)  # columns pooled to nb bins
        rows = np.arange(h, dtype=np.float32)[:, None] - (h - 1) / 2
        thick = r.sum(axis=0) / max(w, 1)
        up = (r * (rows < 0)).sum(axis=0) / max(w, 1)
        down = (r * (rows >= 0)).sum(axis=0) / max(w, 1)
        return np.concatenate([thick, up, down])

    def _radial(self, m: np.ndarray) -> np.ndarray:
        import cv2

        nb = self.config.radial_bins
        cnts, _ = cv2.findContours(m, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
        pts = np.concatenate([c.reshape(-1, 2) for c in cnts]).astype(np.float32)
        ys, xs = np.nonzero(m)
        cx, cy = xs.mean(), ys.mean()
        dx, dy = xs - cx, ys - cy
        cov = np.array([[np.mean(dx * dx), np.mean(dx * dy)], [np.mean(dx * dy), np.mean(dy * dy)]])
        major = np.linalg.eigh(cov)[1][:, 1]
        ang0 = np.arctan2(major[1], major[0])
        px, py = pts[:, 0] - cx, pts[:, 1] - cy
        ang = np.mod(np.arctan2(py, px) - ang0, 2 * np.pi)
        # the skew along the major axis picks which direction counts as angle 0
        proj = dx * major[0] + dy * major[1]
        if np.mean(proj ** 3) < 0:
            ang = np.mod(ang + np.pi, 2 * np.pi)
        idx = np.minimum((ang / (2 * np.pi) * nb).astype(np.int64), nb - 1)
        dist = np.sqrt(px * px + py * py)
        prof = np.zeros(nb, np.float64)
        np.maximum.at(prof, idx, dist)
        # mirror symmetry about the major axis: bin i and bin nb - i describe the same thing
        prof = 0.5 * (prof + np.roll(prof[::-1], 1))
        return prof / max(float(prof.max()), 1e-6)

    def _scalars(self, m: np.ndarray, a: np.ndarray, elong: float, aspect: float) -> np.ndarray:
        import cv2

        nb = self.config.scalar_bins
        area = float(m.sum())
        cnts, _ = cv2.findContours(m, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
        hull = cv2.convexHull(np.concatenate(cnts))
        solidity = area / max(float(cv2.contourArea(hull)), 1.0)
        extent = float(a.sum()) / max(a.size, 1)
        hu = cv2.HuMoments(cv2.moments(m, binaryImage=True)).ravel()[:4]
        loghu = -np.sign(hu) * np.log10(np.abs(hu) + 1e-12)
        # each scalar to roughly [0, 1] before soft binning
        vals = np.array([
            np.log(max(elong, 1.0)) / np.log(12.0),
            solidity,
            extent,
            (extent / (np.pi / 4)),
            (loghu[0] - 0.0) / 1.2,
            (loghu[1] - 0.0) / 4.0,
            (loghu[2] - 1.0) / 6.0,
            (loghu[3] - 1.0) / 7.0,
            0.5 + np.log(aspect) / 3.0,
        ])
        vals = np.clip(np.nan_to_num(vals, nan=0.5), 0.0, 1.0)
        centres = np.linspace(0.0, 1.0, nb)
        width = centres[1] - centres[0]
        soft = np.exp(-((vals[:, None] - centres[None]) ** 2) / (2 * width * width))
        soft /= soft.sum(axis=1, keepdims=True)
        return soft.ravel()

    def _colour(self, img: np.ndarray, m: np.ndarray) -> np.ndarray:
        import cv2

        hb, sb, vb = self.config.hsv_bins
        hsv = cv2.cvtColor(img, cv2.COLOR_RGB2HSV_FULL).reshape(-1, 3).astype(np.int64)
        idx = ((hsv[:, 0] * hb) >> 8) * (sb * vb) + ((hsv[:, 1] * sb) >> 8) * vb + ((hsv[:, 2] * vb) >> 8)
        w = m.ravel().astype(np.float64) + 0.05
        return np.sqrt(np.bincount(idx, weights=w, minlength=hb * sb * vb))

    def describe(self, rgb: np.ndarray) -> np.ndarray:
        """The descriptor of one RGB crop (not yet globally normalised)."""
        cfg = self.config
        h, w = rgb.shape[:2]
        img, rect = self._prepare(rgb)
        m = self._mask(img, rect)
        a, elong = self._align(m)
        blocks = [
            (self._appearance(img), cfg.appearance_weight),
            (self._hog(a, cfg.silhouette_pyramid), cfg.hog_weight),
            (self._hog(m, cfg.pose_pyramid, fit=False), cfg.pose_weight),
            (self._profile(a), cfg.profile_weight),
            (self._radial(m), cfg.radial_weight),
            (self._scalars(m, a, elong, w / h), cfg.scalar_weight),
            (self._colour(img, m), cfg.colour_weight),
        ]
        out = [_unit(np.maximum(vec, 0.0)) * np.sqrt(weight) for vec, weight in blocks]
        out.append(np.zeros(cfg.pad))
        return np.concatenate(out).astype(np.float32)

    def _encode_batch(self, images: list[np.ndarray]) -> np.ndarray:
        return np.stack([self.describe(im) for im in images])
