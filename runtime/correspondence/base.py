"""What every correspondence backend shares: the result type, input checks, the
variant vote and the heat-map picture."""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass, field

import numpy as np

from abc_memory.errors import InputError


@dataclass(frozen=True)
class CorrespondenceResult:
    """Points mapped onto the target.

    Unpacks as ``target_points, similarity, maps = result`` (a 3-tuple, as the
    interface promises); ``variant`` names the winning rotation/flip of the
    source and ``variant_scores`` holds every variant's similarity.
    """

    target_points: np.ndarray  # float32 [N, 2], (x, y) px in the target
    similarity: float  # mean over the N points of the best cosine similarity
    maps: np.ndarray | None  # float32 [N, Ht, Wt] or None
    variant: str = "rot0"
    variant_scores: dict[str, float] = field(default_factory=dict)
    point_similarities: np.ndarray | None = None  # float32 [N]
    backend_id: str = ""

    def __iter__(self) -> Iterator:
        return iter((self.target_points, self.similarity, self.maps))

    def __len__(self) -> int:
        return 3

    def __getitem__(self, i: int):
        return (self.target_points, self.similarity, self.maps)[i]


def check_image(rgb, what: str) -> np.ndarray:
    """An RGB uint8 ``[H, W, 3]`` array, or an :class:`InputError` saying why not."""
    if not isinstance(rgb, np.ndarray):
        raise InputError(f"{what}: expected an RGB numpy array, got {type(rgb).__name__}")
    if rgb.ndim != 3 or rgb.shape[2] != 3:
        raise InputError(f"{what}: expected an RGB image of shape [H, W, 3], got shape {tuple(rgb.shape)}")
    if rgb.dtype != np.uint8:
        raise InputError(f"{what}: expected dtype uint8, got {rgb.dtype}")
    if rgb.shape[0] < 4 or rgb.shape[1] < 4:
        raise InputError(f"{what}: image of {rgb.shape[1]}x{rgb.shape[0]} px is too small (at least 4x4)")
    return np.ascontiguousarray(rgb)


def check_points(points, rgb: np.ndarray, what: str) -> np.ndarray:
    """``[N, 2]`` float32 (x, y) points inside ``rgb``, or an :class:`InputError`."""
    try:
        p = np.asarray(points, dtype=np.float32)
    except (TypeError, ValueError) as exc:
        raise InputError(f"{what}: points are not numbers ({exc})") from None
    if p.ndim == 1 and p.shape == (2,):
        p = p[None]
    if p.ndim != 2 or p.shape[1] != 2 or p.shape[0] < 1:
        raise InputError(f"{what}: expected points of shape [N, 2] with N >= 1, got shape {tuple(p.shape)}")
    if not np.all(np.isfinite(p)):
        raise InputError(f"{what}: points contain NaN or infinity")
    h, w = rgb.shape[:2]
    bad = (p[:, 0] < -0.5) | (p[:, 0] > w - 0.5) | (p[:, 1] < -0.5) | (p[:, 1] > h - 0.5)
    if np.any(bad):
        raise InputError(
            f"{what}: point(s) {p[bad].tolist()} lie outside the {w}x{h} px image"
        )
    # Sub-pixel points on the outer half-pixel are clamped to the pixel centres.
    p[:, 0] = np.clip(p[:, 0], 0, w - 1)
    p[:, 1] = np.clip(p[:, 1], 0, h - 1)
    return p


def pick_variant(scores: dict[str, float]) -> str:
    """The best-scoring variant; ties go to the earliest (``rot0`` first), so the
    vote is deterministic."""
    best_name, best = None, -np.inf
    for name, s in scores.items():
        if s > best + 1e-9:
            best_name, best = name, s
    return best_name


def similarity_heatmap(maps, image: np.ndarray | None = None, alpha: float = 0.5,
                       points=None) -> np.ndarray:
    """A colour picture (RGB uint8 ``[H, W, 3]``) of similarity maps.

    ``maps`` is ``[N, H, W]`` (averaged over the N points) or ``[H, W]``; values
    are scaled from their own min to max and coloured with the JET colour map
    (blue low, red high). With ``image`` (RGB, same H, W) the heat map is blended
    over it; ``points`` (``[M, 2]``) are drawn as white-ringed dots.
    """
    import cv2

    m = np.asarray(maps, dtype=np.float32)
    if m.ndim == 3:
        m = m.mean(axis=0)
    if m.ndim != 2 or m.size == 0:
        raise InputError(f"similarity_heatmap: expected maps of shape [N, H, W] or [H, W], got {np.shape(maps)}")
    lo, hi = float(np.nanmin(m)), float(np.nanmax(m))
    norm = np.zeros_like(m) if hi - lo < 1e-12 else (m - lo) / (hi - lo)
    grey = np.clip(np.nan_to_num(norm) * 255.0 + 0.5, 0, 255).astype(np.uint8)
    colour = cv2.cvtColor(cv2.applyColorMap(grey, cv2.COLORMAP_JET), cv2.COLOR_BGR2RGB)
    if image is not None:
        img = check_image(image, "similarity_heatmap image")
        if img.shape[:2] != colour.shape[:2]:
            raise InputError(
                f"similarity_heatmap: image is {img.shape[1]}x{img.shape[0]} px but maps are "
                f"{colour.shape[1]}x{colour.shape[0]} px"
            )
        colour = cv2.addWeighted(colour, float(alpha), img, 1.0 - float(alpha), 0.0)
    if points is not None:
        r = max(2, round(min(colour.shape[:2]) / 40))
        for x, y in np.asarray(points, dtype=np.float32).reshape(-1, 2):
            c = (round(float(x)), round(float(y)))
            cv2.circle(colour, c, r + 1, (255, 255, 255), -1, lineType=cv2.LINE_AA)
            cv2.circle(colour, c, r, (0, 0, 0), -1, lineType=cv2.LINE_AA)
    return colour
