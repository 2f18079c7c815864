"""The weight-free default correspondence backend: dense DAISY on the crop and on
its silhouette, plus colour, foreground and position-in-object priors.

Why these descriptors. Memory crops and targets are tight object boxes of
*different* instances, often of different categories, so a local appearance
descriptor alone (SIFT, DAISY, ...) finds texture matches that mean nothing
semantically. What does carry over between a mug's handle and a cup's handle is
*shape*: where the point sits on the silhouette, how thin the part is there, and
where it lies relative to the object's extent. So each pixel gets a descriptor
made of unit-normalised blocks, weighted, whose cosine is the weighted mean of the
blocks' cosines:

- ``appearance``: DAISY (Tola et al., PAMI 2010) on the grey image. DAISY is
  SIFT's histogram-of-oriented-gradients idea laid out for *dense* matching:
  orientation maps are Gaussian-blurred once per ring, so a descriptor at every
  pixel costs a few filters and shifts, and points of both images are described
  by the same code (a self-match is exact).
- ``shape``: the same DAISY, at a larger radius, on the soft foreground mask:
  a shape-context-like histogram of silhouette edge directions around the point
  ("the end of the long thin part" looks the same on a mug and a saucepan).
- ``thinness``: the mask's distance transform over its maximum (thin handle vs.
  thick body), as a radial-basis embedding.
- ``position``: the point's place relative to the mask's centroid, in units of
  the mask's spread along x and y, as a radial-basis embedding -- a soft prior
  that the 8 rotation/flip variants make orientation-free.
- ``foreground``: ``[m, 1 - m]`` so an object point does not land on the table.
- ``colour``: Lab standardised over the object's own pixels (lighter/darker or
  more saturated than the rest of the object), small weight: colour rarely
  transfers between instances.

The foreground is estimated from the crop border: object boxes are tight, so
the border is mostly background. Its colours are clustered (k-means, k=3,
deterministic) and a pixel is foreground when its Lab distance to every major
border colour exceeds an Otsu threshold; the largest component, holes filled, is
kept; a centred ellipse stands in when that fails.

Each crop is resized so its long side fills a ``work_size`` square (edge
replicated around it). Optionally (``canonical_orientation``) it is first turned
so the object's major axis is horizontal, after which two objects in any poses
differ by one of the square's 8 symmetries plus shape. The 8 variants'
descriptors are read off the source's filtered maps (the filters commute with
the square's symmetries), so a map costs one filter pass per image; the last
target's dense descriptors are kept, since a query maps k memories onto one
target. The variant vote and the reported similarity use, besides the source
points, a grid of points over the whole source object (``variant_vote``,
``similarity_of``; "points" gives the paper's rule): the variant that aligns the
objects wins, and the similarity that ranks a query's memories says how well the
whole memory object matches the target, not only its contact region. The target is searched coarse to fine: descriptors every
``target_stride`` px, then full resolution around each peak. The reported
similarity and the variant vote use the coarse grid (the same for every
variant); ``maps`` are the coarse maps interpolated to target pixels.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import ClassVar

import numpy as np

from .base import CorrespondenceResult, check_image, check_points, pick_variant
from .variants import VARIANT_NAMES, transform_image, transform_points

BACKEND_VERSION = "v2"  # v2: object-level variant vote and similarity by default


@dataclass(frozen=True)
class DaisyConfig:
    """One DAISY layout: ``rings`` rings of ``ring_points`` samples out to ``radius`` px."""

    radius: float
    rings: int = 3
    ring_points: int = 8
    orientations: int = 8

    def __post_init__(self):
        if self.radius <= 0 or self.rings < 1 or self.ring_points < 1:
            raise ValueError(f"DaisyConfig: radius > 0, rings >= 1 and ring_points >= 1 needed, got {self}")
        # Quarter turns and flips must map orientation bins onto bins (see _orientation_perm).
        if self.orientations < 4 or self.orientations % 4:
            raise ValueError(f"DaisyConfig.orientations must be a multiple of 4, got {self.orientations}")


@dataclass(frozen=True)
class DefaultConfig:
    """Parameters of the weight-free backend (values tuned on synthetic pairs, see
    ``benchmarks/correspondence.py``)."""

    #: the backend itself is not the paper's (which uses DIFT, ``runtime.correspondence.dift``)
    PAPER: ClassVar[dict[str, str]] = {"variants": "all 8 rotations and flips of the source",
                                       "canonical_orientation": "false: no canonical turn"}
    DIFFERS: ClassVar[dict[str, str]] = {"variant_vote": "points: the source points' mean best-match similarity",
                                         "similarity_of": "points"}

    work_size: int = 128  # long side of the working image, px (padded to a square)
    appearance: DaisyConfig = field(default_factory=lambda: DaisyConfig(radius=20.0))
    shape: DaisyConfig = field(default_factory=lambda: DaisyConfig(radius=40.0))
    pre_blur_sigma: float = 1.0  # grey image smoothing before gradients, px
    w_appearance: float = 1.0
    w_shape: float = 2.0
    w_thinness: float = 0.5
    w_position: float = 0.5
    w_foreground: float = 0.5
    w_colour: float = 0.2
    position_grid: int = 7  # RBF centres per axis over [-position_extent, position_extent]
    position_extent: float = 1.5
    position_sigma: float = 0.35  # in units of the mask's normalised spread
    thinness_centres: int = 6
    thinness_sigma: float = 0.15
    colour_sigma: float = 2.0  # Lab smoothing before the colour block, px
    # Foreground estimation from the crop border.
    border_frac: float = 0.04  # border band width as a fraction of the working long side
    border_clusters: int = 3
    border_min_share: float = 0.15  # border colours rarer than this are ignored (object touching the box)
    min_contrast: float = 10.0  # Lab distance below which a pixel is never foreground
    min_fg_frac: float = 0.03  # masks smaller / larger than these fractions fall back to an ellipse
    max_fg_frac: float = 0.97
    mask_soft_sigma: float = 1.0
    subpixel: bool = True  # parabolic refinement of each argmax
    target_stride: int = 2  # coarse search: target descriptors every this many working px
    refine: bool = True  # then a full-resolution search around each coarse peak
    variants: tuple[str, ...] = VARIANT_NAMES  # source orientations tried (the paper: all 8)
    # Turn both objects' major axes horizontal first. Off by default: then the winning
    # variant names the source's rotation/flip relative to the target's own frame, as
    # in the paper; on, it is relative to the canonical frames (benchmark row "default-canonical").
    canonical_orientation: bool = False
    min_elongation: float = 1.25  # sqrt(l1/l2) of the mask below which an object is not turned
    fit: str = "crop"  # what fills the working square: "crop" (the whole crop) or "object" (the mask's box)
    fit_margin: float = 0.0  # margin around the fitted box in the working square
    max_zoom: float = 4.0  # at most this many working px per resized-crop px
    # How the 8 variants are voted: "points" (the paper) scores a variant by the mean best-match
    # similarity of the source points; "object" by that of the points plus ``vote_samples`` points
    # on a grid over the source object, so the variant that aligns the whole object wins (a fork's
    # handle end and tine end both hold locally plausible matches for a handle point).
    variant_vote: str = "object"
    vote_samples: int = 48
    # What ``similarity`` reports, and so how the query ranks its k memories: "points" (the paper)
    # or "object" (as the vote above: how well the whole memory object matches the target).
    # "object" for both was chosen on benchmarks/affordance.py, which reports the paper's row too.
    similarity_of: str = "object"

    def __post_init__(self):
        if self.work_size < 16:
            raise ValueError(f"DefaultConfig.work_size must be at least 16 px, got {self.work_size}")
        if self.target_stride < 1:
            raise ValueError(f"DefaultConfig.target_stride must be at least 1, got {self.target_stride}")
        for name in ("variant_vote", "similarity_of"):
            if getattr(self, name) not in ("points", "object"):
                raise ValueError(f"DefaultConfig.{name} must be 'points' or 'object', got {getattr(self, name)!r}")

    @property
    def tag(self) -> str:
        """``default-daisy-v2``, plus a hash of the parameters when they are not the defaults."""
        import hashlib

        base = f"default-daisy-{BACKEND_VERSION}"
        if self == DefaultConfig():
            return base
        return base + "+" + hashlib.sha256(repr(self).encode()).hexdigest()[:8]


# ---------------------------------------------------------------- preprocessing


@dataclass
class _Prepared:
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
        inv = _invert_affine(self.affine)
        return (np.asarray(pts, np.float64) @ inv[:, :2].T + inv[:, 2]).astype(np.float32)


def _invert_affine(a: np.ndarray) -> np.ndarray:
    lin = np.linalg.inv(a[:, :2])
    return np.concatenate([lin, -(lin @ a[:, 2])[:, None]], axis=1)


def _principal_angle(mask: np.ndarray) -> tuple[float, float, np.ndarray]:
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


def _prepare(rgb: np.ndarray, cfg: DefaultConfig, keep_points: np.ndarray | None = None) -> _Prepared:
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

    angle, elong, centre = _principal_angle(mask > 0.5)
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
    return _Prepared(work, np.clip(wmask, 0, 1).astype(np.float32), valid, total, (w, h), angle)


def _kmeans(x: np.ndarray, k: int, iters: int = 12) -> tuple[np.ndarray, np.ndarray]:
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


def _ellipse_mask(h: int, w: int) -> np.ndarray:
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
    centres, labels = _kmeans(border, cfg.border_clusters)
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
        hard = _ellipse_mask(h, w)
    soft = cv2.GaussianBlur(hard.astype(np.float32), (0, 0), cfg.mask_soft_sigma)
    return np.clip(soft, 0.0, 1.0)


# ---------------------------------------------------------------- descriptors


def _daisy_offsets(dc: DaisyConfig) -> tuple[list[tuple[int, int, int]], list[float]]:
    """(dx, dy, layer) per histogram and the Gaussian sigma of each layer."""
    offs = [(0, 0, 0)]
    for q in range(1, dc.rings + 1):
        r = dc.radius * q / dc.rings
        for j in range(dc.ring_points):
            a = 2 * np.pi * j / dc.ring_points
            offs.append((round(r * np.cos(a)), round(r * np.sin(a)), q))
    sig = [dc.radius / (2 * dc.rings)] + [dc.radius * q / (2 * dc.rings) for q in range(1, dc.rings + 1)]
    return offs, sig


def _daisy_layers(images: np.ndarray, dc: DaisyConfig, pre_blur: float) -> list[np.ndarray]:
    """Blurred orientation maps of a batch: one ``[S, S, B*H]`` array per ring
    (layer 0 for the centre). All images are filtered in one call per layer."""
    import cv2

    b, s, _ = images.shape
    stack = np.ascontiguousarray(images.transpose(1, 2, 0), dtype=np.float32)  # [S, S, B]
    if pre_blur > 0:
        stack = cv2.GaussianBlur(stack, (0, 0), pre_blur, borderType=cv2.BORDER_REPLICATE)
        stack = stack.reshape(s, s, b)
    gx = cv2.Sobel(stack, cv2.CV_32F, 1, 0, ksize=3, borderType=cv2.BORDER_REPLICATE).reshape(s, s, b)
    gy = cv2.Sobel(stack, cv2.CV_32F, 0, 1, ksize=3, borderType=cv2.BORDER_REPLICATE).reshape(s, s, b)
    ang = (2 * np.pi * np.arange(dc.orientations) / dc.orientations).astype(np.float32)
    # G_o = max(0, dI/do): DAISY's orientation maps, [S, S, B, H].
    g = np.maximum(np.float32(0.0), gx[..., None] * np.cos(ang) + gy[..., None] * np.sin(ang))
    g = g.reshape(s, s, b * dc.orientations)
    _, sigmas = _daisy_offsets(dc)
    return [_gauss(g, sg) for sg in sigmas]


def _gauss(x: np.ndarray, sigma: float, passes: int = 3) -> np.ndarray:
    """Gaussian-like blur of a many-channel image in O(1) per pixel: ``passes``
    centred box filters whose variance matches ``sigma``'s. Exact Gaussians of
    DAISY's outer rings (sigma 10-20 px) would dominate the run time; centred odd
    boxes keep the blur symmetric under the square's 8 symmetries, which the
    variants rely on (OpenCV's stack blur is not mirror-symmetric)."""
    import cv2

    s0, s1 = x.shape[:2]
    w = round(float(np.sqrt(12.0 * sigma * sigma / passes + 1.0)))
    w = max(1, w | 1)  # odd width: centred
    out = np.ascontiguousarray(x)
    for _ in range(passes):
        parts = [
            cv2.blur(np.ascontiguousarray(out[..., i:i + 256]), (w, w), borderType=cv2.BORDER_REPLICATE)
            .reshape(s0, s1, -1)
            for i in range(0, out.shape[2], 256)
        ]
        out = np.concatenate(parts, axis=2) if len(parts) > 1 else parts[0]
    return out


def _orientation_perm(name: str, h: int) -> np.ndarray:
    """Channel j of variant ``name``'s orientation maps is channel ``perm[j]`` of
    the original's: the filters (box blur, Sobel, edge replicate) commute with
    the 8 symmetries of the square, and a direction 2*pi*j/H becomes j + k*H/4
    after k quarter turns and H/2 - j after a horizontal flip."""
    from .variants import parse_variant

    flip, k = parse_variant(name)
    src = (np.arange(h) + k * h // 4) % h
    if flip:
        src = (h // 2 - src) % h
    return src


def _variant_layers(layers: list[np.ndarray], name: str, h: int) -> list[np.ndarray]:
    """Orientation layers of variant ``name`` built from the original's (reference
    form of what :func:`_daisy_sparse` does implicitly; the tests compare it with
    extracting the variant image directly)."""
    src = _orientation_perm(name, h)
    return [transform_image(L[..., src], name) for L in layers]


def _normalise_hist(x: np.ndarray, h: int) -> np.ndarray:
    shp = x.shape
    x = x.reshape(*shp[:-1], -1, h)
    x = x / (np.sqrt(np.einsum("...i,...i->...", x, x))[..., None] + 1e-6)
    return x.reshape(shp)


def _daisy_dense(layers: list[np.ndarray], index: int, dc: DaisyConfig, stride: int = 1) -> np.ndarray:
    """DAISY at every ``stride``-th pixel of image ``index``: ``[S/stride, S/stride, (1+R*T)*H]``.
    Histograms are normalised per layer pixel, then shifted into place."""
    import cv2

    offs, _ = _daisy_offsets(dc)
    h = dc.orientations
    s = layers[0].shape[0]
    pad = max(max(abs(dx), abs(dy)) for dx, dy, _ in offs)
    padded = [
        cv2.copyMakeBorder(
            _normalise_hist(np.ascontiguousarray(L[..., index * h:(index + 1) * h]), h),
            pad, pad, pad, pad, cv2.BORDER_REPLICATE,
        ).reshape(s + 2 * pad, s + 2 * pad, h)
        for L in layers
    ]
    g = len(range(0, s, stride))
    out = np.empty((g, g, len(offs) * h), np.float32)
    for i, (dx, dy, q) in enumerate(offs):
        out[..., i * h:(i + 1) * h] = padded[q][pad + dy:pad + dy + s:stride, pad + dx:pad + dx + s:stride]
    return out


def _bilinear(img: np.ndarray, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Bilinear samples of ``img`` [S, S, C] at float (x, y), clamped to the edge."""
    s0, s1 = img.shape[:2]
    x = np.clip(x, 0, s1 - 1)
    y = np.clip(y, 0, s0 - 1)
    x0 = np.minimum(np.floor(x).astype(int), s1 - 2) if s1 > 1 else np.zeros_like(x, int)
    y0 = np.minimum(np.floor(y).astype(int), s0 - 2) if s0 > 1 else np.zeros_like(y, int)
    fx, fy = (x - x0)[..., None], (y - y0)[..., None]
    x1, y1 = np.minimum(x0 + 1, s1 - 1), np.minimum(y0 + 1, s0 - 1)
    return (
        img[y0, x0] * (1 - fx) * (1 - fy) + img[y0, x1] * fx * (1 - fy)
        + img[y1, x0] * (1 - fx) * fy + img[y1, x1] * fx * fy
    ).astype(np.float32)


def _daisy_sparse(layers: list[np.ndarray], index: int, dc: DaisyConfig, xy: np.ndarray,
                  variant: str = "rot0") -> np.ndarray:
    """DAISY of variant ``variant`` of image ``index`` at float points ``xy``
    [N, 2] given in the variant's frame: ``[N, (1+R*T)*H]``.

    The variant image is never built: each sample point (point + ring offset, in
    the variant's frame) is mapped back to the original frame and its histogram
    read there with the orientation channels permuted (:func:`_orientation_perm`);
    bilinear sampling commutes with the grid's symmetries, so this equals
    extracting DAISY from the rotated/flipped image.
    """
    from .variants import inverse_points

    offs, _ = _daisy_offsets(dc)
    h = dc.orientations
    s = layers[0].shape[0]
    perm = _orientation_perm(variant, h)
    n = len(xy)
    out = np.empty((n, len(offs), h), np.float32)
    for q in range(len(layers)):
        sel = [i for i, o in enumerate(offs) if o[2] == q]
        d = np.asarray([offs[i][:2] for i in sel], np.float32)  # [K, 2]
        pv = (xy[:, None, :] + d[None]).reshape(-1, 2)
        po = inverse_points(pv, (s, s), variant) if variant != "rot0" else pv
        vals = _bilinear(layers[q][..., index * h:(index + 1) * h], po[:, 0], po[:, 1])
        out[:, sel] = vals[:, perm].reshape(n, len(sel), h)
    return _normalise_hist(out.reshape(n, -1), h)


def _unit(x: np.ndarray) -> np.ndarray:
    return x / (np.sqrt(np.einsum("...i,...i->...", x, x))[..., None] + 1e-8)


def _direction(uv: np.ndarray, name: str) -> np.ndarray:
    """A direction (or object-normalised offset) expressed in variant ``name``."""
    from .variants import parse_variant

    flip, k = parse_variant(name)
    out = uv.copy()
    if flip:
        out[..., 0] = -out[..., 0]
    for _ in range(k):
        out = np.stack([out[..., 1], -out[..., 0]], axis=-1)
    return out


class _ObjectFrame:
    """Per-image scalar fields -- position in the object (u, v), thinness,
    foreground and standardised Lab -- and their embeddings as descriptor blocks,
    either at every pixel (target) or at a few points (source)."""

    def __init__(self, prep_rgb: np.ndarray, mask: np.ndarray, cfg: DefaultConfig):
        import cv2

        self.cfg = cfg
        s = mask.shape[0]
        m = mask
        wsum = float(m.sum()) + 1e-6
        yy, xx = np.mgrid[0:s, 0:s].astype(np.float32)
        cx, cy = float((m * xx).sum() / wsum), float((m * yy).sum() / wsum)
        # sqrt(3) * std is the half-width of a uniform extent: u, v in ~[-1, 1] over the object.
        sx = float(np.sqrt((m * (xx - cx) ** 2).sum() / wsum)) * np.sqrt(3.0) + 1e-3
        sy = float(np.sqrt((m * (yy - cy) ** 2).sum() / wsum)) * np.sqrt(3.0) + 1e-3
        hard = (m > 0.5).astype(np.uint8)
        dt = cv2.distanceTransform(hard, cv2.DIST_L2, 5) if hard.any() else np.zeros((s, s), np.float32)
        t = dt / (float(dt.max()) + 1e-6)
        lab = cv2.cvtColor(prep_rgb, cv2.COLOR_RGB2LAB).astype(np.float32)
        lab = cv2.GaussianBlur(lab, (0, 0), cfg.colour_sigma)
        mean = (lab * m[..., None]).sum((0, 1)) / wsum
        std = np.sqrt(((lab - mean) ** 2 * m[..., None]).sum((0, 1)) / wsum) + 4.0
        col = (lab - mean) / std
        # Fields: u, v, thinness, mask, L, a, b.
        self.fields = np.concatenate(
            [((xx - cx) / sx)[..., None], ((yy - cy) / sy)[..., None], t[..., None], m[..., None], col], axis=-1
        ).astype(np.float32)

    def _embed(self, f: np.ndarray) -> list[np.ndarray]:
        cfg = self.cfg
        u, v, t, m = f[..., 0], f[..., 1], f[..., 2], f[..., 3]
        g = np.linspace(-cfg.position_extent, cfg.position_extent, cfg.position_grid, dtype=np.float32)
        k = np.float32(1.0 / (2 * cfg.position_sigma ** 2))
        eu = np.exp(-((u[..., None] - g) ** 2) * k)
        ev = np.exp(-((v[..., None] - g) ** 2) * k)
        position = (eu[..., :, None] * ev[..., None, :]).reshape(*u.shape, -1)
        c = np.linspace(0.0, 1.0, cfg.thinness_centres, dtype=np.float32)
        thin = np.exp(-((t[..., None] - c) ** 2) * np.float32(1.0 / (2 * cfg.thinness_sigma ** 2)))
        fg = np.stack([m, 1.0 - m], axis=-1)
        return [thin, position, fg, f[..., 4:7]]

    def dense(self, stride: int = 1) -> list[np.ndarray]:
        return self._embed(self.fields[::stride, ::stride])

    def at(self, xy: np.ndarray, variant: str = "rot0") -> list[np.ndarray]:
        """Blocks at points ``xy`` of variant ``variant`` (points in the variant's
        frame). Thinness, mask and colour are invariant; the object-normalised
        position (u, v) turns like a direction, because the variant's mask
        moments are the rotated/flipped moments of the original's."""
        from .variants import inverse_points

        s = self.fields.shape[0]
        po = inverse_points(xy, (s, s), variant) if variant != "rot0" else xy
        f = _bilinear(self.fields, po[:, 0], po[:, 1])
        f[:, :2] = _direction(f[:, :2], variant)
        return self._embed(f)


class DefaultBackend:
    """Weight-free dense correspondence on CPU (see the module docstring)."""

    name = "default"

    def __init__(self, config: DefaultConfig | None = None):
        self.config = config or DefaultConfig()
        self.id = self.config.tag
        self._target_cache: tuple[bytes, tuple] | None = None

    def _target(self, tgt: np.ndarray):
        """The target's working frame and dense descriptors ``[S*S, D]``. The last
        target is kept: a query maps the points of k memories onto one target."""
        import hashlib

        import cv2

        key = hashlib.blake2b(tgt.tobytes(), digest_size=16).digest() + repr(tgt.shape).encode()
        cached = self._target_cache  # one read: another thread may replace it meanwhile
        if cached is not None and cached[0] == key:
            return cached[1]
        cfg = self.config
        tp = _prepare(tgt, cfg)
        grey = cv2.cvtColor(tp.rgb, cv2.COLOR_RGB2GRAY)[None].astype(np.float32) / 255.0
        app = _daisy_layers(grey, cfg.appearance, cfg.pre_blur_sigma)
        shp = _daisy_layers(tp.mask[None].astype(np.float32), cfg.shape, 0.0)
        st = cfg.target_stride
        blocks = [_daisy_dense(app, 0, cfg.appearance, st), _daisy_dense(shp, 0, cfg.shape, st)]
        frame = _ObjectFrame(tp.rgb, tp.mask, cfg)
        tdesc = self._assemble(blocks + frame.dense(st))  # [G, G, D]
        out = (tp, tdesc.reshape(-1, tdesc.shape[-1]), (app, shp, frame))
        self._target_cache = (key, out)
        return out

    # Block order: appearance DAISY, shape DAISY, then the _ObjectFrame blocks.
    def _weights(self) -> np.ndarray:
        c = self.config
        w = np.array([c.w_appearance, c.w_shape, c.w_thinness, c.w_position, c.w_foreground, c.w_colour], np.float64)
        if w.sum() <= 0:
            raise ValueError("DefaultConfig: at least one descriptor weight must be positive")
        return np.sqrt(w / w.sum()).astype(np.float32)

    def _assemble(self, blocks: list[np.ndarray]) -> np.ndarray:
        w = self._weights()
        return np.concatenate([_unit(b) * wi for b, wi in zip(blocks, w)], axis=-1)

    def map_points(self, source_rgb, source_points, target_rgb, category=None, return_maps=False):
        """Map ``source_points`` of ``source_rgb`` onto ``target_rgb``; ``category``
        is not used by this backend (it has no text conditioning)."""
        import cv2

        cfg = self.config
        src = check_image(source_rgb, "source image")
        tgt = check_image(target_rgb, "target image")
        pts = check_points(source_points, src, "source points")

        sp = _prepare(src, cfg, keep_points=pts)
        tp, tflat, (t_app, t_shp, t_frame) = self._target(tgt)
        s = cfg.work_size
        wpts = sp.to_work(pts)
        names = tuple(cfg.variants)
        if not names or any(n not in VARIANT_NAMES for n in names):
            raise ValueError(f"DefaultConfig.variants must be a non-empty subset of {VARIANT_NAMES}")
        n_pts = len(pts)
        if cfg.variant_vote == "object" or cfg.similarity_of == "object":
            wpts = np.concatenate([wpts, _object_samples(sp.mask, cfg.vote_samples)])
        v_pts = [transform_points(wpts, (s, s), n) for n in names]

        # The source is filtered once; the 8 variants are read off its maps exactly
        # (see _daisy_sparse and _ObjectFrame.at).
        grey = cv2.cvtColor(sp.rgb, cv2.COLOR_RGB2GRAY)[None].astype(np.float32) / 255.0
        app_layers = _daisy_layers(grey, cfg.appearance, cfg.pre_blur_sigma)
        shp_layers = _daisy_layers(sp.mask[None].astype(np.float32), cfg.shape, 0.0)

        sframe = _ObjectFrame(sp.rgb, sp.mask, cfg)
        sdesc = []
        for n, xy in zip(names, v_pts):
            blocks = [
                _daisy_sparse(app_layers, 0, cfg.appearance, xy, n),
                _daisy_sparse(shp_layers, 0, cfg.shape, xy, n),
            ] + sframe.at(xy, n)
            sdesc.append(self._assemble(blocks))
        sdesc = np.stack(sdesc)  # [V, N, D]
        st = cfg.target_stride
        g = len(range(0, s, st))  # target descriptors sit on a g x g grid of working px 0, st, 2 st, ...
        sims = (sdesc.reshape(-1, sdesc.shape[-1]) @ tflat.T).reshape(len(names), sdesc.shape[1], g, g)

        # Only working pixels that come from inside the target are valid answers.
        valid = tp.valid[::st, ::st]
        flat = np.where(valid[None, None], sims, -np.inf).reshape(len(names), sims.shape[1], -1)
        best_all = flat.max(axis=-1)  # [V, N (+ samples)]
        best = best_all[:, :n_pts]
        vote = best_all if cfg.variant_vote == "object" else best
        scores = {n: float(vote[i].mean()) for i, n in enumerate(names)}
        win = pick_variant(scores)
        vi = names.index(win)
        report = best_all if cfg.similarity_of == "object" else best
        similarity = float(report[vi].mean())
        sims, flat = sims[:, :n_pts], flat[:, :n_pts]
        sdesc = sdesc[:, :n_pts]

        wout = np.empty((n_pts, 2), np.float64)
        r = st if cfg.refine and st > 1 else 0
        window = np.stack(np.meshgrid(np.arange(-r, r + 1), np.arange(-r, r + 1)), axis=-1).reshape(-1, 2)
        for j in range(n_pts):
            k = int(np.argmax(flat[vi, j]))
            yy, xx = divmod(k, g)
            if r:
                # Full-resolution search in the (2 st + 1)^2 working px around the coarse peak.
                cand = (np.array([xx * st, yy * st]) + window).astype(np.float32)
                inside = np.all((cand >= 0) & (cand <= s - 1), axis=1)
                inside &= tp.valid[cand[:, 1].astype(int).clip(0, s - 1), cand[:, 0].astype(int).clip(0, s - 1)]
                d = self._assemble([_daisy_sparse(t_app, 0, cfg.appearance, cand),
                                    _daisy_sparse(t_shp, 0, cfg.shape, cand)] + t_frame.at(cand))
                m = np.where(inside, d @ sdesc[vi, j], -np.inf).reshape(2 * r + 1, 2 * r + 1)
                base = (xx * st - r, yy * st - r)
            else:
                m, base = sims[vi, j], (0, 0)
            ly, lx = divmod(int(np.argmax(m)), m.shape[1])
            dx = dy = 0.0
            if cfg.subpixel:
                def at(y, x, _m=m):
                    ok = 0 <= y < _m.shape[0] and 0 <= x < _m.shape[1] and np.isfinite(_m[y, x])
                    return _m[y, x] if ok else None
                dx = _parabola(at(ly, lx - 1), m[ly, lx], at(ly, lx + 1))
                dy = _parabola(at(ly - 1, lx), m[ly, lx], at(ly + 1, lx))
            step = 1 if r or st == 1 else st
            wout[j] = (base[0] + (lx + dx) * step, base[1] + (ly + dy) * step)
        out = tp.to_orig(wout)
        out[:, 0] = np.clip(out[:, 0], 0, tp.orig_size[0] - 1)
        out[:, 1] = np.clip(out[:, 1], 0, tp.orig_size[1] - 1)

        maps = None
        if return_maps:
            w0, h0 = tp.orig_size
            maps = np.stack(
                [cv2.warpAffine(np.ascontiguousarray(sims[vi, j]), tp.affine / st, (w0, h0),
                                flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP, borderMode=cv2.BORDER_REPLICATE)
                 for j in range(n_pts)]
            ).astype(np.float32)
        return CorrespondenceResult(
            target_points=out,
            similarity=similarity,
            maps=maps,
            variant=win,
            variant_scores=scores,
            point_similarities=best[vi].astype(np.float32),
            backend_id=self.id,
        )


def _object_samples(mask: np.ndarray, n: int) -> np.ndarray:
    """About ``n`` working-frame points on a regular grid over the object (mask > 0.5)."""
    ys, xs = np.nonzero(mask > 0.5)
    if len(xs) == 0 or n <= 0:
        return np.zeros((0, 2), np.float32)
    step = max(1, int(np.sqrt(len(xs) / n)))
    keep = (ys % step == 0) & (xs % step == 0)
    xy = np.stack([xs[keep], ys[keep]], axis=1).astype(np.float32)
    if len(xy) > n:
        xy = xy[np.linspace(0, len(xy) - 1, n).astype(int)]
    return xy


def _parabola(left, centre, right) -> float:
    """Offset in [-0.5, 0.5] of the vertex of the parabola through three samples."""
    if left is None or right is None:
        return 0.0
    den = float(left) - 2.0 * float(centre) + float(right)
    if den >= -1e-12:
        return 0.0
    return float(np.clip(0.5 * (float(left) - float(right)) / den, -0.5, 0.5))
