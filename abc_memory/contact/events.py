"""Contact events: a hand in portable/stationary contact with its matched object, smoothed over frames.

One event per (hand side, contiguous contact run). Single-frame flicker of the
contact state is bridged (``max_gap_frames``) and short runs are dropped
(``min_run_frames``); F_j is the first frame of the run, where the hand first
touches the object.

The detections can be a stream (a long recording's
:meth:`~abc_memory.detections.track.DetectionTrack.scan`, in any frame order):
per contact frame only the frame number and side are kept (a few bytes), and
each event keeps its first contact, so an hour of video in contact most of the
time costs megabytes, not a Python object per frame. Gaps are measured in frame
numbers, so a folder of every 6th frame bridges less than a full-rate one.
"""

from __future__ import annotations

from array import array
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass

from abc_memory.boxes import Box
from abc_memory.contact.config import EventConfig
from abc_memory.detections.types import FrameDetections


@dataclass(frozen=True)
class Contact:
    """One hand touching one object in one frame."""

    frame: int
    side: str
    state: str
    hand_box: Box
    object_box: Box


@dataclass(frozen=True)
class ContactEvent:
    """A contiguous run of contact frames of one hand; ``frame_contact`` is F_j, ``first`` its contact."""

    side: str
    start_frame: int
    end_frame: int
    first: Contact
    n_frames: int = 1  # contact frames in the run (bridged gaps not counted)

    @property
    def frame_contact(self) -> int:
        return self.first.frame


def _default_matcher(det: FrameDetections):
    from abc_memory.detections import match_hands_to_objects

    return match_hands_to_objects(det)


def frame_contacts(
    det: FrameDetections,
    config: EventConfig,
    matcher: Callable[[FrameDetections], list] | None = None,
) -> list[Contact]:
    """The hands of one frame that touch a matched object (one per side: the best-scoring hand).

    ``matcher`` returns ``(hand, object or None)`` pairs; the default is
    :func:`abc_memory.detections.match_hands_to_objects` (offset-nearest object)."""
    matcher = matcher or _default_matcher
    best: dict[str, tuple[float, Contact]] = {}
    for hand, obj in matcher(det):
        if obj is None or hand.state not in config.contact_states:
            continue
        if hand.score < config.min_hand_score or obj.score < config.min_object_score:
            continue
        c = Contact(det.frame, hand.side, hand.state, tuple(hand.box), tuple(obj.box))
        if hand.side not in best or hand.score > best[hand.side][0]:
            best[hand.side] = (hand.score, c)
    return [c for _, c in sorted(best.values(), key=lambda sc: sc[1].side)]


def _runs(frames: list[int], max_gap: int) -> list[list[int]]:
    runs: list[list[int]] = []
    for f in sorted(frames):
        if runs and f - runs[-1][-1] <= max_gap + 1:
            runs[-1].append(f)
        else:
            runs.append([f])
    return runs


def find_events(
    detections: Mapping[int, FrameDetections] | Iterable[FrameDetections],
    config: EventConfig = EventConfig(),
    matcher: Callable[[FrameDetections], object] | None = None,
) -> list[ContactEvent]:
    """All contact events of a clip or recording, ordered by F_j then side.

    ``detections``: a mapping frame -> detections, or an iterable of ``FrameDetections``
    (a stream; any order). Only contact frames are remembered, compactly."""
    stream = (detections[f] for f in sorted(detections)) if isinstance(detections, Mapping) else detections
    frames_by_side: dict[str, array] = {}
    # The contacts that may start a run. A contact within max_gap + 1 frames after an earlier contact of
    # its side is mid-run whatever else arrives (more frames only join runs), so in a stream in frame
    # order it is dropped; a stream out of order keeps every contact (safe, and rare).
    starts: dict[str, dict[int, Contact]] = {}
    last: dict[str, int] = {}
    in_order, prev = True, None
    for det in stream:
        if prev is not None and det.frame < prev:
            in_order = False
        prev = det.frame
        for c in frame_contacts(det, config, matcher):
            frames_by_side.setdefault(c.side, array("q")).append(c.frame)
            lf = last.get(c.side)
            if not in_order or lf is None or c.frame - lf > config.max_gap_frames + 1:
                starts.setdefault(c.side, {})[c.frame] = c
            last[c.side] = c.frame if lf is None else max(lf, c.frame)
    events = []
    for side, frames in frames_by_side.items():
        for start, end, count in _runs_compact(frames, config.max_gap_frames):
            if end - start + 1 < config.min_run_frames:
                continue
            events.append(ContactEvent(side, start, end, starts[side][start], count))
    events.sort(key=lambda e: (e.frame_contact, e.side))
    return events


def _runs_compact(frames: array, max_gap: int) -> list[tuple[int, int, int]]:
    """``(start, end, count)`` of each run of ``frames`` (sorted here; gaps up to ``max_gap`` bridged)."""
    import numpy as np

    if not frames:
        return []
    f = np.unique(np.frombuffer(frames, dtype=np.int64))
    breaks = np.flatnonzero(np.diff(f) > max_gap + 1)
    starts = np.concatenate([[0], breaks + 1])
    ends = np.concatenate([breaks, [len(f) - 1]])
    return [(int(f[a]), int(f[b]), int(b - a + 1)) for a, b in zip(starts, ends)]


def anchor_on_held_frames(
    events: list[ContactEvent],
    held: Callable[[int], bool],
    detections: Mapping[int, FrameDetections],
    config: EventConfig = EventConfig(),
    matcher: Callable[[FrameDetections], object] | None = None,
) -> tuple[list[ContactEvent], list[ContactEvent]]:
    """Events whose F_j the source holds, and the others moved onto the first frame of their run it holds.

    A frame folder of every 6th frame (or with gaps) often lacks the first contact
    frame that full-rate detections name; its contact then starts, as far as these
    frames can tell, at the first held frame of the run whose detections still show
    the hand on the object. Returns ``(events, unanchored)``: the second list holds
    events whose run has no such frame at all."""
    out, lost = [], []
    for ev in events:
        if held(ev.frame_contact):
            out.append(ev)
            continue
        moved = None
        for f in range(ev.frame_contact + 1, ev.end_frame + 1):
            if not held(f) or f not in detections:
                continue
            c = next((c for c in frame_contacts(detections[f], config, matcher) if c.side == ev.side), None)
            if c is not None:
                moved = ContactEvent(ev.side, f, ev.end_frame, c, ev.n_frames)
                break
        (out if moved is not None else lost).append(moved if moved is not None else ev)
    out.sort(key=lambda e: (e.frame_contact, e.side))
    return out, lost
