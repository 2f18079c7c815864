"""The affordance memory store: versioned, append-only Parquet shards any Parquet tool can read.

Why it is built this way:

* **Immutable part files, one folder per category.** Adding a category never
  touches another category's files; a reader never sees a half-written file.
* **Journalled commits** (:mod:`abc_memory.store.layout`): a batch of records,
  rejects and sources is one transaction; a writer killed at any point leaves the
  store showing all of the batch or none of it.
* **Content-hash ids**: appending the same records again adds nothing.
* **One writers' lock** (``meta/store.lock``): concurrent appenders queue, and
  each sees the others' ids before it writes.
* **``meta/info.json`` last**: it carries the format version (a newer major
  version is refused), the encoder id and embedding size (vectors of another
  encoder are never mixed in), and per-category counts.
"""

from __future__ import annotations

import json
import os
import time
import uuid
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
from filelock import FileLock, Timeout

from abc_memory import PIPELINE_VERSION, __version__
from abc_memory.errors import StoreError
from abc_memory.store import layout
from abc_memory.store.categories import category_name
from abc_memory.store.hits import Hit
from abc_memory.store.location import is_remote, store_location
from abc_memory.store.schema import (
    FORMAT_MAJOR,
    FORMAT_VERSION,
    PROGRESS_SCHEMA,
    REJECT_SCHEMA,
    SOURCE_SCHEMA,
    memory_schema,
    utcnow,
)

_READ_MAJOR = 2  # 1.x: journalled (this module); 2.x: Delta Lake (delta_store.py)
# Store classes of other formats by major version, registered by their modules (delta_store.py: 2);
# the package's __init__ imports them, so MemoryStore.open/create reach every format without a cycle.
TABLE_FORMATS: dict[int, type] = {}

# Test hook: crash (SIGKILL ourselves) at a named point of a commit, to prove atomicity.
_CRASH_ENV = "ROBO_ABC_STORE_CRASH_AT"


def _crash_point(name: str) -> None:
    if os.environ.get(_CRASH_ENV) == name:
        import signal

        os.kill(os.getpid(), signal.SIGKILL)


_commits_done = 0


def _crash_after_commit() -> None:
    """``ROBO_ABC_STORE_CRASH_AT=after_commit:N``: SIGKILL this process right after its N-th commit (a build
    killed between two batches of a long video)."""
    global _commits_done
    _commits_done += 1
    if os.environ.get(_CRASH_ENV) == f"after_commit:{_commits_done}":
        import signal

        os.kill(os.getpid(), signal.SIGKILL)


@dataclass(frozen=True)
class StoreConfig:
    """Knobs of the on-disk layout (not of the method)."""

    part_max_bytes: int = 64 * 1024 * 1024  # roll over to a new part file past this (uncompressed Arrow size)
    row_group_rows: int = 4096
    compression: str = "zstd"
    compact_below_bytes: int = 16 * 1024 * 1024  # parts smaller than this are merged by compact()
    lock_timeout_s: float = 600.0
    # Approximate top-k (abc_memory/store/ann.py), persisted under <root>/index/.
    # "auto": IVF (8-bit codes, exact re-rank) above ann_min_rows when its calibrated nprobe reaches
    # ann_target_recall, else exact
    # brute force on a memory-mapped float32 copy; "ivf": IVF even when calibration falls short; "exact": in-memory
    # brute force at every size (no index folder).
    ann_index: str = "auto"
    # At or below this many records search stays exact brute force, bit for bit as before: measured on 2
    # cores, 512-d, exact costs <= 2 ms at 20k rows (6 ms at 50k, 11 ms at 100k, ~280 ms at 1M) while an IVF
    # needs training and a persisted index.
    ann_min_rows: int = 20_000
    # Above ann_min_rows, a filter (category, excluded sources) leaving at most this many rows is searched
    # exactly over them: <= 1 ms at 5k; at 20k memory-mapped rows exact took 8 ms vs 5.7 ms for the IVF.
    ann_filter_exact_rows: int = 5_000
    ann_nprobe: int = 0  # lists probed per query; 0: the one calibrated when the index was trained
    ann_nlist: int = 0  # IVF lists; 0: ~sqrt(records) at training (1024 at 1M), retrained at 4x growth
    ann_target_recall: float = 0.98  # recall@5 against exact that calibration asks of nprobe
    ann_max_segments: int = 8  # more segments (one per commit) than this are merged
    # Who writes index/: "writers" (stores opened writable; read-only openers build what is missing in
    # memory), "always" (read-only openers too, where the folder is writable), "never".
    ann_persist: str = "writers"
    # Table format of a new store: "delta" (format 2.x, Delta Lake tables: versions, time travel, writers
    # without a lock; abc_memory/store/delta_store.py) or "journal" (format 1.x, this module's own journalled
    # commits under a lock file). An existing store keeps its format; `robo-abc migrate` converts 1.x to 2.x.
    table_format: str = "delta"
    commit_retries: int = 20  # Delta: attempts of a commit that conflicts with a writer of the same category
    vacuum_retention_hours: float = 168.0  # Delta: files unreferenced for this long are deleted by vacuum


@dataclass(frozen=True)
class StoreInfo:
    format_version: str
    encoder_id: str
    embedding_dim: int
    created_at: str
    updated_at: str
    software_version: str
    categories: dict = field(default_factory=dict)

    def to_json(self) -> dict:
        return {
            "format_version": self.format_version,
            "software_version": self.software_version,
            "encoder_id": self.encoder_id,
            "embedding_dim": self.embedding_dim,
            "created_at": self.created_at,
            "updated_at": self.updated_at,
            "categories": self.categories,
        }


@dataclass
class AppendResult:
    added: int = 0
    skipped: int = 0
    files: list[str] = field(default_factory=list)
    rejects: int = 0
    sources: int = 0


def _now_iso() -> str:
    return datetime.now(UTC).isoformat(timespec="seconds")


def _read_info(root: Path) -> StoreInfo:
    path = root / layout.META_DIR / "info.json"
    try:
        d = json.loads(path.read_text())
    except FileNotFoundError:
        raise StoreError(
            f"no memory store at {root} (missing meta/info.json); build one with "
            f"`robo-abc build SRC --category NAME --store {root}`"
        ) from None
    except (OSError, ValueError) as exc:
        raise StoreError(f"store metadata {path} is unreadable: {exc}") from exc
    version = str(d.get("format_version", "0"))
    try:
        major = int(version.split(".")[0])
    except ValueError:
        raise StoreError(f"store metadata {path} has an invalid format_version {version!r}") from None
    if major > _READ_MAJOR:
        writer = d.get("software_version", "a newer release")
        raise StoreError(
            f"store {root} has format version {version}, written by robo-abc {writer}; this robo-abc "
            f"{__version__} reads formats 1.x and 2.x only. Install robo-abc-memory>={writer} to read it "
            f"(pip install -U 'robo-abc-memory>={writer}')"
        )
    if major < FORMAT_MAJOR:
        raise StoreError(
            f"store {root} has format version {version}, older than {FORMAT_VERSION}; rebuild it with "
            f"`robo-abc build` (no migration exists for format {major})"
        )
    return StoreInfo(
        format_version=version,
        encoder_id=str(d["encoder_id"]),
        embedding_dim=int(d["embedding_dim"]),
        created_at=str(d.get("created_at", "")),
        updated_at=str(d.get("updated_at", "")),
        software_version=str(d.get("software_version", "")),
        categories=dict(d.get("categories", {})),
    )


def _newer_version(a: str, b: str) -> str:
    """The later of two ``major.minor`` versions (a store this code writes into takes its minor version)."""
    def key(v: str) -> tuple[int, ...]:
        return tuple(int(x) for x in v.split(".") if x.isdigit())

    return a if key(a) >= key(b) else b


def _validate_category(name: str, root: Path | None = None) -> str:
    """The one category rule, except for a category the store already holds (made under an older,
    looser rule): it stays writable, as long as it is a plain folder name."""
    cat = str(name).strip().lower()
    if root is not None and cat and "/" not in cat and "\\" not in cat and not cat.startswith(".") \
            and layout.category_dir(root, cat).is_dir():
        return cat
    return category_name(name, StoreError)


class MemoryStore:
    """A memory store on a root folder. Use :meth:`create` or :meth:`open`."""

    version: int | None = None  # the table version read; format 1.x keeps none (DeltaMemoryStore does)

    def __init__(self, root: Path, info: StoreInfo, readonly: bool, config: StoreConfig):
        self.root = root
        self.info = info
        self.readonly = readonly
        self.config = config
        self._schema = memory_schema(info.embedding_dim)
        self._lock = FileLock(str(root / layout.META_DIR / "store.lock"))
        self._footers: dict[tuple[str, int, int], pq.FileMetaData] = {}
        self._index = None  # retrieval index, see abc_memory.store.retrieval
        self._con = None
        self._con_key = None

    # ------------------------------------------------------------------ opening
    @classmethod
    def create(
        cls, root: str | Path, *, encoder_id: str, embedding_dim: int, config: StoreConfig | None = None
    ) -> MemoryStore:
        """Create a store, or open an existing one made with the same encoder."""
        root = store_location(root)
        config = config or StoreConfig()
        info_path = root / layout.META_DIR / "info.json"
        if config.table_format not in ("delta", "journal"):
            raise StoreError(f"StoreConfig.table_format must be 'delta' or 'journal', not {config.table_format!r}")
        if is_remote(root) and config.table_format != "delta":
            raise StoreError(f"{root}: format 1.x (table_format='journal') needs a local folder; object storage "
                             f"takes format 2.x (table_format='delta')")
        if not info_path.exists() and config.table_format == "delta":
            import contextlib

            (root / layout.META_DIR).mkdir(parents=True, exist_ok=True)
            # creating twice at once is harmless (the tables are made with mode='ignore'): no lock remotely
            lock = contextlib.nullcontext() if is_remote(root) else \
                FileLock(str(root / layout.META_DIR / "store.lock"), timeout=config.lock_timeout_s)
            with lock:
                if not info_path.exists():
                    TABLE_FORMATS[2].create_delta(root, encoder_id=encoder_id, embedding_dim=embedding_dim,
                                                  config=config)
        if not info_path.exists():
            (root / layout.META_DIR).mkdir(parents=True, exist_ok=True)
            with FileLock(str(root / layout.META_DIR / "store.lock"), timeout=config.lock_timeout_s):
                if not info_path.exists():
                    now = _now_iso()
                    info = StoreInfo(FORMAT_VERSION, encoder_id, int(embedding_dim), now, now, __version__)
                    layout.write_bytes_atomic(info_path, (json.dumps(info.to_json(), indent=2) + "\n").encode())
                    (root / layout.MEMORY_DIR).mkdir(exist_ok=True)
        store = cls.open(root, readonly=False, config=config)
        if store.info.encoder_id != encoder_id or store.info.embedding_dim != int(embedding_dim):
            raise StoreError(
                f"store {root} holds embeddings of encoder {store.info.encoder_id!r} "
                f"(dim {store.info.embedding_dim}); refusing to add {encoder_id!r} (dim {embedding_dim}). "
                f"Use another --store or the same encoder"
            )
        return store

    @classmethod
    def open(cls, root: str | Path, *, readonly: bool = True, config: StoreConfig | None = None,
             as_of=None) -> MemoryStore:
        """Open a store of either format. ``root``: a folder or ``s3://bucket/prefix``. ``as_of``: a version
        number or timestamp to read the memory as it was then (Delta stores only; read-only)."""
        root = store_location(root)
        if not root.exists():
            raise StoreError(f"no memory store at {root} (folder does not exist)")
        info = _read_info(root)
        if int(info.format_version.split(".")[0]) == 2:
            return TABLE_FORMATS[2](root, info, readonly or as_of is not None, config or StoreConfig(), as_of=as_of)
        if as_of is not None:
            raise StoreError(f"store {root} has format {info.format_version}, which keeps no versions; run "
                             f"`robo-abc migrate --store {root}` to convert it to Delta Lake tables (format 2.x)")
        store = MemoryStore(root, info, readonly, config or StoreConfig())
        if not readonly:
            with store._locked():
                pass  # recovery of interrupted commits happens on taking the lock
        return store

    def __repr__(self) -> str:
        return f"MemoryStore({str(self.root)!r}, encoder={self.info.encoder_id!r}, dim={self.info.embedding_dim})"

    # ------------------------------------------------------------------ locking
    class _Locked:
        def __init__(self, store: MemoryStore):
            self.store = store

        def __enter__(self):
            try:
                self.store._lock.acquire(timeout=self.store.config.lock_timeout_s)
            except Timeout:
                raise StoreError(f"store {self.store.root} is locked by another writer (meta/store.lock)") from None
            layout.recover(self.store.root)
            return self

        def __exit__(self, *exc):
            self.store._lock.release()

    def _locked(self) -> MemoryStore._Locked:
        if self.readonly:
            raise StoreError(f"store {self.root} was opened read-only")
        return MemoryStore._Locked(self)

    # ------------------------------------------------------------------ change signals
    @property
    def table_format(self) -> str:
        return "journal"

    def change_token(self):
        """Changes with every commit; cheap (readers call it per query)."""
        try:
            st = (self.root / layout.META_DIR / "info.json").stat()
            return (st.st_mtime_ns, st.st_size)
        except OSError:
            return None

    def committed_rows(self) -> int:
        """Records committed, as info.json counts them (no footer read: this decides the search path)."""
        try:
            info = json.loads((self.root / layout.META_DIR / "info.json").read_text())
            return sum(int(c.get("records", 0)) for c in info.get("categories", {}).values())
        except (OSError, ValueError, AttributeError, TypeError):
            return 0

    def all_part_files(self) -> list[Path]:
        """Every committed data file of every table."""
        return layout.visible_parts(self.root)

    def part_size(self, path) -> int:
        """Bytes of a committed data file."""
        return path.stat().st_size

    def part_keys(self, parts) -> list[tuple[str, int, int]]:
        """(path, size, mtime) of each part: what tells a reader that a file changed."""
        return [(str(p), st.st_size, st.st_mtime_ns) for p in parts for st in [p.stat()]]

    def after_quarantine(self) -> None:
        """Make the store's own record of its files forget the ones moved aside."""
        self._footers.clear()
        self._write_info()

    # ------------------------------------------------------------------ files
    def part_files(self, kind: str = "memory", category: str | None = None) -> list[Path]:
        """Committed part files of ``memory`` (optionally one category), ``sources`` or ``rejects``."""
        parts = layout.visible_parts(self.root)
        if kind == "memory":
            base = self.root / layout.MEMORY_DIR
            parts = [p for p in parts if p.parent.parent == base]
            if category is not None:
                parts = [p for p in parts if p.parent.name == f"category={category}"]
        else:
            parts = [p for p in parts if p.parent == layout.table_dir(self.root, kind)]
        return parts

    def _footer(self, path: Path) -> pq.FileMetaData:
        key = self.part_keys([path])[0]
        meta = self._footers.get(key)
        if meta is None:
            try:
                meta = pq.read_metadata(str(path))
            except Exception as exc:  # noqa: BLE001 - any footer failure means a bad file
                rel = path.relative_to(self.root)
                raise StoreError(
                    f"corrupt part file {rel} in store {self.root}: {exc}. Run "
                    f"`robo-abc check --store {self.root} --quarantine` to move it aside"
                ) from exc
            self._footers[key] = meta
        return meta

    def validate(self, kind: str = "memory") -> list[Path]:
        """Read every part file's footer; raises StoreError naming the first bad file."""
        parts = self.part_files(kind)
        for p in parts:
            self._footer(p)
        return parts

    # ------------------------------------------------------------------ writing
    def _existing_ids(self, category: str) -> set[str]:
        ids: set[str] = set()
        for p in self.part_files("memory", category):
            self._footer(p)
            ids.update(pq.read_table(p, columns=["id"]).column("id").to_pylist())
        return ids

    def _chunks(self, table: pa.Table) -> list[pa.Table]:
        if table.num_rows == 0:
            return []
        per_row = max(1, table.nbytes // max(1, table.num_rows))
        rows = max(1, self.config.part_max_bytes // per_row)
        return [table.slice(i, rows) for i in range(0, table.num_rows, rows)]

    def _write_tmp(self, table: pa.Table, final: Path) -> Path:
        final.parent.mkdir(parents=True, exist_ok=True)
        tmp = final.with_name(layout.TMP_PREFIX + final.name)
        with open(tmp, "wb") as f:
            pq.write_table(
                table, f, compression=self.config.compression, row_group_size=self.config.row_group_rows
            )
            f.flush()
            os.fsync(f.fileno())
        return tmp

    def _commit(self, new_tables: list[tuple[pa.Table, Path]], removes: list[Path] = ()) -> list[str]:
        """Write ``new_tables`` to their final paths and drop ``removes``, all or nothing. Under the lock."""
        if not new_tables and not removes:
            return []
        txid = uuid.uuid4().hex[:12]
        adds = []
        for table, final in new_tables:
            tmp = self._write_tmp(table, final)
            adds.append((tmp, final))
            _crash_point("after_tmp")
        journal = {
            "txid": txid,
            "created_at": _now_iso(),
            "adds": [[str(t.relative_to(self.root)), str(f.relative_to(self.root))] for t, f in adds],
            "removes": [str(r.relative_to(self.root)) for r in removes],
        }
        jpath = self.root / layout.TXN_DIR / f"{txid}.json"
        layout.write_bytes_atomic(jpath, json.dumps(journal).encode())
        _crash_point("after_journal")
        for i, (tmp, final) in enumerate(adds):
            os.replace(tmp, final)
            layout.fsync_dir(final.parent)
            if i == 0:
                _crash_point("after_first_rename")
        for r in removes:
            r.unlink(missing_ok=True)
        self._write_info()
        _crash_point("before_journal_delete")
        jpath.unlink()
        return [str(f.relative_to(self.root)) for _, f in adds]

    def _part_name(self, stem: str = "part") -> str:
        ts = datetime.now(UTC).strftime("%Y%m%dT%H%M%S%f")
        return f"{stem}-{ts}-{uuid.uuid4().hex[:8]}.parquet"

    def _write_info(self) -> None:
        cats = {}
        for p in self.part_files("memory"):
            name = p.parent.name.split("=", 1)[1]
            c = cats.setdefault(name, {"records": 0, "parts": 0})
            c["records"] += self._footer(p).num_rows
            c["parts"] += 1
        info = StoreInfo(
            format_version=_newer_version(self.info.format_version, FORMAT_VERSION),
            encoder_id=self.info.encoder_id,
            embedding_dim=self.info.embedding_dim,
            created_at=self.info.created_at,
            updated_at=_now_iso(),
            software_version=__version__,
            categories=dict(sorted(cats.items())),
        )
        path = self.root / layout.META_DIR / "info.json"
        layout.write_bytes_atomic(path, (json.dumps(info.to_json(), indent=2) + "\n").encode())
        self.info = info

    def _records_table(self, records: list[dict]) -> pa.Table:
        for r in records:
            if r.get("encoder_id") != self.info.encoder_id:
                raise StoreError(
                    f"record {r.get('id')} was embedded by {r.get('encoder_id')!r}, but store {self.root} "
                    f"holds {self.info.encoder_id!r} embeddings"
                )
            emb = np.asarray(r["embedding"], dtype=np.float32).reshape(-1)
            if emb.shape[0] != self.info.embedding_dim:
                raise StoreError(
                    f"record {r.get('id')} has a {emb.shape[0]}-d embedding; store {self.root} is "
                    f"{self.info.embedding_dim}-d"
                )
        # The embedding column is built from one stacked array (fast); the rest row by row.
        dim = self.info.embedding_dim
        emb = np.stack([np.asarray(r["embedding"], dtype=np.float32).reshape(-1) for r in records])
        emb_arr = pa.FixedSizeListArray.from_arrays(pa.array(emb.reshape(-1), pa.float32()), dim)
        light = self._schema.remove(self._schema.get_field_index("embedding"))
        try:
            table = pa.Table.from_pylist([{k: r.get(k) for k in light.names} for r in records], schema=light)
        except (pa.ArrowInvalid, pa.ArrowTypeError, KeyError) as exc:
            raise StoreError(f"records do not match the memory schema: {exc}") from exc
        i = self._schema.get_field_index("embedding")
        return table.add_column(i, self._schema.field(i), emb_arr).replace_schema_metadata(self._schema.metadata)

    @staticmethod
    def _side_table(rows: list[dict], schema: pa.Schema, what: str) -> pa.Table:
        now = utcnow()
        filled = []
        for r in rows:
            d = {f.name: r.get(f.name) for f in schema}
            d["created_at"] = d["created_at"] or now
            filled.append(d)
        try:
            return pa.Table.from_pylist(filled, schema=schema)
        except (pa.ArrowInvalid, pa.ArrowTypeError) as exc:
            raise StoreError(f"{what} rows do not match the {what} schema: {exc}") from exc

    def append(self, records: list[dict] = (), *, rejects: list[dict] = (), sources: list[dict] = (),
               progress: list[dict] = ()) -> AppendResult:
        """Append records (and reject/source/progress rows) as one atomic transaction; known ids are skipped."""
        records = list(records)
        by_cat: dict[str, list[dict]] = {}
        for r in records:
            by_cat.setdefault(_validate_category(r.get("category", ""), self.root), []).append(r)
        reject_t = self._side_table(list(rejects), REJECT_SCHEMA, "reject") if rejects else None
        source_t = self._side_table(list(sources), SOURCE_SCHEMA, "source") if sources else None
        progress_t = self._side_table(list(progress), PROGRESS_SCHEMA, "progress") if progress else None
        result = AppendResult()
        with self._locked():
            new_tables = []
            for cat, rows in sorted(by_cat.items()):
                seen = self._existing_ids(cat)
                fresh = []
                for r in rows:
                    if r["id"] in seen:
                        result.skipped += 1
                        continue
                    seen.add(r["id"])
                    fresh.append({**r, "category": cat})
                if not fresh:
                    continue
                table = self._records_table(fresh)
                for chunk in self._chunks(table):
                    new_tables.append((chunk, layout.category_dir(self.root, cat) / self._part_name()))
                result.added += len(fresh)
            if reject_t is not None and reject_t.num_rows:
                new_tables.append((reject_t, layout.table_dir(self.root, "rejects") / self._part_name()))
                result.rejects = reject_t.num_rows
            if source_t is not None and source_t.num_rows:
                new_tables.append((source_t, layout.table_dir(self.root, "sources") / self._part_name()))
                result.sources = source_t.num_rows
            if progress_t is not None and progress_t.num_rows:
                new_tables.append((progress_t, layout.table_dir(self.root, "progress") / self._part_name()))
            result.files = self._commit(new_tables)
        if result.added:
            self._maintain_index()
        _crash_after_commit()
        return result

    def compact(self, category: str) -> dict:
        """Merge one category's small part files into as few as the rollover size allows, atomically."""
        category = _validate_category(category, self.root)
        with self._locked():
            small = [
                p for p in self.part_files("memory", category) if p.stat().st_size < self.config.compact_below_bytes
            ]
            if len(small) < 2:
                return {"category": category, "merged": 0, "written": []}
            table = pa.concat_tables([pq.read_table(p, schema=self._schema) for p in small])
            new = [
                (chunk, layout.category_dir(self.root, category) / self._part_name())
                for chunk in self._chunks(table)
            ]
            written = self._commit(new, removes=small)
        self._maintain_index()
        return {"category": category, "merged": len(small), "written": written, "records": table.num_rows}

    def _maintain_index(self) -> None:
        """Keep the persisted approximate index in step with a commit (reads the new parts only). The
        index is derived data: a failure here is logged, never fails the commit; readers rebuild."""
        if self.config.ann_index == "exact":
            return
        try:
            self._index_obj().maintain()
        except Exception as exc:  # noqa: BLE001 - the commit stands; the index is rebuilt from the table
            import logging

            logging.getLogger(__name__).warning("approximate index of %s not updated: %s", self.root, exc)

    def build_index(self) -> dict:
        """Bring the approximate index up to date now (what a commit does), and describe it."""
        index = self._index_obj()
        index.maintain(recheck=True)
        ann = index.ann
        if ann is None or ann.family is None:
            return {"kind": "exact", "rows": self.count()}
        fam = ann.family
        return {"kind": "exact-mmap" if fam.exact else "ivf", "rows": ann.rows(), "segments": len(ann.segments),
                "nlist": fam.nlist, "nprobe": self.config.ann_nprobe or fam.nprobe, "family": fam.key,
                "calibration_recall": fam.doc.get("calibration_recall"), "persisted": ann.persist}

    # ------------------------------------------------------------------ reading
    def refresh(self) -> None:
        """Re-read info.json and forget cached views so files added by other processes are seen."""
        self.info = _read_info(self.root)
        self._con_key = None
        if self._index is not None:
            self._index.invalidate()

    def categories(self) -> list[str]:
        return sorted(
            {p.parent.name.split("=", 1)[1] for p in self.part_files("memory") if self._footer(p).num_rows}
        )

    def has_category(self, name: str | None) -> bool:
        return bool(name) and str(name).strip().lower() in self.categories()

    def count(self, category: str | None = None) -> int:
        return sum(self._footer(p).num_rows for p in self.part_files("memory", category))

    def connect(self):
        """A DuckDB connection with the views of ``warehouse/views.sql`` over the committed files."""
        from abc_memory.store.sql import connect

        key = tuple(str(p) for p in layout.visible_parts(self.root))
        if self._con is None or self._con_key != key:
            if self._con is not None:
                self._con.close()
            self._con = connect(self)
            self._con_key = key
        return self._con

    def sql(self, query: str, params: list | None = None, attempts: int = 5) -> pa.Table:
        from abc_memory.store.sql import MissingPartError, run_sql

        for attempt in range(attempts):
            try:
                return run_sql(self.connect(), query, params)
            except MissingPartError:
                # a writer renamed a part of its batch (temporary -> final name) after the views
                # were bound to the temporary name: bind again to what is committed now
                if attempt == attempts - 1:
                    raise
                self._con_key = None
                time.sleep(0.01 * (attempt + 1))

    def sources(self) -> pa.Table:
        return self.sql("SELECT * FROM sources ORDER BY created_at")

    def rejects(self) -> pa.Table:
        return self.sql("SELECT * FROM rejects ORDER BY created_at")

    def seen_sources(self) -> dict[str, str]:
        """source_uri -> content hash of the latest build of it."""
        t = self.sql("SELECT source_uri, arg_max(source_hash, created_at) AS h FROM sources GROUP BY 1")
        return dict(zip(t.column("source_uri").to_pylist(), t.column("h").to_pylist()))

    # ------------------------------------------------------------ the configs memory was built with
    def save_config(self, config_hash: str, config: dict, stage: str = "build") -> Path:
        """Keep the full config behind a ``config_hash`` (``meta/configs/<hash>.json``), once.

        Written before the records that carry the hash are committed, content-addressed and
        atomically (a temporary name, then a rename), so a reader never finds a hash whose
        config is missing and a killed writer leaves at most an unreferenced config.
        """
        if self.readonly:
            raise StoreError(f"store {self.root} is open read-only")
        folder = self.root / layout.CONFIGS_DIR
        path = folder / f"{config_hash}.json"
        if path.exists():
            return path
        doc = {"config_hash": config_hash, "stage": stage, "pipeline_version": PIPELINE_VERSION,
               "saved_at": _now_iso(), "config": config}
        if is_remote(self.root):  # one PUT is atomic: no temporary name needed
            path.write_bytes((json.dumps(doc, indent=2, sort_keys=True) + "\n").encode())
            return path
        with self._locked():  # a writer's recovery removes orphaned temporary files: not this one
            folder.mkdir(parents=True, exist_ok=True)
            tmp = folder / f"{layout.TMP_PREFIX}{uuid.uuid4().hex}.json"
            with open(tmp, "w", encoding="utf-8") as f:
                f.write(json.dumps(doc, indent=2, sort_keys=True) + "\n")
                f.flush()
                os.fsync(f.fileno())
            os.replace(tmp, path)
            layout.fsync_dir(folder)
        return path

    def stored_configs(self) -> dict[str, dict]:
        """``{config_hash: saved document}`` of every config this store keeps."""
        folder = self.root / layout.CONFIGS_DIR
        out = {}
        for p in sorted(folder.glob("*.json")) if folder.is_dir() else []:
            if p.name.startswith(layout.TMP_PREFIX):
                continue
            try:
                out[p.name.removesuffix(".json")] = json.loads(p.read_text())
            except (OSError, json.JSONDecodeError) as exc:
                raise StoreError(f"stored config {p} cannot be read: {exc}") from None
        return out

    def get(self, ids: list[str], with_crop: bool = True) -> list[dict]:
        """Records by id, in the order asked (missing ids are left out)."""
        ids = list(ids)
        if not ids:
            return []
        cols = "*" if with_crop else "* EXCLUDE (crop)"
        t = self.sql(f"SELECT {cols} FROM memory WHERE id IN (SELECT unnest(?))", [ids])
        rows = {r["id"]: r for r in t.to_pylist()}
        return [rows[i] for i in ids if i in rows]

    def load_crop(self, item: str | Hit | dict) -> np.ndarray:
        """The RGB crop of a record (given its id, a Hit, or a record dict holding ``crop``)."""
        import cv2

        if isinstance(item, dict) and item.get("crop") is not None:
            data = item["crop"]
        else:
            rid = item.id if isinstance(item, Hit) else (item["id"] if isinstance(item, dict) else item)
            data = self._index_obj().crop_bytes(rid)
        img = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
        if img is None:
            raise StoreError(f"crop of record {item} cannot be decoded")
        return cv2.cvtColor(img, cv2.COLOR_BGR2RGB)

    def _index_obj(self):
        from abc_memory.store.retrieval import VectorIndex  # DuckDB and the matrix only when retrieving

        if self._index is None:
            self._index = VectorIndex(self)
        return self._index

    def retrieve(
        self,
        vectors,
        k: int = 5,
        category: str | None = None,
        exclude_sources: tuple | list = (),
        encoder_id: str | None = None,
    ) -> list[list[Hit]]:
        """Top-``k`` memories by cosine similarity for each query vector.

        ``category`` restricts the search to one stored category; None searches all.
        """
        if encoder_id is not None and encoder_id != self.info.encoder_id:
            raise StoreError(
                f"query embeddings come from {encoder_id!r} but store {self.root} holds "
                f"{self.info.encoder_id!r} embeddings; they cannot be compared"
            )
        q = np.asarray(vectors, dtype=np.float32)
        if q.ndim == 1:
            q = q[None, :]
        if q.ndim != 2 or q.shape[1] != self.info.embedding_dim:
            raise StoreError(
                f"query vectors have shape {tuple(np.shape(vectors))}; store {self.root} needs "
                f"[N, {self.info.embedding_dim}]"
            )
        if k < 1:
            raise StoreError(f"k must be >= 1, got {k}")
        return self._index_obj().search(q, k, category, tuple(exclude_sources))

    def stats(self) -> dict[str, Any]:
        cats = self.sql("SELECT * FROM categories ORDER BY name").to_pylist()
        n_sources = self.sql("SELECT count(DISTINCT source_uri) AS n FROM sources").column("n")[0].as_py()
        rejects = self.sql("SELECT stage, reason, count(*) AS n FROM rejects GROUP BY ALL ORDER BY n DESC").to_pylist()
        parts = self.part_files("memory")
        return {
            "root": str(self.root),
            "format_version": self.info.format_version,
            "encoder_id": self.info.encoder_id,
            "embedding_dim": self.info.embedding_dim,
            "records": sum(c["records"] for c in cats),
            "categories": cats,
            "part_files": len(parts),
            "bytes": sum(self.part_size(p) for p in parts),
            "sources": n_sources,
            "rejects": rejects,
            "updated_at": self.info.updated_at,
        }
