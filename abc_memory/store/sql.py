"""DuckDB over the store: the views of ``views.sql`` (shipped in this package; ``warehouse/views.sql``
is the user-facing copy, kept equal by a test) bound to the committed part files."""

from __future__ import annotations

from importlib import resources

import duckdb
import pyarrow as pa

from abc_memory.errors import UserError
from abc_memory.store.location import is_remote
from abc_memory.store.schema import PROGRESS_SCHEMA, REJECT_SCHEMA, SOURCE_SCHEMA, memory_schema

VIEWS_SQL = resources.files("abc_memory.store") / "views.sql"


def sql_list(paths) -> str:
    """A DuckDB list literal of file paths, quoted."""
    return "[" + ", ".join("'" + str(p).replace("'", "''") + "'" for p in paths) + "]"


def _remote_source(con, name: str, parts, schema: pa.Schema) -> str:
    """Parts in object storage: a pyarrow dataset DuckDB scans (projection and filters pushed down), since
    DuckDB's own S3 reader is an extension it would download. Columns a part lacks read as NULL."""
    import pyarrow.dataset as ds

    fs = parts[0].fs
    dataset = ds.dataset([p.fs_path for p in parts], schema=schema, format="parquet", filesystem=fs)
    con.register(f"_parts_{name}", dataset)
    return f"_parts_{name}"


def _source(con, name: str, parts, schema: pa.Schema, all_columns: bool = False) -> str:
    """A relation over ``parts``. ``all_columns``: every column of ``schema`` is there, null in parts
    written before it existed (a table that gained a column in a minor format version)."""
    con.register(f"_empty_{name}", schema.empty_table())
    if not parts:
        return f"_empty_{name}"
    if is_remote(parts[0]):
        return _remote_source(con, name, parts, schema)
    scan = f"read_parquet({sql_list(parts)}, union_by_name = true)"
    if all_columns:
        return f"(SELECT * FROM {scan} UNION ALL BY NAME SELECT * FROM _empty_{name})"
    return scan


def connect(store) -> duckdb.DuckDBPyConnection:
    con = duckdb.connect()
    parts = store.part_files("memory")
    if parts and is_remote(parts[0]):  # one round trip per footer: side by side
        from concurrent.futures import ThreadPoolExecutor

        with ThreadPoolExecutor(16) as pool:
            list(pool.map(store._footer, parts))
    for p in parts:
        store._footer(p)  # name a corrupt file before DuckDB trips over it
    sql = VIEWS_SQL.read_text()
    sql = sql.replace("{memory_source}", _source(con, "memory", store.part_files("memory"),
                                                 memory_schema(store.info.embedding_dim)))
    sql = sql.replace("{sources_source}", _source(con, "sources", store.part_files("sources"), SOURCE_SCHEMA, True))
    sql = sql.replace("{rejects_source}", _source(con, "rejects", store.part_files("rejects"), REJECT_SCHEMA, True))
    sql = sql.replace("{progress_source}", _source(con, "progress", store.part_files("progress"), PROGRESS_SCHEMA, True))
    sql = sql.replace("{embedding_dim}", str(store.info.embedding_dim))
    con.execute(sql)
    return con


def run_sql(con, query: str, params: list | None = None) -> pa.Table:
    try:
        rel = con.sql(query, params=params) if params is not None else con.sql(query)
        if rel is None:  # a statement without a result (SET, CREATE, ...)
            return pa.table({})
        return rel.to_arrow_table()
    except duckdb.IOException as exc:
        msg = str(exc).strip().splitlines()[0]
        if "No files found" in msg or "No such file" in msg:
            raise MissingPartError(f"SQL error: {msg}") from exc
        raise UserError(f"SQL error: {msg}") from exc
    except duckdb.Error as exc:
        msg = str(exc).strip().splitlines()[0]
        raise UserError(f"SQL error: {msg}") from exc


class MissingPartError(UserError):
    """A part file the views were bound to is gone: a concurrent commit renamed it."""
