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
import hashlib
import json
import time
from collections import Counter
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from abc_memory import PIPELINE_VERSION
from abc_memory.contact.config import BuildConfig, config_hash
from abc_memory.errors import InputError, UserError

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
STAGES = ("decode", "detections", "events", "clear_frame", "homography", "contact_points", "crop")
DETECTORS = ("builtin", "jsonl", "hoa")
MEDIA_NAMES = ("video.mp4", "frames", "video.mcap")  # in a synthetic clip folder, in order of preference
_VIDEO_SUFFIXES = (".mp4", ".m4v", ".avi", ".mov", ".mkv", ".webm", ".mpg", ".mpeg", ".wmv", ".flv", ".ts")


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

    def source_entry(self) -> dict:
        """The row for the store's sources table."""
        return {
            "source_uri": self.source_uri,
            "source_hash": self.source_hash,
            "category": self.category,
            "records": len(self.records),
            "events": self.events_found,
            "rejected": len(self.rejects),
            "config_hash": self.config_hash,
            "pipeline_version": PIPELINE_VERSION,
            "detector": self.detector,
            "encoder_id": self.encoder_id,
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
    store: str = ""
    encoder_id: str = ""
    seconds: float = 0.0

    def to_json(self) -> dict:
        return dict(self.__dict__)

    def to_text(self) -> str:
        lines = [
            f"clips: {self.clips} built, {self.clips_skipped} already in the store, "
            f"{self.clips_rejected} rejected whole",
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
            elif c.suffix.lower() in _VIDEO_SUFFIXES + (".mcap",):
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
        k = str(k).strip()
        kp = Path(k).expanduser()
        labels[str((kp if kp.is_absolute() else base / kp).resolve())] = v.strip().lower()
        labels.setdefault(k, v.strip().lower())
    return labels


def category_for(spec: SourceSpec, category: str | None, labels: dict[str, str] | str | None) -> str:
    """The category of one source; UserError when none is given for it."""
    if category:
        return category.strip().lower()
    if labels == "auto":
        cat = spec.gt_category()
        if cat:
            return cat.strip().lower()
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


def _load_detections(detector: str, path: Path | None, frames: list[np.ndarray], spec: SourceSpec,
                     builtin_config=None):
    from abc_memory import detections as D

    h, w = frames[0].shape[:2]
    if detector == "builtin":
        from abc_memory.detections.builtin import BuiltinDetector

        det = BuiltinDetector(builtin_config) if builtin_config is not None else BuiltinDetector()
        return det.detect(frames)
    if path is None:
        raise InputError(f"detector {detector!r} needs a detections file (--detections PATH)")
    if not path.exists():
        raise InputError(f"{path}: no such detections file")
    video_id = None
    if detector == "hoa" and spec.clip_dir is not None and path.parent == spec.clip_dir:
        video_id = _clip_id(spec)  # a synthetic clip's detections.pkl holds its clip id, not "detections"
    return D.load_detections(detector, path, w, h, video_id=video_id)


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


# ----------------------------------------------------------------------------- one clip
def _event_rng(seed: int, source_hash: str, frame: int, side: str) -> np.random.Generator:
    """Per-event generator: depends on the seed and the event only, not on the other events."""
    digest = hashlib.sha256(f"{seed}\0{source_hash}\0{frame}\0{side}".encode()).digest()
    return np.random.default_rng(int.from_bytes(digest[:8], "little"))


def _decode(path: Path):
    """(uri, content hash, frames or None, FrameSourceError or None); InputError if it cannot be opened."""
    from abc_memory.sources import FrameSourceError, open_source

    src = open_source(path)
    try:
        frames = []
        try:
            for _, _, bgr in src:
                frames.append(bgr)
        except FrameSourceError as exc:
            return src.uri, _safe_hash(src, path), None, exc
        return src.uri, _safe_hash(src, path), frames, None
    finally:
        src.close()


def _safe_hash(src, path: Path) -> str:
    try:
        return src.content_hash()
    except (UserError, OSError):
        return _file_hash(path)


def _identity(path: Path) -> tuple[str, str]:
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


def build_clip(
    path: str | Path | SourceSpec,
    category: str,
    *,
    detector: str = "builtin",
    detections_path: str | Path | None = None,
    encoder=None,
    config: BuildConfig = BuildConfig(),
    builtin_config=None,
) -> ClipResult:
    """Extract the memory records of one clip. Writes nothing; bad data gives rejects, not exceptions.

    ``detector``: ``"builtin"`` runs the built-in detector on the decoded frames;
    ``"jsonl"``/``"hoa"`` read ``detections_path`` (default: the synthetic clip
    folder's ``detections.jsonl``/``detections.pkl``). ``encoder``: an encoder
    object (default: ``get_encoder("default")``). A clip damaged part-way is rejected
    whole (``decode_error`` with the first bad frame): a memory from half a clip would
    depend on where the damage happens to be.
    """
    from abc_memory.contact.clear_frame import choose_clear_frame
    from abc_memory.contact.events import find_events
    from abc_memory.contact.homography import FeatureCache, amodal_box, apply_homography, chain_homography
    from abc_memory.contact.postprocess import encode_crop, postprocess
    from abc_memory.contact.skin import contact_points, intersect

    if detector not in DETECTORS:
        raise UserError(f"unknown detector {detector!r}; choose one of {', '.join(DETECTORS)}")
    if encoder is None:
        from abc_memory.encoders import get_encoder

        encoder = get_encoder("default")
    spec = path if isinstance(path, SourceSpec) else clip_spec(path)
    category = category.strip().lower()
    chash = config_hash(config)
    det_id = detector_id(detector)
    t0 = time.perf_counter()
    timings: dict[str, float] = {}

    def result(uri, shash, records, rejects, events=0, n_frames=0) -> ClipResult:
        timings["total"] = time.perf_counter() - t0
        return ClipResult(records, rejects, str(uri), shash, category, events, det_id, encoder.id, chash,
                          n_frames, timings)

    # --- decode
    uri = str(spec.path)
    try:
        uri, shash, frames, err = _decode(spec.path)
    except UserError as exc:
        shash = _file_hash(spec.path)  # what there is of it, so the reject names the bytes it saw
        return result(uri, shash, [], [_reject(uri, shash, category, "decode", "unreadable_source", None, str(exc))])
    if err is not None:
        rej = _reject(uri, shash, category, "decode", "decode_error", err.frame, str(err))
        return result(uri, shash, [], [rej])
    if not frames:
        return result(uri, shash, [], [_reject(uri, shash, category, "decode", "no_frames", None, f"{uri}: no frames")])
    timings["decode"] = time.perf_counter() - t0

    # --- detections
    t1 = time.perf_counter()
    det_path = detections_for(spec, detector, detections_path)
    try:
        dets = _load_detections(detector, Path(det_path) if det_path else None, frames, spec, builtin_config)
    except (UserError, ValueError, OSError) as exc:
        missing = det_path is None or not Path(det_path).exists()
        reason = "detections_missing" if missing else "unreadable_detections"
        return result(uri, shash, [], [_reject(uri, shash, category, "detections", reason, None, str(exc))],
                      n_frames=len(frames))
    beyond = [f for f in dets if f >= len(frames)]
    if beyond:
        rej = _reject(uri, shash, category, "detections", "detections_beyond_clip", min(beyond),
                      f"{det_path or detector}: detections for frame {max(beyond)} but the clip has "
                      f"{len(frames)} frames (wrong detections file for this clip?)")
        return result(uri, shash, [], [rej], n_frames=len(frames))
    timings["detections"] = time.perf_counter() - t1

    # --- events
    t2 = time.perf_counter()
    events = find_events(dets, config.events)
    if not events:
        rej = _reject(uri, shash, category, "events", "no_contact_events", None,
                      "no hand in portable/stationary contact with a matched object for "
                      f"{config.events.min_run_frames}+ frames")
        return result(uri, shash, [], [rej], n_frames=len(frames))

    hand_boxes = {f: [tuple(hd.box) for hd in d.hands] for f, d in dets.items()}
    cache = FeatureCache(config.homography)
    pending = []  # (event, cf, chain, affordance)
    rejects: list[dict] = []
    for ev in events:
        fj = ev.frame_contact
        rng = _event_rng(config.seed, shash, fj, ev.side)
        cf = choose_clear_frame(frames, dets, fj, ev.first.object_box, config.clear_frame,
                                contact_box=intersect(ev.first.hand_box, ev.first.object_box),
                                skin=config.skin if config.clear_frame.skin_occlusion else None,
                                contact_run=(ev.start_frame, ev.end_frame))
        if cf.frame is None:
            rejects.append(_reject(uri, shash, category, "clear_frame", cf.reason, fj, cf.detail))
            continue
        chain = chain_homography(frames, hand_boxes, fj, cf.frame, config.homography, cache)
        if chain.H is None:
            rejects.append(_reject(uri, shash, category, "homography", chain.reason, chain.frame,
                                   f"F_j={fj} -> F_c={cf.frame}: {chain.detail}"))
            continue
        region_box = ev.first.object_box
        if config.skin.amodal_object_box:
            region_box = amodal_box(region_box, cf.object_box, chain.H)
        cp = contact_points(frames[fj], ev.first.hand_box, region_box, config.skin, rng)
        if cp.points is None:
            rejects.append(_reject(uri, shash, category, "contact_points", cp.reason, fj, cp.detail))
            continue
        mapped = apply_homography(chain.H, cp.points)
        aff = postprocess(mapped, frames[cf.frame], cf.object_box, config.postprocess, rng)
        if aff.reason:
            rejects.append(_reject(uri, shash, category, "crop", aff.reason, cf.frame, aff.detail))
            continue
        pending.append((ev, cf, chain, aff))
    timings["extract"] = time.perf_counter() - t2

    # --- embed and make records
    t3 = time.perf_counter()
    records: list[dict] = []
    if pending:
        from abc_memory.store.schema import make_record

        crops_rgb = [np.ascontiguousarray(a.crop_bgr[:, :, ::-1]) for _, _, _, a in pending]
        emb = np.asarray(encoder.encode(crops_rgb), np.float32)
        for (ev, cf, chain, aff), e in zip(pending, emb):
            crop_bytes = encode_crop(aff.crop_bgr, config.postprocess)
            records.append(
                make_record(
                    category=category,
                    crop=crop_bytes,
                    crop_format=config.postprocess.crop_format,
                    crop_size=(aff.crop_bgr.shape[1], aff.crop_bgr.shape[0]),
                    crop_box=aff.crop_box,
                    contact_points=aff.points,
                    contact_mean=aff.mean,
                    source_uri=uri,
                    source_hash=shash,
                    frame_contact=ev.frame_contact,
                    frame_clear=cf.frame,
                    hand_side=ev.side,
                    contact_state=ev.first.state,
                    blur_score=cf.blur_score,
                    homography_inliers=chain.min_inliers,
                    reprojection_error=chain.max_error,
                    detector=det_id,
                    embedding=e,
                    encoder_id=encoder.id,
                    config_hash=chash,
                )
            )
    timings["embed"] = time.perf_counter() - t3
    return result(uri, shash, records, rejects, len(events), len(frames))


def commit_clip(store, result: ClipResult):
    """Append one clip's records, rejects and source row to ``store`` in one transaction."""
    return store.append(result.records, rejects=result.rejects, sources=[result.source_entry()])


# ----------------------------------------------------------------------------- many clips
def _built_keys(store, detector: str) -> set[tuple[str, str, str]]:
    """(uri, content hash, config hash) of the sources this detector already built into the store."""
    t = store.sql("SELECT DISTINCT source_uri, source_hash, config_hash FROM sources WHERE detector = ?",
                  [detector_id(detector)])
    return set(zip(t.column(0).to_pylist(), t.column(1).to_pylist(), t.column(2).to_pylist()))


def build(
    sources: Sequence[str | Path],
    store_root: str | Path,
    *,
    category: str | None = None,
    labels: str | Path | dict | None = None,
    detector: str = "builtin",
    detections: str | Path | None = None,
    encoder: str = "default",
    encoder_path: str | Path | None = None,
    config: BuildConfig = BuildConfig(),
    progress: bool = True,
    rebuild: bool = False,
) -> BuildSummary:
    """Build every source into the store at ``store_root`` (created if missing) and summarise.

    A source already built with the same content hash and config is skipped
    (``rebuild=True`` builds it again; records are still deduplicated by id).
    """
    from abc_memory.encoders import get_encoder
    from abc_memory.store import MemoryStore

    if detector not in DETECTORS:
        raise UserError(f"unknown detector {detector!r}; choose one of {', '.join(DETECTORS)}")
    if category and labels:
        raise UserError("give either a category or a labels file, not both")
    specs = resolve_sources(sources)
    if isinstance(labels, (str, Path)) and str(labels) != "auto":
        labels = load_labels(labels)
    cats = [category_for(s, category, labels) for s in specs]  # fail early, before any work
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
    done = set() if rebuild else _built_keys(store, detector)
    summary = BuildSummary(store=str(store.root), encoder_id=enc.id)
    reasons: Counter[str] = Counter()
    t0 = time.perf_counter()

    def run_one(spec: SourceSpec, cat: str) -> str:
        if not rebuild:
            if (*_identity(spec.path), chash) in done:
                summary.clips_skipped += 1
                return "already built"
        res = build_clip(spec, cat, detector=detector, detections_path=detections, encoder=enc, config=config)
        app = commit_clip(store, res)
        summary.clips += 1
        summary.events += res.events_found
        summary.accepted += len(res.records)
        summary.added += app.added
        summary.duplicates += app.skipped
        summary.rejected += len(res.rejects)
        if any(r["stage"] in ("decode", "detections") for r in res.rejects):
            summary.clips_rejected += 1
        reasons.update(r["reason"] for r in res.rejects)
        return f"{len(res.records)} records, {len(res.rejects)} rejected"

    if progress:
        from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

        with Progress(
            TextColumn("[bold]build[/]"), BarColumn(), MofNCompleteColumn(), TimeRemainingColumn(),
            TextColumn("{task.description}"), transient=False,
        ) as bar:
            task = bar.add_task("", total=len(specs))
            for spec, cat in zip(specs, cats):
                bar.update(task, description=f"{cat}: {spec.clip_dir.name if spec.clip_dir else spec.path.name}")
                note = run_one(spec, cat)
                bar.update(task, advance=1, description=note)
    else:
        for spec, cat in zip(specs, cats):
            run_one(spec, cat)
    summary.rejected_by_reason = dict(reasons)
    summary.seconds = time.perf_counter() - t0
    return summary
