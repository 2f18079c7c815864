"""Prefect flows that build affordance memory: one task per video, cached by content.

Why it is shaped like this:

* **One task per video**, a plain function with explicit inputs
  (:func:`build_video`), so Prefect can cache, retry and parallelise it, and a
  plain loop can call it too (the benchmark's baseline).
* **Cache key = what the memory depends on**: the video's content hash (and its
  detections file's), the build config hash, the code version
  (``PIPELINE_VERSION``), the encoder id, the detector and the category, or with
  annotations the hash of the video's own segments and kept nouns
  (:func:`video_cache_key`). Results persist in ``<store>/.prefect-results``, so
  the cache belongs to the store: in a second run over the same inbox every task
  run ends `Cached` without running its body,
  a changed video always runs.
* **Commit in bounded batches**: a task builds one video (of any length: an hour
  of EPIC video stays one task) and commits its records every ``batch_events``
  contact events, each batch one store transaction with a ``progress`` row; the
  last adds the ``sources`` row (``abc_memory.build.build_into_store``). A run
  killed midway leaves every finished video stored, whole batches of the one in
  progress, and the next run carries on after its last committed batch
  (``resumed_from`` in the report). If a run is killed after the final commit but
  before Prefect persisted the task's result, the next run's task finds the build
  in the store's ``sources`` table and does nothing (status ``in-store``).
* **Progress in frames and events**: a long video's task logs how far its
  detection pass (frames) and its events have come, and keeps a Prefect progress
  artifact up to date.
* **Retries for I/O only**: an ``OSError`` (disk, NFS, lock trouble) is retried
  with exponential backoff; bad input is never retried, it is a reject with its
  reason, recorded in the store's ``rejects`` table (and cached like any result:
  an unchanged bad video is not looked at again).
* **Runner chosen per run** (threads, processes, Dask): the flow opens the task
  runner itself from its parameters, so a scheduled deployment can pick it too.
"""

# No ``from __future__ import annotations`` here: Prefect builds each flow's parameter model from
# these annotations, and a deployment's runner could not resolve the string "BuildConfig | dict".
import hashlib
import os
import time
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path
from typing import Any

from prefect import flow, task

from abc_memory.contact.config import BuildConfig
from abc_memory.detections.ids import DETECTORS
from abc_memory.errors import InputError, UserError
from abc_memory.store.location import is_remote, resolve_root

RUNNERS = ("threads", "processes", "dask")
RESULTS_DIR = ".prefect-results"


@dataclass(frozen=True)
class FlowConfig:
    """How the flows run (not the method: that is ``abc_memory.build.BuildConfig``)."""

    workers: int = 2  # parallel tasks (threads/processes) or Dask LocalCluster workers
    dask_threads_per_worker: int = 1
    retries: int = 3  # retries of a task that failed with OSError
    retry_backoff_s: float = 2.0  # first retry delay; doubles each retry
    settle_seconds: float = 0.0  # skip inbox entries modified more recently than this (still being copied)
    results_dir: str = RESULTS_DIR  # Prefect result/cache storage, inside the store root


# ---------------------------------------------------------------- finding videos
def _hidden(p: Path) -> bool:
    return p.name.startswith((".", "_")) or p.name.endswith((".part", ".tmp", ".crdownload"))


def _newest_mtime(p: Path) -> float:
    if p.is_file():
        return p.stat().st_mtime
    return max([p.stat().st_mtime] + [q.stat().st_mtime for q in p.rglob("*") if q.is_file()])


def job(spec, category: str | None) -> dict:
    """A task's input for one clip (``abc_memory.build.SourceSpec``): plain strings, JSON- and pickle-friendly.

    ``category`` None: the video's events are labelled by the run's annotations."""
    return {"path": str(spec.path), "category": validate_category(category) if category is not None else None,
            "clip_dir": str(spec.clip_dir) if spec.clip_dir is not None else None}


def discover_videos(inbox: str | Path, *, settle_seconds: float = 0.0, now: float | None = None) -> list[dict]:
    """Every video under ``inbox``, in any layout, for a run whose annotations label the events."""
    from abc_memory.build import resolve_sources

    inbox = Path(inbox)
    if not inbox.is_dir():
        raise InputError(f"inbox {inbox} is not a folder")
    now = time.time() if now is None else now
    specs = resolve_sources([inbox])
    if settle_seconds:
        specs = [s for s in specs if now - _newest_mtime(s.path) >= settle_seconds]
    return sorted((job(s, None) for s in specs if not _hidden(s.path)), key=lambda j: j["path"])


def _warn(text: str) -> None:
    """A warning in the flow run's log (or Python's, outside a run)."""
    try:
        from prefect import get_run_logger

        get_run_logger().warning(text)
    except Exception:  # noqa: BLE001 - no run context: not inside a flow
        import logging

        logging.getLogger("robo_abc.flows").warning(text)


def discover_inbox(inbox: str | Path, *, settle_seconds: float = 0.0, now: float | None = None,
                   strict: bool = False) -> list[dict]:
    """Videos of an inbox laid out as ``<inbox>/<category>/<video>``, sorted; hidden entries are skipped.

    A ``<video>`` is whatever ``abc_memory.build.resolve_sources`` accepts: a video
    or MCAP file, an EPIC frame folder, a synthetic clip folder (video plus its
    detections sidecar), or folders of those. Entries modified less than
    ``settle_seconds`` ago are left for the next run (a copy still in progress).
    A ``<category>`` folder whose name is not a category name is an error with
    ``strict`` (the command line checks before a run) and otherwise left out with
    a warning, so one badly named folder does not stop a scheduled run.
    """
    from abc_memory.build import resolve_sources
    from abc_memory.sources import is_media_file

    inbox = Path(inbox)
    if not inbox.is_dir():
        raise InputError(f"inbox {inbox} is not a folder (expected <inbox>/<category>/<video>)")
    now = time.time() if now is None else now
    jobs = []
    for cat_dir in sorted(p for p in inbox.iterdir() if p.is_dir() and not _hidden(p)):
        try:
            validate_category(cat_dir.name)
        except UserError as exc:
            if strict:
                raise UserError(f"inbox {inbox}: folder {cat_dir.name!r}: {exc}") from None
            _warn(f"inbox folder {cat_dir} left out: {exc}")
            continue
        entries = [p for p in sorted(cat_dir.iterdir()) if not _hidden(p)]
        if settle_seconds:
            entries = [p for p in entries if now - _newest_mtime(p) >= settle_seconds]
        for entry in entries:
            if entry.is_file() and not is_media_file(entry):
                continue  # a README, a labels file, a detections sidecar...
            try:
                specs = resolve_sources([entry])
            except UserError:
                continue  # a folder with no media inside
            jobs.extend(job(s, cat_dir.name) for s in specs if not _hidden(s.path))
    return sorted(jobs, key=lambda j: (j["category"], j["path"]))


def jobs_from_paths(paths: list[str | Path], category: str) -> list[dict]:
    """Videos named on a command line: video files, frame folders, clip folders, or folders of those."""
    from abc_memory.build import resolve_sources

    return [job(s, category) for s in resolve_sources(paths)]


# ---------------------------------------------------------------- hashing and caching
def _source_hash(path: str) -> str:
    """As ``abc_memory.build`` hashes a source (its one home): the source's content hash, else the file's."""
    from abc_memory.build import source_identity

    return source_identity(Path(path))[1]


@lru_cache(maxsize=4096)
def _hash_cached(path: str, size: int, mtime_ns: int) -> str:
    return _source_hash(path)


def content_hash(path: str) -> str:
    """Content hash of a source (memoised per file size and mtime, so a big video is read once per process)."""
    p = Path(path)
    if p.is_file():
        st = p.stat()
        return _hash_cached(str(p), st.st_size, st.st_mtime_ns)
    return _source_hash(path)


def file_hash(path: str | None) -> str:
    """sha256 of a file (a detections file, annotations), "" for none."""
    from abc_memory.sources.base import sha256_file

    return sha256_file(path).hexdigest() if path else ""


def detections_file(path: str, detector: str, detections_path: str | None) -> str | None:
    """The detections file ``build_clip`` will read for this clip (None for the built-in detector)."""
    from abc_memory.build import clip_spec, detections_for

    found = detections_for(clip_spec(path), detector, detections_path)
    return str(found) if found is not None and Path(found).is_file() else None


@lru_cache(maxsize=8)
def _annotations_cached(path: str, size: int, mtime_ns: int, nouns: str | None, noun_classes: str | None,
                        video_column: str | None):
    from abc_memory.build import open_annotations

    return open_annotations(path, nouns=nouns, noun_classes=noun_classes, video_column=video_column)


def load_annotations(spec: dict | None):
    """The run's annotations (``{"path", "nouns", "noun_classes", "video_column"}``), read once per process."""
    if not spec:
        return None
    p = Path(spec["path"])
    if not p.is_file():
        raise InputError(f"{p}: no such annotations file")
    st = p.stat()
    return _annotations_cached(str(p.resolve()), st.st_size, st.st_mtime_ns, spec.get("nouns"),
                               spec.get("noun_classes"), spec.get("video_column"))


def video_labels(path: str, clip_dir: str | None, annotations: dict | None):
    """The per-event labels of one video from the run's annotations, or None (a category per video)."""
    ann = load_annotations(annotations)
    if ann is None:
        return None
    from abc_memory.build import SourceSpec, labels_for

    return labels_for(ann, SourceSpec(Path(path), Path(clip_dir) if clip_dir else None))


def cache_key(*, path: str, category: str | None, detector: str, detections_path: str | None, encoder_id: str,
              config, labels_hash: str = "") -> str:
    """What a video's memory depends on, hashed: content, detections, config, code version, encoder, detector,
    and its labels (the category, or what its annotation segments say)."""
    from abc_memory import PIPELINE_VERSION
    from abc_memory.build import config_hash, detector_id

    label = category if category is not None else f"annotations-{labels_hash}"
    parts = [content_hash(path), file_hash(detections_file(path, detector, detections_path)), config_hash(config),
             PIPELINE_VERSION, encoder_id, detector_id(detector), label]
    digest = hashlib.sha256("\0".join(parts).encode()).hexdigest()[:40]
    return f"build-video-{category or 'annotated'}-{digest}"


def video_cache_key(context, parameters: dict[str, Any]) -> str:
    """Prefect ``cache_key_fn`` of :func:`build_video`."""
    labels = video_labels(parameters["path"], parameters.get("clip_dir"), parameters.get("annotations"))
    return cache_key(path=parameters["path"], category=parameters["category"], detector=parameters["detector"],
                     detections_path=parameters.get("detections_path"), encoder_id=parameters["encoder_id"],
                     config=parameters["config"], labels_hash=labels.hash() if labels is not None else "")


def retry_on_oserror(task, task_run, state) -> bool:
    """Prefect ``retry_condition_fn``: retry I/O failures, never bad input or bugs."""
    exc = state.data if isinstance(getattr(state, "data", None), BaseException) else None
    if exc is None:
        try:
            exc = state.result(raise_on_failure=False)
        except Exception:  # noqa: BLE001 - a result that cannot be read is not an I/O error we know of
            return False
    return isinstance(exc, OSError) and not isinstance(exc, UserError)


@lru_cache(maxsize=8)
def load_encoder(name: str, path: str | None = None):
    """One encoder per process and name (loading CLIP for every video would dominate the run)."""
    from abc_memory.encoders import get_encoder

    return get_encoder(name, path)


# ---------------------------------------------------------------- the task
def _already_built(store, source_hash: str, category: str | None, cfg_hash: str, detector: str,
                   labels_hash: str = "") -> dict | None:
    """The store's own record of this exact build, if a previous run committed it (e.g. before a kill)."""
    from abc_memory import PIPELINE_VERSION
    from abc_memory.build import ANNOTATED, detector_id

    rows = store.sql(
        "SELECT records, events, rejected FROM sources WHERE source_hash = ? AND category = ? "
        "AND config_hash = ? AND pipeline_version = ? AND detector = ? AND coalesce(labels_hash, '') = ? "
        "ORDER BY created_at DESC LIMIT 1",
        [source_hash, category if category is not None else ANNOTATED, cfg_hash, PIPELINE_VERSION,
         detector_id(detector), labels_hash],
    ).to_pylist()
    return rows[0] if rows else None


class _Progress:
    """Frames and events of one long video, in the task's log and as a Prefect progress artifact."""

    def __init__(self, name: str, every_s: float = 10.0):
        self.name, self.every_s = name, every_s
        self.last = 0.0
        self.artifact = None
        self.state = {"detect": (0, 0), "events": (0, 0)}

    def __call__(self, stage: str, done: int, total: int) -> None:
        self.state[stage] = (done, total)
        now = time.monotonic()
        if now - self.last < self.every_s and done < total:
            return
        self.last = now
        frames, events = self.state["detect"], self.state["events"]
        parts = []
        if frames[1]:
            parts.append(f"frames {frames[0]}/{frames[1]}")
        if events[1]:
            parts.append(f"events {events[0]}/{events[1]}")
        text = f"{self.name}: " + ", ".join(parts)
        share = events[0] / events[1] if events[1] else (frames[0] / frames[1] if frames[1] else 0.0)
        try:
            from prefect import get_run_logger
            from prefect.artifacts import create_progress_artifact, update_progress_artifact

            get_run_logger().info(text)
            if self.artifact is None:
                self.artifact = create_progress_artifact(progress=100.0 * share, description=text)
            else:
                update_progress_artifact(self.artifact, progress=100.0 * share, description=text)
        except Exception:  # noqa: BLE001 - progress is best effort (no run context in a plain loop)
            pass


def build_video(path: str, category: str | None, store_root: str, detector: str = "builtin",
                detections_path: str | None = None, encoder_name: str = "default",
                encoder_path: str | None = None, encoder_id: str = "", config=None, force: bool = False,
                clip_dir: str | None = None, annotations: dict | None = None, batch_events: int = 64) -> dict:
    """Build one video into the store, committing every ``batch_events`` events; returns a summary for the report.

    A long video stays one task: its batches are committed as it goes (each one
    atomic), and a run killed midway resumes after the last committed batch
    (``resumed_from``). Bad input never raises: it comes back as rejects (stored
    with their reasons). An ``OSError`` propagates, so that Prefect retries it.
    ``force`` builds even when the store already holds this exact build (records are
    still deduplicated). ``category`` None: the run's ``annotations`` label each event.
    """
    from abc_memory.build import BuildConfig, SourceSpec, build_into_store, config_hash
    from abc_memory.store import MemoryStore

    t0 = time.perf_counter()
    config = config or BuildConfig()
    store = MemoryStore.open(store_root, readonly=False)
    base = {"source_uri": path, "category": category if category is not None else "(annotations)",
            "detector": detector}
    labels = video_labels(path, clip_dir, annotations)
    lhash = labels.hash() if labels is not None else ""
    try:
        source_hash = content_hash(path)
    except UserError:
        source_hash = None  # build_clip turns an unreadable source into a reject
    if source_hash and not force:
        done = _already_built(store, source_hash, category, config_hash(config), detector, lhash)
        if done is not None:
            return {**base, "source_hash": source_hash, "status": "in-store", "events": done["events"],
                    "records": done["records"], "added": 0, "skipped": 0, "rejected": done["rejected"],
                    "reject_reasons": {}, "seconds": time.perf_counter() - t0}
    encoder = load_encoder(encoder_name, encoder_path)
    if encoder_id and encoder.id != encoder_id:
        raise UserError(f"encoder {encoder_name!r} loaded as {encoder.id!r} in this worker, expected {encoder_id!r}")
    spec = SourceSpec(Path(path), Path(clip_dir) if clip_dir else None)
    if clip_dir is None:
        from abc_memory.build import clip_spec

        spec = clip_spec(path)
    result, totals = build_into_store(store, spec, category, labels=labels, detector=detector,
                                      detections_path=detections_path, encoder=encoder, config=config,
                                      batch_events=batch_events, rebuild=force, source_hash=source_hash,
                                      progress=_Progress(Path(path).name))
    return {**base, "source_hash": result.source_hash, "status": "built", "events": int(result.events_found),
            "records": int(result.n_records), "added": int(totals["added"]), "skipped": int(totals["skipped"]),
            "rejected": int(result.n_rejected), "reject_reasons": dict(result.reasons),
            "frames": int(result.frames), "frames_decoded": int(result.read.get("frames_decoded", 0)),
            "batches": int(totals["batches"]), "resumed_from": int(totals["resumed_from"]),
            "records_by_category": dict(sorted(result.categories.items())),
            "seconds": time.perf_counter() - t0}


def _task_run_name() -> str:
    from prefect.runtime import task_run

    p = task_run.parameters
    return f"build {p.get('category')}/{Path(str(p.get('path'))).parent.name}/{Path(str(p.get('path'))).name}"


build_video_task = task(build_video, name="build-video", task_run_name=_task_run_name, persist_result=True)


# ---------------------------------------------------------------- runners and storage
def make_task_runner(runner: str = "threads", *, dask_address: str | None = None, workers: int = 2,
                     threads_per_worker: int = 1):
    """Prefect task runner by name: a thread pool, a process pool, or Dask (LocalCluster or an address)."""
    if runner == "threads":
        from prefect.task_runners import ThreadPoolTaskRunner

        return ThreadPoolTaskRunner(max_workers=workers)
    if runner == "processes":
        try:
            from prefect.task_runners import ProcessPoolTaskRunner
        except ImportError as exc:  # older Prefect 3 releases
            raise UserError("this Prefect version has no ProcessPoolTaskRunner; use --runner threads or dask") from exc
        return ProcessPoolTaskRunner(max_workers=workers)
    if runner == "dask":
        from prefect_dask import DaskTaskRunner

        if dask_address:
            return DaskTaskRunner(address=dask_address)
        return DaskTaskRunner(
            cluster_class="distributed.LocalCluster",
            cluster_kwargs={"n_workers": workers, "threads_per_worker": threads_per_worker, "processes": True,
                            "dashboard_address": None},
        )
    raise UserError(f"unknown runner {runner!r}: use one of {', '.join(RUNNERS)}")


def result_storage_slug(store_root: str | Path, results_dir: str = RESULTS_DIR) -> str:
    """A LocalFileSystem block for ``<store>/.prefect-results``, saved on the API (Prefect 3 requires that).
    A store in object storage keeps Prefect's results in a local folder named after it (``$ROBO_ABC_RESULTS_DIR``,
    default ``~/.cache/robo-abc/prefect-results/``): a lost one costs a rebuild, which the store deduplicates."""
    from prefect.filesystems import LocalFileSystem

    root = resolve_root(store_root)
    name = "robo-abc-results-" + hashlib.sha256(root.encode()).hexdigest()[:16]
    if is_remote(root):
        cache = os.environ.get("ROBO_ABC_RESULTS_DIR") or str(Path.home() / ".cache" / "robo-abc" / "prefect-results")
        basepath = Path(cache).resolve() / name
    else:
        basepath = Path(root) / results_dir
    basepath.mkdir(parents=True, exist_ok=True)
    try:
        LocalFileSystem(basepath=str(basepath)).save(name, overwrite=True)
    except Exception:  # noqa: BLE001 - a concurrent run saved it first; it must point at the same folder
        existing = LocalFileSystem.load(name)
        if Path(existing.basepath) != basepath:
            raise
    return f"local-file-system/{name}"


def flow_config_from(value: FlowConfig | dict | None, **fields) -> FlowConfig:
    """The flow run's ``FlowConfig`` (typed, or its JSON form), with the fields given as parameters on top."""
    from dataclasses import replace

    from abc_memory.config import make_config

    fc = value if isinstance(value, FlowConfig) else make_config(FlowConfig, value or {}, "flows")
    given = {k: v for k, v in fields.items() if v is not None}
    return replace(fc, **given) if given else fc


def build_config_from(value: BuildConfig | dict | None) -> BuildConfig:
    """The typed build config of a flow run: a ``BuildConfig``, or its JSON form (a deployment's
    parameters, a partial table like a config file's ``[build]``), validated by :mod:`abc_memory.config`."""
    if value is None:
        return BuildConfig()
    if isinstance(value, BuildConfig):
        return value
    from abc_memory.config import make_config

    return make_config(BuildConfig, value, "build")


# ---------------------------------------------------------------- running a set of jobs
def _failed_summary(j: dict, state) -> dict:
    msg = state.message or state.name
    try:
        exc = state.result(raise_on_failure=False)
        if isinstance(exc, BaseException):
            msg = f"{type(exc).__name__}: {exc}"
    except Exception:  # noqa: BLE001
        pass
    return {"source_uri": j["path"], "category": j["category"], "status": "failed", "events": 0, "records": 0,
            "added": 0, "rejected": 0, "reject_reasons": {}, "error": msg}


def run_jobs(jobs: list[dict], *, store: str, runner: str, dask_address: str | None, detector: str,
             detections_path: str | None, encoder: str, encoder_path: str | None, build_config: BuildConfig | dict | None,
             flow_config: FlowConfig, flow_label: str, inbox: str | None = None, rebuild: bool = False,
             annotations: dict | None = None, batch_events: int = 64) -> dict:
    """Submit one build task per job to the chosen runner, wait, then report. Called inside a flow run."""
    from datetime import UTC, datetime

    from prefect import get_run_logger
    from prefect.context import get_run_context
    from prefect.tasks import exponential_backoff

    from abc_memory import PIPELINE_VERSION
    from abc_memory.build import config_hash
    from abc_memory.store import MemoryStore
    from flows import report

    if detector not in DETECTORS:
        raise UserError(f"unknown detector {detector!r}: use one of {', '.join(DETECTORS)}")
    if detections_path and len(jobs) > 1 and not Path(detections_path).is_dir():
        raise UserError(f"{detections_path}: one detections file for {len(jobs)} videos; give a folder instead")
    logger = get_run_logger()
    started = datetime.now(UTC)
    cfg = build_config_from(build_config)
    if annotations:  # every video needs its segments: a missing one fails the run before any work
        ann = load_annotations(annotations)
        from abc_memory.build import clip_spec, source_names_of

        ann.check_known([source_names_of(clip_spec(j["path"])) for j in jobs])
        for j in jobs:
            video_labels(j["path"], j.get("clip_dir"), annotations)
    enc = load_encoder(encoder, encoder_path)
    store_root = resolve_root(store)
    MemoryStore.create(store_root, encoder_id=enc.id, embedding_dim=enc.dim).save_config(
        config_hash(cfg), cfg.to_dict())  # kept even when every video is cached or already in the store
    t = build_video_task.with_options(
        cache_key_fn=video_cache_key,
        result_storage=result_storage_slug(store_root, flow_config.results_dir),
        persist_result=True,
        retries=flow_config.retries,
        retry_delay_seconds=exponential_backoff(backoff_factor=flow_config.retry_backoff_s)
        if flow_config.retries else 0,
        retry_condition_fn=retry_on_oserror,
        refresh_cache=rebuild,
    )
    logger.info("%s: %d video(s) -> %s (runner %s, detector %s, encoder %s)", flow_label, len(jobs), store_root,
                runner, detector, enc.id)
    summaries: list[dict] = []
    if jobs:
        task_runner = make_task_runner(runner, dask_address=dask_address, workers=flow_config.workers,
                                       threads_per_worker=flow_config.dask_threads_per_worker)
        with task_runner:
            futures = [
                task_runner.submit(t, parameters={
                    "path": j["path"], "category": j["category"], "store_root": store_root, "detector": detector,
                    "detections_path": detections_path, "encoder_name": encoder, "encoder_path": encoder_path,
                    "encoder_id": enc.id, "config": cfg, "force": rebuild, "clip_dir": j.get("clip_dir"),
                    "annotations": annotations, "batch_events": batch_events,
                })
                for j in jobs
            ]
            for j, fut in zip(jobs, futures):
                fut.wait()
                state = fut.state
                if state.is_completed():
                    s = dict(fut.result())
                    if state.name == "Cached":
                        s["status"] = report.CACHED
                    summaries.append(s)
                else:
                    summaries.append(_failed_summary(j, state))
                    logger.error("%s failed: %s", j["path"], summaries[-1]["error"])
    ctx = get_run_context()
    run_id = str(ctx.flow_run.id) if getattr(ctx, "flow_run", None) else ""
    meta = {"flow": flow_label, "started": started.isoformat(timespec="seconds"),
            "finished": datetime.now(UTC).isoformat(timespec="seconds"), "flow_run": run_id,
            "store": store_root, "inbox": inbox or "", "runner": runner + (f" @ {dask_address}" if dask_address else ""),
            "detector": detector, "encoder_id": enc.id, "config_hash": config_hash(cfg),
            "pipeline_version": PIPELINE_VERSION}
    markdown = report.render_markdown(summaries, meta=meta)
    path = report.write_report(store_root, markdown, run_id=run_id)
    report.publish_artifacts(summaries, markdown)
    counts = {k: sum(1 for s in summaries if s["status"] == k) for k in report.STATUSES}
    logger.info("%s done: %s; report %s", flow_label, counts, path)
    return {"videos": summaries, "counts": counts, "report": str(path), "store": store_root,
            "categories": report.category_totals(summaries)}


# ---------------------------------------------------------------- the flows
@flow(name="robo-abc-build-memory")
def build_memory_flow(inbox: str, store: str, runner: str = "threads", dask_address: str | None = None,
                      detector: str = "builtin", detections: str | None = None, encoder: str = "default",
                      encoder_path: str | None = None, build_config: BuildConfig | dict | None = None,
                      flow_config: FlowConfig | dict | None = None, workers: int | None = None,
                      settle_seconds: float | None = None, retries: int | None = None,
                      retry_backoff_s: float | None = None, rebuild: bool = False, annotations: dict | None = None,
                      batch_events: int = 64) -> dict:
    """Build every new or changed video of ``<inbox>/<category>/<video>`` into the store.

    With ``annotations`` (``{"path", "nouns", "noun_classes", "video_column"}``) the inbox may hold videos in
    any layout and each contact event takes the category of its annotated segment. ``rebuild`` ignores the
    cache and the store's sources table (records are still deduplicated by id).
    """
    fc = flow_config_from(flow_config, workers=workers, settle_seconds=settle_seconds, retries=retries,
                          retry_backoff_s=retry_backoff_s)
    if annotations:
        jobs = discover_videos(inbox, settle_seconds=fc.settle_seconds)
    else:
        jobs = discover_inbox(inbox, settle_seconds=fc.settle_seconds)
    return run_jobs(jobs, store=store, runner=runner, dask_address=dask_address, detector=detector,
                    detections_path=detections, encoder=encoder,
                    encoder_path=encoder_path, build_config=build_config, flow_config=fc, flow_label="build-memory",
                    inbox=str(Path(inbox).resolve()), rebuild=rebuild, annotations=annotations,
                    batch_events=batch_events)


@flow(name="robo-abc-add-category")
def add_category_flow(name: str, sources: list[str], store: str, runner: str = "threads",
                      dask_address: str | None = None, detector: str = "builtin", detections: str | None = None,
                      encoder: str = "default", encoder_path: str | None = None, build_config: BuildConfig | dict | None = None,
                      flow_config: FlowConfig | dict | None = None, workers: int | None = None,
                      retries: int | None = None, retry_backoff_s: float | None = None, rebuild: bool = False,
                      batch_events: int = 64) -> dict:
    """Add one category's memories from the given videos; other categories' files are never written.

    The store writes each category into its own folder of immutable part files,
    and every task here carries ``category=name``, so no other folder is touched.
    """
    category = validate_category(name)
    jobs = jobs_from_paths(sources, category)
    fc = flow_config_from(flow_config, workers=workers, retries=retries, retry_backoff_s=retry_backoff_s)
    return run_jobs(jobs, store=store, runner=runner, dask_address=dask_address, detector=detector,
                    detections_path=detections, encoder=encoder,
                    encoder_path=encoder_path, build_config=build_config, flow_config=fc,
                    flow_label=f"add-category {category}", rebuild=rebuild, batch_events=batch_events)


def validate_category(name: str) -> str:
    """A category name usable as a folder (``memory/category=<name>``): the store's one rule."""
    from abc_memory.store.categories import category_name

    return category_name(name)
