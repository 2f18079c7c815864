"""Integrity check of a store: every committed part file read in full, bad ones listed or moved aside."""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import pyarrow.parquet as pq

from abc_memory.store import layout
from abc_memory.store.location import is_remote
from abc_memory.store.schema import PROGRESS_SCHEMA, REJECT_SCHEMA, SOURCE_SCHEMA, memory_schema


@dataclass
class BadFile:
    path: str
    reason: str


def _expected_schema(store, path: Path):
    if path.parent.parent == store.root / layout.MEMORY_DIR:
        return memory_schema(store.info.embedding_dim)
    return {"sources": SOURCE_SCHEMA, "progress": PROGRESS_SCHEMA}.get(path.parent.name, REJECT_SCHEMA)


def check_store(store) -> tuple[list[Path], list[BadFile]]:
    """(good files, bad files). A file is bad if it cannot be read whole or has a foreign schema."""
    good, bad = [], []
    for path in store.all_part_files():
        rel = str(path.relative_to(store.root))
        try:
            table = pq.read_table(str(path))
        except Exception as exc:  # noqa: BLE001 - the reason is reported, the file named
            bad.append(BadFile(rel, f"unreadable: {str(exc).splitlines()[0]}"))
            continue
        expected = _expected_schema(store, path)
        names = set(table.schema.names)
        in_folder = "category=" in path.parent.name
        # a Delta engine's own writer leaves the partition column to the path (and the log)
        missing = [f.name for f in expected if f.name not in names and not f.nullable
                   and not (in_folder and f.name == "category")]
        if missing:
            bad.append(BadFile(rel, f"missing columns {missing}"))
            continue
        if in_folder and "category" in names:
            cat = path.parent.name.split("=", 1)[1]
            cats = set(table.column("category").to_pylist())
            if cats - {cat}:
                bad.append(BadFile(rel, f"holds categories {sorted(cats)} in folder category={cat}"))
                continue
        good.append(path)
    return good, bad


def quarantine(store, bad: list[BadFile]) -> list[str]:
    """Move bad files to ``<root>/quarantine/`` (same relative path), under the writers' lock."""
    moved = []
    with store._locked():
        for b in bad:
            src = store.root / b.path
            if not src.exists():
                continue
            dst = store.root / layout.QUARANTINE_DIR / b.path
            if is_remote(src):
                src.fs.move(src.fs_path, dst.fs_path)  # object storage: copy, then delete
            else:
                dst.parent.mkdir(parents=True, exist_ok=True)
                os.replace(src, dst)
            moved.append(str(dst.relative_to(store.root)))
        store.after_quarantine()
    return moved
