"""The paper's affordance metrics (Robo-ABC, Sec. 4.1.2) as pure functions.

All three score ONE output point against ONE ground-truth heat map (a 2-D array,
AGD20K stores them as 0-255 grayscale PNGs):

* **SR** (:func:`success`): 1 if the point lies inside the ground-truth mask
  ``heat > thr`` (``thr = 122`` in the paper), else 0. The success rate is the
  mean over points.
* **NSS**, the paper's variant (:func:`nss`): ``heat[point] / heat.max()``. It is
  not the saliency literature's z-scored NSS; it lies in [0, 1].
* **DTM** (:func:`dtm`): 0 inside the mask, otherwise the Euclidean distance from
  the point to the nearest contour pixel of the mask, divided by the image
  diagonal ``sqrt(W^2 + H^2)``. Lower is better; it lies in [0, 1].

Precise conventions, shared by the three functions:

* **Sub-pixel points are rounded to the nearest pixel**, half up:
  ``col = floor(x + 0.5)``, ``row = floor(y + 0.5)`` (pixel centres sit at
  integer coordinates, so pixel ``(c, r)`` covers ``[c - 0.5, c + 0.5)``). All
  three metrics, including DTM's distance, use that pixel.
* A point whose pixel falls outside the heat map, or that is not finite, raises
  :class:`PointOutsideImageError` (a :class:`~abc_memory.errors.UserError`):
  it is a bug in whatever produced the point, never a silent zero.
* **Distance to the mask contour**: the contours of the thresholded mask are
  found with ``cv2.findContours(mask, cv2.RETR_LIST, cv2.CHAIN_APPROX_NONE)``, so
  every boundary pixel of every contour (outer boundaries and hole boundaries,
  all components) is a candidate; the distance is the smallest Euclidean
  distance from the point's pixel to any of them.
* **Empty mask at the threshold** (no pixel above ``thr``): SR is 0; NSS follows
  its formula (and is 0 when the heat map's maximum is 0); DTM is undefined and
  reported as **1.0**, the metric's maximum (worst) value.
"""

from __future__ import annotations

import math

import numpy as np

from abc_memory.errors import UserError

#: The paper's ground-truth threshold: heat-map values above it form the mask.
GT_THRESHOLD = 122

#: DTM reported when the mask is empty at the threshold (the distance is undefined).
DTM_EMPTY_MASK = 1.0


class PointOutsideImageError(UserError, ValueError):
    """A point to score lies outside the heat map it is scored against (or is not finite)."""


def _heat(heat) -> np.ndarray:
    h = np.asarray(heat)
    if h.ndim == 3 and h.shape[2] in (1, 3, 4):  # a grayscale PNG read as RGB(A): take one channel
        h = h[..., 0]
    if h.ndim != 2 or h.size == 0:
        raise UserError(f"a heat map must be a non-empty 2-D array, got shape {h.shape}")
    return h


def pixel_of(point, shape: tuple[int, ...]) -> tuple[int, int]:
    """(col, row) of the pixel nearest to ``point = (x, y)``, half up; error if outside ``shape``."""
    try:
        x, y = (float(v) for v in np.asarray(point, dtype=np.float64).reshape(2))
    except (TypeError, ValueError) as exc:
        raise PointOutsideImageError(f"a point must be (x, y), got {point!r}") from exc
    if not (math.isfinite(x) and math.isfinite(y)):
        raise PointOutsideImageError(f"point ({x}, {y}) is not finite")
    col, row = math.floor(x + 0.5), math.floor(y + 0.5)
    h, w = shape[0], shape[1]
    if not (0 <= col < w and 0 <= row < h):
        raise PointOutsideImageError(
            f"point ({x:.2f}, {y:.2f}) lies outside the {w}x{h} heat map (nearest pixel col={col}, row={row})"
        )
    return col, row


def gt_mask(heat, thr: float = GT_THRESHOLD) -> np.ndarray:
    """The ground-truth mask: ``heat > thr`` (strictly greater, as the paper writes)."""
    return _heat(heat) > thr


def success(point, heat, thr: float = GT_THRESHOLD) -> float:
    """1.0 if the point's pixel is inside ``heat > thr``, else 0.0 (empty mask: 0.0)."""
    h = _heat(heat)
    col, row = pixel_of(point, h.shape)
    return 1.0 if h[row, col] > thr else 0.0


def nss(point, heat) -> float:
    """The paper's NSS: heat at the point's pixel divided by the heat map's maximum (max 0 -> 0.0)."""
    h = _heat(heat).astype(np.float64)
    col, row = pixel_of(point, h.shape)
    peak = float(h.max())
    if peak <= 0:
        return 0.0
    return float(h[row, col]) / peak


def contour_pixels(mask: np.ndarray) -> np.ndarray:
    """Every contour pixel (x, y) of every contour of a boolean mask, [M, 2] int (M = 0 if empty)."""
    import cv2

    m = np.ascontiguousarray(mask, dtype=np.uint8)
    found = cv2.findContours(m, cv2.RETR_LIST, cv2.CHAIN_APPROX_NONE)
    contours = found[-2]  # OpenCV 3 returns (image, contours, hierarchy), 4 returns (contours, hierarchy)
    if not contours:
        return np.zeros((0, 2), dtype=np.int64)
    return np.concatenate([c.reshape(-1, 2) for c in contours], axis=0).astype(np.int64)


def dtm(point, heat, thr: float = GT_THRESHOLD) -> float:
    """Distance to mask: 0 inside ``heat > thr``, else distance to the nearest contour pixel / diagonal.

    An empty mask (nothing above ``thr``) has no contour: DTM is reported as 1.0.
    """
    h = _heat(heat)
    col, row = pixel_of(point, h.shape)
    mask = h > thr
    if mask[row, col]:
        return 0.0
    pts = contour_pixels(mask)
    if len(pts) == 0:
        return DTM_EMPTY_MASK
    d = np.sqrt(((pts - np.array([col, row])) ** 2).sum(axis=1)).min()
    return float(d / math.hypot(h.shape[1], h.shape[0]))


def score_point(point, heat, thr: float = GT_THRESHOLD) -> dict[str, float]:
    """All three metrics of one point: ``{"sr", "nss", "dtm"}``."""
    return {"sr": success(point, heat, thr), "nss": nss(point, heat), "dtm": dtm(point, heat, thr)}


def sr_curve(points, heats, thresholds) -> np.ndarray:
    """SR as a function of the ground-truth threshold: mean over (point, heat) pairs of ``heat[pt] > t``."""
    values = []
    for point, heat in zip(points, heats, strict=True):
        h = _heat(heat)
        col, row = pixel_of(point, h.shape)
        values.append(float(h[row, col]))
    v = np.asarray(values, dtype=np.float64)
    t = np.asarray(list(thresholds), dtype=np.float64)
    if len(v) == 0:
        return np.zeros(len(t))
    return (v[None, :] > t[:, None]).mean(axis=1)
