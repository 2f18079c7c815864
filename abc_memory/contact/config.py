"""Every parameter of memory building (Robo-ABC Sec. 3.1 and appendix "Selection of Affordance Buffer").

The paper gives two numbers: 5 points sampled within 4 px of the mean of the
mapped contact points. Everything else (window size, gates, thresholds) it leaves
open; each such field says so in its comment and carries the value we measured to
work on the synthetic benchmark (``benchmarks/extraction.py``).
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import asdict, dataclass, field
from typing import ClassVar

CROP_FORMATS = ("png", "jpeg")
FEATURES = ("orb", "sift")
SKIN_FALLBACKS = ("dilate_then_centre", "dilate_then_reject", "reject")


@dataclass(frozen=True)
class EventConfig:
    """Contact events: runs of frames where one hand touches one object."""

    #: defaults that are the paper's (field -> what the paper says); see abc_memory.config.describe
    PAPER: ClassVar[dict[str, str]] = {"contact_states": "hand-object contact of either kind (Sec. 3.1)"}

    # Contact states that count (Shan et al. 2020); the paper uses hand-object contact of either kind.
    contact_states: tuple[str, ...] = ("portable_object", "stationary_object")
    # Detections below these scores are ignored (paper: not given; Shan et al. use 0.5 / 0.5).
    min_hand_score: float = 0.5
    min_object_score: float = 0.5
    # Runs shorter than this are flicker, not contact (paper: not given).
    min_run_frames: int = 3
    # Gaps of at most this many frames inside a run are bridged (paper: not given).
    max_gap_frames: int = 2


@dataclass(frozen=True)
class SkinConfig:
    """Skin segmentation inside hand box ∩ object box, after Saxen and Al-Hamadi 2014.

    A Bayes classifier on a 2-D chroma histogram (YCrCb's Cr, Cb): skin likelihood
    from hand-box pixels that pass an explicit skin rule, non-skin likelihood from
    object-box pixels outside the hand box. Ranges are the Chai and Ngan 1999 rule.
    """

    PAPER: ClassVar[dict[str, str]] = {"fingertip_quantile": "0: every skin pixel (the switch is not in the paper)"}

    #: defaults that are not the paper's (field -> the paper's rule)
    DIFFERS: ClassVar[dict[str, str]] = {"amodal_object_box": "false: the object box of F_j as detected",
                                         "occlusion_gate": "false: skin colour alone"}
    #: the paper's value of each ``DIFFERS`` field (``abc_memory.config.paper_config``)
    PAPER_VALUE: ClassVar[dict[str, object]] = {"amodal_object_box": False, "occlusion_gate": False}

    cr_range: tuple[int, int] = (133, 173)
    cb_range: tuple[int, int] = (77, 127)
    min_luma: int = 40
    histogram_bins: int = 32
    # Posterior P(skin | colour) above which a pixel is skin.
    posterior_threshold: float = 0.5
    # Fewest training pixels for a learned histogram; below it the explicit rule alone decides.
    min_training_pixels: int = 30
    # Fewest skin pixels in the contact region before the fallbacks start.
    min_skin_pixels: int = 8
    # Number of contact points m sampled from the skin pixels (paper: not given).
    n_contact_points: int = 400
    # No (or too few) skin pixels: grow the region by this many px, then centre or reject.
    fallback: str = "dilate_then_centre"
    dilate_px: int = 6
    # Not in the paper: grow the F_j object box by the F_c box mapped back through the homography,
    # because boxes of the visible object miss the part the hand covers (see homography.amodal_box).
    amodal_object_box: bool = True
    # Not in the paper: keep only the skin pixels at the fingertip end of the contact region, those
    # whose position along the wrist -> fingertip direction is at or beyond this quantile (0 = keep
    # all, the paper). Palm and wrist lie over large objects without touching them and pull the
    # mean off the part (see skin.fingertip_pixels).
    fingertip_quantile: float = 0.0
    # ... only when at least this share of the hand box lies inside the object box (objects larger
    # than the hand); around smaller objects the object box already cuts the hand down.
    fingertip_min_hand_inside: float = 0.8
    # The wrist side is the hand-box edge with the forearm's skin just outside it (a strip this many
    # px wide); False, or no such edge: the frame border / the hand -> object direction below.
    wrist_from_skin: bool = True
    wrist_strip_px: int = 2
    # A hand-box edge this close to the frame border is where the arm enters (the wrist side).
    wrist_border_px: float = 2.0
    # Weight of the hand -> object direction against the away-from-border direction (0..1).
    finger_direction_mix: float = 0.5
    # Not in the paper: skin pixels count only where F_j differs from the clear frame F_c brought onto
    # F_j by the chain's homography (the hand is what covers the object at F_j; a skin-coloured object,
    # table or print looks in F_j as it looked in F_c). Differences: max over channels (0-255) after a
    # Gaussian blur of ``occlusion_blur_px``, beyond F_c's range over a ``occlusion_tolerance_px`` window
    # (the homography is good to a pixel or two; points above the table plane shift a little), with
    # F_c brought to F_j's exposure; grown by ``occlusion_grow_px``. When the gate keeps fewer than
    # ``occlusion_min_share`` of the skin pixels (or fewer than min_skin_pixels), it is not applied.
    # False: the paper's rule (skin colour alone).
    occlusion_gate: bool = True
    occlusion_threshold: int = 20
    occlusion_blur_px: int = 5
    occlusion_tolerance_px: int = 5
    occlusion_grow_px: int = 1
    occlusion_min_share: float = 0.2
    # F_c's exposure is matched to F_j's outside the hand box grown by this many px
    occlusion_hand_margin_px: int = 4


@dataclass(frozen=True)
class ClearFrameConfig:
    """F_c: the sharpest frame near F_j where the object is whole and unoccluded."""

    DIFFERS: ClassVar[dict[str, str]] = {"sharpness_tolerance": "0: the sharpest frame of the window"}
    PAPER_VALUE: ClassVar[dict[str, object]] = {"sharpness_tolerance": 0.0}

    # Frames searched before / after F_j (paper: "a window" around F_j, size not given). After the
    # touch the hand moves the object, which a scene homography does not follow, and covers it,
    # so by default F_c is sought before the touch only.
    window_before: int = 45
    window_after: int = 0
    # Object box closer than this to the frame border counts as cut off (paper: not given).
    border_margin_px: float = 2.0
    # Largest share of the object box (and of the contact region) a hand may cover in F_c
    # (paper: "not occluded", no number).
    max_occlusion: float = 0.02
    # Occlusion counts the skin pixels inside hand boxes rather than the whole hand-box overlap
    # (hand boxes are loose: a wrist, spread fingers); False: box overlap only.
    skin_occlusion: bool = True
    # The contact region (hand box ∩ object box at F_j, placed in each frame's object box and grown
    # by this fraction) must be free of hands in F_c. For objects larger than a hand (doors,
    # drawers), when no frame has the whole box free, a free contact region suffices.
    contact_region_grow: float = 0.25
    # Not in the paper (which takes the sharpest): among frames at least (1 - this) times as sharp as
    # the sharpest, take the one nearest F_j (less camera motion between F_j and F_c, so less parallax
    # of the hand above the table plane that the homography maps). 0 = the paper's rule. 0.3 was chosen
    # on 108 tuning clips of seed 0 (0.15-0.5 all within one record of each other), checked on seed 1
    # (benchmarks/results/extraction*.md).
    sharpness_tolerance: float = 0.3
    # Object tracking from F_j outwards: least IoU with the previous box; frames a track may miss.
    track_min_iou: float = 0.3
    track_max_gap: int = 3


@dataclass(frozen=True)
class HomographyConfig:
    """Frame-to-frame homographies chained from F_j to F_c (features outside hand boxes)."""

    DIFFERS: ClassVar[dict[str, str]] = {"max_step": "1: frame-to-frame homographies",
                                         "work_max_side": "features at full resolution"}
    PAPER_VALUE: ClassVar[dict[str, object]] = {"max_step": 1, "work_max_side": 0}

    feature: str = "orb"
    n_features: int = 500
    # ORB pyramid levels: neighbouring frames differ little in scale, so a short pyramid suffices.
    orb_levels: int = 4
    # Largest frame step of one link (paper: frame-to-frame, i.e. 1). Longer links mean fewer
    # estimates; a link that fails its gates is retried with half the step, down to 1.
    max_step: int = 8
    # Hand boxes are grown by this many px before being masked out of feature detection.
    hand_mask_margin_px: float = 6.0
    ratio_test: float = 0.75
    ransac_reproj_px: float = 3.0
    # Gates (paper: not given): every link of the chain must pass both.
    min_inliers: int = 20
    max_reprojection_px: float = 2.0
    # Not in the paper: features are found on frames resized to at most this many px on their longer
    # side (the pixel figures above are at that size; 0 = the frame as it is). EPIC's 456x256 frames are
    # not resized; on 1080p frames ORB at full size met the inlier gate on none of the events of the
    # 1920x1080 long-recording benchmark (benchmarks/results/long_recording.md).
    work_max_side: int = 640


@dataclass(frozen=True)
class PostprocessConfig:
    """The paper's post-processing: mean of the mapped points, 5 points within 4 px, crop of F_c."""

    PAPER: ClassVar[dict[str, str]] = {"n_points": "5 points (Sec. 3.1)", "radius_px": "within 4 px of the mean (Sec. 3.1)",
                                       "part_coverage": "0: the plain mean of the mapped points"}
    DIFFERS: ClassVar[dict[str, str]] = {"object_support": "false: the mean of the mapped points, wherever it lies"}
    PAPER_VALUE: ClassVar[dict[str, object]] = {"object_support": False}

    n_points: int = 5  # paper
    radius_px: float = 4.0  # paper
    # Margin around the object box of F_c, as a fraction of its width / height (paper: not given).
    crop_margin: float = 0.1
    crop_format: str = "png"
    jpeg_quality: int = 95
    # Not in the paper: keep the contact on the object. A colour model of F_c (object box against a
    # ring around it) marks the object's pixels; mapped points off it are dropped (if enough stay
    # on it) and a mean that still falls off it moves to the nearest object pixel at least
    # ``snap_inset_px`` inside. Detector boxes are loose and the hand often lies beside the object.
    object_support: bool = True
    support_bins: int = 8  # per colour channel
    support_ratio: float = 2.0  # an object colour is this many times denser in the box than in the ring
    support_ring_px: int = 8
    support_min_pixels: int = 30
    support_min_points: int = 3
    # Was 3.0: a thin held part (a drawer or knife handle, 2-4 px across) then could not keep the
    # mean, which moved onto the wide part beside it; 1.5 measured best on two benchmark seeds
    # (benchmarks/results/extraction.md, ``@previous`` rows).
    snap_inset_px: float = 1.5
    # Support fragments (connected) smaller than this are no snap target: with the smaller inset,
    # bits of table texture that pass the colour test could otherwise catch the mean. 0 = off.
    snap_min_fragment_px: int = 30
    # Not in the paper (needs ``object_support``): keep the mapped points on the object colours
    # that the hand's footprint (points grown by ``part_footprint_px``) covers to at least this
    # share, i.e. the part the hand holds rather than the rest of the object it lies over
    # (see postprocess.covered_part). 0 = off (the paper), the default: on 108 tuning clips of seed 0 of
    # the skin-independent generator 0.5 lost to it (hit rate 0.838 against 0.886 with ground-truth
    # boxes, 0.698 against 0.721 with the built-in detector; benchmarks/results/extraction*.md).
    part_coverage: float = 0.0
    part_footprint_px: int = 2


@dataclass(frozen=True)
class BuildConfig:
    """Everything that decides which memory records a clip yields; hashed into every record."""

    events: EventConfig = field(default_factory=EventConfig)
    skin: SkinConfig = field(default_factory=SkinConfig)
    clear_frame: ClearFrameConfig = field(default_factory=ClearFrameConfig)
    homography: HomographyConfig = field(default_factory=HomographyConfig)
    postprocess: PostprocessConfig = field(default_factory=PostprocessConfig)
    seed: int = 0

    def __post_init__(self) -> None:
        if self.homography.feature not in FEATURES:
            raise ValueError(f"homography.feature must be one of {FEATURES}, got {self.homography.feature!r}")
        if self.postprocess.crop_format not in CROP_FORMATS:
            raise ValueError(f"postprocess.crop_format must be one of {CROP_FORMATS}")
        if self.skin.fallback not in SKIN_FALLBACKS:
            raise ValueError(f"skin.fallback must be one of {SKIN_FALLBACKS}, got {self.skin.fallback!r}")
        if self.postprocess.n_points < 1 or self.postprocess.radius_px < 0:
            raise ValueError("postprocess.n_points must be >= 1 and radius_px >= 0")
        if self.events.min_run_frames < 1 or self.events.max_gap_frames < 0:
            raise ValueError("events.min_run_frames must be >= 1 and max_gap_frames >= 0")

    def with_seed(self, seed: int) -> BuildConfig:
        from dataclasses import replace

        return replace(self, seed=int(seed))

    def to_dict(self) -> dict:
        return asdict(self)


def config_hash(config: BuildConfig) -> str:
    """Stable short hash of a config: equal configs give equal hashes across runs and machines."""
    text = json.dumps(config.to_dict(), sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()[:16]
