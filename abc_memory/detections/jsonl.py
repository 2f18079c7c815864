"""The project's detections file: JSON Lines, one ``FrameDetections`` object per line.

The contract is ``schemas/detections.v1.json`` (generated from the code). Every
error names the file and the 1-based line number; blank lines are allowed; an
empty file is an error ("no detections"), and so is a frame that appears twice.
The readers are :class:`~abc_memory.detections.track.JsonlTrack` (streaming) and
:func:`~abc_memory.detections.loaders.load_jsonl` (a whole file); this module
holds the format: one line parsed and checked, a file written.
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Iterable
from pathlib import Path

from abc_memory.detections.types import FrameDetections


def _check_finite(det: FrameDetections) -> None:
    if det.width <= 0 or det.height <= 0:
        raise ValueError(f"width and height must be > 0, got {det.width}x{det.height}")
    for what, items in (("hand", det.hands), ("object", det.objects)):
        for k, d in enumerate(items):
            values = list(d.box) + [d.score] + list(getattr(d, "offset", ()))
            if not all(math.isfinite(v) for v in values):
                raise ValueError(f"{what} {k} has a non-finite box, score or offset: {d.to_json()}")


def parse_line(line: str) -> FrameDetections:
    det = FrameDetections.from_json(json.loads(line))
    _check_finite(det)
    return det


def dump_jsonl(detections: dict[int, FrameDetections] | Iterable[FrameDetections], path: str | Path) -> Path:
    """Write detections sorted by frame, atomically (temporary name, then rename)."""
    path = Path(path)
    items = detections.values() if isinstance(detections, dict) else detections
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "w", encoding="utf-8") as f:
        for det in sorted(items, key=lambda d: d.frame):
            f.write(det.to_line() + "\n")
    os.replace(tmp, path)
    return path
