"""Read only the frames a build needs, in file order, holding only those still needed.

A contact event needs the frames of one window around its contact frame (the
clear-frame search, the homography chain, the crop); an hour of video needs a few
hundred such windows, not its 216,000 frames. :class:`WindowReader` is asked for
windows ``[lo, hi]`` in order of ``lo`` and

* decodes each frame once (frames shared by overlapping windows are kept),
* drops every frame before the current window's ``lo``: at most one window of
  frames (plus the overlap with the next) is ever held, whatever the length,
* reaches a window the cheapest way the container allows: files of frames read
  any frame directly; a video grabs forward over short gaps and seeks over long
  ones (:meth:`abc_memory.sources.video.VideoSource.advance`, seeks checked),
* decodes a video's frames into the buffers of frames it has dropped (when no one
  else holds them), so an hour of windows allocates about one window of frames
  in all and memory cannot fragment into a second window's worth.

Damage is local where the container allows it. A frame file that does not decode
is missing from its windows (``failed``), like a frame a subsampled folder lacks
(``absent``). A video whose decoder fails at frame ``t`` cannot be trusted after
it (a truncated or cut file): ``damaged_from`` is ``t`` and no later frame is read.
The caller decides what an event with missing frames is worth
(:mod:`abc_memory.contact.extract` rejects an event whose contact frame is missing).
"""

from __future__ import annotations

import sys
import time
from dataclasses import dataclass, field

import numpy as np

from abc_memory.sources.base import FrameSource, FrameSourceError

#: buffers of dropped frames kept for decoding into (one window's worth at the default settings)
SPARE_BUFFERS = 64


@dataclass
class ReadStats:
    """What reading cost: frames decoded to images, frames decoded only to be skipped, seeks."""

    frames_decoded: int = 0
    frames_skipped: int = 0
    seeks: int = 0
    windows: int = 0
    peak_frames_held: int = 0
    seconds: float = 0.0

    def to_json(self) -> dict:
        return {k: (round(v, 4) if isinstance(v, float) else v) for k, v in self.__dict__.items()}


@dataclass
class FrameWindow:
    """The frames of one window: decoded ones by index, and the indices that could not be had."""

    lo: int
    hi: int
    frames: dict[int, np.ndarray]
    absent: list[int] = field(default_factory=list)  # indices in [lo, hi] the source does not hold (files only)
    failed: dict[int, FrameSourceError] = field(default_factory=dict)  # held but not decodable

    def indices(self) -> list[int]:
        return sorted(self.frames)

    def __contains__(self, index: object) -> bool:
        return index in self.frames

    def __getitem__(self, index: int) -> np.ndarray:
        return self.frames[index]

    def __len__(self) -> int:
        return len(self.frames)


class WindowReader:
    """Windows ``[lo, hi]`` of one frame source, asked for in order of ``lo`` (see the module docstring)."""

    def __init__(self, source: FrameSource):
        self.source = source
        self._indices = source.indices()
        self._held: dict[int, np.ndarray] = {}
        self._failed: dict[int, FrameSourceError] = {}
        self._last_lo = -(1 << 62)
        #: first frame a streaming decoder failed on (nothing from it on is read), or None
        self.damaged_from: int | None = None
        self.damage: FrameSourceError | None = None
        self.stats = ReadStats()
        self._video_counts = (0, 0, 0)
        self._spare: list[np.ndarray] = []  # buffers of dropped frames, decoded into again (videos)

    def _present(self, lo: int, hi: int) -> np.ndarray:
        a = int(np.searchsorted(self._indices, lo))
        b = int(np.searchsorted(self._indices, hi, side="right"))
        return self._indices[a:b]

    def window(self, lo: int, hi: int) -> FrameWindow:
        """The frames of ``[lo, hi]`` (inclusive) that the source holds and that decode."""
        lo, hi = int(lo), int(hi)
        if lo < self._last_lo:
            raise ValueError(f"windows must come in order of their first frame ({lo} after {self._last_lo})")
        self._last_lo = lo
        t0 = time.perf_counter()
        for k in [k for k in self._held if k < lo]:
            img = self._held.pop(k)
            # nobody else holds it (this name and getrefcount's argument only): decode a later frame into it
            if sys.getrefcount(img) <= 2 and len(self._spare) < SPARE_BUFFERS:
                self._spare.append(img)
            del img
        for k in [k for k in self._failed if k < lo]:
            del self._failed[k]
        want = self._present(lo, hi).tolist()
        out: dict[int, np.ndarray] = {}
        failed: dict[int, FrameSourceError] = {}
        for k in want:
            if k in self._held:
                out[k] = self._held[k]
                continue
            if k in self._failed:
                failed[k] = self._failed[k]
                continue
            if self.damaged_from is not None and k >= self.damaged_from:
                failed[k] = self.damage
                continue
            try:
                img = self._decode(k)
            except FrameSourceError as exc:
                failed[k] = self._failed[k] = exc
                if not self.source.random_access:  # where the decoder failed (a grab may fail before k)
                    self.damaged_from, self.damage = exc.frame if exc.frame is not None else k, exc
                continue
            out[k] = self._held[k] = img
            self.stats.frames_decoded += 1
        self.stats.windows += 1
        self.stats.peak_frames_held = max(self.stats.peak_frames_held, len(self._held))
        self._sync_video_counts()
        self.stats.seconds += time.perf_counter() - t0
        absent = sorted(set(range(lo, hi + 1)) - set(want)) if self.source.random_access else []
        return FrameWindow(lo, hi, out, absent, failed)

    def _decode(self, index: int) -> np.ndarray:
        read_next = getattr(self.source, "read_next", None)
        if read_next is not None:
            out = self._spare.pop() if self._spare else None
            img = read_next(index, out)
            if out is not None and img is not out and len(self._spare) < SPARE_BUFFERS:
                self._spare.append(out)  # another size (a damaged stream): keep it for later
            return img
        return self.source.read(index)

    def _sync_video_counts(self) -> None:
        src = self.source
        if hasattr(src, "frames_grabbed"):
            now = (src.frames_grabbed, src.seeks, 0)
            self.stats.frames_skipped += now[0] - self._video_counts[0]
            self.stats.seeks += now[1] - self._video_counts[1]
            self._video_counts = now

    def release(self) -> None:
        """Drop every held frame (the end of a source) and give their memory back to the system."""
        self._held.clear()
        self._failed.clear()
        self._spare.clear()
        trim_heap()


def trim_heap() -> None:
    """Return freed heap memory to the system (glibc's ``malloc_trim``; a no-op elsewhere).

    glibc keeps freed frame buffers in its heap, where a commit that follows would
    allocate on top of them: one window of frames more in the peak, on some runs and
    not others. Long-running data workers trim for the same reason (Dask's do)."""
    global _libc
    if _libc is None:
        import ctypes
        import ctypes.util

        try:
            _libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
            _libc.malloc_trim.argtypes = [ctypes.c_size_t]
        except (OSError, AttributeError):
            _libc = False
    if _libc:
        _libc.malloc_trim(0)


_libc = None
