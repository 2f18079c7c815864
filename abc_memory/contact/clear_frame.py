"""The clear frame F_c: the sharpest frame near F_j where the object is whole and not occluded.

The object of the event is followed outwards from F_j, frame by frame, through
its detected boxes (greatest IoU with the previous box). Within the window,
candidates are the frames where its box is inside the frame (not cut by the
border) and no hand box covers more than ``max_occlusion`` of it; the winner has
the highest variance of the Laplacian inside the object box (sharpness).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import cv2
import numpy as np

from abc_memory.boxes import Box, iou
from abc_memory.contact.config import ClearFrameConfig, SkinConfig
from abc_memory.contact.skin import rule_mask
from abc_memory.detections.types import FrameDetections


@dataclass(frozen=True)
class ClearFrame:
    frame: int | None
    object_box: Box | None
    blur_score: float
    candidates: int
    reason: str | None = None
    detail: str = ""


def occlusion(obj: Box, hands: Sequence[Box]) -> float:
    """Largest fraction of the object box covered by one hand box."""
    area = max((obj[2] - obj[0]) * (obj[3] - obj[1]), 1e-9)
    worst = 0.0
    for h in hands:
        ix = max(0.0, min(obj[2], h[2]) - max(obj[0], h[0]))
        iy = max(0.0, min(obj[3], h[3]) - max(obj[1], h[1]))
        worst = max(worst, ix * iy / area)
    return worst


def skin_occlusion(bgr: np.ndarray, box: Box, hands: Sequence[Box], skin: SkinConfig) -> float:
    """Fraction of ``box`` covered by skin pixels that lie inside some hand box."""
    h, w = bgr.shape[:2]
    x1, y1 = int(max(0, np.floor(box[0]))), int(max(0, np.floor(box[1])))
    x2, y2 = int(min(w, np.ceil(box[2]))), int(min(h, np.ceil(box[3])))
    if x2 <= x1 or y2 <= y1:
        return 0.0
    inside = np.zeros((y2 - y1, x2 - x1), bool)
    for hb in hands:
        hx1, hy1 = int(max(x1, np.floor(hb[0]))), int(max(y1, np.floor(hb[1])))
        hx2, hy2 = int(min(x2, np.ceil(hb[2]))), int(min(y2, np.ceil(hb[3])))
        if hx2 > hx1 and hy2 > hy1:
            inside[hy1 - y1 : hy2 - y1, hx1 - x1 : hx2 - x1] = True
    if not inside.any():
        return 0.0
    ycrcb = cv2.cvtColor(bgr[y1:y2, x1:x2], cv2.COLOR_BGR2YCrCb)
    return float((rule_mask(ycrcb, skin) & inside).sum()) / inside.size


def laplacian_variance(bgr: np.ndarray, box: Box) -> float:
    """Variance of the Laplacian of the grey image inside ``box`` (the usual sharpness measure)."""
    h, w = bgr.shape[:2]
    x1, y1 = int(max(0, np.floor(box[0]))), int(max(0, np.floor(box[1])))
    x2, y2 = int(min(w, np.ceil(box[2]))), int(min(h, np.ceil(box[3])))
    if x2 - x1 < 3 or y2 - y1 < 3:
        return 0.0
    grey = cv2.cvtColor(bgr[y1:y2, x1:x2], cv2.COLOR_BGR2GRAY)
    return float(cv2.Laplacian(grey, cv2.CV_64F).var())


def track_object(
    detections: Mapping[int, FrameDetections],
    start_frame: int,
    start_box: Box,
    frames: Sequence[int],
    config: ClearFrameConfig,
) -> dict[int, Box]:
    """Boxes of the event's object in ``frames`` (walked outwards from ``start_frame``)."""
    track = {start_frame: tuple(start_box)}
    for step in (1, -1):
        last, gap = tuple(start_box), 0
        for t in (f for f in (frames if step == 1 else reversed(frames)) if (f - start_frame) * step > 0):
            det = detections.get(t)
            best, best_iou = None, config.track_min_iou
            for o in det.objects if det else ():
                v = iou(last, tuple(o.box))
                if v >= best_iou:
                    best, best_iou = tuple(o.box), v
            if best is None:
                gap += 1
                if gap > config.track_max_gap:
                    break
                continue
            track[t], last, gap = best, best, 0
    return track


def _contact_region(box: Box, rel: Box, grow: float) -> Box:
    """``rel`` (fractions of the object box) placed in ``box``, grown by ``grow`` of its own size."""
    w, h = box[2] - box[0], box[3] - box[1]
    x1, y1 = box[0] + rel[0] * w, box[1] + rel[1] * h
    x2, y2 = box[0] + rel[2] * w, box[1] + rel[3] * h
    gx, gy = grow * (x2 - x1), grow * (y2 - y1)
    return (x1 - gx, y1 - gy, x2 + gx, y2 + gy)


def window_frames(frames: Mapping[int, np.ndarray] | Sequence[np.ndarray], lo: int, hi: int) -> list[int]:
    """The frame numbers in ``[lo, hi]`` that ``frames`` holds: a sequence holds ``0..len-1``; a mapping
    (a :class:`~abc_memory.sources.windows.FrameWindow` of a long recording) holds its keys, which may
    have gaps (a folder of every 6th frame, a frame that did not decode)."""
    if isinstance(frames, Mapping) or hasattr(frames, "indices"):
        keys = frames.indices() if hasattr(frames, "indices") else sorted(frames)
        return [int(t) for t in keys if lo <= t <= hi]
    return list(range(max(0, lo), min(len(frames) - 1, hi) + 1))


def choose_clear_frame(
    frames: Mapping[int, np.ndarray] | Sequence[np.ndarray],
    detections: Mapping[int, FrameDetections],
    frame_contact: int,
    object_box: Box,
    config: ClearFrameConfig = ClearFrameConfig(),
    contact_box: Box | None = None,
    skin: SkinConfig | None = None,
    contact_run: tuple[int, int] | None = None,
) -> ClearFrame:
    """Pick F_c in [F_j - window_before, F_j + window_after]; ``frames`` indexable by frame number
    (a list of a clip's frames, or a mapping of the frames a window holds: see :func:`window_frames`).

    ``contact_box`` (hand box ∩ object box at F_j) marks where the contact will be:
    a frame qualifies only if no hand covers that region (placed in the frame's object
    box at the same relative position, grown by ``contact_region_grow``). It also
    enables the fallback for objects larger than a hand (doors, drawers): when no
    frame has the whole object box free of hands, a free contact region suffices.

    With ``skin`` (a :class:`SkinConfig`), occlusion counts the skin pixels (explicit
    rule) where a hand box overlaps the region rather than the whole overlap: hand
    boxes are loose (a wrist, a spread hand) and often overlap an object they do
    not cover. Frames of ``contact_run`` (the event's first and last frame) never
    qualify: a hand in contact is over the object, whatever its box says.
    """
    lo, hi = frame_contact - config.window_before, frame_contact + config.window_after
    window = window_frames(frames, lo, hi)
    lo, hi = (window[0], window[-1]) if window else (max(0, lo), hi)
    track = track_object(detections, frame_contact, object_box, window, config)
    rel = None
    if contact_box is not None:
        ow, oh = max(object_box[2] - object_box[0], 1e-9), max(object_box[3] - object_box[1], 1e-9)
        rel = ((contact_box[0] - object_box[0]) / ow, (contact_box[1] - object_box[1]) / oh,
               (contact_box[2] - object_box[0]) / ow, (contact_box[3] - object_box[1]) / oh)
    strict: list[tuple[float, int, int, Box]] = []
    loose: list[tuple[float, int, int, Box]] = []
    cut = occluded = 0
    for t in sorted(track):
        if contact_run is not None and contact_run[0] <= t <= contact_run[1]:
            occluded += 1
            continue
        box = track[t]
        img = frames[t]
        h, w = img.shape[:2]
        m = config.border_margin_px
        if box[0] < m or box[1] < m or box[2] > w - m or box[3] > h - m:
            cut += 1
            continue
        det = detections.get(t)
        hands = [tuple(hd.box) for hd in det.hands] if det else []
        # Ties go to the frame nearest F_j, then the earlier one: deterministic.
        cover = occlusion if skin is None else (lambda b, hs, img=img: skin_occlusion(img, b, hs, skin))
        region_free = rel is None or cover(_contact_region(box, rel, config.contact_region_grow), hands) <= \
            config.max_occlusion
        if not region_free:
            occluded += 1
        elif cover(box, hands) <= config.max_occlusion:
            strict.append((laplacian_variance(img, box), -abs(t - frame_contact), -t, box))
        elif rel is not None:
            loose.append((laplacian_variance(img, box), -abs(t - frame_contact), -t, box))
        else:
            occluded += 1
    pool = strict or loose
    if not pool:
        return ClearFrame(
            None, None, 0.0, 0, "no_clear_frame",
            f"object tracked in {len(track)} frame(s) of window [{lo}, {hi}]: "
            f"{cut} cut by the border, {occluded} with a hand over it or over the contact region",
        )
    top = max(c[0] for c in pool)
    # Among the frames nearly as sharp as the sharpest, the one nearest F_j: a shorter chain
    # drifts less and sees less parallax of points above the table plane.
    near = [c for c in pool if c[0] >= (1.0 - config.sharpness_tolerance) * top]
    score, _, neg_t, box = max(near, key=lambda c: (c[1], c[2]) if config.sharpness_tolerance > 0 else c[:3])
    return ClearFrame(-neg_t, box, score, len(pool))
