"""Preparing a crop for the weight-free backend: the working square, the canonical turn, and the object's
foreground estimated from the crop border (no mask needed)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .default_config import DefaultConfig


@dataclass
class Prepared:
    """One image in its working frame: a ``work_size`` square."""

    rgb: np.ndarray  # uint8 [S, S, 3]
    mask: np.ndarray  # float32 [S, S] in [0, 1]
    valid: np.ndarray  # bool [S, S]: working pixels that come from inside the image
    affine: np.ndarray  # 2x3, original px -> working px (pixel centres)
    orig_size: tuple[int, int]  # (W, H) of the original image
    angle_deg: float  # rotation applied to put the object's major axis horizontal

    def to_work(self, pts: np.ndarray) -> np.ndarray:
        return (np.asarray(pts, np.float64) @ self.affine[:, :2].T + self.affine[:, 2]).astype(np.float32)

    def to_orig(self, pts: np.ndarray) -> np.ndarray:
        inv = invert_affine(self.affine)
        return (np.asarray(pts, np.float64) @ inv[:, :2].T + inv[:, 2]).astype(np.float32)


def invert_affine(a: np.ndarray) -> np.ndarray:
    lin = np.linalg.inv(a[:, :2])
    return np.concatenate([lin, -(lin @ a[:, 2])[:, None]], axis=1)


def principal_angle(mask: np.ndarray) -> tuple[float, float, np.ndarray]:
    """Major-axis angle (deg, from +x towards +y), elongation sqrt(l1/l2) and centroid of a mask."""
    m = mask.astype(np.float64)
    tot = m.sum() + 1e-9
    yy, xx = np.mgrid[0:m.shape[0], 0:m.shape[1]]
    cx, cy = (m * xx).sum() / tot, (m * yy).sum() / tot
    mu20 = (m * (xx - cx) ** 2).sum() / tot
    mu02 = (m * (yy - cy) ** 2).sum() / tot
    mu11 = (m * (xx - cx) * (yy - cy)).sum() / tot
    theta = 0.5 * np.arctan2(2 * mu11, mu20 - mu02)
    common = np.sqrt(((mu20 - mu02) / 2) ** 2 + mu11 ** 2)
    l1, l2 = (mu20 + mu02) / 2 + common, (mu20 + mu02) / 2 - common
    return float(np.degrees(theta)), float(np.sqrt(max(l1, 1e-9) / max(l2, 1e-9))), np.array([cx, cy])


def prepare(rgb: np.ndarray, cfg: DefaultConfig, keep_points: np.ndarray | None = None) -> Prepared:
    """Resize to the working scale, estimate the foreground, turn the object's
    major axis horizontal (``canonical_orientation``: the 8 variants then cover
    the remaining sign and flip ambiguity exactly, whatever the two objects'
    poses), and fit the object's box (plus ``keep_points``) into the square."""
    import cv2

    h, w = rgb.shape[:2]
    s = cfg.work_size
    f0 = s / max(h, w)
    nw, nh = max(1, round(w * f0)), max(1, round(h * f0))
    small = cv2.resize(rgb, (nw, nh), interpolation=cv2.INTER_AREA if f0 < 1 else cv2.INTER_LINEAR)
    mask = estimate_foreground(small, cfg)
    a0 = np.array([[nw / w, 0, 0.5 * nw / w - 0.5], [0, nh / h, 0.5 * nh / h - 0.5]])  # original -> small

    angle, elong, centre = principal_angle(mask > 0.5)
    if not cfg.canonical_orientation or elong < cfg.min_elongation:
        angle = 0.0
    rot = cv2.getRotationMatrix2D((float(centre[0]), float(centre[1])), angle, 1.0)  # rotates by -angle in image
    # Box to fit: the whole (rotated) crop, or its foreground (and the points to keep), with a margin.
    corners = np.array([[0, 0], [nw - 1, 0], [nw - 1, nh - 1], [0, nh - 1]], np.float64)
    ys, xs = np.nonzero(mask > 0.5)
    pts = np.stack([xs, ys], axis=1).astype(np.float64)
    if cfg.fit == "crop" or len(pts) < 4:
        pts = corners
    if keep_points is not None and len(keep_points):
        pts = np.concatenate([pts, np.asarray(keep_points, np.float64) @ a0[:, :2].T + a0[:, 2]])
    rp = pts @ rot[:, :2].T + rot[:, 2]
    lo, hi = rp.min(0), rp.max(0)
    ext = float(max(hi - lo)) + 1.0
    f1 = (s - 1) / (ext * (1 + 2 * cfg.fit_margin))
    f1 = min(f1, cfg.max_zoom)
    mid = (lo + hi) / 2
    fit = np.array([[f1, 0, (s - 1) / 2 - f1 * mid[0]], [0, f1, (s - 1) / 2 - f1 * mid[1]]])
    a_small = np.concatenate([fit[:, :2] @ rot[:, :2], (fit[:, :2] @ rot[:, 2] + fit[:, 2])[:, None]], axis=1)
    work = cv2.warpAffine(small, a_small, (s, s), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    wmask = cv2.warpAffine(mask, a_small, (s, s), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT)
    valid = cv2.warpAffine(np.ones((nh, nw), np.float32), a_small, (s, s), flags=cv2.INTER_LINEAR,
                           borderMode=cv2.BORDER_CONSTANT) > 0.5
    total = np.concatenate([a_small[:, :2] @ a0[:, :2], (a_small[:, :2] @ a0[:, 2] + a_small[:, 2])[:, None]], axis=1)
    return Prepared(work, np.clip(wmask, 0, 1).astype(np.float32), valid, total, (w, h), angle)


def kmeans(x: np.ndarray, k: int, iters: int = 12) -> tuple[np.ndarray, np.ndarray]:
    """Deterministic k-means (farthest-point initialisation from the median)."""
    centres = [np.median(x, axis=0)]
    for _ in range(1, min(k, len(x))):
        d = np.min(((x[:, None, :] - np.asarray(centres)[None]) ** 2).sum(-1), axis=1)
        centres.append(x[int(np.argmax(d))])
    c = np.asarray(centres, dtype=np.float32)
    for _ in range(iters):
        lab = np.argmin(((x[:, None, :] - c[None]) ** 2).sum(-1), axis=1)
        for j in range(len(c)):
            if np.any(lab == j):
                c[j] = x[lab == j].mean(axis=0)
    lab = np.argmin(((x[:, None, :] - c[None]) ** 2).sum(-1), axis=1)
    return c, lab


def ellipse_mask(h: int, w: int) -> np.ndarray:
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    cx, cy = (w - 1) / 2, (h - 1) / 2
    rx, ry = max(w * 0.45, 1.0), max(h * 0.45, 1.0)
    return (((xx - cx) / rx) ** 2 + ((yy - cy) / ry) ** 2 <= 1.0).astype(np.uint8)


def estimate_foreground(rgb: np.ndarray, cfg: DefaultConfig = DefaultConfig()) -> np.ndarray:
    """Soft foreground mask (float32 [H, W] in [0, 1]) of a tight object crop,
    from the colours of its border (see the module docstring)."""
    import cv2

    h, w = rgb.shape[:2]
    lab = cv2.cvtColor(rgb, cv2.COLOR_RGB2LAB).astype(np.float32)
    lab[..., 0] *= 100.0 / 255.0
    lab[..., 1:] -= 128.0
    lab = cv2.GaussianBlur(lab, (0, 0), 1.0)
    b = max(1, round(cfg.border_frac * max(h, w)))
    border = np.concatenate(
        [lab[:b].reshape(-1, 3), lab[-b:].reshape(-1, 3), lab[:, :b].reshape(-1, 3), lab[:, -b:].reshape(-1, 3)]
    )
    if len(border) > 2048:
        border = border[:: len(border) // 2048 + 1]
    centres, labels = kmeans(border, cfg.border_clusters)
    share = np.bincount(labels, minlength=len(centres)) / len(labels)
    keep = centres[share >= cfg.border_min_share]
    if len(keep) == 0:
        keep = centres[[int(np.argmax(share))]]
    dist = np.min(np.linalg.norm(lab[:, :, None, :] - keep[None, None], axis=-1), axis=-1)
    top = float(dist.max())
    hard = np.zeros((h, w), np.uint8)
    if top > cfg.min_contrast:
        d8 = np.clip(dist / top * 255.0, 0, 255).astype(np.uint8)
        otsu, _ = cv2.threshold(d8, 0, 255, cv2.THRESH_BINARY + cv2.THRESH_OTSU)
        thr = max(cfg.min_contrast, otsu / 255.0 * top)
        hard = (dist > thr).astype(np.uint8)
        k = np.ones((3, 3), np.uint8)
        hard = cv2.morphologyEx(hard, cv2.MORPH_OPEN, k)
        hard = cv2.morphologyEx(hard, cv2.MORPH_CLOSE, k)
        n, comp, stats, _ = cv2.connectedComponentsWithStats(hard, connectivity=8)
        if n > 1:
            big = 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))
            hard = (comp == big).astype(np.uint8)
            # Fill holes: background is what the outside reaches.
            flood = np.pad(1 - hard, 1, constant_values=1).astype(np.uint8)
            ff = np.zeros((h + 4, w + 4), np.uint8)
            cv2.floodFill(flood, ff, (0, 0), 2)
            hard = (flood[1:-1, 1:-1] != 2).astype(np.uint8)
    frac = float(hard.mean())
    if not (cfg.min_fg_frac <= frac <= cfg.max_fg_frac):
        hard = ellipse_mask(h, w)
    soft = cv2.GaussianBlur(hard.astype(np.float32), (0, 0), cfg.mask_soft_sigma)
    return np.clip(soft, 0.0, 1.0)
