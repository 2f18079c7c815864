"""EPIC-KITCHENS-style numbered frame files: a folder of ``frame_0000000001.jpg`` ... (and, in
:mod:`abc_memory.sources.tar`, EPIC's per-video tar of the same files).

A frame's identity is its number on disk: file ``frame_<n>.jpg`` is frame index
``n - 1`` (0-based, as everywhere in the project), so an EPIC HOA ``frame_number``
``n`` and a JSON Lines ``frame`` ``n - 1`` name that file whatever else the folder
holds. Any numbering is accepted: a segment of a video (``frame_0000016827.jpg``
... ``frame_0000016887.jpg``), every Nth frame, gaps. :meth:`indices` lists the
frames present; ``len()`` counts them. Reading a number the folder lacks raises
:class:`FrameSourceError` naming it (a caller reports it; it is not damage of the
other frames). Numbers start at 1 (EPIC's layout); ``frame_0000000000.jpg`` is refused.

JPEG and PNG files are accepted; a JPEG without its end-of-image marker is treated
as truncated (OpenCV would otherwise return a half-grey frame with only a
warning). Folders carry no frame rate: pass ``fps`` if known, otherwise
timestamps are the frame index (seconds unknown) and ``fps`` is ``None``.

Only names are kept per frame (a sorted int64 array of numbers and the file
names), so a folder of an hour at 60 fps costs a few MB to open.
"""

from __future__ import annotations

import hashlib
import re
from collections.abc import Iterator
from pathlib import Path

import numpy as np

from abc_memory.errors import InputError
from abc_memory.sources.base import FrameSource, FrameSourceError, sha256_file

FRAME_NAME = re.compile(r"^frame_(\d+)\.(jpg|jpeg|png)$", re.IGNORECASE)


def decode_frame_bytes(data: bytes, where: str, index: int, path) -> np.ndarray:
    """BGR frame from one JPEG/PNG file's bytes; :class:`FrameSourceError` naming ``where`` if it is corrupt."""
    import cv2

    reason = None
    if not data:
        reason = "empty file"
    elif data[:2] == b"\xff\xd8" and b"\xff\xd9" not in data[-64:]:
        reason = "truncated JPEG (no end-of-image marker)"
    frame = None
    if reason is None:
        frame = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
        if frame is None:
            reason = "not a decodable JPEG/PNG image"
    if reason is not None:
        raise FrameSourceError(f"{where}: frame {index} is corrupt: {reason}", path=path, frame=index)
    return frame


class NumberedFramesSource(FrameSource):
    """Frames stored one file each under EPIC names; subclasses say where the bytes are."""

    random_access = True

    def _set_numbers(self, numbered: dict[int, object], what: str) -> None:
        """``numbered``: number on disk -> the subclass's handle of that file (kept in number order)."""
        if not numbered:
            raise InputError(f"{what}: no frames (expected files named frame_0000000001.jpg ...)")
        lowest = min(numbered)
        if lowest < 1:
            raise InputError(f"{what}: frame numbers start at 1 on disk (EPIC layout), found {lowest}")
        order = sorted(numbered)
        self._numbers = np.asarray(order, dtype=np.int64)
        self._handles = [numbered[n] for n in order]

    def __len__(self) -> int:
        return len(self._numbers)

    def indices(self) -> np.ndarray:
        return self._numbers - 1

    def __contains__(self, index: object) -> bool:
        return self._position(index) is not None

    @property
    def end(self) -> int:
        return int(self._numbers[-1])

    @property
    def first_number(self) -> int:
        return int(self._numbers[0])

    def _position(self, index) -> int | None:
        if not isinstance(index, (int, np.integer)):
            return None
        pos = int(np.searchsorted(self._numbers, int(index) + 1))
        return pos if pos < len(self._numbers) and self._numbers[pos] == int(index) + 1 else None

    def _read_bytes(self, handle) -> bytes:  # pragma: no cover - abstract
        raise NotImplementedError

    def _where(self, handle, number: int) -> str:  # pragma: no cover - abstract
        raise NotImplementedError

    def _decode(self, index: int) -> np.ndarray:
        pos = self._position(index)
        if pos is None:
            raise FrameSourceError(
                f"{self.uri}: no frame file number {int(index) + 1} (frame {index}; the source holds "
                f"{len(self)} frames numbered {self.first_number}..{self.end})",
                path=self.path,
                frame=int(index),
            )
        handle, where = self._handles[pos], self._where(self._handles[pos], int(index) + 1)
        try:
            data = self._read_bytes(handle)
        except OSError as exc:
            raise FrameSourceError(f"cannot read {where}: {exc.strerror or exc}", path=self.path,
                                   frame=int(index)) from exc
        frame = decode_frame_bytes(data, where, int(index), self.path)
        self._note_size(frame, int(index))
        return frame

    def _timestamp(self, index: int) -> float:
        return index / self.fps if self.fps else float(index)

    def iter_frames(self, start: int = 0, stop: int | None = None) -> Iterator[tuple[int, float, np.ndarray]]:
        idx = self.indices()
        lo = int(np.searchsorted(idx, max(0, int(start))))
        hi = len(idx) if stop is None else int(np.searchsorted(idx, int(stop)))
        for index in idx[lo:hi].tolist():
            yield index, self._timestamp(index), self._decode(index)

    def read(self, index: int) -> np.ndarray:
        if not isinstance(index, (int, np.integer)):
            raise IndexError(f"frame index must be an integer, got {index!r}")
        return self._decode(int(index))


class FrameFolderSource(NumberedFramesSource):
    def __init__(self, path: str | Path, fps: float | None = None):
        self.path = Path(path).resolve()
        self.uri = str(self.path)
        self.fps = float(fps) if fps else None
        numbered: dict[int, str] = {}
        for p in self.path.iterdir():
            m = FRAME_NAME.match(p.name)
            if m and p.is_file():
                number = int(m.group(1))
                if number in numbered:
                    raise InputError(f"{self.path}: two files for frame {number}: {numbered[number]}, {p.name}")
                numbered[number] = p.name
        if not numbered and (self.path / "frames").is_dir():
            raise InputError(f"{self.path}: no frames (it has a frames/ folder: pass {self.path / 'frames'})")
        self._set_numbers(numbered, str(self.path))
        self._hash: str | None = None

    def frame_path(self, index: int) -> Path | None:
        """The file of 0-based ``index`` (``frame_{index+1:010d}.jpg``), or None if the folder lacks it."""
        pos = self._position(index)
        return None if pos is None else self.path / self._handles[pos]

    def _read_bytes(self, handle: str) -> bytes:
        return (self.path / handle).read_bytes()

    def _where(self, handle: str, number: int) -> str:
        return str(self.path / handle)

    def content_hash(self) -> str:
        """sha256 over the sorted file names and bytes (a renamed or changed frame changes it)."""
        if self._hash is None:
            h = hashlib.sha256()
            for name in sorted(self._handles):
                p = self.path / name
                h.update(name.encode() + b"\0")
                sha256_file(p, h)
                h.update(b"\0")
            self._hash = h.hexdigest()
        return self._hash
