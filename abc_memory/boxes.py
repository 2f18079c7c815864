"""Box geometry, in one place: boxes are ``(x1, y1, x2, y2)`` floats in pixels (x2, y2 exclusive)."""

from __future__ import annotations

Box = tuple[float, float, float, float]


def area(b: Box) -> float:
    return max(0.0, b[2] - b[0]) * max(0.0, b[3] - b[1])


def intersect(a: Box, b: Box) -> Box | None:
    """The overlap of two boxes, or None when they do not overlap."""
    x1, y1, x2, y2 = max(a[0], b[0]), max(a[1], b[1]), min(a[2], b[2]), min(a[3], b[3])
    if x2 <= x1 or y2 <= y1:
        return None
    return (x1, y1, x2, y2)


def iou(a: Box, b: Box) -> float:
    """Intersection over union (0 for boxes that do not overlap or have no area)."""
    inter = intersect(a, b)
    if inter is None:
        return 0.0
    i = area(inter)
    union = area(a) + area(b) - i
    return i / union if union > 0 else 0.0
