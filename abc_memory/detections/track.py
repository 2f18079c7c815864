"""One source's per-frame detections, read on demand: an index of where each frame's entry lies in its file.

An hour of EPIC video has 216,000 frames of detections; as Python objects they
would take hundreds of MB, and a build needs only the frames around its contact
events. A :class:`DetectionTrack` therefore reads its file twice at most: one
streaming :meth:`~DetectionTrack.scan` that validates the entries (errors name
the file and the line or message), yields each frame's detections once (the
contact events are found from that stream; ``scan(states)`` builds only the
frames with a hand in contact and checks the others as far as indexing needs)
and keeps, per frame, only the entry's byte offset and length; then
``track[frame]`` reads and parses single entries again (a small LRU cache keeps
the ones in use). Memory: 16 bytes per frame.

Formats: the project's JSON Lines (:mod:`.jsonl`; rescaled when made at another
resolution) and EPIC-KITCHENS-100 HOA pickles (:mod:`.hoa`, read opcode by opcode
by :func:`~abc_memory.detections.hoa_proto.iter_pickled_bytes`, never unpickled).
:class:`MemoryTrack` wraps detections already in memory (the built-in detector's,
tests') in the same interface.

Frames are matched by number: JSON Lines ``frame`` is the 0-based frame index,
HOA ``frame_number`` the 1-based EPIC number; both name the frame of that index in
the source (for frame folders and tars: file ``frame_<index + 1>.jpg``).
"""

from __future__ import annotations

import json
from collections import OrderedDict
from collections.abc import Iterable, Iterator, Mapping
from pathlib import Path

import numpy as np

from abc_memory.detections.types import FrameDetections, HandDetection, ObjectDetection
from abc_memory.errors import InputError

CACHE_FRAMES = 256


def rescale(det: FrameDetections, width: int, height: int) -> FrameDetections:
    """``det`` in pixels of a ``width`` x ``height`` frame (detections made at another resolution)."""
    if (det.width, det.height) == (width, height):
        return det
    sx, sy = width / det.width, height / det.height

    def box(b):
        return (b[0] * sx, b[1] * sy, b[2] * sx, b[3] * sy)

    return FrameDetections(
        frame=det.frame,
        width=width,
        height=height,
        hands=tuple(
            HandDetection(box=box(h.box), score=h.score, side=h.side, state=h.state,
                          offset=(h.offset[0] * sx, h.offset[1] * sy))
            for h in det.hands
        ),
        objects=tuple(ObjectDetection(box=box(o.box), score=o.score) for o in det.objects),
    )


class DetectionTrack(Mapping):
    """``{frame: FrameDetections}`` of one source, indexed by one streaming scan and read on demand."""

    kind = "?"

    def __init__(self, path: str | Path, width: int, height: int):
        if width <= 0 or height <= 0:
            raise InputError(f"frame size must be positive, got {width}x{height}")
        self.path = Path(path)
        self.width, self.height = int(width), int(height)
        self._frames: np.ndarray | None = None  # sorted frame numbers
        self._handles: np.ndarray | None = None  # [n, 2] int64 (offset, length), rows in frame order
        self._cache: OrderedDict[int, FrameDetections] = OrderedDict()

    # ---- what a format provides
    def _entries(self, states: frozenset[str] | None = None) -> Iterator[tuple[FrameDetections | int, int, int, int]]:
        """``(detections, offset, length, ordinal)`` for every entry in file order (validated). With
        ``states``, an entry whose hands are in none of them comes as its frame number only (checked
        for what locating it needs; the rest is validated when the frame is read)."""
        raise NotImplementedError

    def _where(self, ordinal: int) -> str:
        """Where entry ``ordinal`` is, for an error message (``file:line``, ``file: message k``)."""
        raise NotImplementedError

    def _read(self, offset: int, length: int) -> FrameDetections:
        raise NotImplementedError

    # ---- the index
    def scan(self, states: Iterable[str] | None = None) -> Iterator[FrameDetections]:
        """Every frame's detections in file order, validated; indexes the file as it goes.

        ``states`` (e.g. the contact states events are made of): yield only the frames with a hand in
        one of them, and skip building the others (most frames of a long recording); every frame is
        indexed either way, and a skipped frame is parsed in full when it is read."""
        from array import array

        wanted = frozenset(states) if states is not None else None
        frames, offsets, lengths, ordinals = array("q"), array("q"), array("q"), array("q")
        for det, offset, length, ordinal in self._entries(wanted):
            offsets.append(offset)
            lengths.append(length)
            ordinals.append(ordinal)
            if isinstance(det, int):
                frames.append(det)
                continue
            frames.append(det.frame)
            yield det
        if not frames:
            raise InputError(f"{self.path}: no detections (the file is empty)")
        f = np.frombuffer(frames, dtype=np.int64)
        order = np.argsort(f, kind="stable")
        f = f[order]
        dup = np.flatnonzero(np.diff(f) == 0)
        if len(dup):
            o = np.frombuffer(ordinals, dtype=np.int64)[order]
            first, again = int(o[dup[0]]), int(o[dup[0] + 1])
            raise InputError(f"{self._where(again)}: frame {int(f[dup[0]])} appears twice "
                             f"(first at {self._where(first)})")
        self._frames = f.copy()
        self._handles = np.stack([np.frombuffer(offsets, dtype=np.int64)[order],
                                  np.frombuffer(lengths, dtype=np.int64)[order]], axis=1)

    def index(self) -> DetectionTrack:
        """Build the index without using the detections (when nobody consumes a scan)."""
        if self._frames is None:
            for _ in self.scan():
                pass
        return self

    @property
    def frames(self) -> np.ndarray:
        """Sorted int64 array of the frames that have an entry."""
        self.index()
        return self._frames

    def __len__(self) -> int:
        return len(self.frames)

    def __iter__(self):
        return iter(self.frames.tolist())

    def __contains__(self, frame: object) -> bool:
        if not isinstance(frame, (int, np.integer)):
            return False
        f = self.frames
        pos = int(np.searchsorted(f, int(frame)))
        return pos < len(f) and f[pos] == int(frame)

    def __getitem__(self, frame: int) -> FrameDetections:
        frame = int(frame)
        hit = self._cache.get(frame)
        if hit is not None:
            self._cache.move_to_end(frame)
            return hit
        f = self.frames
        pos = int(np.searchsorted(f, frame))
        if pos >= len(f) or f[pos] != frame:
            raise KeyError(frame)
        offset, length = (int(v) for v in self._handles[pos])
        det = self._read(offset, length)
        self._cache[frame] = det
        if len(self._cache) > CACHE_FRAMES:
            self._cache.popitem(last=False)
        return det


class JsonlTrack(DetectionTrack):
    """The project's JSON Lines (``schemas/detections.v1.json``); errors name the file and 1-based line."""

    kind = "jsonl"
    #: False: keep each line's own width and height (no rescaling to the track's frame size)
    rescale = True

    def _fit(self, det: FrameDetections) -> FrameDetections:
        return rescale(det, self.width, self.height) if self.rescale else det

    def _entries(self, states=None):
        from abc_memory.detections.jsonl import parse_line

        try:
            f = open(self.path, "rb")  # noqa: SIM115 - closed below
        except OSError as exc:
            raise InputError(f"cannot read detections {self.path}: {exc.strerror or exc}") from exc
        marks = [f'"{st}"'.encode() for st in states] if states is not None else None
        with f:
            offset = 0
            for lineno, raw in enumerate(f, start=1):
                start, offset = offset, offset + len(raw)
                if not raw.strip():
                    continue
                where = f"{self.path}:{lineno}"
                try:
                    text = raw.decode("utf-8")
                except UnicodeDecodeError as exc:
                    raise InputError(f"{where}: not UTF-8 text: {exc.reason}") from exc
                if marks is not None and not any(m in raw for m in marks):  # no hand in those states
                    yield _frame_of_line(text, where), start, len(raw), lineno
                    continue
                try:
                    det = parse_line(text)
                except json.JSONDecodeError as exc:
                    raise InputError(f"{where}: not valid JSON: {exc.msg} (column {exc.colno})") from exc
                except (ValueError, TypeError, KeyError) as exc:
                    raise InputError(f"{where}: bad detections: {exc}") from exc
                yield self._fit(det), start, len(raw), lineno

    def _where(self, ordinal: int) -> str:
        return f"{self.path}:{ordinal}"

    def _read(self, offset: int, length: int) -> FrameDetections:
        from abc_memory.detections.jsonl import parse_line

        with open(self.path, "rb") as f:
            f.seek(offset)
            return self._fit(parse_line(f.read(length).decode("utf-8")))


def _frame_of_line(text: str, where: str) -> int:
    """The frame of a JSON Lines entry, checked as far as indexing needs (valid JSON, a frame >= 0)."""
    try:
        d = json.loads(text)
    except json.JSONDecodeError as exc:
        raise InputError(f"{where}: not valid JSON: {exc.msg} (column {exc.colno})") from exc
    frame = d.get("frame") if isinstance(d, dict) else None
    if isinstance(frame, bool) or not isinstance(frame, int) or frame < 0:
        raise InputError(f"{where}: bad detections: 'frame' must be an integer >= 0, got {frame!r}")
    return frame


class HoaTrack(DetectionTrack):
    """An EPIC-KITCHENS-100 hand-object pickle (normalised boxes, 1-based ``frame_number``)."""

    kind = "hoa"

    def __init__(self, path: str | Path, width: int, height: int, video_id: str | None = None):
        from abc_memory.detections.hoa import resolve_hoa_path

        super().__init__(resolve_hoa_path(path, video_id), width, height)
        self.video_id = video_id or self.path.stem

    def _decode(self, data: bytes, where: str) -> FrameDetections:
        from abc_memory.detections.hoa_proto import decode_frame

        try:
            vid, det = decode_frame(data, self.width, self.height)
        except Exception as exc:  # noqa: BLE001 - a malformed message is the file's fault
            raise InputError(f"{where} is not a valid EPIC Detections message: {exc}") from exc
        if vid and vid != self.video_id:
            raise InputError(f"{where} belongs to video {vid!r}, expected {self.video_id!r}")
        return det

    def _entries(self, states=None):
        from abc_memory.detections.hoa_proto import iter_pickled_bytes, message_classes
        from abc_memory.detections.types import CONTACT_STATES

        wanted = {CONTACT_STATES.index(st) for st in states} if states is not None else None
        cls = message_classes()["Detections"]
        with open(self.path, "rb") as f:
            for k, (offset, length) in enumerate(iter_pickled_bytes(self.path)):
                f.seek(offset)
                data = f.read(length)
                if wanted is not None:
                    msg = cls()
                    try:
                        msg.ParseFromString(data)
                    except Exception as exc:  # noqa: BLE001 - a malformed message is the file's fault
                        raise InputError(f"{self._where(k)} is not a valid EPIC Detections message: {exc}") from exc
                    if not any(h.state in wanted for h in msg.hands):
                        if msg.frame_number < 1:
                            raise InputError(f"{self._where(k)} is not a valid EPIC Detections message: "
                                             f"frame_number must be >= 1, got {msg.frame_number}")
                        if msg.video_id and msg.video_id != self.video_id:
                            raise InputError(f"{self._where(k)} belongs to video {msg.video_id!r}, expected "
                                             f"{self.video_id!r}")
                        yield msg.frame_number - 1, offset, length, k
                        continue
                yield self._decode(data, self._where(k)), offset, length, k

    def _where(self, ordinal: int) -> str:
        return f"{self.path}: message {ordinal}"

    def _read(self, offset: int, length: int) -> FrameDetections:
        with open(self.path, "rb") as f:
            f.seek(offset)
            return self._decode(f.read(length), f"{self.path}: message at byte {offset}")


class MemoryTrack(DetectionTrack):
    """Detections already in memory (the built-in detector's, tests'), with the track's interface."""

    kind = "memory"

    def __init__(self, detections: Mapping[int, FrameDetections], width: int = 1, height: int = 1):
        super().__init__("<memory>", max(1, width), max(1, height))
        self._dets = dict(detections)
        self._frames = np.asarray(sorted(self._dets), dtype=np.int64)

    def scan(self, states: Iterable[str] | None = None) -> Iterator[FrameDetections]:
        wanted = frozenset(states) if states is not None else None
        for f in self._frames.tolist():
            det = self._dets[f]
            if wanted is None or any(h.state in wanted for h in det.hands):
                yield det

    def __getitem__(self, frame: int) -> FrameDetections:
        return self._dets[int(frame)]

    def update(self, detections: Mapping[int, FrameDetections]) -> None:
        self._dets.update(detections)
        self._frames = np.asarray(sorted(self._dets), dtype=np.int64)

    def drop_before(self, frame: int) -> None:
        """Forget detections of frames before ``frame`` (a streaming producer's bounded memory)."""
        for f in [f for f in self._dets if f < frame]:
            del self._dets[f]
        self._frames = np.asarray(sorted(self._dets), dtype=np.int64)


def open_track(kind: str, path: str | Path, width: int, height: int, video_id: str | None = None) -> DetectionTrack:
    """The detections file of ``kind`` (``jsonl`` or ``hoa``) for frames of ``width`` x ``height``."""
    if kind == "jsonl":
        p = Path(path)
        if not p.exists():
            raise InputError(f"{p}: no such detections file")
        return JsonlTrack(p, width, height)
    if kind == "hoa":
        return HoaTrack(path, width, height, video_id=video_id)
    raise InputError(f"unknown detections kind {kind!r} (expected jsonl or hoa)")
