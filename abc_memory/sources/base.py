"""The frame-source interface every container implements, and the error a damaged input raises.

A source yields ``(index, timestamp_s, bgr_uint8)`` with ``index`` the frame's
identity: its 0-based position in a video or MCAP topic, and for numbered frame
files (folders, tars) the number on disk minus one, whatever the numbering (a
segment of a video, every 6th frame and gaps are normal: :meth:`indices` lists
the frames there are). A damaged input does not lose the good frames before the
damage: iteration yields them, then raises :class:`FrameSourceError` whose
``.frame`` is the first bad index, so a caller can either use what was read or
reject the part that needs the damaged frames.

Nothing here holds a whole recording: :meth:`read` and :meth:`iter_frames` decode
what is asked for, and :mod:`abc_memory.sources.windows` reads only the frames a
build needs. ``random_access`` tells how: files of frames (folders, tars, MCAP)
read any frame at the same cost; a video decoder streams, so far jumps seek (to
the key frame before, then decode forward) and short ones decode forward.
"""

from __future__ import annotations

import hashlib
from abc import ABC, abstractmethod
from collections.abc import Iterator
from pathlib import Path

import numpy as np

from abc_memory.errors import InputError

HASH_CHUNK = 1 << 20


class FrameSourceError(InputError):
    """An input is damaged at ``frame`` (0-based); frames before it were readable."""

    def __init__(self, message: str, *, path: str | Path, frame: int | None):
        super().__init__(message)
        self.path = str(path)
        self.frame = frame


def sha256_file(path: str | Path, h: hashlib._Hash | None = None) -> hashlib._Hash:
    """Stream a file into a sha256 (1 MiB chunks: constant memory on long videos)."""
    h = h or hashlib.sha256()
    try:
        with open(path, "rb") as f:
            while chunk := f.read(HASH_CHUNK):
                h.update(chunk)
    except OSError as exc:
        raise InputError(f"cannot read {path}: {exc.strerror or exc}") from exc
    return h


class FrameSource(ABC):
    """One container of frames: iterable, sized, seekable by frame index, hashable by content."""

    #: absolute path (MCAP sources add ``#<topic>``); ``open_source`` accepts it back
    uri: str
    path: Path
    #: frames per second when the container says so (or it can be measured), else ``None``
    fps: float | None = None
    width: int | None = None
    height: int | None = None
    #: True when any frame costs the same to read (files of frames); False for a streaming decoder
    random_access: bool = True

    def __iter__(self) -> Iterator[tuple[int, float, np.ndarray]]:
        return self.iter_frames()

    @abstractmethod
    def iter_frames(self, start: int = 0, stop: int | None = None) -> Iterator[tuple[int, float, np.ndarray]]:
        """Yield ``(index, timestamp_s, bgr)`` for ``start <= index < stop`` in order."""

    @abstractmethod
    def __len__(self) -> int:
        """How many frames the source holds (for numbered files: how many files, not the highest number)."""

    def indices(self) -> np.ndarray:
        """Sorted int64 array of the frame indices the source holds (``0..len-1`` unless numbered sparsely)."""
        return np.arange(len(self), dtype=np.int64)

    def __contains__(self, index: object) -> bool:
        return isinstance(index, (int, np.integer)) and 0 <= int(index) < len(self)

    @property
    def end(self) -> int:
        """One past the highest frame index."""
        return len(self)

    @abstractmethod
    def read(self, index: int) -> np.ndarray:
        """The BGR frame at 0-based ``index``; :class:`FrameSourceError` if it cannot be decoded."""

    @abstractmethod
    def content_hash(self) -> str:
        """sha256 hex of the content (file bytes, or sorted frame names + bytes for a folder)."""

    def close(self) -> None:  # noqa: B027 - optional hook
        """Release file handles; sources without any keep the default."""

    def __enter__(self) -> FrameSource:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def _check_index(self, index: int) -> int:
        n = len(self)
        if not isinstance(index, (int, np.integer)) or not 0 <= int(index) < n:
            raise IndexError(f"frame {index} out of range for {self.uri} ({n} frames)")
        return int(index)

    def _note_size(self, frame: np.ndarray, index: int) -> None:
        """Remember the frame size; a frame of another size is damage, not a new stream."""
        h, w = frame.shape[:2]
        if self.width is None:
            self.width, self.height = int(w), int(h)
        elif (w, h) != (self.width, self.height):
            raise FrameSourceError(
                f"{self.uri}: frame {index} is {w}x{h}, earlier frames are {self.width}x{self.height}",
                path=self.path,
                frame=index,
            )

    def __repr__(self) -> str:
        return f"{type(self).__name__}({self.uri!r})"
