"""Video files through OpenCV's FFmpeg backend (MP4, AVI, MOV, MKV, WebM...).

The frame count comes from the container (``CAP_PROP_FRAME_COUNT``); when the
container does not say, it is counted once by grabbing every frame. A file that
yields fewer frames than it declares is truncated: the frames before the damage
are yielded, then :class:`FrameSourceError` names the first missing frame.
Seeking uses ``CAP_PROP_POS_FRAMES`` (FFmpeg seeks to the previous key frame and
decodes forward, so the frame is exact); sequential reads never seek.
Timestamps are ``index / fps`` (deterministic, unlike the container's clock).
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import numpy as np

from abc_memory.sources.base import FrameSource, FrameSourceError, sha256_file


class VideoSource(FrameSource):
    def __init__(self, path: str | Path):
        import cv2

        self.path = Path(path).resolve()
        self.uri = str(self.path)
        if self.path.stat().st_size == 0:
            raise FrameSourceError(f"video {self.path} is empty", path=self.path, frame=0)
        self._cap = cv2.VideoCapture(str(self.path), cv2.CAP_FFMPEG)
        if not self._cap.isOpened():
            raise FrameSourceError(
                f"cannot open video {self.path}: not a readable video (truncated, corrupt or unknown codec)",
                path=self.path,
                frame=0,
            )
        fps = float(self._cap.get(cv2.CAP_PROP_FPS) or 0.0)
        self.fps = fps if fps > 0 else None
        w = int(self._cap.get(cv2.CAP_PROP_FRAME_WIDTH) or 0)
        h = int(self._cap.get(cv2.CAP_PROP_FRAME_HEIGHT) or 0)
        if w > 0 and h > 0:
            self.width, self.height = w, h
        n = int(self._cap.get(cv2.CAP_PROP_FRAME_COUNT) or 0)
        self._declared = n if n > 0 else None
        self._counted: int | None = None
        self._pos = 0  # index of the frame the next cap.read() returns
        self._hash: str | None = None

    def __len__(self) -> int:
        if self._declared is not None:
            return self._declared
        if self._counted is None:
            import cv2

            cap = cv2.VideoCapture(str(self.path), cv2.CAP_FFMPEG)
            n = 0
            while cap.grab():
                n += 1
            cap.release()
            self._counted = n
        return self._counted

    def _timestamp(self, index: int) -> float:
        return index / self.fps if self.fps else float(index)

    def _seek(self, index: int) -> None:
        import cv2

        if index != self._pos:
            self._cap.set(cv2.CAP_PROP_POS_FRAMES, index)
            self._pos = index

    def _decode_next(self, index: int) -> np.ndarray:
        ok, frame = self._cap.read()
        if not ok or frame is None:
            self._pos = -1  # the decoder state is unknown now: seek before the next read
            raise FrameSourceError(
                f"{self.path}: cannot decode frame {index} of {len(self)} (the file is truncated or corrupt)",
                path=self.path,
                frame=index,
            )
        self._pos = index + 1
        if frame.ndim == 2:
            import cv2

            frame = cv2.cvtColor(frame, cv2.COLOR_GRAY2BGR)
        self._note_size(frame, index)
        return frame

    def iter_frames(self, start: int = 0, stop: int | None = None) -> Iterator[tuple[int, float, np.ndarray]]:
        n = len(self)
        stop = n if stop is None else min(int(stop), n)
        if start >= stop:
            return
        self._seek(int(start))
        for index in range(int(start), stop):
            frame = self._decode_next(index)
            yield index, self._timestamp(index), frame

    def read(self, index: int) -> np.ndarray:
        index = self._check_index(index)
        self._seek(index)
        return self._decode_next(index)

    def content_hash(self) -> str:
        if self._hash is None:
            self._hash = sha256_file(self.path).hexdigest()
        return self._hash

    def close(self) -> None:
        if self._cap is not None:
            self._cap.release()
            self._cap = None
