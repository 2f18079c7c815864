"""Per-frame hand-object detections: one data model, several file formats and detectors.

Backends: EPIC-KITCHENS-100 HOA pickles (:mod:`.hoa`), the project's JSON Lines
(:mod:`.jsonl`), and a built-in CPU detector for tabletop footage (:mod:`.builtin`).
All return ``dict[int, FrameDetections]`` keyed by 0-based frame.
"""

from abc_memory.detections.loaders import DETECTOR_IDS, load_detections
from abc_memory.detections.matching import MatchConfig, match_hands_to_objects
from abc_memory.detections.types import (
    CONTACT_STATES,
    FrameDetections,
    HandDetection,
    ObjectDetection,
)

__all__ = [
    "CONTACT_STATES",
    "DETECTOR_IDS",
    "FrameDetections",
    "HandDetection",
    "MatchConfig",
    "ObjectDetection",
    "load_detections",
    "match_hands_to_objects",
]
