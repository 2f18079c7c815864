"""Per-event labels: the action segment that contains a contact event's F_j names its category.

An egocentric recording shows many objects; its memories take their categories
from action annotations, as the paper took them from EPIC-KITCHENS-100's. Two
formats are read (the format is told from the columns):

* **EPIC-KITCHENS-100 action CSVs exactly as published** (``EPIC_100_train.csv``,
  ``EPIC_100_validation.csv``): ``narration_id, participant_id, video_id,
  narration_timestamp, start_timestamp, stop_timestamp, start_frame, stop_frame,
  narration, verb, verb_class, noun, noun_class, all_nouns, all_noun_classes``.
  Frames are EPIC's 1-based frame numbers (``frame_0000000001.jpg`` is 1). The
  category is the segment's main noun: the key of ``noun_class`` in the noun
  vocabulary ``EPIC_100_noun_classes.csv`` (``id, key, instances, category``;
  found beside the CSV or given), else the ``noun`` column, mapped to a name by
  :func:`abc_memory.labels.nouns.category_of_noun` (``board:chopping`` ->
  ``chopping_board``). EPIC's actions overlap (a "hold" spans a "cut"); where
  several segments contain F_j, those whose noun is kept are considered and the
  one that started last wins (it is the action the touch began).
* **A plain per-segment format** for other datasets, CSV or JSON Lines, with the
  JSON Schema ``schemas/annotations.v1.json``: ``video, start_frame, stop_frame,
  category``. Frames are 0-based frame indices, as in the project's detections
  JSON Lines (for frame folders: file ``frame_<index + 1>.jpg``); ``stop_frame``
  is inclusive. A frame has one label here, so overlapping segments of one
  video are an error.

Videos are matched by EPIC's ``video_id`` (or the plain ``video`` value) against
the source's name: a video file's stem (``P01_01.MP4``), a frame folder's or
tar's name (``rgb_frames/P01/P01_01/``, ``P01_01.tar``), a synthetic clip's id;
``video_column`` names another column. Events outside every segment, or whose
segments' nouns are not kept (``--nouns``), are rejected with that reason.

Bad files fail before anything is built, in one line naming the file, the line
and the column: missing columns, non-integer frames, ``stop_frame <
start_frame``, overlapping plain segments, a plain row naming a video that is not
being built, a source with no segment at all.
"""

from __future__ import annotations

import csv
import hashlib
import io
import json
from bisect import bisect_right
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

from abc_memory.errors import InputError, UserError
from abc_memory.labels.nouns import RULE_VERSION, category_of_noun

EPIC_COLUMNS = ("narration_id", "participant_id", "video_id", "narration_timestamp", "start_timestamp",
                "stop_timestamp", "start_frame", "stop_frame", "narration", "verb", "verb_class", "noun",
                "noun_class", "all_nouns", "all_noun_classes")
EPIC_REQUIRED = ("video_id", "start_frame", "stop_frame", "noun")
PLAIN_REQUIRED = ("video", "start_frame", "stop_frame", "category")
NOUN_CLASS_COLUMNS = ("id", "key")
NOUN_CLASSES_FILE = "EPIC_100_noun_classes.csv"
ANNOTATIONS_SCHEMA_VERSION = "1.0"


@dataclass(frozen=True)
class Segment:
    """One annotated span of one video, in 0-based frame indices (both ends inclusive)."""

    video: str
    start: int
    stop: int
    category: str
    noun: str  # what the file says (EPIC noun key, or the plain category)
    line: int  # 1-based line in the file (a header is line 1)
    label: str = ""  # EPIC narration or the plain row's text, for reports

    def to_json(self) -> dict:
        return {"video": self.video, "start": self.start, "stop": self.stop, "category": self.category,
                "noun": self.noun, "line": self.line}


@dataclass(frozen=True)
class Decision:
    """The label of one event: a category, or a reason (and detail) for rejecting it."""

    category: str | None
    reason: str | None = None
    detail: str = ""
    segment: Segment | None = None


@dataclass
class VideoLabels:
    """The segments of one video and the kept nouns: labels events of that video."""

    video: str
    segments: list[Segment]
    kept: frozenset[str] | None  # None: every noun is kept
    source_file: str
    fmt: str
    _starts: list[int] = field(default_factory=list, repr=False)

    def __post_init__(self) -> None:
        self.segments = sorted(self.segments, key=lambda s: (s.start, s.stop, s.line))
        self._starts = [s.start for s in self.segments]
        self._longest = max((s.stop - s.start for s in self.segments), default=0)

    def containing(self, frame: int) -> list[Segment]:
        """Segments with ``start <= frame <= stop``."""
        hi = bisect_right(self._starts, frame)
        lo = bisect_right(self._starts, frame - self._longest - 1)
        return [s for s in self.segments[lo:hi] if s.start <= frame <= s.stop]

    def label(self, frame: int) -> Decision:
        """The category of an event whose contact frame is ``frame`` (0-based)."""
        segs = self.containing(frame)
        if not segs:
            return Decision(None, "outside_segments",
                            f"F_j={frame} lies in no annotated segment of video {self.video} ({self.source_file})")
        kept = [s for s in segs if self.kept is None or s.category in self.kept]
        if not kept:
            nouns = ", ".join(sorted({s.noun for s in segs}))
            return Decision(None, "noun_not_kept",
                            f"F_j={frame}: segment noun(s) {nouns} not in the kept nouns (--nouns)")
        best = max(kept, key=lambda s: (s.start, -(s.stop - s.start), -s.line))
        return Decision(best.category, None, "", best)

    def hash(self) -> str:
        """What the labels of this video depend on: its segments, the kept nouns and the noun rule."""
        h = hashlib.sha256(f"{RULE_VERSION}\0{self.fmt}\0{sorted(self.kept) if self.kept else 'all'}".encode())
        for s in self.segments:
            h.update(f"\0{s.start},{s.stop},{s.category}".encode())
        return h.hexdigest()[:16]


class Annotations:
    """Segments of many videos from one file; :meth:`for_source` gives one video's :class:`VideoLabels`."""

    def __init__(self, path: Path, fmt: str, segments: list[Segment], kept: frozenset[str] | None,
                 video_column: str):
        self.path, self.fmt, self.kept, self.video_column = path, fmt, kept, video_column
        self.by_video: dict[str, list[Segment]] = {}
        for s in segments:
            self.by_video.setdefault(s.video, []).append(s)

    def __repr__(self) -> str:
        return f"Annotations({str(self.path)!r}, {self.fmt}, {len(self.by_video)} videos)"

    def match(self, names: Sequence[str]) -> str | None:
        """The annotated video among a source's candidate names (most specific first), or None."""
        for n in names:
            if n in self.by_video:
                return n
        return None

    def for_source(self, names: Sequence[str], what: str) -> VideoLabels:
        """The labels of the source known by ``names``; UserError (one line) if the file has none."""
        video = self.match(names)
        if video is None:
            some = ", ".join(sorted(self.by_video)[:5])
            raise UserError(f"{self.path}: no annotated segment for {what} (looked for video "
                            f"{' / '.join(dict.fromkeys(names))}; the file has {len(self.by_video)} videos: {some}"
                            f"{', ...' if len(self.by_video) > 5 else ''})")
        return VideoLabels(video, self.by_video[video], self.kept, str(self.path), self.fmt)

    def check_known(self, known: Iterable[Sequence[str]]) -> None:
        """Plain files name only videos being built: a row naming another video is an error (a typo)."""
        if self.fmt != "plain":
            return  # EPIC's CSVs cover all 700 videos; a build takes a few
        names = {n for ns in known for n in ns}
        for video, segs in sorted(self.by_video.items()):
            if video not in names:
                line = min(s.line for s in segs)
                raise InputError(f"{self.path}:{line}: column {self.video_column!r}: video {video!r} is not "
                                 "among the sources being built")


def _int_cell(value: str, where: str, column: str) -> int:
    text = str(value).strip()
    try:
        if isinstance(value, bool):
            raise ValueError
        if isinstance(value, int):
            return int(value)
        if isinstance(value, float) and value.is_integer():
            return int(value)
        return int(text)
    except (TypeError, ValueError):
        raise InputError(f"{where}: column {column!r}: {value!r} is not an integer frame number") from None


def _read_rows(path: Path) -> tuple[list[str], list[tuple[int, dict]]]:
    """(columns, [(line, row)]) of a CSV with a header or of a JSON Lines file."""
    try:
        text = path.read_text(encoding="utf-8")
    except UnicodeDecodeError as exc:
        raise InputError(f"{path}: not UTF-8 text: {exc.reason}") from exc
    except OSError as exc:
        raise InputError(f"{path}: cannot read annotations: {exc.strerror or exc}") from exc
    if not text.strip():
        raise InputError(f"{path}: no annotations (the file is empty)")
    if path.suffix.lower() in (".jsonl", ".ndjson", ".json"):
        rows, cols = [], []
        for lineno, line in enumerate(text.splitlines(), start=1):
            if not line.strip():
                continue
            try:
                row = json.loads(line)
            except json.JSONDecodeError as exc:
                raise InputError(f"{path}:{lineno}: not valid JSON: {exc.msg} (column {exc.colno})") from exc
            if not isinstance(row, dict):
                raise InputError(f"{path}:{lineno}: a segment must be a JSON object, got {type(row).__name__}")
            for k in row:
                if k not in cols:
                    cols.append(k)
            rows.append((lineno, row))
        return cols, rows
    reader = csv.reader(io.StringIO(text))
    try:
        header = [h.strip() for h in next(reader)]
    except StopIteration:
        raise InputError(f"{path}: no annotations (the file is empty)") from None
    rows = []
    for lineno, cells in enumerate(reader, start=2):
        if not cells or all(not c.strip() for c in cells):
            continue
        if len(cells) != len(header):
            raise InputError(f"{path}:{lineno}: {len(cells)} cells, the header has {len(header)} columns")
        rows.append((lineno, dict(zip(header, cells))))
    return header, rows


def load_noun_classes(path: str | Path) -> dict[int, str]:
    """``EPIC_100_noun_classes.csv``: class id -> noun key."""
    path = Path(path)
    cols, rows = _read_rows(path)
    missing = [c for c in NOUN_CLASS_COLUMNS if c not in cols]
    if missing:
        raise InputError(f"{path}: missing column(s) {', '.join(missing)} (expected id, key, instances, category)")
    out: dict[int, str] = {}
    for lineno, row in rows:
        cid = _int_cell(row["id"], f"{path}:{lineno}", "id")
        key = str(row["key"]).strip()
        if not key:
            raise InputError(f"{path}:{lineno}: column 'key' is empty")
        if cid in out:
            raise InputError(f"{path}:{lineno}: column 'id': class {cid} appears twice")
        out[cid] = key
    return out


def load_annotations(
    path: str | Path,
    *,
    kept: frozenset[str] | None = None,
    noun_classes: str | Path | None = None,
    video_column: str | None = None,
) -> Annotations:
    """Read an EPIC-KITCHENS-100 action CSV or a plain segments file (see the module docstring).

    ``kept``: category names kept (``None``: all; see :func:`~abc_memory.labels.nouns.parse_nouns`).
    ``noun_classes``: the EPIC noun vocabulary (default: ``EPIC_100_noun_classes.csv`` beside ``path``).
    ``video_column``: the column naming the video (default ``video_id`` for EPIC, ``video`` for plain).
    """
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: no such annotations file")
    cols, rows = _read_rows(path)
    epic = "video_id" in cols and "noun" in cols and "category" not in cols
    fmt = "epic" if epic else "plain"
    default_vcol = "video_id" if epic else "video"
    vcol = video_column or default_vcol
    required = [vcol] + [c for c in (EPIC_REQUIRED if epic else PLAIN_REQUIRED) if c != default_vcol]
    missing = [c for c in required if c not in cols]
    if missing:
        kind = "an EPIC-KITCHENS-100 action CSV" if epic else "a plain segments file (video, start_frame, " \
                                                                "stop_frame, category)"
        raise InputError(f"{path}: missing column(s) {', '.join(missing)} for {kind}; it has: {', '.join(cols)}")
    classes: dict[int, str] | None = None
    if epic:
        nc = Path(noun_classes) if noun_classes else path.with_name(NOUN_CLASSES_FILE)
        if noun_classes or nc.is_file():
            classes = load_noun_classes(nc)
    segments: list[Segment] = []
    for lineno, row in rows:
        where = f"{path}:{lineno}"
        video = str(row.get(vcol, "")).strip()
        if not video:
            raise InputError(f"{where}: column {vcol!r} is empty")
        start = _int_cell(row.get("start_frame"), where, "start_frame")
        stop = _int_cell(row.get("stop_frame"), where, "stop_frame")
        if stop < start:
            raise InputError(f"{where}: column 'stop_frame': {stop} < start_frame {start}")
        if epic:
            if start < 1:
                raise InputError(f"{where}: column 'start_frame': {start}: EPIC frame numbers start at 1")
            start, stop = start - 1, stop - 1  # EPIC's 1-based frame numbers -> 0-based indices
            noun = str(row.get("noun", "")).strip()
            if classes is not None and str(row.get("noun_class", "")).strip():
                cid = _int_cell(row.get("noun_class"), where, "noun_class")
                if cid not in classes:
                    raise InputError(f"{where}: column 'noun_class': class {cid} is not in the noun vocabulary")
                noun = classes[cid]
            label = str(row.get("narration", ""))
        else:
            if start < 0:
                raise InputError(f"{where}: column 'start_frame': {start} < 0 (frames are 0-based indices)")
            noun = str(row.get("category", "")).strip()
            label = noun
        if not noun:
            raise InputError(f"{where}: column {'noun' if epic else 'category'!r} is empty")
        try:
            category = category_of_noun(noun)
        except ValueError as exc:
            raise InputError(f"{where}: column {'noun' if epic else 'category'!r}: {exc}") from exc
        segments.append(Segment(video, start, stop, category, noun, lineno, label))
    if not segments:
        raise InputError(f"{path}: no annotations (a header and no rows)")
    if not epic:
        _check_no_overlap(path, segments)
    return Annotations(path, fmt, segments, kept, vcol)


def _check_no_overlap(path: Path, segments: list[Segment]) -> None:
    by_video: dict[str, list[Segment]] = {}
    for s in segments:
        by_video.setdefault(s.video, []).append(s)
    for segs in by_video.values():
        segs = sorted(segs, key=lambda s: (s.start, s.stop))
        for a, b in zip(segs, segs[1:]):
            if b.start <= a.stop:
                raise InputError(f"{path}:{b.line}: segment {b.start}-{b.stop} of video {b.video!r} overlaps line "
                                 f"{a.line} ({a.start}-{a.stop}); a frame can have one label")


def source_names(path: str | Path, clip_id: str | None = None) -> list[str]:
    """The names a source may go by in an annotations file, most specific first.

    ``P01/P01_01.MP4`` -> ``P01_01``; ``rgb_frames/P01/P01_01/`` -> ``P01_01``; ``P01_01.tar`` ->
    ``P01_01``; plus the path itself and its name, for plain files that list paths."""
    p = Path(path)
    names = []
    if clip_id:
        names.append(clip_id)
    if p.name in ("frames", "video.mp4", "video.mcap") and p.parent.name:
        names.append(p.parent.name)
    stem = p.name.split(".")[0] if p.is_file() or p.suffix else p.name
    names += [stem, p.name, str(p), str(p.resolve())]
    return list(dict.fromkeys(n for n in names if n))
