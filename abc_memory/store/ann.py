"""Approximate top-k for large stores: IVF segments persisted beside the table.

Why it is built this way:

* **IVF with 8-bit scalar codes, inner product** (FAISS), the best ``RERANK`` candidates
  re-scored exactly with the float32 copy, so scores are exact cosines. Measured on
  1M 512-d CLIP-like vectors on 2 cores at nprobe 11 of 1024 lists: recall@5 0.987 in
  1.6 ms (IVF-Flat: the same recall in 2.2 ms, and a 2 GB index instead of 0.5 GB,
  so 4x the pages a fresh process faults in). nlist 4096 is no faster at that
  recall and 3x slower to train and fill; HNSW32 took 131 s to build 200k rows
  (~11 min for 1M) and cannot remove. IVF ``add`` is cheap, so a commit only
  assigns its new rows.
* **Segments**: an index is a set of immutable segment folders, each covering a
  set of committed part files (its rows sorted by part path, so one category is one
  contiguous row range). A commit that adds parts adds one segment; nothing covered
  is read again. A segment covering a part that vanished (compaction, quarantine)
  is stale and ignored, and its parts are read from the embedding column again; so
  is a missing, truncated or foreign one. The Parquet embeddings stay the truth.
* **Families**: the trained coarse quantizer (``family.json`` + ``quantizer.faiss``)
  is shared by the segments under it, so one coarse assignment serves them all. Its
  ``nprobe`` is calibrated at training: the smallest that reaches the target recall
  against exact search on a sample of stored vectors. When none does within 1/8 of
  the lists (vectors with no neighbour structure, e.g. uniform random) the family
  is *exact*: segments keep no IVF and are searched by brute force on their
  memory-mapped float32 copy (still no Parquet read on open).
* **Cold open**: a segment is ``seg.json`` + ``emb.npy`` + ``meta.arrow`` (Arrow IPC)
  + ``ivf.faiss``, all memory-mapped, so opening 1M rows reads almost nothing.
* **Atomic**: a segment or family is written under a ``.tmp-`` name and renamed
  into place; readers never take a lock and never see a partial folder. Writers
  (index maintenance, merges, garbage collection) serialise on ``index/.lock``.

Layout::

    <root>/index/<family>/family.json, quantizer.faiss   trained, empty IVF
    <root>/index/<family>/seg-<hash>/seg.json            parts covered, row ranges, file fingerprints
    <root>/index/<family>/seg-<hash>/emb.npy             float32 [rows, dim], rows in part order
    <root>/index/<family>/seg-<hash>/meta.arrow          light columns + _part, _row
    <root>/index/<family>/seg-<hash>/ivf.faiss           IVF-SQ8 over emb.npy (absent in an exact family)
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import logging
import mmap
import os
import shutil
import time
import uuid
from collections import OrderedDict
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc

from abc_memory.store import layout
from abc_memory.store.hits import Hit

log = logging.getLogger(__name__)

FORMAT = 1
INTERNAL = ("_part", "_row")
_FP_BYTES = 65536  # fingerprint head and tail (see _fingerprint)
MAX_PROBE_FRACTION = 8  # calibration tries nprobe up to nlist / 8; beyond that IVF is not clearly faster
RERANK = 20  # SQ8 candidates per segment re-scored exactly with the float32 copy


def _faiss():
    import faiss  # lazily: opening a store must not load FAISS

    return faiss


def topk_rows(scores: np.ndarray, k: int) -> np.ndarray:
    """Indices of the k largest entries of each row of ``scores``, best first."""
    n = scores.shape[1]
    k = min(k, n)
    if k == 0:
        return np.zeros((scores.shape[0], 0), dtype=np.int64)
    if k < n:
        part = np.argpartition(-scores, k - 1, axis=1)[:, :k]
    else:
        part = np.broadcast_to(np.arange(n), scores.shape).copy()
    order = np.argsort(-np.take_along_axis(scores, part, axis=1), axis=1, kind="stable")
    return np.take_along_axis(part, order, axis=1)


def nlist_for(rows: int) -> int:
    """~sqrt(rows) lists, a power of two (1024 at 1M: lists of ~1k rows; measured as fast as 4096 at the
    same recall and 3x cheaper to train and fill)."""
    return int(2 ** max(4, round(np.log2(max(rows, 1) ** 0.5))))


def _fingerprint(path: Path) -> list:
    """Size + hash of the head, the tail and 32 evenly spaced 4 KiB blocks: catches truncation and most
    damage without reading a 2 GB file on open (the files are written once, fsynced, renamed into place)."""
    size = path.stat().st_size
    h = hashlib.sha1()
    with open(path, "rb") as f:
        h.update(f.read(_FP_BYTES))
        for off in np.linspace(_FP_BYTES, max(_FP_BYTES, size - _FP_BYTES), 32).astype(np.int64)[1:-1]:
            f.seek(int(off))
            h.update(f.read(4096))
        if size > _FP_BYTES:
            f.seek(max(_FP_BYTES, size - _FP_BYTES))
            h.update(f.read(_FP_BYTES))
    return [size, h.hexdigest()]


def _prefetch(path: Path) -> None:
    """Ask the OS to read a file into its page cache in the background (queries touch most IVF lists
    soon; opening does not wait for it)."""
    try:
        fd = os.open(path, os.O_RDONLY)
        try:
            os.posix_fadvise(fd, 0, 0, os.POSIX_FADV_WILLNEED)
        finally:
            os.close(fd)
    except (OSError, AttributeError):
        pass


def _random_access(mm) -> None:
    """Rows of emb.npy and meta.arrow are read a few at a time, anywhere: no read-ahead around them."""
    try:
        mm.madvise(mmap.MADV_RANDOM)
    except (AttributeError, OSError, ValueError):
        pass


def _mapped(path: Path) -> mmap.mmap:
    with open(path, "rb") as f:
        mm = mmap.mmap(f.fileno(), 0, access=mmap.ACCESS_READ)
    _random_access(mm)
    return mm


def _fsync_file(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _category_of(rel: str) -> str:
    return Path(rel).parent.name.split("=", 1)[1]


class Family:
    """A trained coarse quantizer and its calibrated nprobe (0: exact, no IVF)."""

    def __init__(self, key: str, path: Path | None, doc: dict, empty=None):
        self.key = key
        self.path = path
        self.doc = doc
        self.nlist = int(doc["nlist"])
        self.nprobe = int(doc["nprobe"])
        self.trained_rows = int(doc["trained_rows"])
        self._empty = empty  # the trained, empty IVF index

    @property
    def exact(self) -> bool:
        return self.nprobe == 0

    def empty(self):
        if self._empty is None:
            self._empty = _faiss().read_index(str(self.path / "quantizer.faiss"))
        return self._empty

    def new_ivf(self):
        faiss = _faiss()
        return faiss.deserialize_index(faiss.serialize_index(self.empty()))

    def quantizer(self):
        return self.empty().quantizer


class Segment:
    """Rows of some committed parts: float32 copy, light metadata, IVF (all memory-mapped when persisted)."""

    def __init__(self, key: str, family: str, parts: list, emb, meta: pa.Table, ivf, path: Path | None = None):
        self.key = key
        self.family = family
        self.parts = parts  # [[rel, size, lo, hi]], sorted by rel
        self.part_keys = frozenset((p[0], p[1]) for p in parts)
        self.rows = int(emb.shape[0])
        self.emb = emb
        self.meta = meta
        self.ivf = ivf
        self.path = path
        self.cats: dict[str, tuple[int, int]] = {}
        for rel, _, lo, hi in parts:
            c = _category_of(rel)
            a, b = self.cats.get(c, (lo, hi))
            self.cats[c] = (min(a, lo), max(b, hi))
        self._sources = None
        self._row_list = None
        self._lists: dict = {}
        self._batches = None
        self._starts = None

    def records(self, rows: list[int]) -> list[dict]:
        """Rows as dicts, each sliced from its own record batch: Table.take on a memory-mapped table of
        many batches concatenates them (touching every page: 80 ms at 1M)."""
        if self._batches is None:
            self._batches = self.meta.to_batches()
            self._starts = np.cumsum([0] + [b.num_rows for b in self._batches])
        pieces = []
        for row in rows:
            b = int(np.searchsorted(self._starts, row, side="right")) - 1
            pieces.append(self._batches[b].slice(row - int(self._starts[b]), 1))
        return pa.Table.from_batches(pieces, schema=self.meta.schema).to_pylist() if pieces else []

    def lists_holding(self, lo: int, hi: int, nlist: int) -> np.ndarray:
        """bool[nlist]: the IVF lists holding any of local rows [lo, hi) (list of each row built once)."""
        key = (lo, hi)
        got = self._lists.get(key)
        if got is None:
            if self._row_list is None:
                faiss = _faiss()
                inv = self.ivf.invlists
                row_list = np.zeros(self.rows, np.int32)
                for li in range(nlist):
                    n = inv.list_size(li)
                    if n:
                        ids = faiss.rev_swig_ptr(inv.get_ids(li), n)
                        row_list[np.asarray(ids)] = li
                self._row_list = row_list
            got = np.zeros(nlist, bool)
            got[np.unique(self._row_list[lo:hi])] = True
            self._lists[key] = got
        return got

    def excluded(self, exclude: tuple) -> np.ndarray:
        """Sorted local rows whose source_uri is in ``exclude`` (a grouping built once per segment)."""
        if self._sources is None:
            enc = self.meta.column("source_uri").combine_chunks().dictionary_encode()
            codes = enc.indices.to_numpy(zero_copy_only=False).astype(np.int64)
            order = np.argsort(codes, kind="stable")
            bounds = np.searchsorted(codes[order], np.arange(len(enc.dictionary) + 1))
            lookup = {u: i for i, u in enumerate(enc.dictionary.to_pylist())}
            self._sources = (lookup, order, bounds)
        lookup, order, bounds = self._sources
        got = [order[bounds[c]:bounds[c + 1]] for c in (lookup.get(u) for u in exclude) if c is not None]
        return np.sort(np.concatenate(got)) if got else np.zeros(0, dtype=np.int64)


def _rerank(emb, q: np.ndarray, cand: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
    """Exact float32 scores of candidate rows ([nq, c], -1: none) and the best k of them, best first."""
    safe = np.maximum(cand, 0)
    flat = np.unique(safe)
    rows = np.asarray(emb[flat])  # a few rows of the memory-mapped copy
    pos = np.searchsorted(flat, safe)
    scores = np.einsum("qcd,qd->qc", rows[pos], q)
    scores = np.where(cand < 0, -np.inf, scores).astype(np.float32)
    top = np.argsort(-scores, axis=1, kind="stable")[:, :k]
    d = np.take_along_axis(scores, top, axis=1)
    i = np.where(np.isneginf(d), -1, np.take_along_axis(cand, top, axis=1))
    return d, i


def _first_allowed(cd: np.ndarray, ci: np.ndarray, mask: np.ndarray, nprobe: int):
    """Per query, the first ``nprobe`` of its ranked lists that ``mask`` allows (-1 padding: skipped)."""
    ok = mask[np.maximum(ci, 0)] & (ci >= 0)
    order = np.argsort(~ok, axis=1, kind="stable")[:, :nprobe]
    pi = np.take_along_axis(ci, order, axis=1)
    pd = np.take_along_axis(cd, order, axis=1)
    pi = np.where(np.take_along_axis(ok, order, axis=1), pi, -1)
    return np.ascontiguousarray(pd), np.ascontiguousarray(pi)


def _seg_key(family: str, parts: list) -> str:
    h = hashlib.sha1(family.encode())
    for rel, size, *_ in parts:
        h.update(f"\0{rel}\0{size}".encode())
    return "seg-" + h.hexdigest()[:20]


class AnnIndex:
    """The segments covering a store's committed parts, kept in step by :meth:`sync`."""

    def __init__(self, root: Path, dim: int, encoder_id: str, config, reader, persist: bool, rows_hint=None,
                 index_dir: Path | None = None):
        from abc_memory.store.location import store_location

        self.root = store_location(root)  # parts are named relative to it (a folder or an s3:// prefix)
        self.dir = Path(index_dir) if index_dir is not None else self.root / layout.INDEX_DIR  # always local
        self._root_str = str(self.root).rstrip("/")
        self.dim = dim
        self.encoder_id = encoder_id
        self.config = config
        self.reader = reader  # parts -> (float32 [n, dim], Arrow light columns with _file, _row)
        self.persist = persist
        self._rows_hint_fn = rows_hint  # () -> records committed (the store's own count), or None
        self.family: Family | None = None
        self.segments: list[Segment] = []
        self._seg_docs: dict[str, tuple] = {}  # segment folder -> (mtime_ns, seg.json) of persisted segments
        self._filters: OrderedDict = OrderedDict()
        self._recent: OrderedDict = OrderedDict()  # id -> (part path, row) of recent hits, for crop_bytes
        # counters (tests assert them): rows read from Parquet, segments opened from disk, families trained
        self.rows_read = 0
        self.segments_built = 0
        self.segments_loaded = 0
        self.trains = 0
        self.merges = 0

    def _doc_keys(self, doc: dict) -> frozenset:
        """The (part, size) keys a persisted segment covers, as a set made once per seg.json read."""
        got = doc.get("_keys")
        if got is None:
            got = doc["_keys"] = frozenset((p[0], p[1]) for p in doc["parts"])
        return got

    def _rel(self, path) -> str:
        """A part's name relative to the store root (string slicing: pathlib's relative_to costs ~10 us a
        call, which a million-record store's thousands of parts pay on every commit they sync)."""
        s, root = str(path), self._root_str
        if s.startswith(root) and s[len(root):len(root) + 1] == "/":
            return s[len(root) + 1:]
        return str(path.relative_to(self.root))

    # ------------------------------------------------------------------ persisted state
    def _families_on_disk(self) -> list[Family]:
        out = []
        if not self.dir.is_dir():
            return out
        for d in sorted(self.dir.iterdir()):
            if d.name.startswith((".", layout.TMP_PREFIX)) or not d.is_dir():
                continue
            try:
                doc = json.loads((d / "family.json").read_text())
                if (doc.get("format"), doc.get("dim"), doc.get("encoder_id"), doc.get("kind")) != \
                        (FORMAT, self.dim, self.encoder_id, "ivf"):
                    continue
                if _fingerprint(d / "quantizer.faiss") != doc["quantizer"]:
                    continue
                out.append(Family(d.name, d, doc))
            except (OSError, ValueError, KeyError, TypeError):
                continue  # unreadable or foreign: ignored (and removed by the next writer)
        return out

    def _segment_docs(self, fam: Family) -> dict[str, dict]:
        docs = {}
        if fam.path is None or not fam.path.is_dir():
            return docs
        for d in fam.path.iterdir():
            if not d.name.startswith("seg-") or not d.is_dir():
                continue
            try:
                mt = (d / "seg.json").stat().st_mtime_ns
                cached = self._seg_docs.get(str(d))
                if cached and cached[0] == mt:
                    doc = cached[1]
                else:
                    doc = json.loads((d / "seg.json").read_text())
                    self._seg_docs[str(d)] = (mt, doc)
                if doc.get("format") == FORMAT and doc.get("family") == fam.key and doc.get("dim") == self.dim:
                    docs[d.name] = doc
            except (OSError, ValueError):
                continue
        return docs

    def _open_segment(self, fam: Family, name: str, doc: dict) -> Segment | None:
        """A persisted segment, memory-mapped; None when any file is missing, truncated or inconsistent."""
        d = fam.path / name
        faiss = _faiss()
        try:
            files = doc["files"]
            for fname, fp in files.items():
                if _fingerprint(d / fname) != fp:
                    raise ValueError(f"{fname} does not match its fingerprint")
            emb = np.load(d / "emb.npy", mmap_mode="r")
            _random_access(getattr(emb, "_mmap", None))
            meta = pa.ipc.open_file(pa.BufferReader(pa.py_buffer(_mapped(d / "meta.arrow")))).read_all()
            ivf = None
            if "ivf.faiss" in files:
                _prefetch(d / "ivf.faiss")
                ivf = faiss.read_index(str(d / "ivf.faiss"), faiss.IO_FLAG_MMAP_IFC)
                if ivf.ntotal != doc["rows"] or ivf.d != self.dim or ivf.nlist != fam.nlist:
                    raise ValueError("ivf does not match seg.json")
            elif not fam.exact:
                raise ValueError("no ivf.faiss in an IVF family")
            if emb.shape != (doc["rows"], self.dim) or emb.dtype != np.float32 or meta.num_rows != doc["rows"]:
                raise ValueError("emb.npy / meta.arrow do not match seg.json")
        except (OSError, ValueError, KeyError, RuntimeError, pa.ArrowInvalid) as exc:
            log.warning("ignoring index segment %s: %s", d, exc)
            return None
        self.segments_loaded += 1
        return Segment(name, fam.key, [list(p) for p in doc["parts"]], emb, meta, ivf, d)

    # ------------------------------------------------------------------ keeping in step
    def sync(self, parts: list[tuple[Path, int]]) -> None:
        """Cover exactly ``parts`` ([(path, size)], sorted): keep valid segments, read only what none covers."""
        keyed = [(self._rel(p), int(s)) for p, s in parts]
        current = set(keyed)
        ctx = self._writer_lock() if self.persist else contextlib.nullcontext()
        with ctx:
            self._sync(parts, current, keyed)
        self._filters.clear()

    def _sync(self, parts, current: set, keyed: list | None = None) -> None:
        total = self._rows_hint(parts)
        fams = self._families_on_disk()
        cands: dict[str, list] = {}  # family key -> [(segment name or in-memory Segment, doc-or-None)]
        for fam in fams:
            docs = self._segment_docs(fam)
            cands[fam.key] = [(n, d) for n, d in docs.items() if self._doc_keys(d) <= current]
        if self.family is not None:
            mem = [(s, None) for s in self.segments if s.part_keys <= current]
            cands.setdefault(self.family.key, [])
            cands[self.family.key] = mem + cands[self.family.key]
        famby = {f.key: f for f in fams}
        if self.family is not None:
            famby.setdefault(self.family.key, self.family)

        def covered_rows(key):
            return sum((c[1]["rows"] if c[1] is not None else c[0].rows) for c in cands.get(key, []))

        fam = max(famby.values(), key=lambda f: (covered_rows(f.key), f.key == getattr(self.family, "key", None)),
                  default=None)
        if fam is not None and self._needs_retrain(fam, total):
            fam = None
        if fam is None:
            self._rebuild(parts)
            self._gc()
            return
        # greedy cover, largest first: segments never overlap
        chosen: list[Segment] = []
        taken: set = set()
        loaded = {s.key: s for s in self.segments if s.family == fam.key}
        for item, doc in sorted(cands.get(fam.key, []),
                                key=lambda c: -(c[1]["rows"] if c[1] is not None else c[0].rows)):
            keys = item.part_keys if doc is None else self._doc_keys(doc)
            if keys & taken:
                continue
            seg = item if doc is None else (loaded.get(item) or self._open_segment(fam, item, doc))
            if seg is None:
                continue
            chosen.append(seg)
            taken |= keys
        if self.persist and (fam.path is None or not (fam.path / "family.json").exists()):
            fam = self._write_family(fam)  # built in memory, or its folder was deleted under us
            chosen = [self._persisted(fam, s) for s in chosen]
        elif self.persist:
            chosen = [s if s.path is not None and s.path.exists() else self._persisted(fam, s) for s in chosen]
        self.family = fam
        keyed = keyed if keyed is not None else [(self._rel(p), int(s)) for p, s in parts]
        missing = [(p, s) for (p, s), k in zip(parts, keyed) if k not in taken]
        if missing:
            mat, t = self._read([p for p, _ in missing])
            seg = self._build_segment(fam, [(self._rel(p), int(s)) for p, s in missing], mat, t)
            chosen.append(self._persisted(fam, seg))
        self.segments = chosen
        self._maybe_merge()
        if self.persist:
            self._gc()

    def _rows_hint(self, parts) -> int:
        if self._rows_hint_fn is not None:
            return int(self._rows_hint_fn())
        try:
            info = json.loads((self.root / layout.META_DIR / "info.json").read_text())
            return sum(int(c.get("records", 0)) for c in info.get("categories", {}).values())
        except (OSError, ValueError, AttributeError):
            return 0

    def _needs_retrain(self, fam: Family, total: int) -> bool:
        """A family trained on far fewer rows has too few lists (nprobe grows): train again at 4x growth.
        Also when the configured kind no longer matches (an exact family under ``ann_index='ivf'``)."""
        if self.config.ann_nlist and self.config.ann_nlist != fam.nlist:
            return True
        if self.config.ann_index == "ivf" and fam.exact:
            return True
        return not self.config.ann_nlist and total > 4 * max(fam.trained_rows, 1)

    def _read(self, paths):
        mat, t = self.reader(paths)
        self.rows_read += mat.shape[0]
        return mat, t

    # ------------------------------------------------------------------ building
    def _rebuild(self, parts) -> None:
        """Train a family on all committed rows and index them as one segment (first build, or retrain)."""
        paths = [p for p, _ in parts]
        keys = [(self._rel(p), int(s)) for p, s in parts]
        mat, t = self._read(paths)
        fam = self._train(mat)
        seg = self._build_segment(fam, keys, mat, t)
        self._calibrate(fam, seg)
        if self.persist:
            fam = self._write_family(fam)
        self.family = fam
        self.segments = [self._persisted(fam, seg)]

    def _train(self, mat: np.ndarray) -> Family:
        faiss = _faiss()
        n = mat.shape[0]
        nlist = self.config.ann_nlist or nlist_for(n)
        nlist = max(1, min(nlist, n // 8 or 1))
        rng = np.random.default_rng(0)
        sample = mat if n <= 64 * nlist else mat[np.sort(rng.choice(n, 64 * nlist, replace=False))]
        quant = faiss.IndexFlatIP(self.dim)
        ivf = faiss.IndexIVFScalarQuantizer(quant, self.dim, nlist, faiss.ScalarQuantizer.QT_8bit,
                                            faiss.METRIC_INNER_PRODUCT)
        ivf.cp.niter = 10
        ivf.cp.seed = 1234
        ivf.train(np.ascontiguousarray(sample, dtype=np.float32))
        self.trains += 1
        doc = {"format": FORMAT, "kind": "ivf", "codec": "sq8", "rerank": RERANK, "metric": "inner_product",
               "dim": self.dim,
               "encoder_id": self.encoder_id, "nlist": nlist, "nprobe": 1, "trained_rows": n,
               "created_at": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())}
        key = f"ivf{nlist}-{uuid.uuid4().hex[:8]}"
        return Family(key, None, doc, empty=ivf)

    def _calibrate(self, fam: Family, seg: Segment, n_queries: int = 200, k: int = 5) -> None:
        """Set ``fam.nprobe``: the smallest whose recall@k against exact reaches the target, on stored
        vectors as queries (each one's own row left out); 0 (exact) when none within nlist / 8 does."""
        mat, ivf = seg.emb, seg.ivf
        n = mat.shape[0]
        rng = np.random.default_rng(1)
        qi = np.sort(rng.choice(n, min(n_queries, n), replace=False))
        q = np.ascontiguousarray(mat[qi])
        truth = []
        for a in range(0, len(qi), 50):  # 50 x 1M scores at a time
            scores = q[a:a + 50] @ np.asarray(mat).T
            scores[np.arange(len(scores)), qi[a:a + 50]] = -np.inf
            truth.append(topk_rows(scores, k))
        truth = np.concatenate(truth) if truth else np.zeros((0, k), np.int64)
        found, best = 0, 0.0
        steps = sorted({int(round(1.5 ** e)) for e in range(40)})  # 1, 2, 3, 5, 8, 11, 17, 26, ...
        for nprobe in [p for p in steps if p <= max(1, fam.nlist // MAX_PROBE_FRACTION)]:
            ivf.nprobe = nprobe
            _, cand = ivf.search(q, max(k, RERANK) + 1)
            cand = np.where(cand == qi[:, None], -1, cand)  # the query's own row is not a neighbour
            got = _rerank(mat, q, cand, k)[1]
            recall = float(np.mean([len(set(g) & set(t)) / k for g, t in zip(got, truth)]))
            best = recall
            if recall >= self.config.ann_target_recall:
                found = nprobe
                break
        if not found and self.config.ann_index == "ivf":
            found = max(1, fam.nlist // MAX_PROBE_FRACTION)
        fam.nprobe = found
        fam.doc.update(nprobe=found, calibration_recall=round(best, 4),
                       target_recall=self.config.ann_target_recall, calibration_queries=len(qi))
        if fam.exact:
            seg.ivf = None  # no neighbour structure to exploit: brute force on the float32 copy


    def _build_segment(self, fam: Family, keys: list, mat: np.ndarray, t: pa.Table) -> Segment:
        """Rows sorted by (part, row), so each part and each category is a contiguous range."""
        order_of = {str(self.root / rel): i for i, (rel, _) in enumerate(keys)}
        enc = t.column("_file").combine_chunks().dictionary_encode()
        lut = np.array([order_of[f if f.startswith("s3://") else str(Path(f))] for f in enc.dictionary.to_pylist()],
                       dtype=np.int32)
        pidx = lut[enc.indices.to_numpy(zero_copy_only=False)] if len(lut) else np.zeros(0, np.int32)
        rows = t.column("_row").to_numpy().astype(np.int64)
        order = np.lexsort((rows, pidx))
        if not np.array_equal(order, np.arange(len(order))):
            mat = mat[order]
            t = t.take(pa.array(order))
            pidx = pidx[order]
        meta = t.drop_columns(["_file", "_row"])
        meta = meta.append_column("_part", pa.array(pidx, pa.int32())).append_column(
            "_row", t.column("_row").cast(pa.int64()))
        meta = meta.combine_chunks()
        counts = np.bincount(pidx, minlength=len(keys))
        hi = np.cumsum(counts)
        lo = hi - counts
        plist = [[rel, size, int(a), int(b)] for (rel, size), a, b in zip(keys, lo, hi)]
        mat = np.ascontiguousarray(mat, dtype=np.float32)
        ivf = None
        if not fam.exact:
            ivf = fam.new_ivf()
            ivf.add(mat)
        self.segments_built += 1
        return Segment(_seg_key(fam.key, plist), fam.key, plist, mat, meta, ivf)

    # ------------------------------------------------------------------ persisting
    def _writer_lock(self):
        from filelock import FileLock

        self.dir.mkdir(parents=True, exist_ok=True)
        return FileLock(str(self.dir / ".lock"), timeout=self.config.lock_timeout_s)

    def _tmpdir(self, parent: Path) -> Path:
        parent.mkdir(parents=True, exist_ok=True)
        d = parent / f"{layout.TMP_PREFIX}{uuid.uuid4().hex}"
        d.mkdir()
        return d

    def _publish(self, tmp: Path, final: Path) -> bool:
        """Rename a finished folder into place; False when another process published it first."""
        try:
            os.rename(tmp, final)
        except OSError:
            shutil.rmtree(tmp, ignore_errors=True)
            return False
        layout.fsync_dir(final.parent)
        return True

    def _write_family(self, fam: Family) -> Family:
        faiss = _faiss()
        tmp = self._tmpdir(self.dir)
        faiss.write_index(fam.empty(), str(tmp / "quantizer.faiss"))
        _fsync_file(tmp / "quantizer.faiss")
        doc = {**fam.doc, "quantizer": _fingerprint(tmp / "quantizer.faiss")}
        (tmp / "family.json").write_text(json.dumps(doc, indent=2) + "\n")
        _fsync_file(tmp / "family.json")
        final = self.dir / fam.key
        self._publish(tmp, final)
        return Family(fam.key, final, doc, empty=fam.empty())

    def _persisted(self, fam: Family, seg: Segment) -> Segment:
        """Write ``seg`` under ``fam`` (when this index persists) and return the memory-mapped copy."""
        if not self.persist or fam.path is None:
            return seg
        faiss = _faiss()
        final = fam.path / seg.key
        if final.exists():  # the same parts indexed before: reuse it unless it fails its checks
            got = self._reopen(fam, final)
            if got is not None:
                return got
            shutil.rmtree(final, ignore_errors=True)  # damaged; we hold the writers' lock
            self._seg_docs.pop(str(final), None)
        if not final.exists():
            tmp = self._tmpdir(fam.path)
            with open(tmp / "emb.npy", "wb") as f:
                np.save(f, np.ascontiguousarray(seg.emb))
            with pa.OSFile(str(tmp / "meta.arrow"), "wb") as sink:
                with pa.ipc.new_file(sink, seg.meta.schema) as w:
                    w.write_table(seg.meta, max_chunksize=1 << 16)
            names = ["emb.npy", "meta.arrow"]
            if seg.ivf is not None:
                faiss.write_index(seg.ivf, str(tmp / "ivf.faiss"))
                names.append("ivf.faiss")
            for name in names:
                _fsync_file(tmp / name)
            doc = {"format": FORMAT, "family": fam.key, "dim": self.dim, "rows": seg.rows, "parts": seg.parts,
                   "files": {name: _fingerprint(tmp / name) for name in names},
                   "created_at": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())}
            (tmp / "seg.json").write_text(json.dumps(doc) + "\n")
            _fsync_file(tmp / "seg.json")
            self._publish(tmp, final)
        return self._reopen(fam, final) or seg

    def _reopen(self, fam: Family, final: Path) -> Segment | None:
        try:
            doc = json.loads((final / "seg.json").read_text())
        except (OSError, ValueError):
            return None
        return self._open_segment(fam, final.name, doc)

    def _maybe_merge(self) -> None:
        """More than ``ann_max_segments`` segments: merge the smallest into one (log-structured, so a row
        is rewritten O(log n) times), reading their float32 copies, not Parquet. A reader that does not
        persist merges only the segments it holds in memory (one per commit it read itself)."""
        limit = max(2, self.config.ann_max_segments)
        pool = self.segments if self.persist else [s for s in self.segments if s.path is None]
        if len(pool) <= limit:
            return
        segs = sorted(pool, key=lambda s: s.rows)
        small = segs[: len(segs) - limit // 2 + 1]
        merged = self._merge(self.family, small)
        self.segments = [s for s in self.segments if s not in small] + [self._persisted(self.family, merged)]
        self.merges += 1

    def _merge(self, fam: Family, segs: list[Segment]) -> Segment:
        pieces = sorted((p[0], p[1], s, p[2], p[3]) for s in segs for p in s.parts)
        emb = np.concatenate([s.emb[lo:hi] for _, _, s, lo, hi in pieces]) if pieces else \
            np.zeros((0, self.dim), np.float32)
        metas, plist, at = [], [], 0
        for i, (rel, size, s, lo, hi) in enumerate(pieces):
            m = s.meta.slice(lo, hi - lo)
            m = m.set_column(m.schema.get_field_index("_part"), "_part", pa.array(np.full(hi - lo, i, np.int32)))
            metas.append(m)
            plist.append([rel, size, at, at + hi - lo])
            at += hi - lo
        meta = pa.concat_tables(metas).combine_chunks()
        emb = np.ascontiguousarray(emb, dtype=np.float32)
        ivf = None
        if not fam.exact:
            ivf = fam.new_ivf()
            ivf.add(emb)
        self.segments_built += 1
        return Segment(_seg_key(fam.key, plist), fam.key, plist, emb, meta, ivf)

    def _gc(self) -> None:
        """Remove what no current reader should pick: other families, unused segments, stale temporaries.
        Readers holding removed files keep their memory maps (POSIX); a reader listing a folder as it goes
        reads those parts from Parquet instead."""
        if not self.persist or not self.dir.is_dir() or self.family is None:
            return
        keep = {s.key for s in self.segments}
        for d in self.dir.iterdir():
            if d.name.startswith(".") and not d.name.startswith(layout.TMP_PREFIX):
                continue  # the lock
            if d.name != self.family.key:
                shutil.rmtree(d, ignore_errors=True) if d.is_dir() else None
                continue
            for s in d.iterdir():
                if s.is_dir() and s.name not in keep:
                    shutil.rmtree(s, ignore_errors=True)
                    self._seg_docs.pop(str(s), None)

    # ------------------------------------------------------------------ searching
    def rows(self) -> int:
        return sum(s.rows for s in self.segments)

    def _filter(self, seg: Segment, category, exclude: tuple):
        """(lo, hi, excluded local rows in [lo, hi)) of a segment for one filter, memoised."""
        key = (seg.key, id(seg), category, exclude)
        got = self._filters.get(key)
        if got is None:
            lo, hi = (0, seg.rows) if category is None else seg.cats.get(category, (0, 0))
            excl = seg.excluded(exclude) if exclude else np.zeros(0, np.int64)
            excl = excl[(excl >= lo) & (excl < hi)]
            got = (lo, hi, excl)
            self._filters[key] = got
            if len(self._filters) > 256:
                self._filters.popitem(last=False)
        return got

    def search(self, q: np.ndarray, k: int, category: str | None, exclude: tuple) -> list[list[Hit]]:
        q = np.ascontiguousarray(q, dtype=np.float32)
        fam = self.family
        nprobe = self.config.ann_nprobe or (fam.nprobe if fam is not None else 0)
        filt = [(s, *self._filter(s, category, exclude)) for s in self.segments]
        filt = [f for f in filt if f[2] > f[1]]
        n_rows = sum(hi - lo - len(ex) for _, lo, hi, ex in filt)
        # a filter that leaves few rows is searched exactly: as fast, and exact
        limit = self.config.ann_filter_exact_rows if (category is not None or exclude) else self.config.ann_min_rows
        use_ivf = nprobe > 0 and n_rows > limit
        if use_ivf:
            # a category filter probes twice the lists (only lists holding its rows; the other rows in them
            # are skipped unscored): a query far from the category has its neighbours spread wider
            probes = min(nprobe * (2 if category is not None else 1), fam.nlist)
            d, i, s = self._search_ivf(q, k, probes, filt, category is not None)
            # fewer than k hits (a filter's rows outside the probed lists, many exclusions): exact for those
            short = np.flatnonzero((i >= 0).sum(1) < min(k, n_rows))
            if len(short):
                ed, ei, es = self._search_exact(q[short], k, filt)
                d[short], i[short], s[short] = ed, ei, es
        else:
            d, i, s = self._search_exact(q, k, filt)
        return self._hits(d, i, s, filt)

    def _search_exact(self, q, k, filt):
        """Brute force over the filtered rows of each segment (contiguous, memory-mapped), then merged."""
        all_d, all_i = [], []
        for seg, lo, hi, excl in filt:
            # a few queries: numpy's own loop, not BLAS threads (measured under load on 2 cores: BLAS
            # waits ~8 ms for its second thread at any size; einsum 0.3 ms at 2k rows, the same at 1M)
            sub = seg.emb[lo:hi]
            scores = np.einsum("qd,nd->qn", q, sub) if q.shape[0] <= 4 else q @ sub.T
            if len(excl):
                scores[:, excl - lo] = -np.inf
            i = topk_rows(scores, k)
            d = np.take_along_axis(scores, i, axis=1)
            all_d.append(d)
            all_i.append(np.where(np.isneginf(d), -1, i + lo))
        return self._merge_topk(all_d, all_i, q.shape[0], k)

    def _search_ivf(self, q, k, nprobe, filt, filtered: bool):
        """One coarse assignment for every segment (they share the family's quantizer). Filtered: the
        nprobe nearest lists that hold any row of the filter, per segment, so a query far from the
        category still probes the category's own lists."""
        faiss = _faiss()
        fam = self.family
        quant = fam.quantizer()
        cd, ci = quant.search(q, fam.nlist if filtered else nprobe)
        all_d, all_i = [], []
        for seg, lo, hi, excl in filt:
            if seg.ivf is None:  # cannot happen within one IVF family; kept exact to be safe
                sd, si_ = self._search_exact(q, k, [(seg, lo, hi, excl)])[:2]
                all_d.append(sd)
                all_i.append(si_)
                continue
            if filtered:
                mask = seg.lists_holding(lo, hi, fam.nlist)
                pd, pi = _first_allowed(cd, ci, mask, nprobe)
            else:
                pd, pi = cd, ci
            d, i = self._ivf_search(faiss, seg, q, k, nprobe, (pd, pi), lo, hi, excl)
            all_d.append(d)
            all_i.append(i)
        return self._merge_topk(all_d, all_i, q.shape[0], k)

    @staticmethod
    def _merge_topk(all_d, all_i, nq: int, k: int):
        """(scores, local rows, segment positions) [nq, k] of the best k over segments; -1 rows: none."""
        if not all_d:
            z = np.zeros((nq, 0))
            return z.astype(np.float32), z.astype(np.int64), z.astype(np.int32)
        s = np.concatenate([np.full(x.shape, n, np.int32) for n, x in enumerate(all_i)], 1)
        d, i = np.concatenate(all_d, 1), np.concatenate(all_i, 1)
        d = np.where(i < 0, -np.inf, d).astype(np.float32)
        top = np.argsort(-d, axis=1, kind="stable")[:, :k]
        d, i, s = (np.take_along_axis(x, top, axis=1) for x in (d, i, s))
        return d.copy(), i.copy(), s.copy()

    def _hits(self, d, i, s, filt) -> list[list[Hit]]:
        out = []
        for qi in range(d.shape[0]):
            sel = [j for j in range(d.shape[1]) if i[qi, j] >= 0]
            by_seg: dict[int, list] = {}
            for j in sel:
                by_seg.setdefault(int(s[qi, j]), []).append(j)
            recs = {}
            for si, js in by_seg.items():
                seg = filt[si][0]
                for j, r in zip(js, seg.records([int(i[qi, j]) for j in js])):
                    p, pr = r.pop("_part"), r.pop("_row")
                    recs[j] = r
                    self._remember(r["id"], self.root / seg.parts[p][0], pr)
            out.append([Hit(id=recs[j]["id"], score=float(d[qi, j]), category=recs[j]["category"],
                            record=recs[j]) for j in sel])
        return out

    def _ivf_search(self, faiss, seg, q, k, nprobe, coarse, lo, hi, excl):
        params = faiss.SearchParametersIVF()
        params.nprobe = nprobe
        keep = []  # selectors must outlive the search
        sel = None
        if lo > 0 or hi < seg.rows:
            sel = faiss.IDSelectorRange(lo, hi)
            keep.append(sel)
        if len(excl):
            batch = faiss.IDSelectorBatch(np.ascontiguousarray(excl, dtype=np.int64))
            notb = faiss.IDSelectorNot(batch)
            keep += [batch, notb]
            sel = notb if sel is None else faiss.IDSelectorAnd(sel, notb)
            keep.append(sel)
        if sel is not None:
            params.sel = sel
        nq, kc = q.shape[0], max(k, RERANK)
        d = np.empty((nq, kc), np.float32)
        i = np.empty((nq, kc), np.int64)
        cd, ci = coarse
        seg.ivf.search_preassigned_c(nq, faiss.swig_ptr(q), kc, faiss.swig_ptr(ci), faiss.swig_ptr(cd),
                                     faiss.swig_ptr(d), faiss.swig_ptr(i), False, params)
        del keep
        return _rerank(seg.emb, q, i, k)

    def _remember(self, rid: str, path: Path, row: int) -> None:
        self._recent[rid] = (path, row)
        self._recent.move_to_end(rid)
        if len(self._recent) > 4096:
            self._recent.popitem(last=False)

    def locate(self, rid: str) -> tuple[Path, int] | None:
        """(part file, row) of a record: recent hits first, else a scan of the id columns."""
        got = self._recent.get(rid)
        if got is not None:
            return got
        for seg in self.segments:
            i = pc.index(seg.meta.column("id"), rid).as_py()
            if i >= 0:
                r = seg.meta.slice(i, 1)
                p = r.column("_part")[0].as_py()
                return self.root / seg.parts[p][0], int(r.column("_row")[0].as_py())
        return None

