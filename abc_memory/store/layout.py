"""Where things live in a store root, and the transaction journal that makes commits atomic.

Layout::

    <root>/meta/info.json                          format version, encoder id, embedding size, counts
    <root>/meta/store.lock                         writers' file lock
    <root>/meta/txn/<txid>.json                    journal of a commit in progress
    <root>/meta/configs/<config_hash>.json         every build config the records were made with
    <root>/memory/category=<name>/part-*.parquet   memory records, immutable
    <root>/tables/sources/part-*.parquet           which inputs were seen (sources table)
    <root>/tables/rejects/part-*.parquet           inputs and events the builder turned down
    <root>/tables/progress/part-*.parquet          batches of long sources committed so far (resume points)
    <root>/quarantine/                             bad files moved aside by ``robo-abc check --quarantine``
    <root>/index/<family>/seg-*/                   approximate-search segments, derived and rebuildable
                                                   (:mod:`abc_memory.store.ann`)

A commit writes every new file under a hidden temporary name (``.tmp-...``, which
no reader globs), fsyncs it, then writes the journal listing the renames (and
the files a compaction removes), renames the files into place, deletes the
removed files, updates ``info.json`` and deletes the journal. Writing the
journal is the commit point: readers resolve a pending journal themselves
(:func:`visible_parts`) and see the whole batch, and the next writer rolls it
forward (:func:`recover`). A writer killed before the journal leaves only
hidden temporary files, which the next writer deletes. So a store shows all of a
batch or none of it, whenever its writer dies. A reader racing a live commit takes
its listing between two identical looks at the journals and ``info.json``; a part it
resolved to a temporary name may be renamed before it reads it, and
:meth:`MemoryStore.sql` then binds its views again and retries.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

MEMORY_DIR = "memory"
TABLES_DIR = "tables"
META_DIR = "meta"
TXN_DIR = "meta/txn"
CONFIGS_DIR = "meta/configs"
QUARANTINE_DIR = "quarantine"
INDEX_DIR = "index"
TMP_PREFIX = ".tmp-"
PART_GLOB = "part-*.parquet"
TABLE_NAMES = ("sources", "rejects", "progress")


def category_dir(root: Path, category: str) -> Path:
    return root / MEMORY_DIR / f"category={category}"


def table_dir(root: Path, table: str) -> Path:
    return root / TABLES_DIR / table


def fsync_dir(path: Path) -> None:
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def write_bytes_atomic(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` through a temporary name, fsync, rename."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f"{TMP_PREFIX}{path.name}.{os.getpid()}")
    with open(tmp, "wb") as f:
        f.write(data)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)
    fsync_dir(path.parent)


def _all_parts(root: Path) -> list[Path]:
    parts = sorted((root / MEMORY_DIR).glob(f"category=*/{PART_GLOB}"))
    for t in TABLE_NAMES:
        parts.extend(sorted(table_dir(root, t).glob(PART_GLOB)))
    return parts


def pending_journals(root: Path) -> list[tuple[Path, dict]]:
    out = []
    txn = root / TXN_DIR
    if not txn.is_dir():
        return out
    for p in sorted(txn.glob("*.json")):
        try:
            out.append((p, json.loads(p.read_text())))
        except (OSError, ValueError):
            # A journal is written atomically, so an unreadable one is foreign: ignore it.
            continue
    return out


def _commit_state(root: Path) -> tuple:
    """What every commit changes: info.json (replaced, so a new inode) and the pending journals."""
    try:
        st = (root / META_DIR / "info.json").stat()
        info = (st.st_ino, st.st_mtime_ns, st.st_size)
    except OSError:
        info = None
    txn = root / TXN_DIR
    names = sorted(txn.glob("*.json")) if txn.is_dir() else []
    return info, names


def visible_parts(root: Path, attempts: int = 20) -> list[Path]:
    """The committed part files, as a reader must see them (pending journals resolved).

    The commit point is the journal: once it exists every added file is complete
    (as a temporary or under its final name), so a reader sees the batch, reading
    a not-yet-renamed file under its temporary name. This is exactly what
    :func:`recover` will roll forward to.
    """
    # A writer may commit while we list: take the listing between two identical looks at the
    # journals and at info.json (replaced by every commit before its journal goes), so the
    # listing never holds part of a batch whose journal we did not see.
    for _ in range(attempts):
        before = _commit_state(root)
        parts = set(_all_parts(root))
        journals = pending_journals(root)
        if _commit_state(root) == before and [p for p, _ in journals] == before[1]:
            break
    for _, j in journals:
        adds = [(root / tmp, root / final) for tmp, final in j.get("adds", [])]
        if all(t.exists() or f.exists() for t, f in adds):
            parts.difference_update(root / r for r in j.get("removes", []))
            parts.update(f if f.exists() else t for t, f in adds)
        else:  # cannot happen for journals this code writes; treat as never committed
            parts.difference_update(f for _, f in adds)
    return sorted(parts)


def recover(root: Path) -> list[str]:
    """Finish or undo interrupted commits; remove orphan temporary files. Call under the lock."""
    actions = []
    referenced = set()
    for jpath, j in pending_journals(root):
        adds = [(root / tmp, root / final) for tmp, final in j.get("adds", [])]
        complete = all(t.exists() or f.exists() for t, f in adds)
        if complete:
            for t, f in adds:
                if t.exists():
                    os.replace(t, f)
                    fsync_dir(f.parent)
            for r in j.get("removes", []):
                (root / r).unlink(missing_ok=True)
            actions.append(f"rolled forward {jpath.name}")
        else:
            for t, f in adds:
                t.unlink(missing_ok=True)
                f.unlink(missing_ok=True)
            actions.append(f"rolled back {jpath.name}")
        referenced.update(str(t) for t, _ in adds)
        jpath.unlink(missing_ok=True)
    for d in [root / MEMORY_DIR, root / TABLES_DIR, root / CONFIGS_DIR]:
        if not d.is_dir():
            continue
        for tmp in d.rglob(f"{TMP_PREFIX}*"):
            if str(tmp) not in referenced:
                tmp.unlink(missing_ok=True)
                actions.append(f"removed orphan {tmp.relative_to(root)}")
    return actions
