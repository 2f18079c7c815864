"""The DIFT source-feature cache: memory records' contact-point features, kept
beside the store so that a query runs the UNet on its target only.

DIFT compares, per rotation/flip variant of a memory crop, the features *at
the memory's contact points* with the target's feature map, so all a query
needs of a memory record is ``V x N`` unit vectors (8 variants x 5 points x C
channels, :meth:`DiftBackend.source_features`). They depend on the record (its
id hashes the crop and the points) and on :meth:`DiftBackend.cache_key`: the
backend id (model and non-default feature parameters), a sample hash of the
weights' bytes, the dtype the model runs in, the variants and the prompt (which
comes from the *query's* category label, so one record has one entry per label
it is queried under).

Layout, under ``DiftCacheConfig.folder`` (default ``<store>/cache/dift``; never
inside ``memory/``, ``tables/`` or ``meta/``, so a store opened read-only is
never written)::

    <folder>/<key>/key.json          the key's document (what the features depend on)
    <folder>/<key>/<record_id>.npy   float32 [V, N, C], L2-normalised rows

``<key>`` is the first 24 hex digits of the SHA-256 of the key document
(:func:`key_hash`). Float32, not float16: the cached vectors are the very
values the uncached path computes, so the answers are the same with the cache
cold, warm or off; fp16 would round them (about 3 significant digits), move
similarities by ~1e-3 and could flip near-tied argmaxes and variant votes. A
record costs ``V*N*C*4`` bytes (200 KB at SD 2.1's 1280 channels).

Files are written under a temporary name in the same folder and renamed into
place (``os.replace``), so several server processes can share a folder and a
reader sees a whole file or none. A file that cannot be read, or whose dtype,
shape, values or norms are not what this query expects, is ignored, recomputed
and overwritten: nothing in the folder is trusted. A folder that cannot be
written (read-only media) leaves the query working, uncached, with one warning.
An in-process LRU (``memory_items`` records) sits on top.

Filling it: a query fills it on first use; :func:`warm_cache` (``robo-abc
dift-cache warm``) fills it for every record of a store, for a serving
deployment to run after each build. (Computing features inside the build
would need ``abc_memory`` to import the DIFT backend of ``runtime``, a layer
above it; the warm-up step keeps the layers pointing down.)
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
import re
import threading
import time
import uuid
from collections import OrderedDict
from dataclasses import replace
from pathlib import Path

import numpy as np

log = logging.getLogger(__name__)

#: Version of the file layout and array format; part of every key.
CACHE_FORMAT = 1
KEY_FILE = "key.json"
TMP_PREFIX = ".tmp-"
#: Store folders the cache must stay out of (abc_memory.store.layout's).
STORE_DIRS = ("memory", "tables", "meta", "quarantine")
_SAFE_ID = re.compile(r"^[A-Za-z0-9_-]{1,128}$")
#: How far from 1 a cached row's norm may be (they are stored L2-normalised, float32).
NORM_TOLERANCE = 1e-3


def key_hash(doc: dict) -> str:
    """The folder name of a key document: 24 hex digits of its SHA-256 (canonical JSON)."""
    text = json.dumps({"format": CACHE_FORMAT, **doc}, sort_keys=True, separators=(",", ":"), default=str)
    return hashlib.sha256(text.encode()).hexdigest()[:24]


class SourceFeatureCache:
    """Source vectors by (key, record id) in files under ``folder``, with an LRU of ``memory_items``.

    ``stats`` counts memory hits, disk hits, misses, rejected files (corrupt or
    mismatched: recomputed), writes and write errors.
    """

    def __init__(self, folder: str | os.PathLike, memory_items: int = 256):
        self.folder = Path(folder)
        self.memory_items = max(0, int(memory_items))
        self._lru: OrderedDict[tuple[str, str], np.ndarray] = OrderedDict()
        self._docs: dict[str, dict] = {}
        self._lock = threading.Lock()
        self._warned = False
        self.stats = {"memory_hits": 0, "disk_hits": 0, "misses": 0, "rejected": 0, "writes": 0, "write_errors": 0}

    def __repr__(self) -> str:
        return f"SourceFeatureCache({str(self.folder)!r}, memory_items={self.memory_items})"

    def key(self, doc: dict) -> str:
        """The key of a :meth:`DiftBackend.cache_key` document (remembered for its ``key.json``)."""
        k = key_hash(doc)
        with self._lock:
            self._docs.setdefault(k, dict(doc))
        return k

    def path(self, key: str, record_id: str) -> Path:
        rid = str(record_id)
        name = rid if _SAFE_ID.match(rid) else "h-" + hashlib.sha256(rid.encode()).hexdigest()[:32]
        return self.folder / key / f"{name}.npy"

    def _count(self, what: str) -> None:
        with self._lock:
            self.stats[what] += 1

    def _remember(self, mk, arr) -> None:
        if not self.memory_items:
            return
        with self._lock:
            self._lru[mk] = arr
            self._lru.move_to_end(mk)
            while len(self._lru) > self.memory_items:
                self._lru.popitem(last=False)

    @staticmethod
    def valid(arr, shape) -> bool:
        """Whether ``arr`` can stand for source vectors of ``shape`` ([V, N, C]): float32, that
        shape, finite, unit rows."""
        if not isinstance(arr, np.ndarray) or arr.dtype != np.float32 or arr.shape != tuple(shape):
            return False
        if not np.all(np.isfinite(arr)):
            return False
        norms = np.linalg.norm(arr.astype(np.float64), axis=-1)
        return bool(np.all(np.abs(norms - 1.0) <= NORM_TOLERANCE))

    def get(self, key: str, record_id: str, shape, remember: bool = True) -> np.ndarray | None:
        """The cached float32 ``[V, N, C]`` vectors (read-only), or None when absent or not valid."""
        mk = (key, str(record_id))
        with self._lock:
            arr = self._lru.get(mk)
            if arr is not None:
                self._lru.move_to_end(mk)
        if arr is not None and arr.shape == tuple(shape):
            self._count("memory_hits")
            return arr
        path = self.path(key, record_id)
        try:
            arr = np.load(path, allow_pickle=False)
        except FileNotFoundError:
            self._count("misses")
            return None
        except (OSError, ValueError, EOFError) as exc:  # truncated, not an .npy, unreadable
            log.info("DIFT cache: ignoring %s (%s); recomputing", path, exc)
            self._count("rejected")
            return None
        if not self.valid(arr, shape):
            log.info("DIFT cache: ignoring %s (%s %s, expected float32 %s of unit rows); recomputing",
                     path, getattr(arr, "dtype", "?"), getattr(arr, "shape", "?"), tuple(shape))
            self._count("rejected")
            return None
        arr.flags.writeable = False
        self._count("disk_hits")
        if remember:
            self._remember(mk, arr)
        return arr

    def put(self, key: str, record_id: str, vectors) -> None:
        """Keep ``vectors`` (float32 ``[V, N, C]``) in memory and, atomically, on disk."""
        arr = np.array(vectors, dtype=np.float32)  # a private copy
        arr.flags.writeable = False
        self._remember((key, str(record_id)), arr)
        path = self.path(key, record_id)
        tmp = path.with_name(f"{TMP_PREFIX}{path.stem}.{os.getpid()}.{uuid.uuid4().hex[:8]}.npy")
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            self._write_key_file(key)
            # No fsync: a file torn by a crash fails the checks of get() and is recomputed.
            with open(tmp, "wb") as f:
                np.save(f, arr, allow_pickle=False)
            os.replace(tmp, path)
            self._count("writes")
        except OSError as exc:
            self._count("write_errors")
            try:
                tmp.unlink(missing_ok=True)
            except OSError:
                pass
            if not self._warned:
                self._warned = True
                log.warning("DIFT cache: cannot write under %s (%s); queries go on, uncached on disk", self.folder, exc)

    def _write_key_file(self, key: str) -> None:
        path = self.folder / key / KEY_FILE
        if path.exists():
            return
        with self._lock:
            doc = self._docs.get(key)
        if doc is None:
            return
        text = json.dumps({"format": CACHE_FORMAT, "key": key, **doc,
                           "created_at": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())}, indent=1, default=str)
        tmp = path.with_name(f"{TMP_PREFIX}{KEY_FILE}.{os.getpid()}.{uuid.uuid4().hex[:8]}")
        tmp.write_text(text + "\n")
        os.replace(tmp, path)


def cache_folder(store_root, folder: str) -> Path:
    """Where the cache lives: ``folder`` itself when absolute, else inside the store folder; never in
    the store's own data or metadata folders."""
    from abc_memory.errors import UserError

    f = Path(str(folder)).expanduser()
    if f.is_absolute():
        return f
    parts = [p for p in f.parts if p not in ("", ".")]
    if not parts or ".." in parts or parts[0] in STORE_DIRS:
        raise UserError(f"DIFT cache folder {folder!r}: a folder inside the store, outside "
                        f"{', '.join(d + '/' for d in STORE_DIRS)} (or an absolute path), e.g. 'cache/dift'")
    return Path(store_root) / Path(*parts)


def open_feature_cache(backend, store_root, config=None) -> SourceFeatureCache | None:
    """The source-feature cache a query over the store at ``store_root`` uses with ``backend``:
    None for backends without source features (the weight-free default) or when the cache is off
    (``config``, default the backend's ``config.cache``: a :class:`~.dift.DiftCacheConfig`)."""
    if not callable(getattr(backend, "map_many", None)) or not callable(getattr(backend, "cache_key", None)):
        return None
    cfg = config if config is not None else getattr(getattr(backend, "config", None), "cache", None)
    if cfg is None or not cfg.enabled:
        return None
    return SourceFeatureCache(cache_folder(store_root, cfg.folder), cfg.memory_items)


def with_cache_option(config, value: str | None):
    """A DiftConfig with the ``--dift-cache`` option applied: ``off`` turns the cache off, anything
    else is the folder (relative: inside the store)."""
    if value is None or not str(value).strip():
        return config
    if config is None:
        from .dift import DiftConfig

        config = DiftConfig()
    v = str(value).strip()
    cache = replace(config.cache, enabled=False) if v.lower() == "off" else replace(config.cache, enabled=True, folder=v)
    return replace(config, cache=cache)


def _records(store) -> list[dict]:
    """id, category and contact points of every record of the store (each id once)."""
    t = store.sql("SELECT id, category, contact_points FROM memory ORDER BY category, id")
    seen, out = set(), []
    for r in t.to_pylist():
        if r["id"] in seen:
            continue
        seen.add(r["id"])
        out.append({"id": r["id"], "category": r["category"],
                    "points": np.asarray(r["contact_points"], np.float32).reshape(-1, 2)})
    return out


def _label(category) -> str | None:
    """The label a query passes to the backend for ``category`` (AffordanceQuery lowercases it)."""
    return category.strip().lower() if isinstance(category, str) and category.strip() else None


def warm_cache(store, backend, categories=None, unlabelled: bool = False, cache: SourceFeatureCache | None = None,
               progress=None) -> dict:
    """Fill ``cache`` (default: the one a query over ``store`` opens) with the source vectors of
    every record of ``store``.

    Prompts: each record under its own category (what a query labelled with a stored category
    uses) unless ``categories`` lists the labels to warm every record under (an unseen query's
    label is its own: pass the labels a deployment expects); ``unlabelled`` adds the prompt of
    queries without a label. Entries already valid are left alone. ``progress(done, total)`` is
    called after each batch. Returns what it did (counts, UNet images, seconds).
    """
    from abc_memory.errors import UserError

    t0 = time.perf_counter()
    if cache is None:
        cache = open_feature_cache(backend, store.root)
    if cache is None:
        raise UserError("the DIFT source-feature cache is off (dift.cache.enabled = false) or the backend "
                        f"{getattr(backend, 'id', backend)!r} has no source features: nothing to warm")
    records = _records(store)
    jobs: dict[str | None, list[dict]] = {}
    if categories:
        for c in categories:
            jobs.setdefault(_label(c), list(records))
    else:
        for r in records:
            jobs.setdefault(_label(r["category"]), []).append(r)
    if unlabelled:
        jobs.setdefault(None, list(records))
    n_var = len(backend.config.variants)
    channels = backend.feature_channels()
    images0 = backend.model.unet_images
    total = sum(len(v) for v in jobs.values())
    done = computed = kept = 0
    prompts = []
    for label, rows in jobs.items():
        prompt = backend.config.prompt(label)
        key = cache.key(backend.cache_key(prompt))
        prompts.append({"label": label, "prompt": prompt, "key": key, "records": len(rows)})
        for r in rows:
            if cache.get(key, r["id"], (n_var, len(r["points"]), channels), remember=False) is None:
                cache.put(key, r["id"], backend.source_features(store.load_crop(r["id"]), r["points"], category=label))
                computed += 1
            else:
                kept += 1
            done += 1
            if progress is not None:
                progress(done, total)
    return {"folder": str(cache.folder), "records": len(records), "prompts": prompts, "entries": total,
            "computed": computed, "already_cached": kept, "unet_images": backend.model.unet_images - images0,
            "write_errors": cache.stats["write_errors"], "seconds": round(time.perf_counter() - t0, 3)}


def cache_info(folder: str | os.PathLike) -> list[dict]:
    """Per key folder under ``folder``: its key document, record files and bytes."""
    out = []
    root = Path(folder)
    for d in sorted(root.iterdir()) if root.is_dir() else []:
        if not d.is_dir():
            continue
        try:
            doc = json.loads((d / KEY_FILE).read_text())
        except (OSError, ValueError):
            doc = {}
        files = [f for f in d.glob("*.npy") if not f.name.startswith(TMP_PREFIX)]
        out.append({"key": d.name, "prompt": doc.get("prompt"), "backend_id": doc.get("backend_id"),
                    "dtype": doc.get("dtype"), "records": len(files),
                    "bytes": sum(f.stat().st_size for f in files)})
    return out


# ---------------------------------------------------------------- robo-abc dift-cache warm|info
def register(subparsers) -> None:
    from abc_memory.config import add_config_args

    p = subparsers.add_parser(
        "dift-cache",
        help="fill or list the DIFT source-feature cache of a store",
        description="DIFT queries need, of each memory record, only the features at its contact points; "
        "they are cached beside the store (default STORE/cache/dift). 'warm' computes them for every record "
        "(run it after each build, so queries run the UNet on their target only); 'info' lists what is there.",
    )
    sub = p.add_subparsers(dest="dift_cache_command", metavar="ACTION", required=True)
    w = sub.add_parser("warm", help="compute the source features of every record of a store")
    w.add_argument("--store", required=True, metavar="DIR", help="memory store folder (opened read-only)")
    w.add_argument("--dift-path", metavar="DIR",
                   help="local Stable Diffusion 2.1 folder (else env ROBO_ABC_DIFT_PATH; never downloaded)")
    w.add_argument("--category", action="append", metavar="LABEL",
                   help="warm every record under this query label (repeatable); default: each record under "
                   "its own category")
    w.add_argument("--unlabelled", action="store_true", help="also warm the prompt of queries with no label")
    w.add_argument("--device", default=None, help="torch device (default: CUDA if present, else CPU); warm "
                   "on the kind of device that serves: fp16 CUDA and fp32 CPU features are cached apart")
    w.add_argument("--dift-cache", metavar="DIR", help="cache folder (relative: inside the store); "
                   "default dift.cache.folder")
    w.add_argument("--json", action="store_true", help="print the summary as JSON")
    add_config_args(w, ["dift"])
    w.set_defaults(func=cmd_warm)
    i = sub.add_parser("info", help="list the cache's keys, records and size")
    i.add_argument("--store", required=True, metavar="DIR", help="memory store: a folder or s3://bucket/prefix")
    i.add_argument("--dift-cache", metavar="DIR", help="cache folder (relative: inside the store)")
    i.add_argument("--json", action="store_true", help="print as JSON")
    add_config_args(i, ["dift"])
    i.set_defaults(func=cmd_info)


def _dift_config(args):
    from abc_memory.config import from_args

    from .dift import DiftConfig

    cfg = from_args(args, "dift") if "dift" in getattr(args, "config_stages", ()) else DiftConfig()
    return with_cache_option(cfg, getattr(args, "dift_cache", None))


def cmd_warm(args) -> int:
    import sys

    from abc_memory.errors import UserError
    from abc_memory.store import MemoryStore

    from .dift import DiftBackend

    cfg = _dift_config(args)
    if str(getattr(args, "dift_cache", "") or "").strip().lower() == "off" or not cfg.cache.enabled:
        raise UserError("the DIFT cache is off (--dift-cache off / dift.cache.enabled = false): nothing to warm")
    store = MemoryStore.open(args.store, readonly=True)
    opts = {"model_path": args.dift_path} if args.dift_path else {}
    backend = DiftBackend(config=cfg, device=args.device, **opts)

    def progress(done, total):
        print(f"\r  {done}/{total} record prompts", end="", file=sys.stderr, flush=True)

    out = warm_cache(store, backend, categories=args.category, unlabelled=args.unlabelled,
                     progress=None if args.json else progress)
    if not args.json:
        print(file=sys.stderr)
    out["backend_id"] = backend.id
    if args.json:
        print(json.dumps(out, indent=1))
    else:
        print(f"{out['folder']}: {out['records']} records x {len(out['prompts'])} prompt(s) = {out['entries']} "
              f"entries; computed {out['computed']}, already cached {out['already_cached']}; "
              f"{out['unet_images']} UNet images in {out['seconds']:.1f}s ({backend.id})")
        if out["write_errors"]:
            print(f"warning: {out['write_errors']} entries could not be written", file=sys.stderr)
    return 0


def cmd_info(args) -> int:
    from abc_memory.store import MemoryStore

    cfg = _dift_config(args)
    store = MemoryStore.open(args.store, readonly=True)
    folder = cache_folder(store.root, cfg.cache.folder)
    rows = cache_info(folder)
    if args.json:
        print(json.dumps({"folder": str(folder), "keys": rows}, indent=1))
    else:
        print(f"{folder}: {len(rows)} key(s)")
        for r in rows:
            print(f"  {r['key']}  {r['records']:>6} records  {r['bytes'] / 1e6:8.1f} MB  {r['prompt']!r}  "
                  f"{r['backend_id']} {r['dtype']}")
    return 0
