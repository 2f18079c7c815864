"""EPIC-KITCHENS-style frame folders: ``frame_0000000001.jpg`` ... numbered from 1 on disk.

Index 0 is ``frame_0000000001``. The frame numbers must run 1..N without gaps; a
missing number is damage at that index (earlier frames are still yielded). JPEG
and PNG files are accepted; a JPEG without its end-of-image marker is treated as
truncated (OpenCV would otherwise return a half-grey frame with only a warning).
Folders carry no frame rate: pass ``fps`` if known, otherwise timestamps are the
frame index (seconds unknown) and ``fps`` is ``None``.
"""

from __future__ import annotations

import hashlib
import re
from collections.abc import Iterator
from pathlib import Path

import numpy as np

from abc_memory.errors import InputError
from abc_memory.sources.base import HASH_CHUNK, FrameSource, FrameSourceError

FRAME_NAME = re.compile(r"^frame_(\d+)\.(jpg|jpeg|png)$", re.IGNORECASE)


class FrameFolderSource(FrameSource):
    def __init__(self, path: str | Path, fps: float | None = None):
        self.path = Path(path).resolve()
        self.uri = str(self.path)
        self.fps = float(fps) if fps else None
        numbered: dict[int, Path] = {}
        for p in self.path.iterdir():
            m = FRAME_NAME.match(p.name)
            if m and p.is_file():
                number = int(m.group(1))
                if number in numbered:
                    raise InputError(
                        f"{self.path}: two files for frame {number}: {numbered[number].name}, {p.name}"
                    )
                numbered[number] = p
        if not numbered:
            hint = ""
            if (self.path / "frames").is_dir():
                hint = f" (it has a frames/ folder: pass {self.path / 'frames'})"
            raise InputError(f"{self.path}: no frames (expected files named frame_0000000001.jpg ...){hint}")
        if min(numbered) < 1:
            raise InputError(
                f"{self.path}: frame numbers start at 1 on disk (EPIC layout), found {min(numbered)}"
            )
        self._numbered = numbered
        self._count = max(numbered)
        self._hash: str | None = None

    def __len__(self) -> int:
        return self._count

    def frame_path(self, index: int) -> Path | None:
        """The file of 0-based ``index`` (``frame_{index+1:010d}.jpg``), or None if it is missing."""
        return self._numbered.get(int(index) + 1)

    def _decode(self, index: int) -> np.ndarray:
        import cv2

        p = self.frame_path(index)
        if p is None:
            raise FrameSourceError(
                f"{self.path}: frame file number {index + 1} is missing (frame {index}; numbers must be 1..{self._count})",
                path=self.path,
                frame=index,
            )
        try:
            data = p.read_bytes()
        except OSError as exc:
            raise FrameSourceError(f"cannot read {p}: {exc.strerror or exc}", path=p, frame=index) from exc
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
            raise FrameSourceError(f"{p}: frame {index} is corrupt: {reason}", path=p, frame=index)
        self._note_size(frame, index)
        return frame

    def _timestamp(self, index: int) -> float:
        return index / self.fps if self.fps else float(index)

    def iter_frames(self, start: int = 0, stop: int | None = None) -> Iterator[tuple[int, float, np.ndarray]]:
        stop = self._count if stop is None else min(int(stop), self._count)
        for index in range(max(0, int(start)), stop):
            yield index, self._timestamp(index), self._decode(index)

    def read(self, index: int) -> np.ndarray:
        return self._decode(self._check_index(index))

    def content_hash(self) -> str:
        if self._hash is None:
            h = hashlib.sha256()
            for _, p in sorted(self._numbered.items(), key=lambda kv: kv[1].name):
                h.update(p.name.encode() + b"\0")
                try:
                    with open(p, "rb") as f:
                        while chunk := f.read(HASH_CHUNK):
                            h.update(chunk)
                except OSError as exc:
                    raise InputError(f"cannot read {p}: {exc.strerror or exc}") from exc
                h.update(b"\0")
            self._hash = h.hexdigest()
        return self._hash
