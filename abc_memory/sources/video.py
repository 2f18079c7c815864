"""Video files through OpenCV's FFmpeg backend (MP4, AVI, MOV, MKV, WebM...).

The frame count comes from the container (``CAP_PROP_FRAME_COUNT``); when the
container does not say, it is counted once by grabbing every frame. A file that
yields fewer frames than it declares is truncated: the frames before the damage
are yielded, then :class:`FrameSourceError` names the first missing frame.
Timestamps are ``index / fps`` (deterministic, unlike the container's clock).

Reading a few windows of a long video (:mod:`abc_memory.sources.windows`) uses
:meth:`VideoSource.advance`: a short jump forward grabs the frames in between
(OpenCV's ``grab`` still decodes them, but skips the colour conversion and the
copy), a far one seeks with ``CAP_PROP_POS_FRAMES`` (FFmpeg seeks to the key
frame before it and decodes forward, so the frame is exact). Every seek is
checked: after the next read the decoder must report the frame asked for
(``CAP_PROP_POS_FRAMES == index + 1``, which OpenCV derives from the decoded
packet's timestamp). A container whose seeks miss is reopened and read by
grabbing forward from then on (``seek_exact`` becomes False); the tests stamp
each frame's number into its pixels and check seeks land on it for mp4v, MJPG,
XVID, FFV1, VP8/VP9 and the other codecs this OpenCV writes.
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import numpy as np

from abc_memory.sources.base import FrameSource, FrameSourceError, sha256_file


class VideoSource(FrameSource):
    random_access = False
    #: jumps forward of at most this many frames grab instead of seeking (a seek decodes from the key
    #: frame before its target: mp4v's key frames are 12 apart as OpenCV writes it)
    max_grab_gap = 24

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
        self._verify_seek = False  # the next read checks that the last seek landed where asked
        #: False once a seek has missed its frame: from then on jumps are made by grabbing forward
        self.seek_exact = True
        #: frames decoded and converted / decoded and skipped (grab) / seeks made (see windows.ReadStats)
        self.frames_read = 0
        self.frames_grabbed = 0
        self.seeks = 0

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

        if index == self._pos:
            return
        if not self.seek_exact:
            self._grab_from_start(index)
            return
        self._cap.set(cv2.CAP_PROP_POS_FRAMES, index)
        self._pos = index
        self._verify_seek = True
        self.seeks += 1

    def _grab_from_start(self, index: int) -> None:
        """Position the decoder at ``index`` without seeking: reopen if behind, then grab forward."""
        import cv2

        if index < self._pos or self._pos < 0:
            self._cap.release()
            self._cap = cv2.VideoCapture(str(self.path), cv2.CAP_FFMPEG)
            self._pos = 0
        self._grab(index - self._pos)

    def _grab(self, n: int) -> None:
        for _ in range(n):
            if not self._cap.grab():
                bad = self._pos
                self._pos = -1
                raise FrameSourceError(
                    f"{self.path}: cannot decode frame {bad} of {len(self)} (the file is truncated or corrupt)",
                    path=self.path,
                    frame=bad,
                )
            self._pos += 1
            self.frames_grabbed += 1

    def advance(self, index: int) -> None:
        """Make ``index`` the next frame read: grab short jumps forward, seek far ones (or backwards)."""
        index = int(index)
        if index == self._pos:
            return
        gap = index - self._pos
        if self._pos >= 0 and 0 < gap <= self.max_grab_gap:
            self._grab(gap)
        else:
            self._seek(index)

    def read_next(self, index: int, out: np.ndarray | None = None) -> np.ndarray:
        """Decode frame ``index``: the next frame after :meth:`advance` (or the previous read).

        ``out``: a BGR buffer of the frame's size to decode into (a reader recycling the buffers of
        frames it no longer needs allocates nothing per frame, so its memory cannot fragment)."""
        self.advance(index)
        return self._decode_next(index, out)

    def _decode_next(self, index: int, out: np.ndarray | None = None) -> np.ndarray:
        import cv2

        ok, frame = self._cap.read(out) if out is not None else self._cap.read()
        if not ok or frame is None:
            self._pos = -1  # the decoder state is unknown now: seek before the next read
            self._verify_seek = False
            raise FrameSourceError(
                f"{self.path}: cannot decode frame {index} of {len(self)} (the file is truncated or corrupt)",
                path=self.path,
                frame=index,
            )
        if self._verify_seek:
            self._verify_seek = False
            landed = int(round(self._cap.get(cv2.CAP_PROP_POS_FRAMES))) - 1
            if landed != index:  # this container's seeks are not frame-accurate: grab from here on
                self.seek_exact = False
                self._pos = -1
                self._grab_from_start(index)
                return self._decode_next(index, out)
        self.frames_read += 1
        self._pos = index + 1
        if frame.ndim == 2:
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
