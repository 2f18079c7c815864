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
  masked out while it covers at most ``register_skin_max_frac`` of the frame), so hand masks and images
  of different frames can be compared.
* **The hand is the skin that moves** (``moving_skin``): kitchens are full of things the fixed skin
  rule takes for skin (wood, cork, cardboard, bread, beige plastic; reds and pinks; whites and greys
  under warm light). The clip's background is each pixel's median over its earliest frames without skin
  colour near it (``background_samples``; the scene before the hand came); a pixel is foreground where
  the frame, brought to the background's exposure, lies outside the background's range over a small
  window (``foreground_tolerance_px``) by more than ``foreground_threshold``, in this frame and a
  neighbouring one. **The hand's colour is learnt per clip** (``hand_colour_model``): the largest
  foreground region entering through the frame border in the frames before ``hand_model_until`` is the
  arm, its distal part (``hand_distal_frac``) the hand; a Gaussian in chromaticity fitted to it (robustly)
  decides which foreground pixels are the hand (a sleeve or a moved object of another colour is not),
  whether or not the fixed rule takes them. Without a background the rule alone decides.
* **Contact onset = the hand comes to rest** (``use_hand_rest``): a grasping hand reaches fast, slows
  down while the fingers close, and holds still before it lifts. The *reach* is the frame of largest
  change of the registered hand mask (XOR over union, mean over ``reach_window``) among frames whose
  hands are clear of the frame border (a hand entering the view changes a lot too); the onset is the
  first frame after it from which the mask changes by less than ``max(rest_change, rest_frac * reach)``
  over the next ``rest_span`` frames. Every local maximum of at least ``reach_rel`` of the largest is a
  candidate reach (at most ``max_reaches``, in ``reach_order``); of their rests with a moved object next
  to the hand, the grasp is the one whose hand tip covers the largest share of the pixels that changed
  between the reference frame and the end (``rest_choice = "tip_change"``: not a pause short of the
  object, nor the rest after the lift), or the first (``"first"``; a hand that enters mid-view and waits
  has no moved object next to it).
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
reported); one grasp per clip (one rest of those after the candidate reaches, see ``rest_choice``); the onset rule assumes the hand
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
from dataclasses import replace

import numpy as np

from abc_memory.detections.builtin_clip import ClipAnalysis
from abc_memory.detections.builtin_config import BuiltinDetectorConfig
from abc_memory.detections.builtin_frame import (  # noqa: F401  (re-exported: the detector's API)
    HandRegion,
    ObjectRegion,
    PreparedFrame,
    box_of,
    disk,
    skin_mask,
    smooth_mask,
)
from abc_memory.detections.ids import DETECTOR_IDS
from abc_memory.detections.types import FrameDetections, HandDetection, ObjectDetection

DETECTOR_ID = DETECTOR_IDS["builtin"]



class BuiltinDetector(ClipAnalysis):
    """Skin-colour hands, texture-saliency objects, contact from overlap. See the module docstring."""

    id = DETECTOR_ID

    def __init__(self, config: BuiltinDetectorConfig = BuiltinDetectorConfig()):
        if config.contact_type not in (None, "portable_object", "stationary_object"):
            raise ValueError(
                f"contact_type must be None, 'portable_object' or 'stationary_object', got {config.contact_type!r}"
            )
        self.config = config

    # ---- one frame ----

    def _hands(self, skin: np.ndarray) -> list[HandRegion]:
        import cv2

        cfg = self.config
        m = skin.astype(np.uint8)
        m = cv2.morphologyEx(m, cv2.MORPH_OPEN, disk(cfg.skin_open_px))
        m = cv2.morphologyEx(m, cv2.MORPH_CLOSE, disk(cfg.skin_close_px))
        grouped = cv2.dilate(m, disk(cfg.hand_group_px))
        n, labels = cv2.connectedComponents(grouped, connectivity=8)
        min_area = cfg.min_hand_area_frac * m.size
        hands = []
        for k in range(1, n):
            pix = (labels == k) & (m > 0)
            area = int(pix.sum())
            if area < min_area:
                continue
            box = box_of(pix)
            fill = area / max((box[2] - box[0]) * (box[3] - box[1]), 1)
            hands.append(HandRegion(mask=pix, box=box, area=area, fill=fill))
        hands.sort(key=lambda h: -h.area)
        hands = [hd for i, hd in enumerate(hands) if i == 0 or hd.area >= cfg.second_hand_min_ratio * hands[0].area]
        return hands[: cfg.max_hands]

    def _regions(self, bgr: np.ndarray, skin: np.ndarray) -> list[tuple[np.ndarray, int]]:
        """Smooth non-skin regions: (mask, area)."""
        import cv2

        cfg = self.config
        smooth = smooth_mask(bgr, cfg) & ~cv2.dilate(skin.astype(np.uint8), disk(3)).astype(bool)
        m = cv2.morphologyEx(smooth.astype(np.uint8), cv2.MORPH_OPEN, disk(3))
        m = cv2.morphologyEx(m, cv2.MORPH_CLOSE, disk(cfg.object_close_px))
        n, labels, stats, _ = cv2.connectedComponentsWithStats(m, connectivity=8)
        total = m.size
        out = []
        grow = disk(max(3, cfg.texture_window // 2 * 2 + 1))
        for k in range(1, n):
            area = int(stats[k, cv2.CC_STAT_AREA])
            if area < cfg.min_object_area_frac * total or area > cfg.max_object_area_frac * total:
                continue
            reg = cv2.dilate((labels == k).astype(np.uint8), grow).astype(bool) & ~skin
            out.append((reg, area))
        return out

    def _is_sleeve(self, reg: np.ndarray, hands: list[HandRegion]) -> bool:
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
        near = cv2.dilate(reg.astype(np.uint8), disk(2 * cfg.contact_dilate_px + 1)).astype(bool)
        return any((near & hd.mask).any() for hd in hands)

    def _side(self, hand: HandRegion, sleeve: np.ndarray | None, width: int) -> str:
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

    def _frame_objects(self, small: np.ndarray, skin: np.ndarray, hands: list[HandRegion]):
        """Texture-saliency objects and sleeves of one frame (work resolution)."""
        objects: list[ObjectRegion] = []
        sleeves: list[np.ndarray] = []
        for reg, area in self._regions(small, skin):
            if hands and self._is_sleeve(reg, hands):
                sleeves.append(reg)
                continue
            box = box_of(reg)
            fill = area / max((box[2] - box[0]) * (box[3] - box[1]), 1)
            objects.append(
                ObjectRegion(mask=reg, box=box, area=area, score=float(np.clip(0.5 + 0.5 * fill, 0, 1)))
            )
        objects.sort(key=lambda o: -o.area)
        return objects[: self.config.max_objects], sleeves

    def _assemble(
        self,
        frame: int,
        shape,
        scale: float,
        hands: list[HandRegion],
        objects: list[ObjectRegion],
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
        ring = disk(2 * cfg.contact_dilate_px + 1)
        touch = disk(2 * cfg.moved_contact_dilate_px + 1) if moved else ring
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
                r_skins, r_hands = skins, hands
                if cfg.moving_skin:
                    # the hand is the skin that moves: skin-coloured things at rest are left out (the
                    # fallbacks below keep the rule's skin: they find objects as smooth regions of any
                    # other colour, and a sleeve the colour model leaves out would pass for one)
                    r_skins = self._moving_skin(smalls, skins, homs)
                    r_hands = [self._hands(s) for s in r_skins]
                out = self._detect_rest(indices, shapes, scales, smalls, r_skins, r_hands, homs)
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
                objects = [ObjectRegion(mask=mask, box=box_of(mask), area=int(mask.sum()), score=0.9)]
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
        obj0, reach, onset = self._choose_rest(smalls, skins, filled, hands, hmasks)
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
            o = ObjectRegion(mask=mask, box=box_of(mask), area=int(mask.sum()), score=0.9)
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
        if cfg.single_grasp:
            out = self._first_run_only(out)
        return out

    def _choose_rest(self, smalls, skins, filled, hands, hmasks):
        """``(object at rest, reach, rest onset)`` of the grasp, ``(None, 0, 0)`` when none is found."""
        cfg = self.config
        h, w = smalls[0].shape[:2]
        if cfg.rest_choice not in ("first", "tip_change"):
            raise ValueError(f"rest_choice must be 'first' or 'tip_change', got {cfg.rest_choice!r}")
        cands = self._reach_candidates(hands, hmasks, w, h)[: max(1, cfg.max_reaches)]
        if cfg.rest_choice == "tip_change":
            # every candidate's object; the grasp is the rest whose hand tip covers the largest share of
            # what changed between the reference frame and the end (the object's old place is under the
            # fingers), not a pause short of the object (table under the tip, unchanged) nor the rest
            # after the lift (skin at the end there: left out of the change)
            best, best_score = (None, 0, 0), -1.0
            for cand_reach, cand_onset in cands:
                dbg: dict = {}
                obj = self._rest_object(smalls, skins, filled, hmasks, cand_onset, debug=dbg)
                if obj is None or obj.sum() < cfg.min_moved_area_frac * h * w:
                    continue
                tip = dbg["hand"]
                score = float((tip & dbg["change"]).sum()) / max(1, int(tip.sum()))
                if score > best_score + cfg.rest_choice_margin:
                    best, best_score = (obj, cand_reach, cand_onset), score
            return best
        # the strongest reach first; a rest next to which nothing was moved is no grasp (a hand that
        # enters the view and waits), then the next reach is tried
        for cand_reach, cand_onset in cands:
            obj0 = self._rest_object(smalls, skins, filled, hmasks, cand_onset)
            if obj0 is not None and obj0.sum() >= cfg.min_moved_area_frac * h * w:
                return obj0, cand_reach, cand_onset
        return None, 0, 0

    def _first_run_only(self, out: dict[int, FrameDetections]) -> dict[int, FrameDetections]:
        """Contact only in the first run of contact frames (gaps of ``single_grasp_gap`` frames bridged):
        the clip path finds one grasp, and its hand's box flickers in and out of the grown object box
        while it lifts the object."""
        frames = sorted(out)
        for f in frames:  # one hand holds it: the one whose box overlaps the object's box the most
            det = out[f]
            touching = [h for h in det.hands if h.in_object_contact]
            if len(touching) > 1 and det.objects:
                ob = det.objects[0].box

                def overlap(h, ob=ob):
                    return max(0.0, min(h.box[2], ob[2]) - max(h.box[0], ob[0])) * max(
                        0.0, min(h.box[3], ob[3]) - max(h.box[1], ob[1]))

                keep = max(touching, key=overlap)
                out[f] = replace(det, hands=tuple(h if (h is keep or not h.in_object_contact) else
                                                  replace(h, state="no_contact", offset=(0.0, 0.0))
                                                  for h in det.hands))
        contact = [any(h.in_object_contact for h in out[f].hands) for f in frames]
        if not any(contact):
            return out
        start = contact.index(True)
        one_hand = self.config.single_grasp_one_hand
        if one_hand:
            first = next(h for h in out[frames[start]].hands if h.in_object_contact)
            side = first.side
            for i, f in enumerate(frames):
                if any(h.in_object_contact and h.side != side for h in out[f].hands):
                    out[f] = replace(out[f], hands=tuple(h if (h.side == side or not h.in_object_contact) else
                                                         replace(h, state="no_contact", offset=(0.0, 0.0))
                                                         for h in out[f].hands))
                contact[i] = any(h.in_object_contact for h in out[f].hands)
        end, gap = start, 0
        for i in range(start + 1, len(frames)):
            if contact[i]:
                end, gap = i, 0
            else:
                gap += 1
                if gap > self.config.single_grasp_gap:
                    break
        for i, f in enumerate(frames):
            if i > end and contact[i]:
                out[f] = replace(out[f], hands=tuple(replace(h, state="no_contact", offset=(0.0, 0.0))
                                                     for h in out[f].hands))
            elif one_hand and start < i < end and not contact[i] and out[f].objects:
                same = [h for h in out[f].hands if h.side == side]
                if len(same) == 1:
                    oc = out[f].objects[0].centre
                    out[f] = replace(out[f], hands=tuple(
                        replace(h, state=first.state, offset=(oc[0] - h.centre[0], oc[1] - h.centre[1]))
                        if h is same[0] else h for h in out[f].hands))
        return out

    def _contact_type(self, obj: ObjectRegion, w: int, h: int) -> str:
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
