"""One contact event in, its affordance (crop + points in crop pixels) or the reason there is none out.

This is Robo-ABC Sec. 3.1 for a single event, on the frames of its window only
(:func:`event_window`): the clear frame F_c before the touch, the homography chain
F_j -> F_c, the skin contact points at F_j mapped to F_c, the mean and the 5
points within 4 px, the crop of F_c. Nothing here depends on the rest of the
recording, so an event gives the same memory whether it is built from a 3-second
clip or from the hour of video it was cut from (tested).

The event's random draws (which skin pixels, which 5 points) come from a
generator seeded by the build seed and by what the event sees: the pixels of F_j,
the hand's side and box (:func:`event_rng`). The same event in another container
or at another frame number draws the same points; two events never share draws
unless they see the same pixels.
"""

from __future__ import annotations

import hashlib
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from abc_memory.contact.config import BuildConfig
from abc_memory.contact.events import ContactEvent


@dataclass
class EventResult:
    """What one event gave: the pieces of a memory record, or a reject (stage, reason, frame, detail)."""

    event: ContactEvent
    clear: object | None = None  # clear_frame.ClearFrame
    chain: object | None = None  # homography.ChainResult
    affordance: object | None = None  # postprocess.Affordance
    reject: tuple[str, str, int | None, str] | None = None

    @property
    def ok(self) -> bool:
        return self.reject is None


def event_window(event: ContactEvent, config: BuildConfig) -> tuple[int, int]:
    """``[lo, hi]``: every frame the event may read (the clear-frame window around F_j, which holds the
    homography chain's frames and the crop's frame too)."""
    fj = event.frame_contact
    return max(0, fj - config.clear_frame.window_before), fj + config.clear_frame.window_after


def event_rng(seed: int, frame_bgr: np.ndarray, side: str, hand_box) -> np.random.Generator:
    """Per-event generator: the seed and what the event sees, not where it sits in which file."""
    h = hashlib.sha256(f"{int(seed)}\0{side}\0".encode())
    h.update(np.round(np.asarray(hand_box, np.float64), 3).tobytes())
    h.update(np.ascontiguousarray(frame_bgr).tobytes())
    return np.random.default_rng(int.from_bytes(h.digest()[:8], "little"))


def extract_event(event: ContactEvent, frames, detections: Mapping, config: BuildConfig, cache) -> EventResult:
    """The affordance of ``event`` from ``frames`` (its window: a mapping or a clip's list of frames).

    ``detections`` maps frame -> ``FrameDetections`` (at least over the window);
    ``cache`` is a :class:`~abc_memory.contact.homography.FeatureCache` shared by
    the events of one source (neighbouring events share frames).
    """
    from abc_memory.boxes import intersect
    from abc_memory.contact.clear_frame import choose_clear_frame, window_frames
    from abc_memory.contact.homography import amodal_box, apply_homography, chain_homography
    from abc_memory.contact.postprocess import postprocess
    from abc_memory.contact.skin import contact_points

    fj = event.frame_contact
    lo, hi = event_window(event, config)
    held = window_frames(frames, lo, hi)
    if fj not in held:
        return EventResult(event, reject=("decode", "contact_frame_missing", fj,
                                          f"F_j={fj}: the contact frame is not in the source or does not decode"))
    first = event.first
    cf = choose_clear_frame(frames, detections, fj, first.object_box, config.clear_frame,
                            contact_box=intersect(first.hand_box, first.object_box),
                            skin=config.skin if config.clear_frame.skin_occlusion else None,
                            contact_run=(event.start_frame, event.end_frame))
    if cf.frame is None:
        return EventResult(event, cf, reject=("clear_frame", cf.reason, fj, cf.detail))
    hand_boxes = {}
    for t in held:
        det = detections.get(t)
        hand_boxes[t] = [tuple(hd.box) for hd in det.hands] if det is not None else []
    chain = chain_homography(frames, hand_boxes, fj, cf.frame, config.homography, cache)
    if chain.H is None:
        return EventResult(event, cf, chain, reject=("homography", chain.reason, chain.frame,
                                                      f"F_j={fj} -> F_c={cf.frame}: {chain.detail}"))
    rng = event_rng(config.seed, frames[fj], event.side, first.hand_box)
    region_box = first.object_box
    if config.skin.amodal_object_box:
        region_box = amodal_box(region_box, cf.object_box, chain.H)
    cp = contact_points(frames[fj], first.hand_box, region_box, config.skin, rng,
                        reference=(frames[cf.frame], chain.H))
    if cp.points is None:
        return EventResult(event, cf, chain, reject=("contact_points", cp.reason, fj, cp.detail))
    mapped = apply_homography(chain.H, cp.points)
    aff = postprocess(mapped, frames[cf.frame], cf.object_box, config.postprocess, rng)
    if aff.reason:
        return EventResult(event, cf, chain, aff, reject=("crop", aff.reason, cf.frame, aff.detail))
    return EventResult(event, cf, chain, aff)
