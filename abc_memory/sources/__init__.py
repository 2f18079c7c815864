"""Frame sources: one interface over video files, EPIC frame folders and MCAP image topics.

``open_source(path)`` picks the implementation from the container: a folder is a
frame folder, ``.tar`` an EPIC per-video frame archive (read in place), ``.mcap``
an MCAP file (``file.mcap#/topic`` selects a topic, which is also the source's
``uri``), anything else a video file read by OpenCV. ``windows.WindowReader``
reads only the frames a build needs from any of them.
"""

from __future__ import annotations

from pathlib import Path

from abc_memory.errors import InputError
from abc_memory.sources.base import FrameSource, FrameSourceError

__all__ = ["FrameSource", "FrameSourceError", "open_source", "is_media_file", "MEDIA_SUFFIXES", "VIDEO_EXTENSIONS"]

VIDEO_EXTENSIONS = (".mp4", ".m4v", ".avi", ".mov", ".mkv", ".webm", ".mpg", ".mpeg", ".wmv", ".flv", ".ts")
#: file suffixes that are a source on their own (videos, MCAP files, EPIC frame tars)
MEDIA_SUFFIXES = VIDEO_EXTENSIONS + (".mcap", ".tar")


def is_media_file(path: str | Path) -> bool:
    """True for a file ``open_source`` reads as one source (by its suffix; it may still be damaged)."""
    return Path(path).suffix.lower() in MEDIA_SUFFIXES


def _split_topic(path: str | Path, topic: str | None) -> tuple[Path, str | None]:
    s = str(path)
    if topic is None and "#" in s and not Path(s).exists():
        head, _, tail = s.partition("#")
        if head.lower().endswith(".mcap") and tail:
            return Path(head), tail
    return Path(s), topic


def open_source(path: str | Path, topic: str | None = None, fps: float | None = None) -> FrameSource:
    """Open frames from ``path``: a video file, an EPIC-style frame folder, or an MCAP file.

    ``topic`` picks the MCAP image topic (default: the only one); ``fps`` gives a frame
    folder or tar its frame rate (they carry none). Errors are :class:`InputError` naming the path.
    """
    p, topic = _split_topic(path, topic)
    if not p.exists():
        raise InputError(f"{p}: no such file or folder")
    if p.is_dir():
        from abc_memory.sources.folder import FrameFolderSource

        return FrameFolderSource(p, fps=fps)
    from abc_memory.sources.tar import is_tar_path

    if is_tar_path(p):
        from abc_memory.sources.tar import FrameTarSource

        return FrameTarSource(p, fps=fps)
    if p.suffix.lower() == ".mcap":
        from abc_memory.sources.mcap_source import McapSource

        return McapSource(p, topic=topic)
    if p.suffix.lower() in VIDEO_EXTENSIONS:
        from abc_memory.sources.video import VideoSource

        return VideoSource(p)
    raise InputError(
        f"{p}: unsupported input type {p.suffix or '(no extension)'!r}; expected a video "
        f"({', '.join(VIDEO_EXTENSIONS)}), an .mcap file, a folder of frame_0000000001.jpg files, or a .tar of them"
    )
