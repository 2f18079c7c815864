"""Top-k retrieval over the store: DuckDB filters, numpy scores.

The committed embeddings are loaded once into a contiguous float32 matrix (with
DuckDB, casting the variable lists it returns back to ``FLOAT[D]``), next to an
Arrow table of the light record columns. A filter (one category, excluded
sources) is evaluated by DuckDB over that Arrow table and its row set memoised,
so the per-query cost is one matrix-vector product and a partial sort: the same
work as numpy brute force on an in-memory array (see benchmarks/retrieval.py).
The index notices new commits by the store's change token (``meta/info.json``, which
every journalled commit rewrites last; the Delta tables' versions). Part files are immutable, so a commit that only adds parts
is read incrementally: the new parts' rows are appended to the matrix and the
metadata, and nothing already loaded is read again. A part that vanished or
changed (compaction) makes the next search reload everything.

Above ``StoreConfig.ann_min_rows`` committed records the index switches to the
approximate, persisted segments of :mod:`abc_memory.store.ann` (no matrix is
loaded; a writer keeps them up to date on every commit). At or below it nothing
changes: exact brute force is as fast there.
"""

from __future__ import annotations

import os
from collections import OrderedDict

import duckdb
import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from abc_memory.errors import StoreError
from abc_memory.store.ann import AnnIndex, topk_rows
from abc_memory.store.hits import Hit
from abc_memory.store.location import is_remote
from abc_memory.store.sql import sql_list

_INTERNAL = ("_file", "_row", "_ord")


class VectorIndex:
    """In-memory embedding matrix + record metadata of a store, refreshed on new commits."""

    def __init__(self, store, filter_cache_size: int = 64):
        self.store = store
        self._stat_key = None
        self._parts_key = None
        self.matrix = np.zeros((0, store.info.embedding_dim), dtype=np.float32)
        self.meta: pa.Table | None = None
        self._con = None
        self._filters: OrderedDict = OrderedDict()
        self._filter_cache_size = filter_cache_size
        self._id_to_ord: dict[str, int] | None = None
        self._buf: np.ndarray | None = None  # the matrix's storage, with room to grow (appends are amortised)
        self.loads = 0  # full reads of every part (the first open, or after a compaction)
        self.appends = 0  # incremental reads of new parts only
        self.ann: AnnIndex | None = None  # the approximate index, above config.ann_min_rows

    def invalidate(self) -> None:
        self._stat_key = None

    def _committed_rows(self) -> int:
        return self.store.committed_rows()

    def _want_ann(self) -> bool:
        cfg = self.store.config
        if cfg.ann_index == "exact":
            return False
        if cfg.ann_index not in ("auto", "ivf"):
            raise StoreError(f"StoreConfig.ann_index must be 'auto', 'ivf' or 'exact', not {cfg.ann_index!r}")
        return self._committed_rows() > cfg.ann_min_rows

    def _persists(self) -> bool:
        mode = self.store.config.ann_persist
        if mode == "writers":
            return not self.store.readonly
        if mode == "always":
            return is_remote(self.store.root) or os.access(self.store.root, os.W_OK)
        return False

    def _index_dir(self):
        """Where the segments live: beside a local store; for an ``s3://`` store, in a local cache folder
        named after its URI (``$ROBO_ABC_INDEX_CACHE``, default ``~/.cache/robo-abc/index/``), since the
        segments are memory-mapped files."""
        if not is_remote(self.store.root):
            return None
        import hashlib
        from pathlib import Path

        base = os.environ.get("ROBO_ABC_INDEX_CACHE") or str(Path.home() / ".cache" / "robo-abc" / "index")
        return Path(base) / hashlib.sha256(str(self.store.root).encode()).hexdigest()[:16]

    def maintain(self, recheck: bool = False) -> None:
        """After a commit (writers): bring the persisted approximate index up to date, reading only the new
        parts. Below the threshold nothing happens (and no matrix is loaded). ``recheck``: look at the
        index folder again even if no commit happened (it may have been deleted or damaged)."""
        if self._want_ann():
            if recheck:
                self._stat_key = self._parts_key = None
            self._ensure()

    def _ensure(self) -> None:
        key = self.store.change_token()
        if key is not None and key == self._stat_key:
            return
        for attempt in range(3):  # a concurrent commit may rename a file we just listed
            try:
                parts = self.store.part_files("memory")
                pkey = tuple(self.store.part_keys(parts))
                if pkey != self._parts_key and self._want_ann():
                    self._drop_exact()
                    if self.ann is None:
                        self.ann = AnnIndex(self.store.root, self.store.info.embedding_dim,
                                            self.store.info.encoder_id, self.store.config, self._read,
                                            persist=self._persists(), rows_hint=self.store.committed_rows,
                                            index_dir=self._index_dir())
                    self.ann.sync([(p, k[1]) for p, k in zip(parts, pkey)])
                    self._parts_key = pkey
                elif pkey != self._parts_key:
                    self.ann = None
                    old = set(self._parts_key or ())
                    if self._parts_key is not None and self.meta is not None and old <= set(pkey):
                        self._append([p for p, k in zip(parts, pkey) if k not in old])
                    else:
                        self._load(parts)
                    self._parts_key = pkey
                break
            except (FileNotFoundError, duckdb.IOException):
                if attempt == 2:
                    raise
        self._stat_key = key

    def _read(self, parts) -> tuple[np.ndarray, pa.Table]:
        """The embeddings and light columns of ``parts`` (checked first: a corrupt file is named)."""
        dim = self.store.info.embedding_dim
        for p in parts:
            self.store._footer(p)  # a corrupt file is named, not a DuckDB stack trace
        if parts and is_remote(parts[0]):
            return self._read_remote(parts)
        if self._con is None:
            self._con = duckdb.connect()
        t = self._con.sql(
            f"SELECT * EXCLUDE (crop, embedding), embedding::FLOAT[{dim}] AS embedding, "
            f"filename AS _file, file_row_number AS _row "
            f"FROM read_parquet({sql_list(parts)}, filename = true, file_row_number = true)"
        ).to_arrow_table()
        emb = t.column("embedding").combine_chunks()
        flat = emb.values.to_numpy(zero_copy_only=False)
        mat = np.ascontiguousarray(flat.reshape(-1, dim), dtype=np.float32)
        return mat, t.drop_columns(["embedding"])

    def _read_remote(self, parts) -> tuple[np.ndarray, pa.Table]:
        """What :meth:`_read` gives, for parts in object storage (pyarrow reads them; no DuckDB extension)."""
        dim = self.store.info.embedding_dim
        schema = self.store._schema
        light = [f.name for f in schema if f.name not in ("crop", "embedding")]
        mats, metas = [], []
        for p in parts:
            t = pq.read_table(str(p), columns=[*light, "embedding"])
            emb = t.column("embedding").combine_chunks()
            mats.append(np.asarray(emb.flatten().to_numpy(zero_copy_only=False), np.float32).reshape(-1, dim))
            n = t.num_rows
            t = t.drop_columns(["embedding"]).cast(pa.schema([schema.field(c) for c in light]))
            metas.append(t.append_column("_file", pa.array([str(p)] * n, pa.string()))
                         .append_column("_row", pa.array(np.arange(n, dtype=np.int64))))
        return np.ascontiguousarray(np.concatenate(mats)), pa.concat_tables(metas)

    def _drop_exact(self) -> None:
        self.matrix = np.zeros((0, self.store.info.embedding_dim), dtype=np.float32)
        self.meta = None
        self._buf = None
        self._filters.clear()
        self._id_to_ord = None

    def _load(self, parts) -> None:
        dim = self.store.info.embedding_dim
        self._filters.clear()
        self._id_to_ord = None
        if self._con is not None:
            self._con.close()
        self._con = duckdb.connect()
        self.loads += 1
        self._buf = None
        if not parts:
            self.matrix = np.zeros((0, dim), dtype=np.float32)
            self.meta = pa.table({"id": pa.array([], pa.string()), "category": pa.array([], pa.string()),
                                  "source_uri": pa.array([], pa.string()), "_ord": pa.array([], pa.int64())})
        else:
            self.matrix, t = self._read(parts)
            t = t.combine_chunks()  # take() on one chunk is ~10x faster than on DuckDB's many batches
            self.meta = t.append_column("_ord", pa.array(np.arange(t.num_rows, dtype=np.int64)))
        self._con.register("idx", self.meta)

    def _append(self, parts) -> None:
        """Add the rows of new, immutable parts; what is loaded is not read again."""
        self.appends += 1
        if not parts:
            return
        mat, t = self._read(parts)
        n0, n1 = self.matrix.shape[0], self.matrix.shape[0] + mat.shape[0]
        if self._buf is None or self._buf.shape[0] < n1:
            buf = np.empty((max(n1, 2 * n0, 1024), mat.shape[1]), dtype=np.float32)
            buf[:n0] = self.matrix
            self._buf = buf
        self._buf[n0:n1] = mat
        self.matrix = self._buf[:n1]  # a contiguous view of the first rows
        light = self.meta.drop_columns(["_ord"])
        if light.num_rows == 0:  # the empty placeholder has fewer columns than a real part
            t = t.combine_chunks()
        else:
            t = pa.concat_tables([light, t.cast(light.schema)])
            if t.column(0).num_chunks > 16:  # take() is fastest on few chunks
                t = t.combine_chunks()
        self.meta = t.append_column("_ord", pa.array(np.arange(t.num_rows, dtype=np.int64)))
        self._filters.clear()
        self._id_to_ord = None
        self._con.unregister("idx")
        self._con.register("idx", self.meta)

    def _rows(self, category: str | None, exclude: tuple) -> np.ndarray | None:
        if category is None and not exclude:
            return None
        key = (category, exclude)
        rows = self._filters.get(key)
        if rows is None:
            q = "SELECT _ord FROM idx WHERE (CAST(? AS VARCHAR) IS NULL OR category = ?) "
            params: list = [category, category]
            if exclude:
                q += "AND NOT list_contains(?, source_uri) "
                params.append(list(exclude))
            q += "ORDER BY _ord"
            got = self._con.execute(q, params).fetchnumpy()["_ord"]
            ords = np.asarray(got, dtype=np.int64)
            rows = (ords, np.ascontiguousarray(self.matrix[ords]))
            self._filters[key] = rows
            if len(self._filters) > self._filter_cache_size:
                self._filters.popitem(last=False)
        else:
            self._filters.move_to_end(key)
        return rows

    def search(self, q: np.ndarray, k: int, category: str | None, exclude: tuple):
        self._ensure()
        if category is not None:
            category = str(category).strip().lower()
        norms = np.linalg.norm(q, axis=1, keepdims=True)
        q = q / np.maximum(norms, 1e-12)
        if self.ann is not None:
            return self.ann.search(q, k, category, exclude)
        filt = self._rows(category, exclude)
        if filt is None:
            ords, mat = None, self.matrix
        else:
            ords, mat = filt
        if mat.shape[0] == 0:
            return [[] for _ in range(q.shape[0])]
        scores = q @ mat.T
        top = topk_rows(scores, k)
        out = []
        for qi in range(q.shape[0]):
            sel = top[qi]
            glob = sel if ords is None else ords[sel]
            recs = self.meta.take(pa.array(glob)).drop_columns(list(_INTERNAL)).to_pylist()
            out.append(
                [Hit(id=r["id"], score=float(scores[qi, j]), category=r["category"], record=r)
                 for j, r in zip(sel, recs)]
            )
        return out

    def crop_bytes(self, record_id: str) -> bytes:
        self._ensure()
        if self.ann is not None:
            got = self.ann.locate(record_id)
            if got is None:
                raise StoreError(f"no record with id {record_id} in store {self.store.root}")
            return self._crop_at(str(got[0]), got[1], record_id)
        if self._id_to_ord is None:
            self._id_to_ord = {rid: i for i, rid in enumerate(self.meta.column("id").to_pylist())}
        i = self._id_to_ord.get(record_id)
        if i is None:
            raise StoreError(f"no record with id {record_id} in store {self.store.root}")
        path = self.meta.column("_file")[i].as_py()
        row = int(self.meta.column("_row")[i].as_py())
        return self._crop_at(path, row, record_id)

    @staticmethod
    def _crop_at(path: str, row: int, record_id: str) -> bytes:
        pf = pq.ParquetFile(path)
        start = 0
        for rg in range(pf.metadata.num_row_groups):
            n = pf.metadata.row_group(rg).num_rows
            if row < start + n:
                t = pf.read_row_group(rg, columns=["crop"])
                return t.column("crop")[row - start].as_py()
            start += n
        raise StoreError(f"record {record_id} not found in {path}")
