"""``robo-abc migrate``: turn a journalled store (format 1.x) into Delta Lake tables (format 2.x) in place.

No data file is copied or rewritten: format 1.x already keeps one immutable Parquet file per
part under ``memory/category=<name>/`` and ``tables/<name>/``, which is where a Delta table
partitioned by category keeps them. Migration writes the four tables' logs, each adding the
files that are committed now (pending journals are rolled forward first, under the old
writers' lock), then rewrites ``meta/info.json`` with format 2.0: that rename is the switch.
A migration killed before it leaves a 1.x store (its half-written logs are ignored by 1.x
code and rewritten by the next ``migrate``); after it, 1.x writers refuse the store.
"""

from __future__ import annotations

import json
import shutil
import time

import pyarrow.parquet as pq

from abc_memory import __version__
from abc_memory.errors import StoreError
from abc_memory.store import layout
from abc_memory.store.delta_store import (
    DELTA_FORMAT_VERSION,
    SIDE_TABLES,
    _deltalake,
    table_path,
)
from abc_memory.store.schema import PROGRESS_SCHEMA, REJECT_SCHEMA, SOURCE_SCHEMA, memory_schema
from abc_memory.store.store import MemoryStore, _crash_point, _now_iso

_SCHEMAS = {"sources": SOURCE_SCHEMA, "rejects": REJECT_SCHEMA, "progress": PROGRESS_SCHEMA}


def migrate_to_delta(root) -> dict:
    """Convert the store at ``root`` to format 2.x; returns what was taken over. A 2.x store is left alone."""
    deltalake, tx = _deltalake()
    store = MemoryStore.open(root, readonly=False)
    if store.table_format == "delta":
        return {"root": str(store.root), "migrated": False, "format_version": store.info.format_version,
                "version": store.version}
    root = store.root
    out = {"root": str(root), "migrated": True, "from_format": store.info.format_version,
           "format_version": DELTA_FORMAT_VERSION, "files": {}, "records": 0}
    with store._locked():  # no 1.x writer commits while the logs are written; recovery ran on taking it
        for name in ("memory", *SIDE_TABLES):
            log = table_path(root, name) / "_delta_log"
            if log.exists():  # left by a migration killed before its switch: never visible, start again
                shutil.rmtree(log)
        now = int(time.time() * 1000)
        for name in (*SIDE_TABLES, "memory"):  # side tables first (time travel to memory's version 0)
            base = table_path(root, name)
            parts = store.part_files(name)
            actions = []
            for p in parts:
                meta = pq.read_metadata(p)
                part = {"category": p.parent.name.split("=", 1)[1]} if name == "memory" else {}
                actions.append(tx.AddAction(str(p.relative_to(base)), p.stat().st_size, part, now, True,
                                            json.dumps({"numRecords": meta.num_rows})))
                if name == "memory":
                    out["records"] += meta.num_rows
            schema = memory_schema(store.info.embedding_dim) if name == "memory" else _SCHEMAS[name]
            kwargs = {}
            if name == "memory":
                kwargs = dict(partition_by=["category"],
                              configuration={"robo_abc.format_version": DELTA_FORMAT_VERSION,
                                             "robo_abc.encoder_id": store.info.encoder_id,
                                             "robo_abc.embedding_dim": str(store.info.embedding_dim),
                                             "robo_abc.migrated_from": store.info.format_version},
                              description=f"Robo-ABC affordance memory ({store.info.encoder_id}, "
                                          f"{store.info.embedding_dim}-d embeddings)")
            base.mkdir(parents=True, exist_ok=True)
            deltalake.DeltaTable.create(str(base), schema=schema, mode="error", name=name,
                                        raise_if_key_not_exists=False, **kwargs)
            if actions:
                dt = deltalake.DeltaTable(str(base))
                meta = {"robo_abc.operation": "migrate", "robo_abc.records": out["records"] if name == "memory" else 0,
                        "robo_abc.categories": store.categories() if name == "memory" else [],
                        "robo_abc.software_version": __version__}
                dt.create_write_transaction(actions, mode="append", schema=dt.schema(),
                                            partition_by=["category"] if name == "memory" else None,
                                            commit_properties=tx.CommitProperties(custom_metadata=meta))
            out["files"][name] = len(actions)
            _crash_point(f"migrate_after_{name}")
        info = {"format_version": DELTA_FORMAT_VERSION, "software_version": __version__,
                "encoder_id": store.info.encoder_id, "embedding_dim": store.info.embedding_dim,
                "created_at": store.info.created_at, "updated_at": _now_iso(), "table_format": "delta",
                "migrated_from": store.info.format_version}
        layout.write_bytes_atomic(root / layout.META_DIR / "info.json", (json.dumps(info, indent=2) + "\n").encode())
    migrated = MemoryStore.open(root)
    if migrated.count() != out["records"]:
        raise StoreError(f"migration of {root} reads {migrated.count()} records, expected {out['records']}")
    out["version"] = migrated.version
    return out
