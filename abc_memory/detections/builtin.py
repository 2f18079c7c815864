"""A built-in CPU hand-object detector for tabletop footage (no weights): skin colour + texture saliency.

What it does, per frame, at a working width of ``work_width`` pixels:

* **Hands**: explicit skin rules in the style of Saxen & Al-Hamadi 2014 (YCrCb
  ranges of Chai & Ngan, intersected with a permissive HSV hue/saturation rule,
  which removes most red/orange non-skin surfaces that pass YCrCb alone), then
  morphological opening/closing and connected components. Pieces closer than
  ``hand_group_px`` are one hand (a held handle splits fingers from the palm);
  the ``max_hands`` largest groups above ``min_hand_area_frac`` are hands.
* **Objects**: *texture saliency against the table*. Kitchen and tabletop
  surfaces are busy (wood grain, prints, clutter; the synthetic tables are
  deliberately so), while manipulated objects are mostly smooth, uniformly
  coloured, shaded surfaces. A pixel is "smooth" when the local mean of its
  gradient magnitude (strongest colour channel, window ``texture_window``) is
  below ``smooth_threshold``; smooth, non-skin regions are closed, grown back by
  half a window (the window erodes their rims) and kept as objects when their
  area lies in ``[min_object_area_frac, max_object_area_frac]`` of the frame.
  We chose this over a background model over the clip: a static object on the
  table is background to such a model until it is picked up, which is exactly
  the moment we need it; texture saliency needs no clip-level registration.
* **Sleeves**: the arm leaves the frame, so a smooth region that touches the
  bottom border (or the lower part of a side border) and touches a hand is the
  sleeve, not an object. It also tells the hand's side (the arm enters from that
  side); without a sleeve the side comes from the hand's position in the frame.
* **Contact**: a hand is in contact with the object whose region overlaps the hand
  mask dilated by ``contact_dilate_px`` by at least ``min_contact_pixels`` (the most
  overlap wins). The contact type is ``config.contact_type`` when the caller knows
  it (e.g. from the category: drawers and doors are stationary); otherwise
  *stationary* when the object box touches the frame border or covers more than
  ``stationary_area_frac`` of the frame (furniture does not fit in view), else
  *portable*. Offset = object box centre - hand box centre, as Shan et al. define it.
* **Temporal clean-up**: a hand's contact state is the majority over a window of
  ``smoothing_window`` frames, which removes one-frame flicker at contact onset.

Clip level (``detect``; tried first, the per-frame and moved-object paths below are its fallback):

* **Registration**: every frame onto frame 0 by an ORB + RANSAC homography of the table plane (skin
  masked out), so hand masks and images of different frames can be compared.
* **Contact onset = the hand comes to rest** (``use_hand_rest``): a grasping hand reaches fast, slows
  down while the fingers close, and holds still before it lifts. The *reach* is the frame of largest
  change of the registered hand mask (XOR over union, mean over ``reach_window``) among frames whose
  hands are clear of the frame border (a hand entering the view changes a lot too); the onset is the
  first frame after it from which the mask changes by less than ``max(rest_change, rest_frac * reach)``
  over the next ``rest_span`` frames. If no moved
  object is found next to the hand there (a hand that enters mid-view and waits), the next strongest
  reach (``reach_rel``, ``max_reaches``) is tried.
* **The held object at rest**: a *reference frame* before the onset whose hand is at least
  ``reference_clear_px`` from the hand at the onset (the object is in view, unoccluded), against the
  median of the clip's last ``end_frames`` frames, at least ``end_gap_frames`` after the onset (the object
  has been moved by then), each brought to the reference's exposure (``match_exposure``: one gain per
  channel) and both blurred (``change_blur_px``). Non-skin pixels whose colour differs by more than
  ``change_threshold``, within ``search_px`` of the hand at the onset, are the object's old and new places
  and the arm; the arm (changed regions that reach the frame border, pieces within ``arm_grow_px`` of it
  or of the reference frame's hand) is left out except within ``arm_keep_px`` of the hand. The convex
  hull of what is left and of the hand at the onset (``use_hull``: a uniform object changes only along
  its edges) holds the object and some table. A colour test then keeps the hull's pixels of the object's
  colours: colours (``colour_bins`` per channel) seen in the changed pixels both in the reference frame
  and at the end (the object in its old and new places; a table shape it uncovers or covers is seen in
  one of them only; ``model_from_change``) that are ``colour_ratio`` times denser there than in a ring
  ``ring_px`` wide around the hull, of unchanged pixels only (the table; ``ring_unchanged``); plus,
  under the hand at the onset, pixels of colours rare in the ring that the end frames do not show
  unchanged (the held part, hidden under the hand at the end; ``held_part_colours``). What touches the
  hand at the onset (``touch_px``) and the change or the held part is the object (at least
  ``min_held_area_frac`` of the frame), grown over connected pixels of its colours within ``grow_px`` of
  the hull (a pan's body beyond the search area), holes filled. The mask is
  found once, in frame-0 coordinates, and warped into every frame: the box is tight (the hand is absent
  from the reference frame) and whole (the hand's occlusion at the onset does not cut it).
* **Contact** from the onset on, while the hand box overlaps the object box grown by
  ``contact_box_grow``. The hand's side: the half of the view the hand is in before its reach (median
  over frames with one hand; ``min_side_frames``), else the per-frame sleeve/position vote.

Limits (documented, not hidden): skin-coloured objects (wood, cardboard, bread)
count as hands or are lost; objects with strong texture (printed packaging) are
missed, and smooth table regions (a plain tablecloth) are taken for objects; two
hands that overlap merge into one; a sleeve in a skin colour is taken for the
arm's skin (its box grows towards the border). Scores are heuristic confidences
(hands: 0.5 + half the skin fill ratio of the box, so every skin hand above the area floor passes the
usual 0.5 threshold; objects: smoothness / fixed 0.9 on the clip path), not probabilities.
Clip path limits: it reports one object, the one the hand takes (other objects on the table are not
reported); one grasp per clip (the first rest after the largest reach); the onset rule assumes the hand
holds still when it touches (a hand that grabs in passing, or a hand that pauses in mid-air after its
reach, gives a wrong onset: on the synthetic clips the onset is typically 1-4 frames early); the object
must have been moved by the clip's end, and be larger than ``min_moved_area_frac`` (else the fallback
paths run); its colours must differ from the table next to it (an object in the table's own colours is
cut short; table shapes of a rare colour under the hand or inside the hull can be taken with it, and a
sleeve in the object's colour can cut it); its parts farther than ``search_px`` + ``grow_px`` from the
hand are missed, and so are parts of other colours beyond ``search_px`` (a pan's body far from its
handle); the mask is warped by the table-plane homography, so after
the onset the box does not follow the object as the hand carries it, and a tall object's top drifts
with parallax. Ids: ``builtin-skin-fg-v1``.

Long recordings: :mod:`abc_memory.detections.builtin_stream` runs the clip path over bounded spans
of hand activity (one streaming pass, at most ``span_max_frames`` frames at work resolution held), so
"the clip" above is one span there: one grasp per span, the object moved by the span's end; its
docstring says what that changes.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass, replace

import numpy as np

from abc_memory.detections.types import FrameDetections, HandDetection, ObjectDetection

DETECTOR_ID = "builtin-skin-fg-v1"


@dataclass(frozen=True)
class BuiltinDetectorConfig:
    #: frames are processed at this width (aspect kept); boxes are scaled back to full size
    work_width: int = 320
    # --- skin (YCrCb after Chai & Ngan 1999, HSV rule after Saxen & Al-Hamadi 2014's survey)
    skin_cr: tuple[int, int] = (133, 173)
    skin_cb: tuple[int, int] = (77, 127)
    skin_min_luma: int = 40
    use_hsv_rule: bool = True
    #: hue (degrees) of skin: [0, hue_max] or [hue_wrap_min, 360)
    skin_hue_max: float = 50.0
    skin_hue_wrap_min: float = 335.0
    skin_sat: tuple[float, float] = (0.08, 0.85)
    skin_open_px: int = 3
    skin_close_px: int = 5
    hand_group_px: int = 9
    min_hand_area_frac: float = 0.003
    max_hands: int = 2
    # --- objects (texture saliency)
    texture_window: int = 7
    #: mean gradient magnitude (Sobel, intensities in [0, 1]) below which a neighbourhood is smooth
    smooth_threshold: float = 0.12
    object_close_px: int = 5
    min_object_area_frac: float = 0.002
    max_object_area_frac: float = 0.6
    max_objects: int = 4
    # --- sleeves: smooth regions touching the bottom border (or a side border below this height fraction)
    sleeve_side_border_from: float = 0.45
    #: a region larger than this fraction of the frame is furniture, never a sleeve
    sleeve_max_area_frac: float = 0.12
    # --- contact
    contact_dilate_px: int = 4
    min_contact_pixels: int = 12
    #: 'portable_object' / 'stationary_object' to force the contact type, None to infer it
    contact_type: str | None = None
    stationary_area_frac: float = 0.25
    border_margin_px: int = 2
    smoothing_window: int = 3
    # --- clip level: the object the hand moves (camera motion compensated by table-plane homographies)
    use_motion: bool = True
    orb_features: int = 1500
    ransac_px: float = 3.0
    min_inliers: int = 25
    #: background = median of the registered frames in [0, background_until * n)
    background_until: float = 0.45
    #: after the manipulation = median of the registered frames in [after_from * n, n)
    after_from: float = 0.88
    #: colour change (max over channels, 0-255) between background and after that counts as moved
    change_threshold: int = 40
    change_open_px: int = 3
    min_moved_area_frac: float = 0.002
    #: background pixels within this distance (px) of skin in a frame are not taken from that frame
    #: (0: off; on the synthetic clips it removed hand ghosts but also real background, net worse)
    background_hand_px: int = 0
    #: erosion radius (px) that separates the arm from the object it holds before labelling
    split_px: int = 2
    #: skin within this distance (px) of the moved region at the end is the part of the hand holding it
    hold_px: int = 6
    #: a hand touches the moved object when this many of its skin pixels lie over the object's
    #: footprint (the fingers occlude it), after dilating the hand by ``moved_contact_dilate_px``
    moved_contact_pixels: int = 10
    moved_contact_dilate_px: int = 6
    #: the object has started to move from the first frame where the running median (over
    #: ``motion_onset_frames``) of the fraction of its footprint that differs from the background
    #: (not counting skin) exceeds ``motion_onset_frac``
    motion_onset_frac: float = 0.1
    motion_onset_frames: int = 5
    #: contact starts at most this many frames before the object starts to move (grasp, then lift: the
    #: hand passes over the object in the image before it touches it, so overlap alone fires early)
    grasp_lead_frames: int = 6
    #: with a moved object, per-frame sleeve/side analysis runs on every n-th frame and is voted
    side_vote_stride: int = 5
    # --- contact onset from the hand coming to rest (table-registered hand masks)
    #: contact starts when the hand stops moving after its reach: the first frame after the reach where
    #: the hand mask, registered onto the previous frame, changes by less than ``rest_change`` (XOR over
    #: union); None: onset from the object's motion only (``grasp_lead_frames``)
    use_hand_rest: bool = True
    rest_change: float = 0.07
    #: the change is measured from each frame to the one ``rest_span`` frames later (the hand stays
    #: still from the onset on; a span over 1 also sees the slow end of the fingers' closing)
    rest_span: int = 2
    #: ... or less than this share of the reach's change, if that is more (fast clips: the hand's
    #: motion per frame scales with the frame rate)
    rest_frac: float = 0.15
    #: the reach is the frame of largest hand-mask change (mean over ``reach_window`` frames) among
    #: frames whose hands do not touch the frame border (a hand entering the view changes a lot too)
    reach_window: int = 3
    #: a reach weaker than this (XOR over union) is no reach: fall back to the object's motion onset
    min_reach_change: float = 0.2
    #: other local maxima of the change reaching this share of the largest are reaches too; they are
    #: tried, strongest first (at most ``max_reaches``), until one ends next to an object that was moved
    reach_rel: float = 0.7
    max_reaches: int = 3
    # --- the object at rest (with a rest onset): seen in a reference frame before the hand reaches it
    #: the reference frame is the latest one before the onset whose hand lies farther than this (px,
    #: work resolution) from the hand at the onset
    reference_clear_px: int = 15
    #: the object's footprint is what differs (``change_threshold``) between the reference frame and the
    #: median of the clip's last ``end_frames`` frames (the object has been moved), within
    #: ``search_px`` of the hand at the onset
    end_frames: int = 5
    search_px: int = 40
    #: ... taken at least this many frames after the onset (the object needs time to be moved)
    end_gap_frames: int = 5
    #: end frames are brought to the reference frame's exposure (per-channel median gain over the table)
    match_exposure: bool = True
    #: both images are blurred (Gaussian, this size in px) before the change test: registration is
    #: good to a pixel or two, the table's fine print is not
    change_blur_px: int = 3
    #: the colour test runs over the convex hull of the change and the hand at the onset (a uniform
    #: object changes along its edges only); False: over those pixels grown by ``object_grow_px``
    use_hull: bool = True
    #: the object's colours are those of the changed pixels seen both in the reference frame and at the
    #: end (False: those of the whole hull)
    model_from_change: bool = True
    #: ... plus, under the hand at the onset, pixels of colours rare in the ring that the end frames do
    #: not show unchanged (the held part, hidden under the hand at the end)
    held_part_colours: bool = True
    #: the object's colours are grown from the hull over connected pixels within this distance (px; 0: off)
    grow_px: int = 40
    #: holes in the object mask are filled
    fill_holes: bool = True
    #: smallest object (share of the frame; a spatula's handle is thin)
    min_held_area_frac: float = 0.0005
    #: the mask is eroded by this many px (work resolution) at the end, as its rim is colour blends
    #: (0: off; 1 made no difference on the synthetic clips)
    edge_erode_px: int = 0
    #: changed regions that reach the frame border (the arm at the end) are left out, unless nothing
    #: else changed near the hand
    drop_arm: bool = True
    #: changed pieces within this distance (px) of the arm, or of the reference frame's hand (+5), are
    #: the arm too
    arm_grow_px: int = 6
    #: ... except within this distance (px) of the hand at the onset, where arm and object touch
    arm_keep_px: int = 10
    #: the object is what (after the colour test) touches pixels within ``touch_px`` of the hand at the
    #: onset that are next to the change or on the held part
    touch_px: int = 12
    #: colour test: the hull grown by ``object_grow_px``; colours (``colour_bins`` per channel) that are
    #: ``colour_ratio`` times denser in the object's pixels than in a ring ``ring_px`` wide around the
    #: hull (the table next to the object) are the object's
    object_grow_px: int = 3
    ring_px: int = 12
    #: the ring holds unchanged pixels only (the table, not the moved object's far side)
    ring_unchanged: bool = True
    colour_bins: int = 8
    colour_ratio: float = 1.5
    #: the hand's side is where it is (left / right half of the view) in the frames before its reach,
    #: when there are at least this many with one hand
    min_side_frames: int = 3
    #: after the onset, a hand stays in contact while its box overlaps the object box grown by this share
    contact_box_grow: float = 0.2
    # --- long recordings (builtin_stream): the clip path runs on bounded spans of hand activity
    #: a source of at most this many frames is one span (a clip is detected as ``detect`` does); a
    #: longer hand episode is cut into spans of this many frames
    span_max_frames: int = 300
    #: consecutive spans of one long episode overlap by this many frames (a grasp near a cut is whole in one)
    span_overlap_frames: int = 90
    #: frames before the first hand of an episode that its span starts with (the object before the reach)
    span_pad_before: int = 30
    #: frames after the last hand of an episode that its span keeps
    span_pad_after: int = 15
    #: an episode goes on through at most this many frames without a hand
    span_max_gap: int = 10
    #: a scene cut ends an episode: consecutive 32x18 grey thumbnails differing by more than this mean
    #: absolute grey level (0-255); head motion within a take stays well below (measured on the
    #: synthetic recordings, see builtin_stream)
    cut_threshold: float = 25.0
    #: an event within this many frames of an event of the same hand from an overlapping span is the same
    span_dedupe_frames: int = 15


def _disk(px: int):
    import cv2

    px = max(1, int(px))
    return cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (px, px))


def skin_mask(bgr: np.ndarray, config: BuiltinDetectorConfig = BuiltinDetectorConfig()) -> np.ndarray:
    """Boolean skin mask by the explicit YCrCb (+ HSV) rules, before morphology."""
    import cv2

    from abc_memory.contact.skin import ycrcb_rule

    ycrcb = cv2.cvtColor(bgr, cv2.COLOR_BGR2YCrCb)
    m = ycrcb_rule(ycrcb, config.skin_cr, config.skin_cb, config.skin_min_luma)
    if config.use_hsv_rule:
        hsv = cv2.cvtColor(bgr, cv2.COLOR_BGR2HSV_FULL)
        hue = hsv[..., 0].astype(np.float32) * (360.0 / 256.0)
        sat = hsv[..., 1].astype(np.float32) / 255.0
        m &= ((hue <= config.skin_hue_max) | (hue >= config.skin_hue_wrap_min)) & (
            (sat >= config.skin_sat[0]) & (sat <= config.skin_sat[1])
        )
    return m


def smooth_mask(bgr: np.ndarray, config: BuiltinDetectorConfig = BuiltinDetectorConfig()) -> np.ndarray:
    """Boolean mask of low-texture neighbourhoods (candidate object surfaces)."""
    import cv2

    f = bgr.astype(np.float32) / 255.0
    gx = cv2.Sobel(f, cv2.CV_32F, 1, 0, ksize=3)
    gy = cv2.Sobel(f, cv2.CV_32F, 0, 1, ksize=3)
    mag = np.sqrt((gx * gx + gy * gy).max(axis=2))
    k = max(3, int(config.texture_window) | 1)
    energy = cv2.blur(mag, (k, k))
    return energy < config.smooth_threshold


@dataclass
class _Hand:
    mask: np.ndarray
    box: tuple[int, int, int, int]  # work-resolution x1, y1, x2, y2 (exclusive)
    area: int
    fill: float
    side: str = "right"


@dataclass
class _Object:
    mask: np.ndarray
    box: tuple[int, int, int, int]
    area: int
    score: float


def _box_of(mask: np.ndarray) -> tuple[int, int, int, int]:
    ys, xs = np.nonzero(mask)
    return int(xs.min()), int(ys.min()), int(xs.max()) + 1, int(ys.max()) + 1


@dataclass(frozen=True)
class PreparedFrame:
    """A frame at work resolution: its original shape, the small image, scale, skin mask and hands."""

    shape: tuple
    small: np.ndarray
    scale: float
    skin: np.ndarray
    hands: list


class BuiltinDetector:
    """Skin-colour hands, texture-saliency objects, contact from overlap. See the module docstring."""

    id = DETECTOR_ID

    def __init__(self, config: BuiltinDetectorConfig = BuiltinDetectorConfig()):
        if config.contact_type not in (None, "portable_object", "stationary_object"):
            raise ValueError(
                f"contact_type must be None, 'portable_object' or 'stationary_object', got {config.contact_type!r}"
            )
        self.config = config

    # ---- one frame ----

    def _hands(self, skin: np.ndarray) -> list[_Hand]:
        import cv2

        cfg = self.config
        m = skin.astype(np.uint8)
        m = cv2.morphologyEx(m, cv2.MORPH_OPEN, _disk(cfg.skin_open_px))
        m = cv2.morphologyEx(m, cv2.MORPH_CLOSE, _disk(cfg.skin_close_px))
        grouped = cv2.dilate(m, _disk(cfg.hand_group_px))
        n, labels = cv2.connectedComponents(grouped, connectivity=8)
        min_area = cfg.min_hand_area_frac * m.size
        hands = []
        for k in range(1, n):
            pix = (labels == k) & (m > 0)
            area = int(pix.sum())
            if area < min_area:
                continue
            box = _box_of(pix)
            fill = area / max((box[2] - box[0]) * (box[3] - box[1]), 1)
            hands.append(_Hand(mask=pix, box=box, area=area, fill=fill))
        hands.sort(key=lambda h: -h.area)
        return hands[: cfg.max_hands]

    def _regions(self, bgr: np.ndarray, skin: np.ndarray) -> list[tuple[np.ndarray, int]]:
        """Smooth non-skin regions: (mask, area)."""
        import cv2

        cfg = self.config
        smooth = smooth_mask(bgr, cfg) & ~cv2.dilate(skin.astype(np.uint8), _disk(3)).astype(bool)
        m = cv2.morphologyEx(smooth.astype(np.uint8), cv2.MORPH_OPEN, _disk(3))
        m = cv2.morphologyEx(m, cv2.MORPH_CLOSE, _disk(cfg.object_close_px))
        n, labels, stats, _ = cv2.connectedComponentsWithStats(m, connectivity=8)
        total = m.size
        out = []
        grow = _disk(max(3, cfg.texture_window // 2 * 2 + 1))
        for k in range(1, n):
            area = int(stats[k, cv2.CC_STAT_AREA])
            if area < cfg.min_object_area_frac * total or area > cfg.max_object_area_frac * total:
                continue
            reg = cv2.dilate((labels == k).astype(np.uint8), grow).astype(bool) & ~skin
            out.append((reg, area))
        return out

    def _is_sleeve(self, reg: np.ndarray, hands: list[_Hand]) -> bool:
        import cv2

        cfg = self.config
        h, w = reg.shape
        if reg.sum() > cfg.sleeve_max_area_frac * h * w:
            return False
        b = cfg.border_margin_px + 1
        from_y = int(cfg.sleeve_side_border_from * h)
        touches = reg[h - b :, :].any() or reg[from_y:, :b].any() or reg[from_y:, w - b :].any()
        if not touches:
            return False
        near = cv2.dilate(reg.astype(np.uint8), _disk(2 * cfg.contact_dilate_px + 1)).astype(bool)
        return any((near & hd.mask).any() for hd in hands)

    def _side(self, hand: _Hand, sleeve: np.ndarray | None, width: int) -> str:
        cx = (hand.box[0] + hand.box[2]) / 2
        if sleeve is not None and sleeve.any():
            ys, xs = np.nonzero(sleeve)
            # the arm's far end: the sleeve pixels nearest the frame bottom
            low = ys >= ys.max() - 3
            ax = float(xs[low].mean())
            if abs(ax - cx) > 0.05 * width:
                return "right" if ax > cx else "left"
        return "right" if cx >= width / 2 else "left"

    def _work(self, bgr: np.ndarray) -> tuple[np.ndarray, float]:
        import cv2

        H, W = bgr.shape[:2]
        scale = min(1.0, self.config.work_width / W)
        if scale >= 1:
            return bgr, 1.0
        size = (max(1, round(W * scale)), max(1, round(H * scale)))
        return cv2.resize(bgr, size, interpolation=cv2.INTER_AREA), scale

    def _frame_objects(self, small: np.ndarray, skin: np.ndarray, hands: list[_Hand]):
        """Texture-saliency objects and sleeves of one frame (work resolution)."""
        objects: list[_Object] = []
        sleeves: list[np.ndarray] = []
        for reg, area in self._regions(small, skin):
            if hands and self._is_sleeve(reg, hands):
                sleeves.append(reg)
                continue
            box = _box_of(reg)
            fill = area / max((box[2] - box[0]) * (box[3] - box[1]), 1)
            objects.append(
                _Object(mask=reg, box=box, area=area, score=float(np.clip(0.5 + 0.5 * fill, 0, 1)))
            )
        objects.sort(key=lambda o: -o.area)
        return objects[: self.config.max_objects], sleeves

    def _assemble(
        self,
        frame: int,
        shape,
        scale: float,
        hands: list[_Hand],
        objects: list[_Object],
        sleeves,
        w: int,
        h: int,
        moved: bool = False,
    ) -> FrameDetections:
        import cv2

        cfg = self.config
        H, W = shape[:2]
        inv = 1.0 / scale

        def full(box) -> tuple[float, float, float, float]:
            return (box[0] * inv, box[1] * inv, min(box[2] * inv, W), min(box[3] * inv, H))

        out_objects = [ObjectDetection(box=full(o.box), score=o.score) for o in objects]
        out_hands = []
        ring = _disk(2 * cfg.contact_dilate_px + 1)
        touch = _disk(2 * cfg.moved_contact_dilate_px + 1) if moved else ring
        need = cfg.moved_contact_pixels if moved else cfg.min_contact_pixels
        for hd in hands:
            sleeve = None
            grown = cv2.dilate(hd.mask.astype(np.uint8), ring).astype(bool)
            for s in sleeves:
                if (grown & s).any():
                    sleeve = s if sleeve is None else (sleeve | s)
            side = self._side(hd, sleeve, w)
            contact = cv2.dilate(hd.mask.astype(np.uint8), touch).astype(bool) if moved else grown
            best, best_px = None, 0
            for k, o in enumerate(objects):
                px = int((contact & o.mask).sum())
                if px >= need and px > best_px:
                    best, best_px = k, px
            hbox = full(hd.box)
            if best is None:
                state, offset = "no_contact", (0.0, 0.0)
            else:
                o = out_objects[best]
                state = cfg.contact_type or self._contact_type(objects[best], w, h)
                hc = ((hbox[0] + hbox[2]) / 2, (hbox[1] + hbox[3]) / 2)
                offset = (o.centre[0] - hc[0], o.centre[1] - hc[1])
            out_hands.append(
                HandDetection(
                    box=hbox, score=float(np.clip(0.5 + 0.5 * hd.fill, 0, 1)), side=side, state=state, offset=offset
                )
            )
        if len(out_hands) == 2 and out_hands[0].side == out_hands[1].side:
            # two hands, one side: the one further left is the left hand
            a, b = sorted(out_hands, key=lambda x: x.centre[0])
            out_hands = [replace(a, side="left"), replace(b, side="right")]
        return FrameDetections(
            frame=int(frame), width=W, height=H, hands=tuple(out_hands), objects=tuple(out_objects)
        )

    def detect_frame(self, bgr: np.ndarray, frame: int = 0) -> FrameDetections:
        """Detections of one BGR frame from its own pixels only (texture saliency; no clip context)."""
        small, scale = self._work(bgr)
        skin = skin_mask(small, self.config)
        hands = self._hands(skin)
        objects, sleeves = self._frame_objects(small, skin, hands)
        h, w = small.shape[:2]
        return self._assemble(frame, bgr.shape, scale, hands, objects, sleeves, w, h)

    # ---- clip level: the object that the hand moves ----

    def _register(self, smalls: list[np.ndarray], skins: list[np.ndarray]) -> list[np.ndarray | None]:
        """Homography of every frame onto frame 0 (table plane; skin masked out), or None if it fails."""
        import cv2

        cfg = self.config
        orb = cv2.ORB_create(nfeatures=cfg.orb_features)
        matcher = cv2.BFMatcher(cv2.NORM_HAMMING)

        def feats(k):
            grey = cv2.cvtColor(smalls[k], cv2.COLOR_BGR2GRAY)
            mask = (~cv2.dilate(skins[k].astype(np.uint8), _disk(9)).astype(bool)).astype(np.uint8) * 255
            return orb.detectAndCompute(grey, mask)

        kp0, d0 = feats(0)
        out: list[np.ndarray | None] = [np.eye(3)]
        for k in range(1, len(smalls)):
            kp, d = feats(k)
            H = None
            if d is not None and d0 is not None and len(kp) >= 8:
                pairs = matcher.knnMatch(d, d0, k=2)
                good = [m[0] for m in pairs if len(m) == 2 and m[0].distance < 0.75 * m[1].distance]
                if len(good) >= cfg.min_inliers:
                    src = np.float32([kp[m.queryIdx].pt for m in good])
                    dst = np.float32([kp0[m.trainIdx].pt for m in good])
                    H, inl = cv2.findHomography(src, dst, cv2.RANSAC, cfg.ransac_px)
                    if H is None or inl is None or int(inl.sum()) < cfg.min_inliers:
                        H = None
            out.append(H)
        return out

    def _moved_object(self, smalls, skins, homs) -> tuple[np.ndarray, np.ndarray] | None:
        """``(mask, background)`` in frame-0 coordinates: what moved between the start and the end of the
        clip next to a hand, and the median background before it moved; None if nothing did."""
        import cv2

        cfg = self.config
        n = len(smalls)
        h, w = smalls[0].shape[:2]
        ok = [k for k in range(n) if homs[k] is not None]
        before = [k for k in ok if k < max(1, int(cfg.background_until * n))]
        after = [k for k in ok if k >= int(cfg.after_from * n)]
        if len(before) < 3 or len(after) < 2:
            return None

        def stack(ks, avoid_hands: bool):
            imgs, valid = [], np.ones((h, w), bool)
            ones = np.full((h, w), 255, np.uint8)
            for k in ks:
                img = cv2.warpPerspective(smalls[k], homs[k], (w, h), flags=cv2.INTER_LINEAR).astype(
                    np.float32
                )
                if avoid_hands:
                    # a hand that lingers (hovering before the grasp) would leave a ghost in the median
                    near = cv2.warpPerspective(
                        skins[k].astype(np.uint8), homs[k], (w, h), flags=cv2.INTER_NEAREST
                    )
                    near = cv2.dilate(near, _disk(2 * cfg.background_hand_px + 1)).astype(bool)
                    img[near] = np.nan
                imgs.append(img)
                valid &= cv2.warpPerspective(ones, homs[k], (w, h), flags=cv2.INTER_NEAREST) > 0
            st = np.stack(imgs)
            med = np.nanmedian(st, axis=0) if avoid_hands else np.median(st, axis=0)
            if avoid_hands:  # pixels always near a hand: plain median
                med = np.where(np.isnan(med), np.median(np.nan_to_num(st, nan=0.0), axis=0), med)
            return med.astype(np.uint8), valid

        import warnings

        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)  # all-NaN pixels are handled above
            bg, v1 = stack(before, cfg.background_hand_px > 0)
        end, v2 = stack(after, False)
        valid = cv2.erode((v1 & v2).astype(np.uint8), _disk(5)).astype(bool)
        change = np.abs(end.astype(np.int16) - bg.astype(np.int16)).max(axis=2) > cfg.change_threshold
        end_skin = skin_mask(end, cfg)
        skin_any = cv2.dilate((end_skin | skin_mask(bg, cfg)).astype(np.uint8), _disk(5)).astype(bool)
        m = (change & valid & ~skin_any).astype(np.uint8)
        m = cv2.morphologyEx(m, cv2.MORPH_OPEN, _disk(cfg.change_open_px))
        m = cv2.morphologyEx(m, cv2.MORPH_CLOSE, _disk(cfg.object_close_px))
        # label as is; if every candidate touches the border, erode first: the arm and the held object
        # can touch at the wrist, and once apart the arm reaches the border while the object does not
        near_hand = cv2.dilate(end_skin.astype(np.uint8), _disk(31)).astype(bool)
        inner = np.zeros((h, w), bool)
        b = cfg.border_margin_px + 1
        inner[b : h - b, b : w - b] = True
        for split in (0, cfg.split_px):
            cut = cv2.erode(m, _disk(2 * split + 1)) if split else m
            n_cc, labels, stats, _ = cv2.connectedComponentsWithStats(cut, connectivity=8)
            border = cv2.dilate((~valid | ~inner).astype(np.uint8), _disk(2 * split + 3)).astype(bool)
            arm = np.zeros((h, w), bool)
            kept = []
            for k in range(1, n_cc):
                comp = labels == k
                if (comp & border).any():
                    arm |= comp  # the arm (it leaves the frame) or a registration artefact at the edge
                    continue
                if (
                    stats[k, cv2.CC_STAT_AREA] < cfg.min_moved_area_frac * h * w
                    or not (comp & near_hand).any()
                ):
                    continue
                kept.append(comp)
            if kept:
                break
        keep = np.zeros((h, w), bool)
        grow = _disk(2 * split + 3)
        arm = cv2.dilate(arm.astype(np.uint8), grow).astype(bool)
        for comp in kept:
            comp = cv2.dilate(comp.astype(np.uint8), grow).astype(bool) & (m > 0) & ~arm
            # the hull of the region and the fingers holding it at the end fills the hole the hand leaves
            # in the change mask (the part it holds is hidden under it)
            hold = end_skin & cv2.dilate(comp.astype(np.uint8), _disk(2 * cfg.hold_px + 1)).astype(bool)
            pts = np.argwhere(comp | hold)[:, ::-1].astype(np.int32)
            hull = cv2.convexHull(pts)
            canvas = keep.astype(np.uint8)
            cv2.fillConvexPoly(canvas, hull, 1)
            keep = canvas.astype(bool)
        return (keep, bg) if keep.any() else None

    def _motion_onset(self, smalls, skins, homs, footprint, background) -> int | None:
        """First frame where the object has visibly left its place (see ``motion_onset_frac``)."""
        import cv2

        cfg = self.config
        h, w = smalls[0].shape[:2]
        area = max(int(footprint.sum()), 1)
        fracs = []
        for k in range(len(smalls)):
            warped = cv2.warpPerspective(smalls[k], homs[k], (w, h), flags=cv2.INTER_LINEAR)
            skin = cv2.warpPerspective(skins[k].astype(np.uint8), homs[k], (w, h), flags=cv2.INTER_NEAREST)
            skin = cv2.dilate(skin, _disk(5)).astype(bool)
            diff = (
                np.abs(warped.astype(np.int16) - background.astype(np.int16)).max(axis=2)
                > cfg.change_threshold
            )
            fracs.append(float((diff & footprint & ~skin).sum()) / area)
        win = max(1, int(cfg.motion_onset_frames))
        for k in range(len(fracs) - win + 1):
            if float(np.median(fracs[k : k + win])) > cfg.motion_onset_frac:
                # the first frame of the window that is itself above the threshold
                return next(j for j in range(k, k + win) if fracs[j] > cfg.motion_onset_frac)
        return None

    def _registered_hands(self, hands, homs, w, h) -> list[np.ndarray]:
        import cv2

        out = []
        for k in range(len(hands)):
            m = np.zeros((h, w), np.uint8)
            for hd in hands[k]:
                m |= hd.mask.astype(np.uint8)
            out.append(cv2.warpPerspective(m, homs[k], (w, h), flags=cv2.INTER_NEAREST) > 0)
        return out

    def _rest_onset(self, hands: list[list[_Hand]], masks: list[np.ndarray], w: int, h: int) -> int | None:
        """First frame after the hand's reach where it comes to rest (see ``rest_change``), or None.
        ``masks``: each frame's hand mask registered onto frame 0."""
        return self._reach_and_rest(hands, masks, w, h)[1]

    def _reach_and_rest(self, hands, masks, w: int, h: int) -> tuple[int | None, int | None]:
        """``(reach frame, rest onset)`` of the strongest reach; see :meth:`_rest_onset`."""
        cands = self._reach_candidates(hands, masks, w, h)
        return cands[0] if cands else (None, None)

    def _reach_candidates(self, hands, masks, w: int, h: int) -> list[tuple[int, int]]:
        """``(reach, rest onset)`` pairs, strongest reach first: local maxima of the hand-mask change of at
        least ``reach_rel`` of the largest, each with the first rest after it."""
        cfg = self.config
        n = len(hands)
        b = cfg.border_margin_px
        border = [
            not hands[k]
            or any(x1 <= b or y1 <= b or x2 >= w - b or y2 >= h - b for x1, y1, x2, y2 in (hd.box for hd in hands[k]))
            for k in range(n)
        ]
        change = np.ones(n)
        change[0] = 0.0  # no frame before the first
        for k in range(1, n):
            union = int((masks[k] | masks[k - 1]).sum())
            if union:
                change[k] = float((masks[k] ^ masks[k - 1]).sum()) / union
        win = max(1, int(cfg.reach_window))
        mean = np.convolve(change, np.ones(win) / win, mode="same")
        cands = [k for k in range(1, n) if not border[k] and not border[k - 1]]
        if not cands:
            return []
        top = max(float(mean[k]) for k in cands)
        if top < cfg.min_reach_change:
            return []
        peaks = [
            k
            for k in cands
            if mean[k] >= cfg.reach_rel * top and mean[k] >= mean[k - 1] and (k + 1 == n or mean[k] >= mean[k + 1])
        ]
        span = max(1, int(cfg.rest_span))
        ahead = np.ones(n)  # change from frame k to frame k + span: the hand stays still from k on
        for k in range(n - span):
            union = int((masks[k] | masks[k + span]).sum())
            if union:
                ahead[k] = float((masks[k] ^ masks[k + span]).sum()) / union
        out = []
        for reach in sorted(peaks, key=lambda k: (-mean[k], k)):
            level = max(cfg.rest_change, cfg.rest_frac * float(mean[reach]))
            rest = next((k for k in range(reach, n) if ahead[k] < level and not border[k]), None)
            if rest is not None and all(rest != r for _, r in out):
                out.append((reach, rest))
        return out

    def _rest_object(self, smalls, skins, homs, hmasks, onset: int, debug: dict | None = None) -> np.ndarray | None:
        """The held object at rest, in frame-0 coordinates (see ``reference_clear_px``), or None.
        ``debug``: a dict that receives the intermediate images and masks (for inspection)."""
        debug = {} if debug is None else debug
        import cv2

        cfg = self.config
        n = len(smalls)
        h, w = smalls[0].shape[:2]
        at_onset = hmasks[onset].astype(np.uint8)
        if not at_onset.any():
            return None
        near = cv2.dilate(at_onset, _disk(2 * cfg.reference_clear_px + 1)).astype(bool)
        ref_k = max((k for k in range(onset) if not (hmasks[k] & near).any()), default=None)
        ends = list(range(max(onset + cfg.end_gap_frames, n - cfg.end_frames), n))
        debug["ref_k"] = ref_k
        if ref_k is None or len(ends) < 2:
            return None
        ones = np.full((h, w), 255, np.uint8)

        def warp(img, k, flags=cv2.INTER_LINEAR):
            return cv2.warpPerspective(img, homs[k], (w, h), flags=flags)

        ref = warp(smalls[ref_k], ref_k)
        valid = warp(ones, ref_k, cv2.INTER_NEAREST) > 0
        skin_end = np.zeros((h, w), bool)
        for k in ends:
            valid &= warp(ones, k, cv2.INTER_NEAREST) > 0
            skin_end |= warp(skins[k].astype(np.uint8), k, cv2.INTER_NEAREST) > 0
        valid = cv2.erode(valid.astype(np.uint8), _disk(5)).astype(bool)
        skin_any = cv2.dilate(
            (skin_end | (warp(skins[ref_k].astype(np.uint8), ref_k, cv2.INTER_NEAREST) > 0)).astype(np.uint8), _disk(5)
        ).astype(bool)
        ref_f = ref.astype(np.float32)
        stat = valid & ~skin_any & (ref_f.min(axis=2) > 8)
        imgs = []
        for k in ends:
            img = warp(smalls[k], k).astype(np.float32)
            if cfg.match_exposure and stat.sum() > 100:
                # exposure changes over a clip (auto exposure, lighting): one gain per channel, the
                # median ratio over the table, brings the frame to the reference's exposure
                gain = np.median(img[stat] / ref_f[stat], axis=0)
                img = img / np.maximum(gain, 1e-3)
            imgs.append(img)
        end = np.clip(np.median(np.stack(imgs), axis=0), 0, 255).astype(np.uint8)
        k_blur = max(1, int(cfg.change_blur_px)) | 1
        a_img = cv2.GaussianBlur(ref, (k_blur, k_blur), 0).astype(np.int16)
        e_img = cv2.GaussianBlur(end, (k_blur, k_blur), 0).astype(np.int16)
        change = np.abs(e_img - a_img).max(axis=2) > cfg.change_threshold
        m = (change & valid & ~skin_any).astype(np.uint8)
        m = cv2.morphologyEx(m, cv2.MORPH_OPEN, _disk(cfg.change_open_px))
        search = cv2.dilate(at_onset, _disk(2 * cfg.search_px + 1)).astype(bool)
        # what changed next to the hand: the object's old and new places, and the arm; the colour test
        # below keeps the pixels that look like the object in the reference frame
        cand = (m > 0) & search
        if cfg.drop_arm:
            # the arm at the end (a changed region that leaves the frame) is no object; it covers the
            # table next to the object, whose shapes would pass the colour test below
            n_cc, labels, stats, _ = cv2.connectedComponentsWithStats(m, connectivity=8)
            b = cfg.border_margin_px + 1
            edge = np.zeros((h, w), bool)
            edge[:b, :] = edge[-b:, :] = True
            edge[:, :b] = edge[:, -b:] = True
            edge |= cv2.dilate((~valid).astype(np.uint8), _disk(3)).astype(bool)
            arm_ids = np.unique(labels[edge & (m > 0)])
            arm = np.isin(labels, arm_ids[arm_ids > 0])
            # bits of the arm cut off by the skin gap at the wrist go with it
            near_arm = cv2.dilate(arm.astype(np.uint8), _disk(2 * cfg.arm_grow_px + 1)).astype(bool)
            # the sleeve of the hand in the reference frame (next to its skin) changed too
            ref_hand = warp(skins[ref_k].astype(np.uint8), ref_k, cv2.INTER_NEAREST)
            near_arm |= cv2.dilate(ref_hand, _disk(2 * (cfg.arm_grow_px + 5) + 1)).astype(bool)
            n_c, lab_c = cv2.connectedComponents(cand.astype(np.uint8), connectivity=8)
            arm_c = np.unique(lab_c[near_arm & cand])
            drop = np.isin(lab_c, arm_c[arm_c > 0]) | arm
            if cfg.arm_keep_px > 0:
                # next to the hand the object and the arm touch: keep that part (the colour test sorts
                # it out: the sleeve's colours are seen at the end only)
                drop &= ~cv2.dilate(at_onset, _disk(2 * cfg.arm_keep_px + 1)).astype(bool)
            if (cand & ~drop).sum() >= cfg.min_held_area_frac * h * w:
                cand &= ~drop
        debug.update(ref=ref, end=end, change=m > 0, cand=cand)
        if cand.sum() < cfg.min_held_area_frac * h * w:
            return None
        seeds = cand | hmasks[onset]
        if cfg.use_hull:
            # the change outlines the object (a uniform object changes only along its edges): its convex
            # hull, with what the hand covers at the onset, holds the object and some table
            pts = np.argwhere(seeds)[:, ::-1].astype(np.int32)
            canvas = np.zeros((h, w), np.uint8)
            cv2.fillConvexPoly(canvas, cv2.convexHull(pts), 1)
            region = canvas.astype(bool)
        else:
            region = seeds
        region = cv2.dilate(region.astype(np.uint8), _disk(2 * cfg.object_grow_px + 1)).astype(bool) & valid
        ring = cv2.dilate(region.astype(np.uint8), _disk(2 * cfg.ring_px + 1)).astype(bool) & ~region & valid
        ref_skin = warp(cv2.dilate(skins[ref_k].astype(np.uint8), _disk(7)), ref_k, cv2.INTER_NEAREST) > 0
        ring &= ~ref_skin
        if cfg.ring_unchanged:
            # the table around the hull is what did not change: the moved object's far side (outside the
            # hull when it is larger than the search area) is left out of the table's colours
            ring &= ~cv2.dilate((m > 0).astype(np.uint8), _disk(5)).astype(bool)
        region &= ~ref_skin  # the hand elsewhere in the reference frame is no object
        if region.sum() < 10 or ring.sum() < 10:
            return None
        q = (ref.astype(np.int32) * cfg.colour_bins) // 256
        code = (q[..., 0] * cfg.colour_bins + q[..., 1]) * cfg.colour_bins + q[..., 2]
        nb = cfg.colour_bins**3
        # the object's colours: those of the changed pixels (not of the whole hull, which holds table
        # shapes too), when there are enough of them
        model = region & cand if cfg.model_from_change and (region & cand).sum() >= 30 else region
        d_in = np.bincount(code[model], minlength=nb) / model.sum()
        if cfg.model_from_change and model is not region:
            # a colour of the object is seen in the changed pixels both before (its old place) and at
            # the end (its new place); a table shape it uncovers or covers is seen in one of them only
            qe = (end.astype(np.int32) * cfg.colour_bins) // 256
            code_e = (qe[..., 0] * cfg.colour_bins + qe[..., 1]) * cfg.colour_bins + qe[..., 2]
            d_end = np.bincount(code_e[model], minlength=nb) / model.sum()
            d_in = np.minimum(d_in, d_end)
        held_obj = np.zeros((h, w), bool)
        if cfg.held_part_colours and model is not region:
            # the part the hand holds is under the hand at the end, so the rule above misses its colours:
            # under the hand at the onset, pixels of colours rare in the ring are object too
            held = hmasks[onset] & region
            if held.sum() >= 30:
                d_held = np.bincount(code[held], minlength=nb) / held.sum()
                d_ring0 = np.bincount(code[ring], minlength=nb) / ring.sum()
                held_obj = held & (d_held > cfg.colour_ratio * d_ring0)[code]
                # ... where the end frames do not show the same thing (the part moved or is still under
                # the hand): table shapes the hand covered at the onset are back in view, unchanged
                hidden = cv2.dilate(skin_end.astype(np.uint8), _disk(5)).astype(bool)
                held_obj &= change | hidden
        d_ring = np.bincount(code[ring], minlength=nb) / ring.sum()
        obj_bins = d_in > cfg.colour_ratio * d_ring
        obj = (region & obj_bins[code]) | held_obj
        debug.update(region=region, colour=obj)
        if cfg.grow_px > 0:
            # the object's colours continue beyond the hull (a pan's body far from its handle): pixels of
            # those colours within ``grow_px`` of the hull, connected to it, are the object too
            near = cv2.dilate(region.astype(np.uint8), _disk(2 * cfg.grow_px + 1)).astype(bool) & valid
            grown = (obj_bins[code] & near & ~ref_skin) | obj
            n_g, lab_g = cv2.connectedComponents(grown.astype(np.uint8), connectivity=8)
            ids = np.unique(lab_g[obj])
            obj = np.isin(lab_g, ids[ids > 0])
        obj = cv2.morphologyEx(obj.astype(np.uint8), cv2.MORPH_OPEN, _disk(3))
        obj = cv2.morphologyEx(obj, cv2.MORPH_CLOSE, _disk(cfg.object_close_px))
        n_cc, labels, stats, _ = cv2.connectedComponentsWithStats(obj, connectivity=8)
        touch = cv2.dilate(at_onset, _disk(2 * cfg.touch_px + 1)).astype(bool)
        # next to the hand, and next to the change or on the held part (a thin object that the hand
        # lifts towards the camera hardly changes)
        touch &= cv2.dilate(cand.astype(np.uint8), _disk(7)).astype(bool) | held_obj
        keep = np.zeros((h, w), bool)
        for k in range(1, n_cc):
            comp = labels == k
            if stats[k, cv2.CC_STAT_AREA] >= cfg.min_held_area_frac * h * w and (comp & touch).any():
                keep |= comp
        if keep.any() and cfg.edge_erode_px > 0:
            # the rim pixels are blends of the object and the table (blur, anti-aliasing, shadow) and
            # pass the colour test; a box around them is too large by about a pixel each side
            keep = cv2.erode(keep.astype(np.uint8), _disk(2 * cfg.edge_erode_px + 1)).astype(bool)
        if keep.any() and cfg.fill_holes:
            # holes (a mug's opening, a specular patch) are part of the object's box anyway
            inv = (~keep).astype(np.uint8)
            n_cc, labels = cv2.connectedComponents(inv, connectivity=4)
            outside = np.unique(np.concatenate([labels[0], labels[-1], labels[:, 0], labels[:, -1]]))
            keep |= ~np.isin(labels, outside) & (labels > 0)
        return keep if keep.any() else None

    def detect(self, frames: Iterable) -> dict[int, FrameDetections]:
        """Detections for every frame: ``frames`` is a frame source, ``(index, t, bgr)`` tuples, or BGR arrays."""
        indices, preps = [], []
        for k, item in enumerate(frames):
            if isinstance(item, tuple):
                index, bgr = int(item[0]), item[-1]
            else:
                index, bgr = k, item
            indices.append(index)
            preps.append(self.prepare(bgr))
        if not preps:
            return {}
        return self.detect_prepared(indices, [p.shape for p in preps], [p.small for p in preps],
                                    [p.scale for p in preps], [p.skin for p in preps], [p.hands for p in preps])

    def prepare(self, bgr: np.ndarray) -> PreparedFrame:
        """One frame at work resolution with its skin mask and hands (what the clip path starts from)."""
        bgr = np.asarray(bgr)
        small, scale = self._work(bgr)
        skin = skin_mask(small, self.config)
        return PreparedFrame(bgr.shape, small, scale, skin, self._hands(skin))

    def detect_prepared(self, indices, shapes, smalls, scales, skins, hands) -> dict[int, FrameDetections]:
        """:meth:`detect` on frames already at work resolution (a span of a long recording)."""
        import cv2

        cfg = self.config
        moved = None
        homs: list = []
        same_size = len({s.shape for s in smalls}) == 1
        if cfg.use_motion and same_size and len(smalls) >= 8:
            homs = self._register(smalls, skins)
            if cfg.use_hand_rest:
                out = self._detect_rest(indices, shapes, scales, smalls, skins, hands, homs)
                if out is not None:
                    return out
            moved = self._moved_object(smalls, skins, homs)
        raw: dict[int, FrameDetections] = {}
        if moved is None:
            for k, index in enumerate(indices):
                h, w = smalls[k].shape[:2]
                objects, sleeves = self._frame_objects(smalls[k], skins[k], hands[k])
                raw[index] = self._assemble(index, shapes[k], scales[k], hands[k], objects, sleeves, w, h)
            return self._smooth(raw)
        footprint, background = moved
        h, w = smalls[0].shape[:2]
        filled, last = [], np.eye(3)
        for H in homs:
            last = H if H is not None else last
            filled.append(last)
        onset = self._motion_onset(smalls, skins, filled, footprint, background)
        first_contact = len(smalls) if onset is None else max(0, onset - cfg.grasp_lead_frames)
        votes: list[str] = []
        for k in range(0, len(smalls), max(1, cfg.side_vote_stride)):
            if len(hands[k]) == 1:
                _, sleeves = self._frame_objects(smalls[k], skins[k], hands[k])
                votes.append(
                    self._assemble(indices[k], shapes[k], scales[k], hands[k], [], sleeves, w, h)
                    .hands[0]
                    .side
                )
        clip_side = max(("left", "right"), key=votes.count) if votes else None
        for k, index in enumerate(indices):
            objects = []
            mask = cv2.warpPerspective(
                footprint.astype(np.uint8), np.linalg.inv(filled[k]), (w, h), flags=cv2.INTER_NEAREST
            ).astype(bool)
            if mask.any():
                objects = [_Object(mask=mask, box=_box_of(mask), area=int(mask.sum()), score=0.9)]
            touching = objects if k >= first_contact else []
            det = self._assemble(index, shapes[k], scales[k], hands[k], touching, [], w, h, moved=True)
            if not touching and objects:
                inv = 1.0 / scales[k]
                b = objects[0].box
                box = (b[0] * inv, b[1] * inv, min(b[2] * inv, shapes[k][1]), min(b[3] * inv, shapes[k][0]))
                det = replace(det, objects=(ObjectDetection(box=box, score=0.9),))
            if clip_side is not None and len(det.hands) == 1:
                det = replace(det, hands=(replace(det.hands[0], side=clip_side),))
            raw[index] = det
        return self._smooth(raw)

    def _clip_side(self, indices, shapes, scales, smalls, skins, hands) -> str | None:
        h, w = smalls[0].shape[:2]
        votes: list[str] = []
        for k in range(0, len(smalls), max(1, self.config.side_vote_stride)):
            if len(hands[k]) == 1:
                _, sleeves = self._frame_objects(smalls[k], skins[k], hands[k])
                votes.append(
                    self._assemble(indices[k], shapes[k], scales[k], hands[k], [], sleeves, w, h).hands[0].side
                )
        return max(("left", "right"), key=votes.count) if votes else None

    def _detect_rest(self, indices, shapes, scales, smalls, skins, hands, homs):
        """Clip path with a rest onset and the object at rest found; None when either is missing."""
        import cv2

        cfg = self.config
        h, w = smalls[0].shape[:2]
        filled, last = [], np.eye(3)
        for H in homs:
            last = H if H is not None else last
            filled.append(last)
        hmasks = self._registered_hands(hands, filled, w, h)
        # the strongest reach first; a rest next to which nothing was moved is no grasp (a hand that
        # enters the view and waits), then the next reach is tried
        obj0, reach, onset = None, 0, 0
        for cand_reach, cand_onset in self._reach_candidates(hands, hmasks, w, h)[: max(1, cfg.max_reaches)]:
            obj0 = self._rest_object(smalls, skins, filled, hmasks, cand_onset)
            if obj0 is not None and obj0.sum() >= cfg.min_moved_area_frac * h * w:
                reach, onset = cand_reach, cand_onset
                break
            obj0 = None
        if obj0 is None:
            return None
        # the side: where the single hand waits before its reach (a right hand enters and waits on the
        # right of an egocentric view); without such frames, the per-frame sleeve/position vote
        before = [(hs[0].box[0] + hs[0].box[2]) / 2 for hs in hands[:reach] if len(hs) == 1]
        if len(before) >= cfg.min_side_frames:
            clip_side = "right" if float(np.median(before)) >= w / 2 else "left"
        else:
            clip_side = self._clip_side(indices, shapes, scales, smalls, skins, hands)
        out: dict[int, FrameDetections] = {}
        for k, index in enumerate(indices):
            mask = cv2.warpPerspective(
                obj0.astype(np.uint8), np.linalg.inv(filled[k]), (w, h), flags=cv2.INTER_NEAREST
            ).astype(bool)
            det = self._assemble(index, shapes[k], scales[k], hands[k], [], [], w, h)
            if not mask.any():
                out[index] = det
                continue
            o = _Object(mask=mask, box=_box_of(mask), area=int(mask.sum()), score=0.9)
            inv = 1.0 / scales[k]
            H_full, W_full = shapes[k][:2]
            ob = (o.box[0] * inv, o.box[1] * inv, min(o.box[2] * inv, W_full), min(o.box[3] * inv, H_full))
            odet = ObjectDetection(box=ob, score=o.score)
            gx, gy = cfg.contact_box_grow * (ob[2] - ob[0]), cfg.contact_box_grow * (ob[3] - ob[1])
            hands_out = []
            for hd in det.hands:
                hb = hd.box
                touching = k >= onset and min(hb[2], ob[2] + gx) > max(hb[0], ob[0] - gx) and min(
                    hb[3], ob[3] + gy
                ) > max(hb[1], ob[1] - gy)
                side = clip_side if (clip_side is not None and len(det.hands) == 1) else hd.side
                if touching:
                    state = cfg.contact_type or self._contact_type(o, w, h)
                    off = (odet.centre[0] - hd.centre[0], odet.centre[1] - hd.centre[1])
                    hands_out.append(replace(hd, side=side, state=state, offset=off))
                else:
                    hands_out.append(replace(hd, side=side, state="no_contact", offset=(0.0, 0.0)))
            out[index] = replace(det, hands=tuple(hands_out), objects=(odet,))
        return out

    def _contact_type(self, obj: _Object, w: int, h: int) -> str:
        m = self.config.border_margin_px
        x1, y1, x2, y2 = obj.box
        on_border = x1 <= m or y1 <= m or x2 >= w - m or y2 >= h - m
        big = (x2 - x1) * (y2 - y1) > self.config.stationary_area_frac * w * h
        return "stationary_object" if on_border or big else "portable_object"

    def _smooth(self, raw: dict[int, FrameDetections]) -> dict[int, FrameDetections]:
        """Majority vote of each hand's contact state over a centred window (hands matched by side)."""
        win = int(self.config.smoothing_window)
        if win <= 1 or len(raw) < 2:
            return raw
        frames = sorted(raw)
        half = win // 2
        out = {}
        for pos, f in enumerate(frames):
            det = raw[f]
            hands = []
            for hd in det.hands:
                votes = []
                for q in range(max(0, pos - half), min(len(frames), pos + half + 1)):
                    for other in raw[frames[q]].hands:
                        if other.side == hd.side:
                            votes.append(other.in_object_contact)
                            break
                    else:
                        votes.append(False)
                in_contact = sum(votes) * 2 > len(votes)
                if in_contact == hd.in_object_contact:
                    hands.append(hd)
                elif not in_contact:
                    hands.append(replace(hd, state="no_contact", offset=(0.0, 0.0)))
                else:
                    hands.append(
                        hd
                    )  # a contact the neighbours agree on but this frame missed: no object to name
            out[f] = replace(det, hands=tuple(hands))
        return out
