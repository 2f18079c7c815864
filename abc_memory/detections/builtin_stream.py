"""The built-in detector over a recording of any length: one streaming pass, bounded spans.

The clip-level detector (:class:`~abc_memory.detections.builtin.BuiltinDetector`)
compares frames across a whole clip: every frame registered onto the first, the
hand's reach and rest, a reference frame before the reach against the end of the
clip. Over an hour those comparisons mean nothing and the frames do not fit in
memory, so a long recording is decoded once, frame by frame, at the detector's
work resolution, and cut into **spans** that each hold one stretch of activity:

* a **hand episode** is a run of frames with a hand in view (``span_max_gap``
  frames without one are bridged); its span starts ``span_pad_before`` frames
  before the first hand (the object before the reach: the reference frame) and
  ends ``span_pad_after`` frames after the last;
* a **scene cut** (a recording made of several takes; the camera switched off and
  on) ends an episode: consecutive frames whose 32x18 grey thumbnails differ by
  more than ``cut_threshold`` (head motion within a take stays far below);
* an episode longer than ``span_max_frames`` is cut into spans of that length
  overlapping by ``span_overlap_frames``; an event found in two overlapping spans
  (same hand, F_j within ``span_dedupe_frames``) is kept once, from the first.

A source of at most ``span_max_frames`` frames is one span, so a clip is detected
exactly as :meth:`BuiltinDetector.detect` does. Per span, the clip path runs, the
contact events are found, and only the detections of the frames around each
event (its extraction window) are kept: memory is one span of work-resolution
frames (about 0.25 MB a frame at the default 320 px) plus the events' windows.

What changes for long recordings: the clip path's one-grasp rule holds per span,
so two grasps in one hand episode shorter than a span give one event (footage
where hands never leave the view becomes ``span_max_frames`` windows, and grasps
closer than a span apart are missed but one); the object must have moved by the
end of its span, not of the recording; the reach is searched within the span. A
decoding failure ends the pass: events found before it are kept.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from abc_memory.detections.builtin import BuiltinDetector, PreparedFrame
from abc_memory.detections.track import MemoryTrack
from abc_memory.sources.base import FrameSource, FrameSourceError


@dataclass
class StreamResult:
    """Events of a recording, the detections of their windows, and what the pass saw."""

    events: list
    track: MemoryTrack
    spans: list[tuple[int, int]] = field(default_factory=list)
    damage: FrameSourceError | None = None
    frames_decoded: int = 0


def thumbnail(small: np.ndarray) -> np.ndarray:
    import cv2

    grey = cv2.cvtColor(small, cv2.COLOR_BGR2GRAY) if small.ndim == 3 else small
    return cv2.resize(grey, (32, 18), interpolation=cv2.INTER_AREA).astype(np.float32)


def cut_score(a: np.ndarray, b: np.ndarray) -> float:
    """Mean absolute grey difference of two thumbnails (0-255)."""
    return float(np.abs(a - b).mean())


def detect_stream(
    detector: BuiltinDetector,
    source: FrameSource,
    event_config,
    window: Callable[[int], tuple[int, int]],
    progress: Callable[[int, int, int], None] | None = None,
) -> StreamResult:
    """Run ``detector`` over ``source`` in spans; keep the detections of ``window(F_j)`` of each event.

    ``window`` maps a contact frame to the frames its extraction reads (``[lo, hi]``);
    ``progress(frames_done, frames_total, events)`` is called now and then.
    """
    from abc_memory.contact.events import find_events

    cfg = detector.config
    total = len(source)
    result = StreamResult([], MemoryTrack({}, source.width or 1, source.height or 1))
    span: list[tuple[int, PreparedFrame]] = []
    pre: deque[tuple[int, PreparedFrame]] = deque(maxlen=max(0, cfg.span_pad_before))
    one_span = total <= cfg.span_max_frames
    active, last_hand, prev_thumb = False, -1, None

    def flush(frames: list[tuple[int, PreparedFrame]]) -> None:
        if not frames:
            return
        idx = [i for i, _ in frames]
        dets = detector.detect_prepared(idx, [p.shape for _, p in frames], [p.small for _, p in frames],
                                        [p.scale for _, p in frames], [p.skin for _, p in frames],
                                        [p.hands for _, p in frames])
        result.spans.append((idx[0], idx[-1]))
        keep: dict[int, object] = {}
        for ev in find_events(dets, event_config):
            if any(e.side == ev.side and abs(e.frame_contact - ev.frame_contact) <= cfg.span_dedupe_frames
                   for e in result.events[-8:]):
                continue
            result.events.append(ev)
            lo, hi = window(ev.frame_contact)
            keep.update({f: d for f, d in dets.items() if lo <= f <= hi})
        result.track.update(keep)

    try:
        for index, _, bgr in source.iter_frames():
            prep = detector.prepare(bgr)
            result.frames_decoded += 1
            if progress is not None and result.frames_decoded % 500 == 0:
                progress(result.frames_decoded, total, len(result.events))
            if one_span:
                span.append((index, prep))
                continue
            thumb = thumbnail(prep.small)
            if prev_thumb is not None and cut_score(thumb, prev_thumb) > cfg.cut_threshold:
                if active:
                    flush(span)
                span, active = [], False
                pre.clear()
            prev_thumb = thumb
            item = (index, prep)
            if not active:
                if prep.hands:
                    active, last_hand = True, index
                    span = [*pre, item]
                    pre.clear()
                else:
                    pre.append(item)
                continue
            span.append(item)
            if prep.hands:
                last_hand = index
            if index - last_hand > max(cfg.span_max_gap, cfg.span_pad_after):
                tail = [x for x in span if x[0] > last_hand + cfg.span_pad_after]
                flush([x for x in span if x[0] <= last_hand + cfg.span_pad_after])
                span, active = [], False
                pre.extend(tail)
            elif len(span) >= cfg.span_max_frames:
                flush(span)
                span = span[-cfg.span_overlap_frames:] if cfg.span_overlap_frames > 0 else []
    except FrameSourceError as exc:
        result.damage = exc
    if one_span or active:
        flush(span)
    if progress is not None:
        progress(result.frames_decoded, total, len(result.events))
    result.events.sort(key=lambda e: (e.frame_contact, e.side))
    return result
