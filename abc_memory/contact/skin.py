"""Skin segmentation inside hand box ∩ object box, and the contact points sampled from it.

After Saxen and Al-Hamadi 2014 ("Color-based skin segmentation: an evaluation of
the state of the art"): skin is told from non-skin by colour alone, best with a
Bayes classifier on a colour histogram, and chroma (YCrCb's Cr, Cb) keeps most
of the information while dropping illumination. We have no skin training set
and every scene differs, so the classifier is trained per frame:

* skin likelihood: a Cr-Cb histogram of hand-box pixels (outside the object box)
  that pass an explicit skin rule (Chai and Ngan's Cr/Cb ranges);
* non-skin likelihood: a Cr-Cb histogram of object-box pixels outside the hand box;
* a pixel of the contact region is skin when P(skin | Cr, Cb) > threshold and it
  passes the explicit rule. With too little training data the rule alone decides.

Fallbacks (``SkinConfig.fallback``) when the region holds fewer than
``min_skin_pixels`` skin pixels: grow the region by ``dilate_px`` and retry; then
either take the region's centre as the single contact point (``dilate_then_centre``)
or reject the event (``no_skin_pixels``).

Not in the paper, on by default (``occlusion_gate``): with the clear frame F_c and the homography
F_j -> F_c, a skin pixel counts only where F_j differs from F_c brought onto F_j (:func:`occluder_mask`):
the hand is what covers the object at F_j, while a skin-coloured object, table or print looks in F_j as
it looked in F_c. The Bayes classifier alone cannot tell a hand from a wooden handle of its colour.

Optional, off by default (``fingertip_quantile``): when the hand box lies inside a large
object's box, keep only the skin pixels at the fingertip end (``fingertip_pixels``; the wrist
side is where the forearm leaves the hand box, else the frame border, else opposite the
object).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from abc_memory.boxes import Box, intersect
from abc_memory.contact.config import SkinConfig


@dataclass(frozen=True)
class ContactPoints:
    """Contact points in F_j pixels, or the reason there are none."""

    points: np.ndarray | None  # [m, 2] float32 (x, y)
    method: str  # "skin", "skin_dilated", "centre"
    skin_pixels: int
    reason: str | None = None
    detail: str = ""


def _int_box(box: Box, w: int, h: int, grow: float = 0.0) -> tuple[int, int, int, int]:
    x1 = int(np.clip(np.floor(box[0] - grow), 0, w))
    y1 = int(np.clip(np.floor(box[1] - grow), 0, h))
    x2 = int(np.clip(np.ceil(box[2] + grow), 0, w))
    y2 = int(np.clip(np.ceil(box[3] + grow), 0, h))
    return x1, y1, x2, y2


def ycrcb_rule(ycrcb: np.ndarray, cr_range, cb_range, min_luma) -> np.ndarray:
    """The explicit skin rule (Chai and Ngan 1999): a box in (Cr, Cb) above a least luma; boolean mask.

    The one implementation: contact points (:func:`rule_mask`) and the built-in detector use it.
    """
    y, cr, cb = ycrcb[..., 0], ycrcb[..., 1], ycrcb[..., 2]
    return (
        (y >= min_luma)
        & (cr >= cr_range[0])
        & (cr <= cr_range[1])
        & (cb >= cb_range[0])
        & (cb <= cb_range[1])
    )


def rule_mask(ycrcb: np.ndarray, config: SkinConfig) -> np.ndarray:
    """Explicit skin rule in YCrCb with the contact stage's bounds: boolean mask."""
    return ycrcb_rule(ycrcb, config.cr_range, config.cb_range, config.min_luma)


def _hist(crcb: np.ndarray, bins: int) -> np.ndarray:
    """Normalised, lightly smoothed 2-D Cr-Cb histogram of an [N, 2] uint8 array."""
    idx = (crcb.astype(np.int32) * bins) // 256
    h = np.zeros((bins, bins), np.float64)
    np.add.at(h, (idx[:, 0], idx[:, 1]), 1.0)
    h = cv2.GaussianBlur(h, (3, 3), 0.8)
    return h / max(h.sum(), 1e-12)


class SkinModel:
    """Per-frame Bayes skin classifier on Cr-Cb histograms (see module docstring)."""

    def __init__(self, bgr: np.ndarray, hand_box: Box, object_box: Box, config: SkinConfig):
        self.config = config
        self.ycrcb = cv2.cvtColor(bgr, cv2.COLOR_BGR2YCrCb)
        h, w = bgr.shape[:2]
        hx1, hy1, hx2, hy2 = _int_box(hand_box, w, h)
        ox1, oy1, ox2, oy2 = _int_box(object_box, w, h)
        in_hand = np.zeros((h, w), bool)
        in_hand[hy1:hy2, hx1:hx2] = True
        in_obj = np.zeros((h, w), bool)
        in_obj[oy1:oy2, ox1:ox2] = True
        rule = rule_mask(self.ycrcb, config)
        crcb = self.ycrcb[..., 1:]
        skin_train = crcb[in_hand & ~in_obj & rule]
        non_train = crcb[in_obj & ~in_hand]
        self.learned = len(skin_train) >= config.min_training_pixels and len(non_train) >= config.min_training_pixels
        if self.learned:
            ps = _hist(skin_train, config.histogram_bins)
            pn = _hist(non_train, config.histogram_bins)
            self.posterior = ps / np.maximum(ps + pn, 1e-12)  # equal priors
        else:
            self.posterior = None

    def mask(self, region: tuple[int, int, int, int]) -> np.ndarray:
        """Boolean skin mask of the pixels of ``region`` (x1, y1, x2, y2 ints)."""
        x1, y1, x2, y2 = region
        sub = self.ycrcb[y1:y2, x1:x2]
        m = rule_mask(sub, self.config)
        if self.posterior is not None:
            bins = self.config.histogram_bins
            idx = (sub[..., 1:].astype(np.int32) * bins) // 256
            post = self.posterior[idx[..., 0], idx[..., 1]]
            m &= post > self.config.posterior_threshold
        return m


def skin_mask(bgr: np.ndarray, hand_box: Box, object_box: Box, config: SkinConfig = SkinConfig()) -> np.ndarray:
    """Full-frame boolean mask of skin pixels inside hand box ∩ object box (empty if disjoint)."""
    h, w = bgr.shape[:2]
    out = np.zeros((h, w), bool)
    inter = intersect(hand_box, object_box)
    if inter is None:
        return out
    region = _int_box(inter, w, h)
    x1, y1, x2, y2 = region
    if x2 > x1 and y2 > y1:
        out[y1:y2, x1:x2] = SkinModel(bgr, hand_box, object_box, config).mask(region)
    return out


def occluder_mask(bgr: np.ndarray, reference: tuple[np.ndarray, np.ndarray] | None, hand_box: Box,
                  config: SkinConfig) -> np.ndarray | None:
    """Pixels of ``bgr`` (F_j) that differ from the clear frame: ``reference`` = ``(F_c, H)`` with H
    mapping F_j to F_c (see ``SkinConfig.occlusion_gate``); None when there is no reference."""
    if reference is None or not config.occlusion_gate:
        return None
    ref, H = reference
    h, w = bgr.shape[:2]
    try:
        Hi = np.linalg.inv(np.asarray(H, np.float64))
    except np.linalg.LinAlgError:
        return None
    kb = max(1, int(config.occlusion_blur_px)) | 1
    warped = cv2.warpPerspective(cv2.GaussianBlur(ref, (kb, kb), 0), Hi, (w, h), flags=cv2.INTER_LINEAR)
    valid = cv2.warpPerspective(np.full(ref.shape[:2], 255, np.uint8), Hi, (w, h), flags=cv2.INTER_NEAREST)
    valid = cv2.erode(valid, np.ones((2 * kb + 1, 2 * kb + 1), np.uint8)) > 0
    img = cv2.GaussianBlur(bgr, (kb, kb), 0).astype(np.float32)
    warped = warped.astype(np.float32)
    # F_c at F_j's exposure: one gain per channel, the median ratio outside the hand box (grown: it is loose)
    outside = valid.copy()
    x1, y1, x2, y2 = _int_box(hand_box, w, h, grow=float(config.occlusion_hand_margin_px))
    outside[y1:y2, x1:x2] = False
    if outside.sum() > 100:
        warped *= np.median(img[outside] / np.maximum(warped[outside], 1.0), axis=0)
    tol = np.ones((max(1, int(config.occlusion_tolerance_px)),) * 2, np.uint8)
    diff = np.maximum(cv2.erode(warped, tol) - img, img - cv2.dilate(warped, tol)).max(axis=2)
    changed = (diff > config.occlusion_threshold) | ~valid  # unknown: left to the colour
    if config.occlusion_grow_px > 0:
        g = 2 * int(config.occlusion_grow_px) + 1
        changed = cv2.dilate(changed.astype(np.uint8), np.ones((g, g), np.uint8)) > 0
    return changed


def contact_points(
    bgr: np.ndarray,
    hand_box: Box,
    object_box: Box,
    config: SkinConfig,
    rng: np.random.Generator,
    reference: tuple[np.ndarray, np.ndarray] | None = None,
) -> ContactPoints:
    """Sample ``n_contact_points`` skin pixels of hand box ∩ object box at F_j (seeded by ``rng``).

    ``reference``: ``(F_c, H)``, the clear frame and the homography F_j -> F_c; with
    ``occlusion_gate`` only skin pixels where F_j differs from F_c count (the hand covers the object
    at F_j; a skin-coloured object looks the same in both)."""
    h, w = bgr.shape[:2]
    model = SkinModel(bgr, hand_box, object_box, config)
    occluder = occluder_mask(bgr, reference, hand_box, config)
    inter = intersect(hand_box, object_box)
    attempts: list[tuple[str, float]] = [("skin", 0.0)]
    if config.fallback != "reject":
        attempts.append(("skin_dilated", float(config.dilate_px)))
    region_box = inter
    for method, grow in attempts:
        if inter is None:
            # Boxes only touch: grow both by ``grow`` and see if they overlap then.
            region_box = intersect(_grow(hand_box, grow), _grow(object_box, grow)) if grow > 0 else None
        else:
            region_box = _grow(inter, grow)
        if region_box is None:
            continue
        region = _int_box(region_box, w, h)
        x1, y1, x2, y2 = region
        if x2 <= x1 or y2 <= y1:
            continue
        m = model.mask(region)
        if occluder is not None:
            gated = m & occluder[y1:y2, x1:x2]
            if gated.sum() >= max(config.min_skin_pixels, config.occlusion_min_share * m.sum()):
                m = gated
        ys, xs = np.nonzero(m)
        if len(xs) >= config.min_skin_pixels:
            xs, ys = fingertip_pixels(xs + x1 + 0.5, ys + y1 + 0.5, hand_box, object_box, (h, w), config, model)
            xs, ys = xs - x1 - 0.5, ys - y1 - 0.5
            n = min(config.n_contact_points, len(xs))
            pick = rng.choice(len(xs), size=n, replace=False)
            pts = np.stack([xs[pick] + x1 + 0.5, ys[pick] + y1 + 0.5], axis=1).astype(np.float32)
            return ContactPoints(pts, method, int(m.sum()))
    if region_box is not None and config.fallback == "dilate_then_centre":
        base = inter if inter is not None else region_box
        cx, cy = (base[0] + base[2]) / 2, (base[1] + base[3]) / 2
        return ContactPoints(np.array([[cx, cy]], np.float32), "centre", 0)
    if inter is None and region_box is None:
        return ContactPoints(
            None, "none", 0, "hand_object_boxes_disjoint",
            f"hand box {_fmt(hand_box)} does not overlap object box {_fmt(object_box)}",
        )
    return ContactPoints(
        None, "none", 0, "no_skin_pixels",
        f"fewer than {config.min_skin_pixels} skin pixels in hand box ∩ object box {_fmt(inter or region_box)}",
    )


def wrist_direction(model: SkinModel, hand_box: Box, shape: tuple[int, int], config: SkinConfig) -> np.ndarray | None:
    """Unit vector away from the hand-box edge the forearm leaves through, or None.

    The box holds the hand; the forearm goes on past one edge, so the strip of
    ``wrist_strip_px`` just outside that edge is skin along the forearm's width, while outside
    the fingertip edges lies object or table. The outside strip with the most skin, if it holds
    ``min_skin_pixels``, is the wrist side.
    """
    h, w = shape
    x1, y1, x2, y2 = _int_box(hand_box, w, h)
    k = max(1, int(config.wrist_strip_px))
    if x2 <= x1 or y2 <= y1:
        return None
    strips = {
        (1.0, 0.0): (max(0, x1 - k), y1, x1, y2),  # skin left of the box -> fingers point right
        (-1.0, 0.0): (x2, y1, min(w, x2 + k), y2),
        (0.0, 1.0): (x1, max(0, y1 - k), x2, y1),
        (0.0, -1.0): (x1, y2, x2, min(h, y2 + k)),
    }
    counts = {d: int(model.mask(r).sum()) if r[2] > r[0] and r[3] > r[1] else 0 for d, r in strips.items()}
    best = max(counts, key=lambda d: (counts[d], d))
    if counts[best] < config.min_skin_pixels:
        return None
    return np.array(best)


def finger_direction(
    hand_box: Box, object_box: Box, shape: tuple[int, int], config: SkinConfig, model: SkinModel | None = None
) -> np.ndarray | None:
    """Unit vector from the wrist towards the fingertips in image pixels, or None when unknown.

    With ``wrist_from_skin`` and a skin model, the edge the forearm leaves through (``wrist_direction``)
    decides; otherwise the frame border and the reach below.

    The arm enters the frame where the hand box touches the frame border (within
    ``wrist_border_px``): the fingers point away from those borders. Without a border the hand
    reaches towards the object: the direction is hand-box centre -> object-box centre.
    ``finger_direction_mix`` blends the two when both exist (0 = border only, 1 = object only).
    """
    if config.wrist_from_skin and model is not None:
        d = wrist_direction(model, hand_box, shape, config)
        if d is not None:
            return d
    h, w = shape
    m = config.wrist_border_px
    border = np.zeros(2)
    if hand_box[0] <= m:
        border[0] += 1
    if hand_box[2] >= w - m:
        border[0] -= 1
    if hand_box[1] <= m:
        border[1] += 1
    if hand_box[3] >= h - m:
        border[1] -= 1
    hc = np.array([(hand_box[0] + hand_box[2]) / 2, (hand_box[1] + hand_box[3]) / 2])
    oc = np.array([(object_box[0] + object_box[2]) / 2, (object_box[1] + object_box[3]) / 2])
    reach = oc - hc
    nb, nr = np.linalg.norm(border), np.linalg.norm(reach)
    if nb > 0 and nr > 1e-6:
        d = (1 - config.finger_direction_mix) * border / nb + config.finger_direction_mix * reach / nr
    elif nb > 0:
        d = border / nb
    elif nr > 1e-6:
        d = reach / nr
    else:
        return None
    n = np.linalg.norm(d)
    return d / n if n > 1e-6 else None


def fingertip_pixels(
    xs: np.ndarray, ys: np.ndarray, hand_box: Box, object_box: Box, shape: tuple[int, int], config: SkinConfig,
    model: SkinModel | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """The skin pixels at the fingertip end of the contact region (``fingertip_quantile``).

    Not in the paper: skin inside hand box ∩ object box includes palm and wrist, which lie over
    the object in the image without touching it; fingertips do. Pixels are ranked by their
    position along the wrist -> fingertip direction and those at or beyond the quantile are kept.
    0 keeps them all (the paper's rule); so does an unknown direction. Only applied when at least
    ``fingertip_min_hand_inside`` of the hand box lies in the object box (objects larger than the
    hand: drawers, doors, pans), where hand box ∩ object box holds the whole hand; around a small
    object the fingers wrap it and all skin in the overlap touches.
    """
    q = config.fingertip_quantile
    if q <= 0 or len(xs) < config.min_skin_pixels:
        return xs, ys
    inter = intersect(hand_box, object_box)
    hand_area = max((hand_box[2] - hand_box[0]) * (hand_box[3] - hand_box[1]), 1e-9)
    if inter is None or (inter[2] - inter[0]) * (inter[3] - inter[1]) / hand_area < config.fingertip_min_hand_inside:
        return xs, ys  # the object box already cuts the hand down to where it touches
    d = finger_direction(hand_box, object_box, shape, config, model)
    if d is None:
        return xs, ys
    proj = xs * d[0] + ys * d[1]
    keep = proj >= np.quantile(proj, q)
    if keep.sum() < config.min_skin_pixels:
        return xs, ys
    return xs[keep], ys[keep]


def _grow(box: Box, px: float) -> Box:
    return (box[0] - px, box[1] - px, box[2] + px, box[3] + px)


def _fmt(box) -> str:
    return "[" + ", ".join(f"{v:.0f}" for v in box) + "]"
