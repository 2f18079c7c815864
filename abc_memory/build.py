"""One clip in, memory records and rejects out (Robo-ABC Sec. 3.1); and the batch build into a store.

:func:`build_clip` never writes anything and never raises for bad data: an
unreadable video, a broken detections file or an event that fails a gate comes
back as a reject row (``stage``, machine-friendly ``reason``, ``frame``, human
``detail``). :func:`commit_clip` appends one clip's records, rejects and source
row in one store transaction. :func:`build` does both for many sources, with a
progress bar, and skips sources the store has already built with the same
content hash and config (so re-running a build adds nothing).

The clip is decoded once and kept in memory (clips are short); features for the
homography chain are computed only on the frames of the chain.

Sources (:func:`resolve_sources`) may be: a video file, an EPIC-style frame
folder, an MCAP file, a synthetic clip folder (``<clip>/video.mp4`` with
``detections.jsonl``/``detections.pkl``/``gt.json`` beside it), or any folder
holding such things (searched recursively, e.g. a ``robo-abc synth`` output root).
Categories come from ``category=`` (all sources), or ``labels=``: a CSV
(``path,category``) or JSON (``{path: category}``) file, or ``"auto"`` to read
each synthetic clip's ``gt.json``.
"""

from __future__ import annotations

import csv
import json
import time
from collections import Counter
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from abc_memory import PIPELINE_VERSION
from abc_memory.contact.config import BuildConfig, config_hash
from abc_memory.contact.events import find_events
from abc_memory.detections.ids import DETECTORS
from abc_memory.errors import InputError, UserError
from abc_memory.sources import is_media_file
from abc_memory.store.categories import category_name

__all__ = [
    "BuildConfig",
    "BuildSummary",
    "ClipResult",
    "SourceSpec",
    "build",
    "build_clip",
    "commit_clip",
    "config_hash",
    "resolve_sources",
    "load_labels",
]

# In the order an event meets them: F_c and the chain come first, because the contact region at F_j
# uses the object's unoccluded extent seen at F_c (SkinConfig.amodal_object_box).
STAGES = ("decode", "detections", "events", "labels", "clear_frame", "homography", "contact_points", "crop")
#: reject reasons that cost a source all its events (the others cost one event, or nothing)
WHOLE_SOURCE_REASONS = ("unreadable_source", "detections_missing", "unreadable_detections",
                        "detections_beyond_clip")
#: finished events are embedded and turned into records in groups of this many (their crops are freed)
EMBED_EVERY = 8
#: the sources-table category of a source labelled per event (no category name contains parentheses)
ANNOTATED = "(annotations)"
MEDIA_NAMES = ("video.mp4", "frames", "video.mcap")  # in a synthetic clip folder, in order of preference


# ----------------------------------------------------------------------------- results
@dataclass
class ClipResult:
    """What one clip yields: records ready for the store, rejects with reasons, and counts."""

    records: list[dict]
    rejects: list[dict]
    source_uri: str
    source_hash: str
    category: str
    events_found: int
    detector: str
    encoder_id: str
    config_hash: str = ""
    frames: int = 0
    timings: dict[str, float] = field(default_factory=dict)
    labels_hash: str = ""  # per-event labels: what they depend on (empty: one category for the source)
    #: records and rejects of the whole source, batches handed to ``on_batch`` included
    n_records: int = 0
    n_rejected: int = 0
    #: what reading cost (``sources.windows.ReadStats``: frames decoded, skipped, seeks ...)
    read: dict = field(default_factory=dict)
    #: reject reason -> count over every batch of this build (``rejects`` holds the last batch's rows)
    reasons: dict[str, int] = field(default_factory=dict)
    #: category -> records over every batch (one entry unless labelled per event)
    categories: dict[str, int] = field(default_factory=dict)
    #: the full build config behind ``config_hash`` (what the store keeps in ``meta/configs``)
    config: dict = field(default_factory=dict, repr=False)

    def source_entry(self) -> dict:
        """The row for the store's sources table (counts cover every batch of the source)."""
        return {
            "source_uri": self.source_uri,
            "source_hash": self.source_hash,
            "category": self.category,
            "records": max(self.n_records, len(self.records)),
            "events": self.events_found,
            "rejected": max(self.n_rejected, len(self.rejects)),
            "config_hash": self.config_hash,
            "pipeline_version": PIPELINE_VERSION,
            "detector": self.detector,
            "encoder_id": self.encoder_id,
            "labels_hash": self.labels_hash,
        }


@dataclass
class BuildSummary:
    """Totals of a batch build, readable by people (:meth:`to_text`) and programs (:meth:`to_json`)."""

    clips: int = 0
    clips_skipped: int = 0  # already built with the same content and config
    clips_rejected: int = 0  # rejected whole (decode / detections)
    events: int = 0
    accepted: int = 0  # records produced
    added: int = 0  # records new to the store
    duplicates: int = 0  # records the store already had
    rejected: int = 0  # reject rows
    rejected_by_reason: dict[str, int] = field(default_factory=dict)
    frames: int = 0  # frames the sources hold
    frames_decoded: int = 0  # frames decoded: the events' windows (and the built-in detector's pass)
    resumed: int = 0  # sources whose interrupted build was carried on
    store: str = ""
    encoder_id: str = ""
    seconds: float = 0.0

    def to_json(self) -> dict:
        return dict(self.__dict__)

    def to_text(self) -> str:
        lines = [
            f"clips: {self.clips} built, {self.clips_skipped} already in the store, "
            f"{self.clips_rejected} rejected whole",
            f"frames: {self.frames} in the sources, {self.frames_decoded} decoded for the events"
            + (f"; {self.resumed} interrupted build(s) resumed" if self.resumed else ""),
            f"events: {self.events}; accepted: {self.accepted} "
            f"(new {self.added}, already stored {self.duplicates}); "
            f"rejected: {self.rejected}",
        ]
        for reason, n in sorted(self.rejected_by_reason.items(), key=lambda kv: (-kv[1], kv[0])):
            lines.append(f"  rejected {n:4d}  {reason}")
        lines.append(f"store: {self.store} (encoder {self.encoder_id}); {self.seconds:.1f} s")
        return "\n".join(lines)


def _reject(uri, shash, category, stage, reason, frame=None, detail="") -> dict:
    assert stage in STAGES, stage
    return {
        "source_uri": str(uri),
        "source_hash": shash or None,
        "category": category,
        "stage": stage,
        "reason": reason,
        "frame": None if frame is None else int(frame),
        "detail": detail,
    }


# ----------------------------------------------------------------------------- sources
@dataclass(frozen=True)
class SourceSpec:
    """One clip to build: the media path, and the synthetic clip folder around it if any."""

    path: Path
    clip_dir: Path | None = None

    def gt_category(self) -> str | None:
        if self.clip_dir is None or not (self.clip_dir / "gt.json").is_file():
            return None
        try:
            return str(json.loads((self.clip_dir / "gt.json").read_text())["category"])
        except (OSError, ValueError, KeyError, TypeError):
            return None


def _is_clip_dir(p: Path) -> bool:
    return p.is_dir() and (
        (p / "gt.json").is_file() or (p / "video.mp4").is_file() or (p / "detections.jsonl").is_file()
    ) and any((p / m).exists() for m in MEDIA_NAMES)


def _is_frame_dir(p: Path) -> bool:
    from abc_memory.sources.folder import FRAME_NAME

    return p.is_dir() and any(FRAME_NAME.match(c.name) for c in p.iterdir())


def clip_spec(path: str | Path) -> SourceSpec:
    """The spec of one media path or synthetic clip folder (clip folder found beside the media)."""
    p = Path(path).expanduser().resolve()
    if _is_clip_dir(p):
        media = next(p / m for m in MEDIA_NAMES if (p / m).exists())
        return SourceSpec(media, p)
    parent = p.parent
    if p.name in MEDIA_NAMES and _is_clip_dir(parent):
        return SourceSpec(p, parent)
    return SourceSpec(p, None)


def resolve_sources(paths: Iterable[str | Path]) -> list[SourceSpec]:
    """Expand what a user names into clips (see the module docstring); missing paths are a UserError."""
    out: list[SourceSpec] = []
    seen: set[Path] = set()

    def add(spec: SourceSpec) -> None:
        if spec.path not in seen:
            seen.add(spec.path)
            out.append(spec)

    def walk(d: Path) -> None:
        for c in sorted(d.iterdir()):
            if c.name.startswith("."):
                continue
            if _is_clip_dir(c) or _is_frame_dir(c):
                add(clip_spec(c))
            elif c.is_dir():
                walk(c)
            elif is_media_file(c):
                add(clip_spec(c))

    for raw in paths:
        p = Path(raw).expanduser()
        if not p.exists():
            raise UserError(f"{p}: no such file or folder")
        p = p.resolve()
        if p.is_file() or _is_clip_dir(p) or _is_frame_dir(p):
            add(clip_spec(p))
        else:
            before = len(out)
            walk(p)
            if len(out) == before:
                raise UserError(f"{p}: no video, MCAP, frame folder or clip folder found inside")
    return out


def load_labels(path: str | Path) -> dict[str, str]:
    """A labels file: CSV rows ``path,category`` (header optional) or JSON ``{path: category}``."""
    p = Path(path)
    try:
        text = p.read_text()
    except OSError as exc:
        raise InputError(f"{p}: cannot read labels file: {exc.strerror or exc}") from exc
    labels: dict[str, str] = {}
    if p.suffix.lower() == ".json":
        try:
            data = json.loads(text)
        except ValueError as exc:
            raise InputError(f"{p}: labels file is not valid JSON: {exc}") from exc
        if isinstance(data, list):
            data = {str(d.get("path")): d.get("category") for d in data if isinstance(d, dict)}
        if not isinstance(data, dict):
            raise InputError(f"{p}: labels JSON must map source path -> category")
        items = data.items()
    else:
        items = []
        for i, row in enumerate(csv.reader(text.splitlines())):
            if not row or row[0].strip().startswith("#"):
                continue
            if len(row) < 2:
                raise InputError(f"{p}: line {i + 1}: expected 'path,category', got {row!r}")
            if i == 0 and row[0].strip().lower() in ("path", "source", "source_path"):
                continue
            items.append((row[0], row[1]))
    base = p.resolve().parent
    for k, v in items:
        if not isinstance(v, str) or not v.strip():
            raise InputError(f"{p}: category for {k!r} must be a non-empty string")
        v = category_name(v, InputError)
        k = str(k).strip()
        kp = Path(k).expanduser()
        labels[str((kp if kp.is_absolute() else base / kp).resolve())] = v
        labels.setdefault(k, v)
    return labels


def category_for(spec: SourceSpec, category: str | None, labels: dict[str, str] | str | None) -> str:
    """The category of one source; UserError when none is given for it."""
    if category:
        return category_name(category)
    if labels == "auto":
        cat = spec.gt_category()
        if cat:
            return category_name(cat, InputError)
        raise UserError(f"{spec.path}: --labels auto needs a synthetic clip folder with gt.json")
    if isinstance(labels, dict):
        keys = [spec.path, spec.clip_dir]
        for k in keys:
            if k is not None:
                for form in (str(k.resolve()), str(k), k.name, k.stem):
                    if form in labels:
                        return labels[form]
        raise UserError(f"{spec.path}: no category for this source in the labels file")
    raise UserError("give --category NAME or --labels FILE (or --labels auto for synthetic clips)")


# ----------------------------------------------------------------------------- detections
def default_detections_path(spec: SourceSpec, detector: str) -> Path | None:
    if spec.clip_dir is None:
        return None
    return spec.clip_dir / ("detections.jsonl" if detector == "jsonl" else "detections.pkl")


def detections_for(spec: SourceSpec, detector: str, detections: str | Path | None) -> Path | None:
    """Detections file of one source: the given file, one named after the source in a given folder
    (``<dir>/<name>.pkl``, ``<dir>/<participant>/<name>.pkl`` as in EPIC's hand-object release,
    or ``<dir>/<name>/detections.*``), or the synthetic clip's own file."""
    if detector == "builtin":
        return None
    suffix = ".jsonl" if detector == "jsonl" else ".pkl"
    if detections is None:
        return default_detections_path(spec, detector)
    d = Path(detections).expanduser()
    if not d.is_dir():
        return d
    name = spec.clip_dir.name if spec.clip_dir is not None else (
        spec.path.stem if spec.path.is_file() else spec.path.name
    )
    cands = [d / f"{name}{suffix}", d / name.split("_")[0] / f"{name}{suffix}", d / name / f"detections{suffix}"]
    for c in cands:
        if c.is_file():
            return c
    return cands[0]


def _clip_id(spec: SourceSpec) -> str:
    try:
        return str(json.loads((spec.clip_dir / "gt.json").read_text())["clip_id"])
    except (OSError, ValueError, KeyError, TypeError):
        return spec.clip_dir.name


def detector_id(detector: str) -> str:
    try:
        from abc_memory.detections import DETECTOR_IDS

        return str(DETECTOR_IDS.get(detector, detector))
    except ImportError:
        return detector


# ----------------------------------------------------------------------------- one source
def _safe_hash(src, path: Path) -> str:
    try:
        return src.content_hash()
    except (UserError, OSError):
        return _file_hash(path)


def source_identity(path: Path) -> tuple[str, str]:
    """(uri, content hash) of a source without decoding it; the raw file hash if it cannot be opened."""
    from abc_memory.sources import open_source

    try:
        src = open_source(path)
        try:
            return src.uri, src.content_hash()
        finally:
            src.close()
    except (UserError, OSError):
        return str(path), _file_hash(path)


def _file_hash(path: Path) -> str:
    try:
        if path.is_file():
            from abc_memory.sources.base import sha256_file

            return sha256_file(path).hexdigest()
    except (UserError, OSError):
        pass
    return ""


def _frame_size(src) -> tuple[int, int]:
    """(width, height) of a source's frames: from the container, else from its first frame that decodes."""
    from abc_memory.sources import FrameSourceError

    if src.width and src.height:
        return int(src.width), int(src.height)
    last = None
    for index in src.indices()[:8].tolist():
        try:
            img = src.read(index)
            return int(img.shape[1]), int(img.shape[0])
        except FrameSourceError as exc:
            last = exc
    raise InputError(f"{src.uri}: none of the first frames decodes, so the frame size is unknown: {last}")


@dataclass
class Batch:
    """Records and rejects of consecutive events of one source, handed over before the source ends."""

    records: list[dict]
    rejects: list[dict]
    upto_frame: int  # every event with F_j < upto_frame is in this batch or an earlier one
    events_done: int  # events processed so far (all batches, this one included)


def _is_numbered_files(src) -> bool:
    from abc_memory.sources.folder import NumberedFramesSource

    return isinstance(src, NumberedFramesSource)


def build_clip(
    path: str | Path | SourceSpec,
    category: str | None = None,
    *,
    labels=None,
    detector: str = "builtin",
    detections_path: str | Path | None = None,
    encoder=None,
    config: BuildConfig = BuildConfig(),
    builtin_config=None,
    on_batch: Callable[[Batch], None] | None = None,
    batch_events: int = 64,
    resume_from: int = 0,
    progress: Callable[[str, int, int], None] | None = None,
    source_hash: str | None = None,
) -> ClipResult:
    """Extract the memory records of one source, of any length. Writes nothing; bad data gives rejects.

    The category is ``category`` (the whole source) or, per contact event, ``labels``
    (a :class:`~abc_memory.labels.VideoLabels`: the annotated segment containing F_j).
    ``detector``: ``"builtin"`` runs the built-in detector in one streaming pass;
    ``"jsonl"``/``"hoa"`` read ``detections_path`` (default: the synthetic clip folder's
    ``detections.jsonl``/``detections.pkl``) as a stream and index it. ``encoder``: an
    encoder object (default: ``get_encoder("default")``).

    Memory stays bounded whatever the length: the events are found from the
    detections first, then only their windows are decoded (:mod:`abc_memory.sources.windows`),
    and with ``on_batch`` records leave every ``batch_events`` events (at a change of
    F_j) instead of piling up; the last batch stays in the result. ``resume_from``
    skips events with F_j below it (committed by an earlier, interrupted build).
    ``progress(stage, done, total)`` reports ``detect`` (frames) and ``events``.

    Damage is local: a video that stops decoding at frame t keeps the events whose
    frames come before t, and each later event is rejected (``decode_error``, frame
    t); a frame file that is missing or corrupt costs only the events that need it.
    A memory depends on its event's window only, so the damage elsewhere cannot
    change it (a clip is no longer rejected whole for damage outside its events).
    """
    from abc_memory.contact.extract import EventResult, event_window, extract_event
    from abc_memory.contact.homography import FeatureCache
    from abc_memory.sources import open_source
    from abc_memory.sources.windows import WindowReader, trim_heap

    if detector not in DETECTORS:
        raise UserError(f"unknown detector {detector!r}; choose one of {', '.join(DETECTORS)}")
    if (category is None) == (labels is None):
        raise UserError("give a category for the whole source or per-event labels (annotations), not both")
    if encoder is None:
        from abc_memory.encoders import get_encoder

        encoder = get_encoder("default")
    spec = path if isinstance(path, SourceSpec) else clip_spec(path)
    src_category = category_name(category) if category is not None else ANNOTATED
    t0 = time.perf_counter()
    res = ClipResult([], [], str(spec.path), "", src_category, 0, detector_id(detector), encoder.id,
                     config_hash(config), labels_hash=labels.hash() if labels is not None else "",
                     config=config.to_dict())

    def reject(stage, reason, frame=None, detail="", cat=None) -> None:
        res.reasons[reason] = res.reasons.get(reason, 0) + 1
        res.rejects.append(_reject(res.source_uri, res.source_hash, cat or src_category, stage, reason, frame,
                                   detail))

    def finish() -> ClipResult:
        res.timings["total"] = time.perf_counter() - t0
        res.n_records += len(res.records)
        res.n_rejected += len(res.rejects)
        return res

    # --- open (nothing is decoded yet)
    try:
        src = open_source(spec.path)
    except UserError as exc:
        res.source_hash = source_hash or _file_hash(spec.path)  # what there is of it: the reject names those bytes
        reject("decode", "unreadable_source", None, str(exc))
        return finish()
    with src:
        res.source_uri = src.uri
        res.source_hash = source_hash or _safe_hash(src, spec.path)
        res.frames = len(src)
        damage_text = getattr(src, "damage", None)  # MCAP / tar: why the index stops early

        # --- detections and contact events
        t1 = time.perf_counter()
        if detector == "builtin":
            from abc_memory.detections.builtin import BuiltinDetector
            from abc_memory.detections.builtin_stream import detect_stream

            det = BuiltinDetector(builtin_config) if builtin_config is not None else BuiltinDetector()
            stream = detect_stream(det, src, config.events,
                                   lambda fj: (max(0, fj - config.clear_frame.window_before),
                                               fj + config.clear_frame.window_after),
                                   progress=(lambda d, n, e: progress("detect", d, n)) if progress else None)
            track, events = stream.track, stream.events
            res.read["frames_decoded_detector"] = stream.frames_decoded
            if stream.damage is not None and resume_from == 0:
                reject("decode", "decode_error", stream.damage.frame,
                       f"{stream.damage}; the built-in detector stopped there (events after it are not found)")
        else:
            det_path = detections_for(spec, detector, detections_path)
            if det_path is None or not Path(det_path).exists():
                what = det_path or f"--detections for {detector}"
                reject("detections", "detections_missing", None, f"{what}: no such detections file")
                return finish()
            try:
                width, height = _frame_size(src)
                video_id = None
                if detector == "hoa" and spec.clip_dir is not None and Path(det_path).parent == spec.clip_dir:
                    video_id = _clip_id(spec)  # a synthetic clip's detections.pkl holds its clip id
                from abc_memory.detections.track import open_track

                track = open_track(detector, Path(det_path), width, height, video_id=video_id)
                events = find_events(track.scan(config.events.contact_states), config.events)
            except (UserError, ValueError, OSError) as exc:
                reject("detections", "unreadable_detections", None, str(exc))
                return finish()
            named = track.frames
            if _is_numbered_files(src):
                lacking = named[~np.isin(named, src.indices())]
                if len(lacking) and resume_from == 0:
                    reject("detections", "frames_missing", int(lacking[0]),
                           f"{det_path}: {len(lacking)} of the {len(named)} frames it names are not in {src.uri} "
                           f"(frames {int(lacking[0])}..{int(lacking[-1])}; the source holds {len(src)}: "
                           f"{int(src.indices()[0])}..{int(src.indices()[-1])}); events there are rejected")
            elif len(named) and int(named[-1]) >= src.end and damage_text is None:
                reject("detections", "detections_beyond_clip", int(named[named >= src.end][0]),
                       f"{det_path}: detections for frame {int(named[-1])} but the source has {src.end} frames "
                       "(wrong detections file for this source?)")
                return finish()
        res.timings["detections"] = time.perf_counter() - t1
        res.events_found = len(events)
        lost = []
        if _is_numbered_files(src) and events:  # a subsampled folder: F_j onto the first frame it holds
            from abc_memory.contact.events import anchor_on_held_frames

            events, lost = anchor_on_held_frames(events, src.__contains__, track, config.events)
        for ev in lost:
            if ev.frame_contact >= resume_from:
                reject("decode", "contact_frame_missing", ev.frame_contact,
                       f"contact run {ev.start_frame}..{ev.end_frame} ({ev.side} hand): {src.uri} holds none of "
                       "its frames")
        if not events:
            if resume_from == 0 and not lost:
                reject("events", "no_contact_events", None,
                       "no hand in portable/stationary contact with a matched object for "
                       f"{config.events.min_run_frames}+ frames")
            return finish()
        # --- labels, then the events' windows in file order
        todo = []
        for ev in events:
            if ev.frame_contact < resume_from:
                continue
            if labels is None:
                todo.append((ev, src_category))
                continue
            decision = labels.label(ev.frame_contact)
            if decision.category is None:
                reject("labels", decision.reason, ev.frame_contact, decision.detail)
            else:
                todo.append((ev, decision.category))
        todo.sort(key=lambda ec: (event_window(ec[0], config)[0], ec[0].frame_contact, ec[0].side))
        t2 = time.perf_counter()
        reader = WindowReader(src)
        cache = FeatureCache(config.homography)
        pending: list[tuple] = []
        embed_s, since_batch = 0.0, 0
        done_before = sum(1 for ev in events if ev.frame_contact < resume_from) + len(lost)
        for k, (ev, cat) in enumerate(todo):
            fj = ev.frame_contact
            lo, hi = event_window(ev, config)
            win = reader.window(lo, hi)
            cache.drop_before(lo)
            if fj in win.failed:
                err = win.failed[fj]
                reject("decode", "decode_error", err.frame if err.frame is not None else fj,
                       f"event at F_j={fj}: {err}", cat)
            elif fj >= src.end and damage_text:
                reject("decode", "decode_error", src.end, f"event at F_j={fj}: {src.uri} {damage_text}", cat)
            else:
                try:
                    out = extract_event(ev, win, track, config, cache)
                except InputError as exc:  # a detections entry of the window that a scan only indexed
                    out = EventResult(ev, reject=("detections", "unreadable_detections", fj, str(exc)))
                if out.ok:
                    pending.append((out, cat))
                else:
                    reject(*out.reject, cat=cat)
            nxt = todo[k + 1][0].frame_contact if k + 1 < len(todo) else None
            if progress is not None:
                progress("events", done_before + k + 1, len(events))
            if len(pending) >= EMBED_EVERY:  # crops leave as records (PNG bytes + embedding) in small groups
                te = time.perf_counter()
                res.records.extend(_make_records(pending, res, encoder, config))
                embed_s += time.perf_counter() - te
                pending = []
            since_batch += 1
            if on_batch is not None and nxt is not None and nxt != fj and since_batch >= max(1, batch_events):
                since_batch = 0
                te = time.perf_counter()
                res.records.extend(_make_records(pending, res, encoder, config))
                embed_s += time.perf_counter() - te
                pending = []
                trim_heap()  # the commit should not pile on top of memory the loop has freed
                batch = Batch(res.records, res.rejects, nxt, done_before + k + 1)
                on_batch(batch)
                res.n_records += len(res.records)
                res.n_rejected += len(res.rejects)
                res.records, res.rejects = [], []
        te = time.perf_counter()
        res.records.extend(_make_records(pending, res, encoder, config))
        embed_s += time.perf_counter() - te
        reader.release()
        res.read.update(reader.stats.to_json())
        if reader.damaged_from is not None:
            res.read["damaged_from"] = reader.damaged_from
        res.timings["decode"] = reader.stats.seconds
        res.timings["extract"] = time.perf_counter() - t2 - embed_s - reader.stats.seconds
        res.timings["embed"] = embed_s
    return finish()


def _make_records(pending: list[tuple], res: ClipResult, encoder, config: BuildConfig) -> list[dict]:
    """Embed the crops of finished events (one encoder batch) and make their records."""
    if not pending:
        return []
    from abc_memory.contact.postprocess import encode_crop
    from abc_memory.store.schema import make_record

    crops_rgb = [np.ascontiguousarray(out.affordance.crop_bgr[:, :, ::-1]) for out, _ in pending]
    emb = np.asarray(encoder.encode(crops_rgb), np.float32)
    records = []
    for (out, cat), e in zip(pending, emb):
        res.categories[cat] = res.categories.get(cat, 0) + 1
        ev, cf, chain, aff = out.event, out.clear, out.chain, out.affordance
        records.append(
            make_record(
                category=cat,
                crop=encode_crop(aff.crop_bgr, config.postprocess),
                crop_format=config.postprocess.crop_format,
                crop_size=(aff.crop_bgr.shape[1], aff.crop_bgr.shape[0]),
                crop_box=aff.crop_box,
                contact_points=aff.points,
                contact_mean=aff.mean,
                source_uri=res.source_uri,
                source_hash=res.source_hash,
                frame_contact=ev.frame_contact,
                frame_clear=cf.frame,
                hand_side=ev.side,
                contact_state=ev.first.state,
                blur_score=cf.blur_score,
                homography_inliers=chain.min_inliers,
                reprojection_error=chain.max_error,
                detector=res.detector,
                embedding=e,
                encoder_id=encoder.id,
                config_hash=res.config_hash,
            )
        )
    return records


def commit_clip(store, result: ClipResult):
    """Append one source's records, rejects and source row to ``store`` in one transaction."""
    if result.config and result.config_hash:
        store.save_config(result.config_hash, result.config)
    return store.append(result.records, rejects=result.rejects, sources=[result.source_entry()])


# ----------------------------------------------------------------------------- into a store, in batches
def resume_point(store, *, source_hash: str, config_hash: str, detector: str, encoder_id: str,
                 labels_hash: str = "") -> dict | None:
    """The latest committed batch of an unfinished build of this exact source and setup, or None."""
    t = store.sql(
        "SELECT upto_frame, events_done, events, records, rejected FROM progress WHERE source_hash = ? "
        "AND config_hash = ? AND detector = ? AND encoder_id = ? AND labels_hash = ? AND pipeline_version = ? "
        "ORDER BY upto_frame DESC, created_at DESC LIMIT 1",
        [source_hash, config_hash, detector_id(detector), encoder_id, labels_hash or "", PIPELINE_VERSION],
    ).to_pylist()
    return t[0] if t else None


def build_into_store(
    store,
    spec: SourceSpec,
    category: str | None = None,
    *,
    labels=None,
    detector: str = "builtin",
    detections_path: str | Path | None = None,
    encoder=None,
    config: BuildConfig = BuildConfig(),
    builtin_config=None,
    batch_events: int = 64,
    rebuild: bool = False,
    source_hash: str | None = None,
    progress: Callable[[str, int, int], None] | None = None,
) -> tuple[ClipResult, dict]:
    """Build one source into ``store``, committing every ``batch_events`` events, and resume a killed build.

    Each batch is one transaction (its records, rejects and a ``progress`` row); the
    last one adds the ``sources`` row that marks the source built. A build killed
    in between leaves whole batches; the next call with the same source, config,
    detector, encoder and labels starts after the last committed F_j (``rebuild``
    starts over; records are deduplicated by id either way). Returns the result and
    the totals of what the store took (``added``, ``skipped``).
    """
    if encoder is None:
        from abc_memory.encoders import get_encoder

        encoder = get_encoder("default")
    shash = source_hash or source_identity(spec.path)[1]
    lhash = labels.hash() if labels is not None else ""
    chash = config_hash(config)
    store.save_config(chash, config.to_dict())  # before any record that names the hash is committed
    prior = None if rebuild else resume_point(store, source_hash=shash, config_hash=chash, detector=detector,
                                              encoder_id=encoder.id, labels_hash=lhash)
    totals = {"added": 0, "skipped": 0, "batches": 0, "resumed_from": int(prior["upto_frame"]) if prior else 0}
    base = {"records": int(prior["records"]) if prior else 0, "rejected": int(prior["rejected"]) if prior else 0}

    def on_batch(b: Batch) -> None:
        row = {"source_uri": res_uri[0] or str(spec.path), "source_hash": shash, "category": cat_label,
               "config_hash": chash, "pipeline_version": PIPELINE_VERSION, "detector": detector_id(detector),
               "encoder_id": encoder.id, "labels_hash": lhash, "upto_frame": int(b.upto_frame),
               "events_done": int(b.events_done), "events": int(events_total[0]),
               "records": base["records"] + done_counts[0] + len(b.records),
               "rejected": base["rejected"] + done_counts[1] + len(b.rejects)}
        app = store.append(b.records, rejects=b.rejects, progress=[row])
        done_counts[0] += len(b.records)
        done_counts[1] += len(b.rejects)
        totals["added"] += app.added
        totals["skipped"] += app.skipped
        totals["batches"] += 1

    res_uri, events_total, done_counts = [None], [0], [0, 0]
    cat_label = category_name(category) if category is not None else ANNOTATED

    def tracking_progress(stage, done, total):
        if stage == "events":
            events_total[0] = total
        if progress is not None:
            progress(stage, done, total)

    res = build_clip(spec, category, labels=labels, detector=detector, detections_path=detections_path,
                     encoder=encoder, config=config, builtin_config=builtin_config, on_batch=on_batch,
                     batch_events=batch_events, resume_from=totals["resumed_from"], progress=tracking_progress,
                     source_hash=shash)
    res_uri[0] = res.source_uri
    res.n_records += base["records"]
    res.n_rejected += base["rejected"]
    app = store.append(res.records, rejects=res.rejects, sources=[res.source_entry()])
    totals["added"] += app.added
    totals["skipped"] += app.skipped
    totals["batches"] += 1
    return res, totals


# ----------------------------------------------------------------------------- many sources
def _built_keys(store, detector: str) -> set[tuple[str, str, str, str]]:
    """(uri, content hash, config hash, labels hash) of the sources this detector already built."""
    t = store.sql("SELECT DISTINCT source_uri, source_hash, config_hash, coalesce(labels_hash, '') FROM sources "
                  "WHERE detector = ?", [detector_id(detector)])
    return set(zip(*(t.column(i).to_pylist() for i in range(4))))


def open_annotations(annotations: str | Path, *, nouns: str | None = None, noun_classes: str | Path | None = None,
                     video_column: str | None = None):
    """An annotations file as ``--annotations`` / ``--nouns`` / ``--noun-classes`` give it."""
    from abc_memory.labels import load_annotations, parse_nouns

    return load_annotations(annotations, kept=parse_nouns(nouns), noun_classes=noun_classes,
                            video_column=video_column)


def labels_for(annotations, spec: SourceSpec):
    """The per-event labels of one source from an :class:`~abc_memory.labels.Annotations` (UserError if none)."""
    from abc_memory.labels import source_names

    clip_id = _clip_id(spec) if spec.clip_dir is not None else None
    return annotations.for_source(source_names(spec.path, clip_id), str(spec.path))


def source_names_of(spec: SourceSpec) -> list[str]:
    from abc_memory.labels import source_names

    return source_names(spec.path, _clip_id(spec) if spec.clip_dir is not None else None)


def build(
    sources: Sequence[str | Path],
    store_root: str | Path,
    *,
    category: str | None = None,
    labels: str | Path | dict | None = None,
    annotations=None,
    detector: str = "builtin",
    detections: str | Path | None = None,
    encoder: str = "default",
    encoder_path: str | Path | None = None,
    config: BuildConfig = BuildConfig(),
    progress: bool = True,
    rebuild: bool = False,
    batch_events: int = 64,
) -> BuildSummary:
    """Build every source into the store at ``store_root`` (created if missing) and summarise.

    The category comes from ``category`` (every source), ``labels`` (a file or dict
    ``path -> category``, or ``"auto"``) or ``annotations`` (an
    :class:`~abc_memory.labels.Annotations`: per contact event). A source already
    built with the same content hash, config and labels is skipped (``rebuild=True``
    builds it again; records are still deduplicated by id); one whose build was
    interrupted resumes after its last committed batch.
    """
    from abc_memory.encoders import get_encoder
    from abc_memory.store import MemoryStore

    if detector not in DETECTORS:
        raise UserError(f"unknown detector {detector!r}; choose one of {', '.join(DETECTORS)}")
    if sum(x is not None and x != "" for x in (category, labels, annotations)) > 1:
        raise UserError("give one of a category, a labels file or an annotations file")
    specs = resolve_sources(sources)
    if isinstance(labels, (str, Path)) and str(labels) != "auto":
        labels = load_labels(labels)
    if annotations is not None:  # fail early, before any work: every source needs its segments
        annotations.check_known([source_names_of(s) for s in specs])
        per_event = [labels_for(annotations, s) for s in specs]
        cats = [None] * len(specs)
    else:
        per_event = [None] * len(specs)
        cats = [category_for(s, category, labels) for s in specs]
    if detections is not None and len(specs) > 1 and not Path(detections).is_dir():
        raise UserError(f"{detections}: one detections file for {len(specs)} sources; give a folder instead")
    if detector != "builtin" and detections is None:
        lacking = [s.path for s in specs if s.clip_dir is None]
        if lacking and len(lacking) == len(specs):  # some lacking among clip folders: rejected one by one
            raise UserError(f"{lacking[0]}: --detector {detector} needs --detections PATH "
                            "(only synthetic clip folders carry their own detections)")
    enc = get_encoder(encoder, encoder_path)
    store = MemoryStore.create(store_root, encoder_id=enc.id, embedding_dim=enc.dim)
    chash = config_hash(config)
    store.save_config(chash, config.to_dict())  # also when every source is already built (older stores)
    done = set() if rebuild else _built_keys(store, detector)
    summary = BuildSummary(store=str(store.root), encoder_id=enc.id)
    reasons: Counter[str] = Counter()
    t0 = time.perf_counter()

    def run_one(spec: SourceSpec, cat: str | None, lab, report) -> str:
        uri, shash = source_identity(spec.path)
        if not rebuild and (uri, shash, chash, lab.hash() if lab is not None else "") in done:
            summary.clips_skipped += 1
            return "already built"
        res, app = build_into_store(store, spec, cat, labels=lab, detector=detector, detections_path=detections,
                                    encoder=enc, config=config, batch_events=batch_events, rebuild=rebuild,
                                    source_hash=shash, progress=report)
        summary.clips += 1
        summary.events += res.events_found
        summary.accepted += res.n_records
        summary.added += app["added"]
        summary.duplicates += app["skipped"]
        summary.rejected += res.n_rejected
        summary.frames += res.frames
        summary.frames_decoded += int(res.read.get("frames_decoded", 0)) + int(
            res.read.get("frames_decoded_detector", 0))
        if app["resumed_from"]:
            summary.resumed += 1
        if any(reason in WHOLE_SOURCE_REASONS for reason in res.reasons):
            summary.clips_rejected += 1
        reasons.update(res.reasons)
        return f"{res.n_records} records, {res.n_rejected} rejected"

    if progress:
        from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

        with Progress(
            TextColumn("[bold]build[/]"), BarColumn(), MofNCompleteColumn(), TimeRemainingColumn(),
            TextColumn("{task.description}"), transient=False,
        ) as bar:
            task = bar.add_task("", total=len(specs))
            inner = bar.add_task("", total=None, visible=False)

            def report(stage: str, done_n: int, total: int) -> None:
                what = "frames" if stage == "detect" else "events"
                bar.update(inner, completed=done_n, total=max(total, 1), visible=True,
                           description=f"  {what} {done_n}/{total}")

            for spec, cat, lab in zip(specs, cats, per_event):
                name = spec.clip_dir.name if spec.clip_dir else spec.path.name
                bar.update(task, description=f"{cat or 'per-event labels'}: {name}")
                note = run_one(spec, cat, lab, report)
                bar.update(inner, visible=False)
                bar.update(task, advance=1, description=note)
    else:
        for spec, cat, lab in zip(specs, cats, per_event):
            run_one(spec, cat, lab, None)
    summary.rejected_by_reason = dict(reasons)
    summary.seconds = time.perf_counter() - t0
    return summary
