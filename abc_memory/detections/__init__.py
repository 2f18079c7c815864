"""Per-frame hand-object detections: one data model, several file formats and detectors."""

from abc_memory.detections.types import (
    CONTACT_STATES,
    FrameDetections,
    HandDetection,
    ObjectDetection,
)

__all__ = ["CONTACT_STATES", "FrameDetections", "HandDetection", "ObjectDetection"]
