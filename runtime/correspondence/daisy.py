"""DAISY-style dense descriptors (Tola et al. 2010) on a crop and its silhouette, and their 8 variants."""

from __future__ import annotations

import numpy as np

from .default_config import DaisyConfig
from .variants import transform_image


def daisy_offsets(dc: DaisyConfig) -> tuple[list[tuple[int, int, int]], list[float]]:
    """(dx, dy, layer) per histogram and the Gaussian sigma of each layer."""
    offs = [(0, 0, 0)]
    for q in range(1, dc.rings + 1):
        r = dc.radius * q / dc.rings
        for j in range(dc.ring_points):
            a = 2 * np.pi * j / dc.ring_points
            offs.append((round(r * np.cos(a)), round(r * np.sin(a)), q))
    sig = [dc.radius / (2 * dc.rings)] + [dc.radius * q / (2 * dc.rings) for q in range(1, dc.rings + 1)]
    return offs, sig


def daisy_layers(images: np.ndarray, dc: DaisyConfig, pre_blur: float) -> list[np.ndarray]:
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
    _, sigmas = daisy_offsets(dc)
    return [gauss(g, sg) for sg in sigmas]


def gauss(x: np.ndarray, sigma: float, passes: int = 3) -> np.ndarray:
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


def orientation_perm(name: str, h: int) -> np.ndarray:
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


def variant_layers(layers: list[np.ndarray], name: str, h: int) -> list[np.ndarray]:
    """Orientation layers of variant ``name`` built from the original's (reference
    form of what :func:`daisy_sparse` does implicitly; the tests compare it with
    extracting the variant image directly)."""
    src = orientation_perm(name, h)
    return [transform_image(L[..., src], name) for L in layers]


def normalise_hist(x: np.ndarray, h: int) -> np.ndarray:
    shp = x.shape
    x = x.reshape(*shp[:-1], -1, h)
    x = x / (np.sqrt(np.einsum("...i,...i->...", x, x))[..., None] + 1e-6)
    return x.reshape(shp)


def daisy_dense(layers: list[np.ndarray], index: int, dc: DaisyConfig, stride: int = 1) -> np.ndarray:
    """DAISY at every ``stride``-th pixel of image ``index``: ``[S/stride, S/stride, (1+R*T)*H]``.
    Histograms are normalised per layer pixel, then shifted into place."""
    import cv2

    offs, _ = daisy_offsets(dc)
    h = dc.orientations
    s = layers[0].shape[0]
    pad = max(max(abs(dx), abs(dy)) for dx, dy, _ in offs)
    padded = [
        cv2.copyMakeBorder(
            normalise_hist(np.ascontiguousarray(L[..., index * h:(index + 1) * h]), h),
            pad, pad, pad, pad, cv2.BORDER_REPLICATE,
        ).reshape(s + 2 * pad, s + 2 * pad, h)
        for L in layers
    ]
    g = len(range(0, s, stride))
    out = np.empty((g, g, len(offs) * h), np.float32)
    for i, (dx, dy, q) in enumerate(offs):
        out[..., i * h:(i + 1) * h] = padded[q][pad + dy:pad + dy + s:stride, pad + dx:pad + dx + s:stride]
    return out


def bilinear(img: np.ndarray, x: np.ndarray, y: np.ndarray) -> np.ndarray:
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


def daisy_sparse(layers: list[np.ndarray], index: int, dc: DaisyConfig, xy: np.ndarray,
                  variant: str = "rot0") -> np.ndarray:
    """DAISY of variant ``variant`` of image ``index`` at float points ``xy``
    [N, 2] given in the variant's frame: ``[N, (1+R*T)*H]``.

    The variant image is never built: each sample point (point + ring offset, in
    the variant's frame) is mapped back to the original frame and its histogram
    read there with the orientation channels permuted (:func:`orientation_perm`);
    bilinear sampling commutes with the grid's symmetries, so this equals
    extracting DAISY from the rotated/flipped image.
    """
    from .variants import inverse_points

    offs, _ = daisy_offsets(dc)
    h = dc.orientations
    s = layers[0].shape[0]
    perm = orientation_perm(variant, h)
    n = len(xy)
    out = np.empty((n, len(offs), h), np.float32)
    for q in range(len(layers)):
        sel = [i for i, o in enumerate(offs) if o[2] == q]
        d = np.asarray([offs[i][:2] for i in sel], np.float32)  # [K, 2]
        pv = (xy[:, None, :] + d[None]).reshape(-1, 2)
        po = inverse_points(pv, (s, s), variant) if variant != "rot0" else pv
        vals = bilinear(layers[q][..., index * h:(index + 1) * h], po[:, 0], po[:, 1])
        out[:, sel] = vals[:, perm].reshape(n, len(sel), h)
    return normalise_hist(out.reshape(n, -1), h)


def unit(x: np.ndarray) -> np.ndarray:
    return x / (np.sqrt(np.einsum("...i,...i->...", x, x))[..., None] + 1e-8)


def direction(uv: np.ndarray, name: str) -> np.ndarray:
    """A direction (or object-normalised offset) expressed in variant ``name``."""
    from .variants import parse_variant

    flip, k = parse_variant(name)
    out = uv.copy()
    if flip:
        out[..., 0] = -out[..., 0]
    for _ in range(k):
        out = np.stack([out[..., 1], -out[..., 0]], axis=-1)
    return out
