"""One entry point for detection files, and the ids that name each backend in provenance."""

from __future__ import annotations

from pathlib import Path

from abc_memory.detections.track import rescale
from abc_memory.detections.types import FrameDetections
from abc_memory.errors import InputError

#: backend -> the id written into memory records' ``detector`` field
DETECTOR_IDS = {"jsonl": "jsonl", "hoa": "hoa", "builtin": "builtin-skin-fg-v1"}
FILE_KINDS = ("jsonl", "hoa")


def load_detections(
    kind: str,
    path: str | Path,
    width: int,
    height: int,
    n_frames: int | None = None,
    video_id: str | None = None,
) -> dict[int, FrameDetections]:
    """Detections of ``kind`` (``jsonl`` or ``hoa``) in pixels of a ``width`` x ``height`` frame.

    JSON Lines made at another resolution are rescaled; HOA boxes are normalised and
    scaled. With ``n_frames`` (the frame source's length), a detection for a frame the
    source does not have is an InputError: the file belongs to another clip.
    """
    if kind == "jsonl":
        from abc_memory.detections.jsonl import load_jsonl

        dets = load_jsonl(path)
        dets = {f: rescale(d, width, height) for f, d in dets.items()}
    elif kind == "hoa":
        from abc_memory.detections.hoa import load_hoa

        dets = load_hoa(path, width=width, height=height, video_id=video_id)
    else:
        raise InputError(f"unknown detections kind {kind!r} (expected one of {', '.join(FILE_KINDS)})")
    if n_frames is not None and dets:
        last = max(dets)
        if last >= n_frames:
            raise InputError(
                f"{path}: detections for frame {last} but the frames source has {n_frames} frames "
                "(is this the detections file of another clip?)"
            )
    return dets
