"""Contact events: a hand in portable/stationary contact with its matched object, smoothed over frames.

One event per (hand side, contiguous contact run). Single-frame flicker of the
contact state is bridged (``max_gap_frames``) and short runs are dropped
(``min_run_frames``); F_j is the first frame of the run, where the hand first
touches the object.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass

from abc_memory.contact.config import EventConfig
from abc_memory.detections.types import FrameDetections

Box = tuple[float, float, float, float]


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
    """A contiguous run of contact frames of one hand; ``frame_contact`` is F_j."""

    side: str
    start_frame: int
    end_frame: int
    contacts: tuple[Contact, ...]

    @property
    def frame_contact(self) -> int:
        return self.contacts[0].frame

    @property
    def first(self) -> Contact:
        return self.contacts[0]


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
    detections: Mapping[int, FrameDetections],
    config: EventConfig = EventConfig(),
    matcher: Callable[[FrameDetections], object] | None = None,
) -> list[ContactEvent]:
    """All contact events of a clip, ordered by F_j then side."""
    by_side: dict[str, dict[int, Contact]] = {}
    for frame in sorted(detections):
        for c in frame_contacts(detections[frame], config, matcher):
            by_side.setdefault(c.side, {})[frame] = c
    events = []
    for side, contacts in by_side.items():
        for run in _runs(list(contacts), config.max_gap_frames):
            span = run[-1] - run[0] + 1
            if span < config.min_run_frames:
                continue
            events.append(ContactEvent(side, run[0], run[-1], tuple(contacts[f] for f in run)))
    events.sort(key=lambda e: (e.frame_contact, e.side))
    return events
