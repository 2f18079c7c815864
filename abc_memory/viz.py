"""Pictures people would rather look at than read: contact points on crops, contact sheets.

All helpers take and return RGB ``uint8`` arrays (points are ``(x, y)`` pixels of
the image given) and draw with OpenCV, so they are fast and need no display.
Other parts (correspondence, query) reuse :func:`draw_points` and
:func:`contact_sheet`.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import cv2
import numpy as np

from abc_memory.errors import UserError

POINT_RGB = (255, 40, 40)
MEAN_RGB = (40, 255, 40)
TEXT_RGB = (255, 255, 255)


def fit(rgb: np.ndarray, size: int) -> tuple[np.ndarray, float]:
    """Scale so the longer side is ``size`` px (nearest-neighbour when enlarging: pixels stay visible)."""
    h, w = rgb.shape[:2]
    s = size / max(h, w, 1)
    interp = cv2.INTER_NEAREST if s > 1 else cv2.INTER_AREA
    out = cv2.resize(rgb, (max(1, round(w * s)), max(1, round(h * s))), interpolation=interp)
    return out, s


def draw_points(
    rgb: np.ndarray,
    points: np.ndarray | Sequence | None,
    mean: Sequence[float] | None = None,
    *,
    size: int | None = 256,
    color: tuple[int, int, int] = POINT_RGB,
    mean_color: tuple[int, int, int] = MEAN_RGB,
    radius: int = 2,
) -> np.ndarray:
    """The image (scaled to ``size``) with ``points`` as dots and ``mean`` as a cross."""
    img = np.ascontiguousarray(rgb[..., :3] if rgb.ndim == 3 else np.stack([rgb] * 3, -1), dtype=np.uint8)
    s = 1.0
    if size:
        img, s = fit(img, size)
    img = img.copy()
    if mean is not None:
        c = (int(round(mean[0] * s)), int(round(mean[1] * s)))
        for col, t in (((0, 0, 0), 3), (mean_color, 1)):
            cv2.drawMarker(img, c, col, cv2.MARKER_CROSS, 6 * radius + 6, t, cv2.LINE_AA)
    if points is not None:
        for x, y in np.asarray(points, np.float64).reshape(-1, 2):
            c = (int(round(x * s)), int(round(y * s)))
            cv2.circle(img, c, radius + 1, (0, 0, 0), -1, cv2.LINE_AA)
            cv2.circle(img, c, radius, color, -1, cv2.LINE_AA)
    return img


def label(rgb: np.ndarray, lines: Sequence[str], *, scale: float = 0.4) -> np.ndarray:
    """The image with a dark band of text lines under it."""
    lh = int(18 * scale / 0.4)
    band = np.zeros((lh * len(lines) + 4, rgb.shape[1], 3), np.uint8)
    for i, line in enumerate(lines):
        cv2.putText(band, str(line), (3, lh * (i + 1) - 4), cv2.FONT_HERSHEY_SIMPLEX, scale, TEXT_RGB, 1,
                    cv2.LINE_AA)
    return np.concatenate([rgb, band], axis=0)


def contact_sheet(
    tiles: Sequence[np.ndarray], *, cols: int = 6, pad: int = 4, background: int = 32, title: str | None = None
) -> np.ndarray:
    """Tiles laid out in a grid (each cell the size of the largest tile), optional title on top."""
    if not tiles:
        raise ValueError("contact_sheet needs at least one tile")
    cols = max(1, min(cols, len(tiles)))
    rows = (len(tiles) + cols - 1) // cols
    ch = max(t.shape[0] for t in tiles)
    cw = max(t.shape[1] for t in tiles)
    top = 26 if title else 0
    sheet = np.full((top + rows * (ch + pad) + pad, cols * (cw + pad) + pad, 3), background, np.uint8)
    for i, t in enumerate(tiles):
        r, c = divmod(i, cols)
        y, x = top + pad + r * (ch + pad), pad + c * (cw + pad)
        sheet[y : y + t.shape[0], x : x + t.shape[1]] = t[..., :3]
    if title:
        cv2.putText(sheet, title, (pad + 2, 18), cv2.FONT_HERSHEY_SIMPLEX, 0.55, TEXT_RGB, 1, cv2.LINE_AA)
    return sheet


def record_tile(record: dict, crop_rgb: np.ndarray, *, size: int = 200) -> np.ndarray:
    """One memory record drawn: its crop, the 5 contact points, their mean, category and id."""
    img = draw_points(crop_rgb, record.get("contact_points"), record.get("contact_mean"), size=size)
    frame_info = f"F_j {record.get('frame_contact')}  F_c {record.get('frame_clear')}  {record.get('hand_side', '')}"
    return label(img, [f"{record.get('category', '')}  {str(record.get('id', ''))[:12]}", frame_info])


def save_png(path: str | Path, rgb: np.ndarray) -> Path:
    """Write an RGB image as PNG (parent folders created); UserError naming the path on failure."""
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    ok = cv2.imwrite(str(p), np.ascontiguousarray(rgb[..., ::-1]))
    if not ok:
        raise UserError(f"{p}: could not write the image (is the extension .png?)")
    return p
