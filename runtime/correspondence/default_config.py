"""Parameters of the weight-free correspondence backend (:mod:`runtime.correspondence.default`)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import ClassVar

from .variants import VARIANT_NAMES

BACKEND_VERSION = "v3"  # v2: object-level variant vote and similarity by default; v3: the paper's (points) again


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
                                       "canonical_orientation": "false: no canonical turn",
                                       "variant_vote": "points: the source points' mean best-match similarity",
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
    variant_vote: str = "points"
    vote_samples: int = 48
    # What ``similarity`` reports, and so how the query ranks its k memories: "points" (the paper)
    # or "object" (as the vote above: how well the whole memory object matches the target).
    # "points" for both: on benchmarks/affordance.py's tuning seed 0 the paper's rule scored SR 0.463
    # against 0.438 for "object" (seen 0.578 / 0.511, unseen 0.314 / 0.343), with the memory of this
    # round's extraction defaults; the benchmark reports the other vote in the same run. With the
    # benchmark's later 6-clip memory, "object" against "points" in overall SR: -0.04 (seed 0), +0.01
    # (seed 3), -0.03 (seed 4).
    similarity_of: str = "points"
    # Memory for the sources' descriptors (the 8 variants at the source points, and the object grid when
    # it votes), kept per source crop and points: they do not depend on the target, and a query maps the
    # same few memories again and again. Least recently used first out; 0 turns it off. Not part of the
    # method: it changes no answer, so it is left out of ``tag`` (and of equality and repr).
    source_cache_mb: float = field(default=256.0, compare=False, repr=False)

    def __post_init__(self):
        if self.work_size < 16:
            raise ValueError(f"DefaultConfig.work_size must be at least 16 px, got {self.work_size}")
        if self.target_stride < 1:
            raise ValueError(f"DefaultConfig.target_stride must be at least 1, got {self.target_stride}")
        if not self.source_cache_mb >= 0:
            raise ValueError(f"DefaultConfig.source_cache_mb must be >= 0, got {self.source_cache_mb!r}")
        for name in ("variant_vote", "similarity_of"):
            if getattr(self, name) not in ("points", "object"):
                raise ValueError(f"DefaultConfig.{name} must be 'points' or 'object', got {getattr(self, name)!r}")

    @property
    def tag(self) -> str:
        """``default-daisy-v3``, plus a hash of the parameters when they are not the defaults (the cache size
        is not one: it changes no answer)."""
        import hashlib

        base = f"default-daisy-{BACKEND_VERSION}"
        if self == DefaultConfig():
            return base
        return base + "+" + hashlib.sha256(repr(self).encode()).hexdigest()[:8]
