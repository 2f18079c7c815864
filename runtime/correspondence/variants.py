"""The 8 rotation/flip variants of a source crop (Robo-ABC Sec. 3.3).

A memory crop and a target object rarely share an orientation (a mug's handle on
the left, a cup's on the right, a knife lying vs. standing), so the source is
tried in all 8 orientations of the dihedral group of the square: rotations by
0/90/180/270 degrees, each with and without a horizontal flip. The variant with
the highest correspondence similarity wins.

Points are ``(x, y)`` in pixels with pixel centres at integer coordinates, so a
horizontal flip maps ``x`` to ``W - 1 - x`` and a 90-degree counter-clockwise
rotation (``np.rot90``) maps ``(x, y)`` to ``(y, W - 1 - x)``. A variant is the
flip (if any) applied first, then the rotation.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

import numpy as np

#: Variant names in evaluation order; ``rot0`` is the identity.
VARIANT_NAMES: tuple[str, ...] = (
    "rot0", "rot90", "rot180", "rot270",
    "flip_rot0", "flip_rot90", "flip_rot180", "flip_rot270",
)


class Variant(NamedTuple):
    """One orientation of the source: its image, its points and the way back."""

    name: str
    rgb: np.ndarray
    points: np.ndarray
    inverse_fn: Callable[[np.ndarray], np.ndarray]


def parse_variant(name: str) -> tuple[bool, int]:
    """(flipped, quarter turns) of a variant name such as ``flip_rot90``."""
    if name not in VARIANT_NAMES:
        raise ValueError(f"unknown variant {name!r}; expected one of {', '.join(VARIANT_NAMES)}")
    flip = name.startswith("flip_")
    k = int(name.rsplit("rot", 1)[1]) // 90
    return flip, k


def _rot90_points(points: np.ndarray, width: int) -> np.ndarray:
    """Counter-clockwise quarter turn of points in an image ``width`` px wide."""
    return np.stack([points[:, 1], (width - 1) - points[:, 0]], axis=1)


def transform_image(rgb: np.ndarray, name: str) -> np.ndarray:
    """The image of variant ``name`` (contiguous copy)."""
    flip, k = parse_variant(name)
    out = rgb[:, ::-1] if flip else rgb
    return np.ascontiguousarray(np.rot90(out, k))


def transform_points(points: np.ndarray, shape: tuple[int, ...], name: str) -> np.ndarray:
    """Points of an image of ``shape`` (H, W, ...) expressed in variant ``name``."""
    flip, k = parse_variant(name)
    h, w = int(shape[0]), int(shape[1])
    p = np.asarray(points, dtype=np.float64).reshape(-1, 2).copy()
    if flip:
        p[:, 0] = (w - 1) - p[:, 0]
    for _ in range(k):
        p = _rot90_points(p, w)
        h, w = w, h
    return p.astype(np.float32)


def inverse_points(points: np.ndarray, shape: tuple[int, ...], name: str) -> np.ndarray:
    """Points given in variant ``name`` of an image of ``shape`` back in the original image."""
    flip, k = parse_variant(name)
    h, w = int(shape[0]), int(shape[1])
    # Sizes of the image after each rotation step, to undo them in reverse.
    sizes = []
    for _ in range(k):
        sizes.append(w)
        h, w = w, h
    p = np.asarray(points, dtype=np.float64).reshape(-1, 2).copy()
    for width_before in reversed(sizes):
        # Undo (x, y) -> (y, W - 1 - x): x = W - 1 - y', y = x'.
        p = np.stack([(width_before - 1) - p[:, 1], p[:, 0]], axis=1)
    if flip:
        p[:, 0] = (int(shape[1]) - 1) - p[:, 0]
    return p.astype(np.float32)


def make_variants(rgb: np.ndarray, points: np.ndarray) -> list[Variant]:
    """All 8 variants of ``rgb`` with ``points`` carried along.

    Returns ``[(name, rgb, points, inverse_fn), ...]`` in :data:`VARIANT_NAMES`
    order; ``inverse_fn(pts)`` maps points in the variant image back to ``rgb``.
    """
    shape = tuple(rgb.shape)
    out = []
    for name in VARIANT_NAMES:
        out.append(
            Variant(
                name=name,
                rgb=transform_image(rgb, name),
                points=transform_points(points, shape, name),
                inverse_fn=lambda pts, _n=name: inverse_points(pts, shape, _n),
            )
        )
    return out
