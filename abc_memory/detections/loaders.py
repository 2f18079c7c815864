"""Whole detection files in memory (short clips, tests), and the ids that name each backend in provenance.

Long recordings use the streaming readers of :mod:`abc_memory.detections.track`,
which these loaders are built on.
"""

from __future__ import annotations

from pathlib import Path

from abc_memory.detections.hoa import EPIC_HEIGHT, EPIC_WIDTH
from abc_memory.detections.ids import DETECTOR_IDS, FILE_KINDS  # noqa: F401  (re-exported)
from abc_memory.detections.track import HoaTrack, JsonlTrack, rescale
from abc_memory.detections.types import FrameDetections
from abc_memory.errors import InputError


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
        dets = load_jsonl(path)
        dets = {f: rescale(d, width, height) for f, d in dets.items()}
    elif kind == "hoa":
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


def load_jsonl(path: str | Path) -> dict[int, FrameDetections]:
    """``{frame: FrameDetections}`` from a detections JSON Lines file; InputError names file and line.

    Everything in memory: for long recordings use :class:`abc_memory.detections.track.JsonlTrack`.
    """
    path = Path(path)
    if not path.exists():
        raise InputError(f"cannot read detections {path}: no such file")
    track = JsonlTrack(path, 1, 1)
    track.rescale = False
    return {d.frame: d for d in track.scan()}


def load_hoa(
    path: str | Path, width: int = EPIC_WIDTH, height: int = EPIC_HEIGHT, video_id: str | None = None
) -> dict[int, FrameDetections]:
    """``{frame: FrameDetections}`` in pixels of a ``width`` x ``height`` frame, 0-based frames.

    Everything in memory: for long recordings use :class:`abc_memory.detections.track.HoaTrack`.
    """
    return {d.frame: d for d in HoaTrack(path, int(width), int(height), video_id=video_id).scan()}
