"""Which object each hand holds, as the ``epic_kitchens.hoa`` library decides it.

For a hand in object contact (portable or stationary) the object is the one whose
box centre is nearest to ``hand centre + offset`` (Shan et al.'s offset vector
points from the hand to the object it touches). When the offset is zero or absent
(detectors that do not predict it), the fallback is the object with the largest
intersection over the hand box, then the nearest centre. Hands that are not in
object contact (no contact, self, other person) and frames without objects get
``None``. Scores below the thresholds are ignored, as in the library.
"""

from __future__ import annotations

from dataclasses import dataclass

from abc_memory.detections.types import FrameDetections, HandDetection, ObjectDetection


@dataclass(frozen=True)
class MatchConfig:
    #: objects scoring below this are not candidates (hoa library's ``object_threshold``)
    object_threshold: float = 0.0
    #: hands scoring below this are not matched (the library's ``hand_threshold``, default 0)
    hand_threshold: float = 0.0
    #: an offset shorter than this (pixels) counts as absent: fall back to box overlap
    min_offset_px: float = 1e-3


def _intersection(a, b) -> float:
    w = min(a[2], b[2]) - max(a[0], b[0])
    h = min(a[3], b[3]) - max(a[1], b[1])
    return max(0.0, w) * max(0.0, h)


def match_object(hand: HandDetection, objects, config: MatchConfig = MatchConfig()) -> ObjectDetection | None:
    """The object ``hand`` is in contact with, or None."""
    if not hand.in_object_contact or hand.score < config.hand_threshold:
        return None
    cands = [o for o in objects if o.score >= config.object_threshold]
    if not cands:
        return None
    hx, hy = hand.centre
    dx, dy = hand.offset
    if (dx * dx + dy * dy) ** 0.5 >= config.min_offset_px:
        ex, ey = hx + dx, hy + dy
        return min(cands, key=lambda o: (o.centre[0] - ex) ** 2 + (o.centre[1] - ey) ** 2)
    area = max((hand.box[2] - hand.box[0]) * (hand.box[3] - hand.box[1]), 1e-9)

    def key(o: ObjectDetection):
        d2 = (o.centre[0] - hx) ** 2 + (o.centre[1] - hy) ** 2
        return (-_intersection(hand.box, o.box) / area, d2)

    return min(cands, key=key)


def match_hands_to_objects(
    det: FrameDetections, config: MatchConfig = MatchConfig()
) -> list[tuple[HandDetection, ObjectDetection | None]]:
    """One ``(hand, object or None)`` pair per hand, in the frame's hand order."""
    return [(h, match_object(h, det.objects, config)) for h in det.hands]
