"""The memory store as Delta Lake tables (format 2.x): versions, time travel, writers without a lock.

Layout (every data file is a plain Parquet file that any Parquet tool reads on its own)::

    <root>/meta/info.json                        format version, encoder id, embedding size (written once)
    <root>/meta/configs/<config_hash>.json       the build configs the records were made with
    <root>/memory/_delta_log/                    the memory table's log (delta-rs, no JVM)
    <root>/memory/category=<name>/part-*.parquet memory records, partitioned by category
    <root>/tables/{sources,rejects,progress}/    the side tables, each a Delta table
    <root>/index/<family>/seg-*/                 approximate-search segments (derived, rebuildable)

Why it is built this way:

* **The Delta log is the commit point.** Files are written first, under their final names,
  and become visible only when a log entry adds them; a writer killed before that leaves
  unreferenced files, which ``vacuum`` removes. A reader sees a table version, never a
  half-written batch.
* **Writers need no lock.** Each memory commit carries a Delta application transaction per
  category it adds to (``robo-abc/memory/<category>``, version + 1). Two writers adding to
  the same category at once conflict in Delta's own conflict check; the loser re-reads the
  ids now committed, drops what is there, and retries. Writers of different categories
  commit side by side. This is what lets the store live where lock files do not work.
* **Merge on id.** Record ids are content hashes: a record whose id is committed is skipped,
  so appending the same records twice adds nothing.
* **Across tables, a rerun completes a batch.** Delta has no multi-table transaction. A
  batch commits memory, then rejects, then progress, then its sources row last (the mark
  that a source is done). A writer killed between two of them leaves a source without its
  sources row; the builder rebuilds it, its records are skipped by id and its side rows by
  content, so the store ends as if the first run had finished. Tested with SIGKILL at every step.
* **Each data file carries its category column** as well as the Delta partition value, so a
  single file is self-describing; readers take the category from the path where a file lacks it
  (written by another Delta engine's OPTIMIZE).
* **Versions.** ``MemoryStore.open(root, as_of=VERSION|TIMESTAMP)`` reads the memory table at
  that version (the side tables at its commit time); :meth:`DeltaMemoryStore.history` lists
  what each commit added.
"""

from __future__ import annotations

import json
import os
import time
from collections import Counter
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import pyarrow as pa
import pyarrow.parquet as pq

from abc_memory import __version__
from abc_memory.errors import StoreError
from abc_memory.store import layout
from abc_memory.store.location import delta_storage_options, is_remote
from abc_memory.store.schema import PROGRESS_SCHEMA, REJECT_SCHEMA, SOURCE_SCHEMA, memory_schema
from abc_memory.store.store import (
    TABLE_FORMATS,
    AppendResult,
    MemoryStore,
    StoreInfo,
    _crash_after_commit,
    _crash_point,
    _now_iso,
    _validate_category,
)

DELTA_FORMAT_VERSION = "2.0"
DELTA_FORMAT_MAJOR = 2
SIDE_TABLES = ("rejects", "progress", "sources")  # commit order after memory: sources last
_SIDE_SCHEMAS = {"sources": SOURCE_SCHEMA, "rejects": REJECT_SCHEMA, "progress": PROGRESS_SCHEMA}
_APP_PREFIX = "robo-abc/memory/"


def _deltalake():
    try:
        import deltalake
        from deltalake import transaction
    except ImportError as exc:  # a hard dependency; this names it if an install lost it
        raise StoreError(f"the Delta Lake store needs the deltalake package ({exc}); pip install deltalake") from exc
    return deltalake, transaction


def table_path(root: Path, table: str) -> Path:
    return root / layout.MEMORY_DIR if table == "memory" else layout.table_dir(root, table)


def _is_conflict(exc: Exception) -> bool:
    text = str(exc)
    return "Concurrent" in text or "conflict" in text.lower() or "version already exists" in text.lower()


def parse_as_of(value: str | int | datetime | None) -> int | datetime | None:
    """``--as-of`` as given: a table version (an integer) or a timestamp (ISO 8601; UTC if no zone)."""
    if value is None or isinstance(value, (int, datetime)):
        if isinstance(value, datetime) and value.tzinfo is None:
            return value.replace(tzinfo=UTC)
        return value
    text = str(value).strip()
    if text.isdigit():
        return int(text)
    try:
        ts = datetime.fromisoformat(text.replace("Z", "+00:00"))
    except ValueError:
        raise StoreError(
            f"--as-of {value!r} is neither a version number nor an ISO timestamp (e.g. 2026-12-01T09:30:00Z)"
        ) from None
    return ts if ts.tzinfo else ts.replace(tzinfo=UTC)


class DeltaMemoryStore(MemoryStore):
    """A memory store whose tables are Delta Lake tables. Open with :meth:`MemoryStore.open`."""

    def __init__(self, root: Path, info: StoreInfo, readonly: bool, config, as_of=None):
        super().__init__(root, info, readonly, config)
        self.as_of = parse_as_of(as_of)
        if self.as_of is not None:
            self.readonly = True
        self._tables: dict[str, Any] = {}
        self._files: dict[tuple[str, int], list[tuple[str, str | None, int]]] = {}
        self._ids: dict[str, frozenset] = {}
        self._side_rows: dict[str, pa.Table] = {}
        self._sizes: dict[str, int] = {}
        self._paths: dict[tuple[str, str], Path] = {}  # data file -> bytes, from the log (no stat call, no HEAD request)
        self._synced = False  # False: read the logs on the next look
        self._open_tables()

    # ------------------------------------------------------------------ opening
    @classmethod
    def create_delta(cls, root: Path, *, encoder_id: str, embedding_dim: int, config) -> None:
        """Make the tables of an empty store (side tables first, so a time-travel to the memory table's
        first version finds them), then ``meta/info.json`` last: the store exists once that is there."""
        deltalake, _ = _deltalake()
        root.mkdir(parents=True, exist_ok=True)
        opts = delta_storage_options(root)
        now = _now_iso()
        for name in SIDE_TABLES:
            deltalake.DeltaTable.create(str(table_path(root, name)), schema=_SIDE_SCHEMAS[name], mode="ignore",
                                        name=name, storage_options=opts)
        deltalake.DeltaTable.create(
            str(table_path(root, "memory")), schema=memory_schema(int(embedding_dim)), mode="ignore",
            partition_by=["category"], name="memory",
            description=f"Robo-ABC affordance memory ({encoder_id}, {embedding_dim}-d embeddings)",
            configuration={"robo_abc.format_version": DELTA_FORMAT_VERSION, "robo_abc.encoder_id": encoder_id,
                           "robo_abc.embedding_dim": str(int(embedding_dim))},
            raise_if_key_not_exists=False, storage_options=opts,
        )
        info = StoreInfo(DELTA_FORMAT_VERSION, encoder_id, int(embedding_dim), now, now, __version__)
        doc = {**info.to_json(), "table_format": "delta"}
        doc.pop("categories")
        data = (json.dumps(doc, indent=2) + "\n").encode()
        if is_remote(root):
            (root / layout.META_DIR / "info.json").write_bytes(data)  # one PUT: atomic
        else:
            layout.write_bytes_atomic(root / layout.META_DIR / "info.json", data)

    def _open_tables(self) -> None:
        deltalake, _ = _deltalake()
        try:
            opts = delta_storage_options(self.root)
            mem = deltalake.DeltaTable(str(table_path(self.root, "memory")), storage_options=opts)
            if isinstance(self.as_of, int):
                if self.as_of > mem.version():
                    raise StoreError(f"store {self.root} has no version {self.as_of}: the latest is {mem.version()}")
                mem.load_as_version(self.as_of)
            elif isinstance(self.as_of, datetime):
                first = self._first_commit_time(mem)
                if first is not None and self.as_of < first:
                    raise StoreError(f"store {self.root} did not exist at {self.as_of.isoformat()}: its first "
                                     f"version is of {first.isoformat(timespec='seconds')}")
                mem.load_as_version(self.as_of)
            self._tables["memory"] = mem
            when = None
            if self.as_of is not None:
                when = self._commit_time(mem.version())
            for name in SIDE_TABLES:
                t = deltalake.DeltaTable(str(table_path(self.root, name)), storage_options=opts)
                if when is not None:
                    try:
                        t.load_as_version(when)
                    except Exception:  # noqa: BLE001 - created with the store: before it, the table is empty
                        t.load_as_version(0)
                self._tables[name] = t
        except StoreError:
            raise
        except Exception as exc:  # noqa: BLE001 - delta-rs raises several types; name the store and why
            first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
            if self.as_of is not None:
                raise StoreError(f"store {self.root} cannot be read as of {self.as_of}: {first}") from exc
            raise StoreError(f"Delta tables of store {self.root} cannot be read: {first}") from exc
        cfg = self._tables["memory"].metadata().configuration or {}
        version = str(cfg.get("robo_abc.format_version", DELTA_FORMAT_VERSION))
        if int(version.split(".")[0]) > DELTA_FORMAT_MAJOR:
            raise StoreError(f"store {self.root} memory table has format {version}; this robo-abc {__version__} "
                             f"reads {DELTA_FORMAT_MAJOR}.x only: upgrade robo-abc-memory")
        self._refresh_info()

    @staticmethod
    def _first_commit_time(mem) -> datetime | None:
        stamps = [int(h["timestamp"]) for h in mem.history() if "timestamp" in h]
        return datetime.fromtimestamp(min(stamps) / 1000, UTC) if stamps else None

    def _commit_time(self, version: int) -> datetime:
        for h in self._tables["memory"].history():
            if int(h.get("version", -1)) == version:
                return datetime.fromtimestamp(int(h["timestamp"]) / 1000 + 0.0005, UTC)
        return datetime.now(UTC)

    @property
    def version(self) -> int:
        """The memory table's version this store reads."""
        return int(self._tables["memory"].version())

    def versions(self) -> dict[str, int]:
        return {name: int(t.version()) for name, t in self._tables.items()}

    def __repr__(self) -> str:
        pinned = f", as_of={self.as_of!r}" if self.as_of is not None else ""
        return (f"MemoryStore({str(self.root)!r}, format=delta, version={self.version}, "
                f"encoder={self.info.encoder_id!r}{pinned})")

    # ------------------------------------------------------------------ snapshots
    def _update(self) -> bool:
        """Follow new commits (not when pinned by ``as_of``). True when the memory table moved."""
        if self.as_of is not None:
            return False
        before = self.version
        if self._synced:
            moved_tables = [t for name, t in self._tables.items()
                            if (table_path(self.root, name) / "_delta_log" / f"{int(t.version()) + 1:020d}.json")
                            .exists()]
            if not moved_tables:
                return False  # no table has a next version: four stat calls, no log read
        else:
            moved_tables = list(self._tables.values())
        for t in moved_tables:
            t.update_incremental()
        self._synced = True
        moved = self.version != before
        if moved:
            self._refresh_info()
        return moved

    def _actions(self, table: str) -> list[tuple[str, str | None, int]]:
        """(relative path, category partition value, records) of the table's files at its version."""
        t = self._tables[table]
        key = (table, int(t.version()))
        got = self._files.get(key)
        if got is None:
            acts = pa.table(t.get_add_actions(flatten=True))
            paths = acts.column("path").to_pylist()
            cats = (acts.column("partition.category").to_pylist() if "partition.category" in acts.column_names
                    else [None] * len(paths))
            counts = (acts.column("num_records").to_pylist() if "num_records" in acts.column_names
                      else [None] * len(paths))
            base = str(table_path(self.root, table)).rstrip("/")
            for p, size in zip(paths, acts.column("size_bytes").to_pylist()):
                self._sizes[base + "/" + p] = int(size)
            got = []
            for p, c, n in zip(paths, cats, counts):
                if n is None:
                    n = pq.read_metadata(str(table_path(self.root, table) / p)).num_rows
                got.append((p, c, int(n)))
            got.sort()
            self._files = {k: v for k, v in self._files.items() if k[0] != table}
            self._files[key] = got
        return got

    def _refresh_info(self) -> None:
        cats: dict[str, dict] = {}
        for _, c, n in self._actions("memory"):
            e = cats.setdefault(c, {"records": 0, "parts": 0})
            e["records"] += n
            e["parts"] += 1
        self.info = StoreInfo(self.info.format_version, self.info.encoder_id, self.info.embedding_dim,
                              self.info.created_at, self._updated_at(), self.info.software_version,
                              dict(sorted(cats.items())))

    def _updated_at(self) -> str:
        """When the version read was committed."""
        try:
            if self.as_of is not None:
                return self._commit_time(self.version).isoformat(timespec="seconds")
            h = next(iter(self._tables["memory"].history(1)))
            return datetime.fromtimestamp(int(h["timestamp"]) / 1000, UTC).isoformat(timespec="seconds")
        except (StopIteration, KeyError, ValueError, TypeError):
            return self.info.updated_at

    def refresh(self) -> None:
        self._synced = False
        self._update()
        self._con_key = None
        if self._index is not None:
            self._index.invalidate()

    def change_token(self):
        self._update()
        return ("delta", self.version)

    def committed_rows(self) -> int:
        self._update()
        return sum(n for _, _, n in self._actions("memory"))

    # ------------------------------------------------------------------ files
    def part_files(self, kind: str = "memory", category: str | None = None) -> list[Path]:
        self._update()
        acts = self._actions(kind)
        if kind == "memory" and category is not None:
            acts = [a for a in acts if a[1] == category]
        return [self._path(kind, p) for p, _, _ in acts]

    def _path(self, table: str, rel: str):
        """The Path of a table's file, made once (files keep their names; pathlib's join is slow)."""
        got = self._paths.get((table, rel))
        if got is None:
            got = table_path(self.root, table) / rel
            self._paths[(table, rel)] = got
        return got

    @property
    def table_format(self) -> str:
        return "delta"

    def part_size(self, path) -> int:
        got = self._sizes.get(str(path))
        return got if got is not None else super().part_size(path)

    def part_keys(self, parts) -> list[tuple[str, int, int]]:
        """Files of a Delta table never change under one name: the log's size identifies them."""
        return [(str(p), self.part_size(p), 0) for p in parts]

    def all_part_files(self) -> list[Path]:
        return [p for kind in ("memory", *SIDE_TABLES) for p in self.part_files(kind)]

    def after_quarantine(self) -> None:
        """Files moved aside are dropped from the tables by Delta's own REPAIR (FSCK), one commit per table."""
        for t in self._tables.values():
            t.repair(dry_run=False)
        self._footers.clear()
        self.refresh()

    def categories(self) -> list[str]:
        self._update()
        return sorted({c for _, c, n in self._actions("memory") if n})

    def count(self, category: str | None = None) -> int:
        self._update()
        return sum(n for _, c, n in self._actions("memory") if category is None or c == category)

    def connect(self):
        from abc_memory.store.sql import connect

        self._update()
        key = tuple(sorted(self.versions().items()))
        if self._con is None or self._con_key != key:
            if self._con is not None:
                self._con.close()
            self._con = connect(self)
            self._con_key = key
        return self._con

    # ------------------------------------------------------------------ writing
    class _Writer:
        """Writers of a Delta store take no lock; this only refuses read-only stores."""

        def __init__(self, store):
            self.store = store

        def __enter__(self):
            return self

        def __exit__(self, *exc):
            return False

    def _locked(self):
        if self.readonly:
            raise StoreError(f"store {self.root} was opened read-only"
                             + (f" (as of {self.as_of})" if self.as_of is not None else ""))
        return DeltaMemoryStore._Writer(self)

    def _category(self, name: str) -> str:
        """The category rule, except for a name the log already holds (made under an older, looser rule)."""
        cat = str(name).strip().lower()
        if cat and "/" not in cat and "\\" not in cat and not cat.startswith(".") and cat in self.info.categories:
            return cat
        return _validate_category(name)

    def _ids_of(self, rel: str) -> frozenset:
        got = self._ids.get(rel)
        if got is None:
            path = table_path(self.root, "memory") / rel
            self._footer(path)
            got = frozenset(pq.read_table(str(path), columns=["id"]).column("id").to_pylist())
            self._ids[rel] = got
        return got

    def _existing_ids(self, category: str) -> set[str]:
        ids: set[str] = set()
        rels = [rel for rel, c, _ in self._actions("memory") if c == category]
        missing = [r for r in rels if r not in self._ids]
        if len(missing) > 1:  # one read per file, latency-bound on object storage: side by side
            from concurrent.futures import ThreadPoolExecutor

            with ThreadPoolExecutor(min(16, len(missing))) as pool:
                list(pool.map(self._ids_of, missing))
        for rel in rels:
            ids.update(self._ids_of(rel))
        return ids

    def _write_file(self, table: pa.Table, base: Path, rel: str, partition: dict | None, data_change: bool = True):
        _, tx = _deltalake()
        path = base / rel
        kw = dict(compression=self.config.compression, row_group_size=self.config.row_group_rows)
        if is_remote(path):
            with path.open_output() as f:  # one PUT: the object appears whole or not at all
                pq.write_table(table, f, **kw)
                size = f.tell()
        else:
            path.parent.mkdir(parents=True, exist_ok=True)
            with open(path, "wb") as f:
                pq.write_table(table, f, **kw)
                f.flush()
                os.fsync(f.fileno())
                size = f.tell()
        stats = {"numRecords": table.num_rows}
        if "id" in table.column_names and partition:  # a memory file: its ids are known without reading it
            self._ids[rel] = frozenset(table.column("id").to_pylist())
        return tx.AddAction(rel, int(size), partition or {}, int(time.time() * 1000), data_change,
                            json.dumps(stats)), path

    def _write_files(self, base, jobs) -> tuple[list, list]:
        """Write a commit's files side by side (object storage: one PUT each, latency-bound)."""
        if len(jobs) < 2:
            got = [self._write_file(t, base, rel, part) for t, rel, part in jobs]
        else:
            from concurrent.futures import ThreadPoolExecutor

            with ThreadPoolExecutor(min(8, len(jobs))) as pool:
                got = list(pool.map(lambda j: self._write_file(j[0], base, j[1], j[2]), jobs))
        return [a for a, _ in got], [p for _, p in got]

    def _commit_actions(self, name: str, actions: list, *, txns=(), metadata: dict | None = None) -> None:
        _, tx = _deltalake()
        t = self._tables[name]
        props = tx.CommitProperties(custom_metadata=metadata or None, app_transactions=list(txns) or None)
        t.create_write_transaction(actions, mode="append", schema=t.schema(),
                                   partition_by=["category"] if name == "memory" else None,
                                   commit_properties=props)
        # the handle now reads the version just written; a later commit by another writer shows up in the
        # next-version look of _update (and a conflicting one fails the next commit, which then re-reads)

    def _commit_memory(self, by_cat: dict[str, list[dict]], result: AppendResult, metadata: dict) -> None:
        _, tx = _deltalake()
        base = table_path(self.root, "memory")
        for attempt in range(self.config.commit_retries):
            if attempt:
                self._synced = False  # a conflict: read everything committed since
            self._update()
            mem = self._tables["memory"]
            jobs, txns = [], []
            added = skipped = 0
            for cat, rows in sorted(by_cat.items()):
                seen = self._existing_ids(cat)
                fresh = []
                for r in rows:
                    if r["id"] in seen:
                        skipped += 1
                        continue
                    seen.add(r["id"])
                    fresh.append({**r, "category": cat})
                if not fresh:
                    continue
                table = self._records_table(fresh)
                for chunk in self._chunks(table):
                    jobs.append((chunk, f"category={cat}/{self._part_name()}", {"category": cat}))
                app = _APP_PREFIX + cat
                txns.append(tx.Transaction(app, int(mem.transaction_version(app) or 0) + 1))
                added += len(fresh)
            actions, written = self._write_files(base, jobs)
            _crash_point("after_files")
            if not actions:
                result.added, result.skipped = 0, skipped
                return
            try:
                self._commit_actions("memory", actions, txns=txns,
                                     metadata={**metadata, "robo_abc.records": added,
                                               "robo_abc.categories": sorted(c for c in by_cat)})
            except Exception as exc:  # noqa: BLE001 - a conflict with another writer of the same category
                for p in written:
                    p.unlink(missing_ok=True)
                if _is_conflict(exc) and attempt < self.config.commit_retries - 1:
                    time.sleep(0.02 * (attempt + 1))
                    continue
                raise StoreError(f"commit to store {self.root} failed: {str(exc).splitlines()[0]}") from exc
            result.added, result.skipped = added, skipped
            result.files = [str(p.relative_to(self.root)) for p in written]
            return
        raise StoreError(f"commit to store {self.root} kept conflicting with other writers")

    def _side_existing(self, name: str) -> pa.Table:
        """The side table's rows as committed now (each immutable file read once)."""
        tables = []
        for p in self.part_files(name):
            t = self._side_rows.get(str(p))
            if t is None:
                t = pq.read_table(str(p))
                self._side_rows[str(p)] = t
            tables.append(t)
        return pa.concat_tables(tables, promote_options="permissive") if tables else _SIDE_SCHEMAS[name].empty_table()

    @staticmethod
    def _row_key(row: dict) -> tuple:
        return tuple(sorted((k, repr(v)) for k, v in row.items() if k != "created_at"))

    def _commit_side(self, name: str, table: pa.Table, metadata: dict) -> int:
        """Append side rows not already there (by content, created_at aside): what a rerun completes."""
        import pyarrow.compute as pc

        existing = self._side_existing(name)
        uris = sorted(set(table.column("source_uri").to_pylist()))
        old = existing.filter(pc.is_in(existing.column("source_uri"), value_set=pa.array(uris, pa.string())))
        old = old.to_pylist()
        have = Counter(self._row_key(r) for r in old)
        keep = []
        for i, r in enumerate(table.to_pylist()):
            k = self._row_key(r)
            if have[k] > 0:
                have[k] -= 1
                continue
            keep.append(i)
        if not keep:
            return 0
        table = table.take(pa.array(keep))
        act, path = self._write_file(table, table_path(self.root, name), self._part_name(), None)
        self._commit_actions(name, [act], metadata=metadata)
        self._side_rows[str(path)] = table
        return table.num_rows

    def append(self, records: list[dict] = (), *, rejects: list[dict] = (), sources: list[dict] = (),
               progress: list[dict] = ()) -> AppendResult:
        """Append records and side rows: memory first, sources last; known ids and rows are skipped."""
        records = list(records)
        by_cat: dict[str, list[dict]] = {}
        names: dict[str, str] = {}
        for r in records:
            raw = str(r.get("category", ""))
            if raw not in names:
                names[raw] = self._category(raw)
            by_cat.setdefault(names[raw], []).append(r)
        side = {
            "rejects": self._side_table(list(rejects), REJECT_SCHEMA, "reject") if rejects else None,
            "progress": self._side_table(list(progress), PROGRESS_SCHEMA, "progress") if progress else None,
            "sources": self._side_table(list(sources), SOURCE_SCHEMA, "source") if sources else None,
        }
        result = AppendResult()
        with self._locked():
            uris = sorted({str(r.get("source_uri")) for r in [*records, *sources]} - {"None"})
            metadata = {"robo_abc.operation": "append", "robo_abc.sources": uris[:50],
                        "robo_abc.software_version": __version__}
            if by_cat:
                self._commit_memory(by_cat, result, metadata)
                _crash_point("after_memory_commit")
            for name in SIDE_TABLES:
                t = side[name]
                if t is not None and t.num_rows:
                    n = self._commit_side(name, t, metadata)
                    if name == "rejects":
                        result.rejects = n
                    elif name == "sources":
                        result.sources = n
                    _crash_point(f"after_{name}_commit")
            self._update()
        if result.added:
            self._maintain_index()
        _crash_after_commit()
        return result

    def compact(self, category: str) -> dict:
        """Merge one category's small files in one Delta commit (adds and removes, no data change). The old
        files stay for time travel until :meth:`vacuum`."""
        _, tx = _deltalake()
        category = _validate_category(category, self.root)
        with self._locked():
            for attempt in range(self.config.commit_retries):
                self._synced = False
                self._update()
                mem = self._tables["memory"]
                base = table_path(self.root, "memory")
                small = [(rel, n) for rel, c, n in self._actions("memory")
                         if c == category and self.part_size(base / rel) < self.config.compact_below_bytes]
                if len(small) < 2:
                    return {"category": category, "merged": 0, "written": []}
                table = pa.concat_tables([pq.read_table(str(base / rel), schema=self._schema) for rel, _ in small])
                actions, written = [], []
                for chunk in self._chunks(table):
                    act, path = self._write_file(chunk, base, f"category={category}/{self._part_name()}",
                                                 {"category": category}, data_change=False)
                    actions.append(act)
                    written.append(path)
                now = int(time.time() * 1000)
                for rel, _ in small:
                    actions.append(tx.RemoveAction(rel, False, now, self.part_size(base / rel),
                                                   {"category": category}))
                app = _APP_PREFIX + category
                try:
                    self._commit_actions("memory", actions, txns=[tx.Transaction(
                        app, int(mem.transaction_version(app) or 0) + 1)],
                        metadata={"robo_abc.operation": "compact", "robo_abc.categories": [category],
                                  "robo_abc.records": 0, "robo_abc.files_merged": len(small)})
                except Exception as exc:  # noqa: BLE001 - a writer of this category committed meanwhile
                    for p in written:
                        p.unlink(missing_ok=True)
                    if _is_conflict(exc) and attempt < self.config.commit_retries - 1:
                        continue
                    raise StoreError(f"compaction of {category} in {self.root} failed: {exc}") from exc
                break
            self._update()
        self._maintain_index()
        return {"category": category, "merged": len(small),
                "written": [str(p.relative_to(self.root)) for p in written], "records": table.num_rows}

    def compact_table(self, name: str) -> dict:
        """Merge a side table's small files (one per commit: one per video) in one Delta commit, as
        :meth:`compact` does for a category."""
        _, tx = _deltalake()
        if name not in SIDE_TABLES:
            raise StoreError(f"no side table {name!r}: one of {', '.join(SIDE_TABLES)} (categories: compact())")
        schema = _SIDE_SCHEMAS[name]
        with self._locked():
            for attempt in range(self.config.commit_retries):
                self._synced = False
                self._update()
                t = self._tables[name]
                base = table_path(self.root, name)
                small = [rel for rel, _, _ in self._actions(name)
                         if self.part_size(base / rel) < self.config.compact_below_bytes]
                if len(small) < 2:
                    return {"table": name, "merged": 0, "written": []}
                parts = [pq.read_table(str(base / rel)) for rel in small]
                table = pa.concat_tables(parts, promote_options="permissive")
                for f in schema:  # rows of an older minor format lack a nullable column: it is null
                    if f.name not in table.column_names:
                        table = table.append_column(f, pa.nulls(table.num_rows, f.type))
                table = table.select(schema.names).cast(schema)
                act, path = self._write_file(table, base, self._part_name(), None, data_change=False)
                now = int(time.time() * 1000)
                actions = [act, *[tx.RemoveAction(rel, False, now, self.part_size(base / rel)) for rel in small]]
                app = "robo-abc/table/" + name
                try:
                    self._commit_actions(name, actions, txns=[tx.Transaction(
                        app, int(t.transaction_version(app) or 0) + 1)],
                        metadata={"robo_abc.operation": "compact", "robo_abc.files_merged": len(small)})
                except Exception as exc:  # noqa: BLE001 - another compaction of this table won
                    path.unlink(missing_ok=True)
                    if _is_conflict(exc) and attempt < self.config.commit_retries - 1:
                        continue
                    raise StoreError(f"compaction of table {name} in {self.root} failed: {exc}") from exc
                break
            self._update()
        return {"table": name, "merged": len(small), "written": [str(path.relative_to(self.root))],
                "rows": table.num_rows}

    def vacuum(self, retention_hours: float | None = None, dry_run: bool = False) -> dict[str, list[str]]:
        """Delete files no version within the retention references (compacted-away parts, files of killed
        writers): Delta's VACUUM on every table. Time travel before the retention ends with it."""
        hours = self.config.vacuum_retention_hours if retention_hours is None else retention_hours
        with self._locked():
            out = {}
            for name, t in self._tables.items():
                out[name] = list(t.vacuum(retention_hours=int(hours), dry_run=dry_run,
                                          enforce_retention_duration=False))
            self.refresh()
        return out

    # ------------------------------------------------------------------ versions
    def history(self, limit: int | None = None) -> list[dict]:
        """The memory table's commits, newest first: version, time, operation and what each added."""
        out = []
        for h in self._tables["memory"].history(limit):
            op = h.get("robo_abc.operation") or str(h.get("operation", "")).lower()
            out.append({
                "version": int(h.get("version", -1)),
                "timestamp": datetime.fromtimestamp(int(h["timestamp"]) / 1000, UTC).isoformat(timespec="seconds"),
                "operation": op,
                "records": int(h.get("robo_abc.records", 0) or 0),
                "categories": list(h.get("robo_abc.categories") or []),
                "sources": list(h.get("robo_abc.sources") or []),
                "software_version": h.get("robo_abc.software_version", h.get("clientVersion", "")),
            })
        return out

    def stats(self) -> dict[str, Any]:
        s = super().stats()
        s["table_format"] = "delta"
        s["version"] = self.version
        s["as_of"] = None if self.as_of is None else str(self.as_of)
        return s


TABLE_FORMATS[DELTA_FORMAT_MAJOR] = DeltaMemoryStore
