"""EPIC-KITCHENS-100 hand-object detections (Shan et al. 2020 detector, one pickle per video).

Layout as EPIC ships it: ``<root>/<participant>/<video_id>.pkl`` (``P01/P01_01.pkl``);
``path`` may be that root (with ``video_id``), the participant folder, or the file.
Boxes and offsets are normalised to the frame and scaled here to ``width`` x
``height`` (EPIC's detections were made on 456x256 frames, the default; pass the
frame source's size to get pixels of your frames). Frame numbers become 0-based.
The pickle is read by :func:`~abc_memory.detections.hoa_proto.iter_pickled_bytes`,
which unpickles nothing and admits no opcode a list of bytes does not need, so a
hostile file fails before anything runs. The readers are
:class:`~abc_memory.detections.track.HoaTrack` (streaming) and
:func:`~abc_memory.detections.loaders.load_hoa` (a whole file).
"""

from __future__ import annotations

from pathlib import Path

from abc_memory.errors import InputError

EPIC_WIDTH, EPIC_HEIGHT = 456, 256


def resolve_hoa_path(path: str | Path, video_id: str | None = None) -> Path:
    """The pickle file for ``path`` (a file, a participant folder or the EPIC root) and ``video_id``."""
    path = Path(path)
    if path.is_file():
        return path
    if not path.exists():
        raise InputError(f"{path}: no such hand-object file or folder")
    if video_id is None:
        raise InputError(
            f"{path} is a folder: pass the video id (e.g. P01_01) to find <participant>/<video_id>.pkl"
        )
    participant = video_id.split("_")[0]
    for cand in (path / participant / f"{video_id}.pkl", path / f"{video_id}.pkl"):
        if cand.is_file():
            return cand
    raise InputError(
        f"{path}: no {participant}/{video_id}.pkl (EPIC layout <root>/<participant>/<video_id>.pkl)"
    )

