"""Compaction on a schedule: one memory commit per video leaves many small Parquet files; this flow merges
them and vacuums what no recent version needs.

Readers never see a half-compacted state: each category's merge is one Delta commit (the new file
added and the small ones removed together, marked as no data change), and a reader keeps reading
the version it opened, whose files stay until ``vacuum`` runs past the retention. A writer that
appends to the category at the same moment conflicts with the merge in Delta's own check (both
carry the category's application transaction) and one of them retries.
"""

from __future__ import annotations

from prefect import flow, task

from abc_memory.store import MemoryStore

DEFAULT_MIN_FILES = 8  # a category with fewer small files than this is left alone


@task(name="compact-category", retries=2, retry_delay_seconds=1)
def compact_category(store_root: str, category: str) -> dict:
    return MemoryStore.open(store_root, readonly=False).compact(category)


@task(name="compact-table", retries=2, retry_delay_seconds=1)
def compact_side_table(store_root: str, table: str) -> dict:
    return MemoryStore.open(store_root, readonly=False).compact_table(table)


def small_files(store: MemoryStore) -> dict[str, int]:
    """Per category, how many of its files are below ``StoreConfig.compact_below_bytes``."""
    limit = store.config.compact_below_bytes
    out: dict[str, int] = {}
    for cat in store.categories():
        out[cat] = sum(1 for p in store.part_files("memory", cat) if store.part_size(p) < limit)
    return out


@flow(name="robo-abc-compact", log_prints=True)
def compact_memory_flow(store: str, min_files: int = DEFAULT_MIN_FILES, vacuum: bool = True,
                        retention_hours: float | None = None) -> dict:
    """Merge the small files of every category that has ``min_files`` or more, then (format 2.x) vacuum
    files unreferenced for ``retention_hours`` (default StoreConfig's 168)."""
    from prefect import get_run_logger

    logger = get_run_logger()
    opened = MemoryStore.open(store, readonly=False)
    before = small_files(opened)
    due = sorted(c for c, n in before.items() if n >= max(2, int(min_files)))
    merged = {c: compact_category(str(opened.root), c) for c in due}
    sides = {}
    if opened.table_format == "delta":  # sources, rejects, progress: a file per video too
        limit = opened.config.compact_below_bytes
        for name in ("sources", "rejects", "progress"):
            n = sum(1 for p in opened.part_files(name) if opened.part_size(p) < limit)
            if n >= max(2, int(min_files)):
                sides[name] = compact_side_table(str(opened.root), name)
    deleted = {}
    if vacuum and opened.table_format == "delta":
        deleted = {t: len(files) for t, files in opened.vacuum(retention_hours).items()}
    opened.refresh()
    out = {"store": str(opened.root), "small_files_before": before, "compacted": {
        c: {"merged": r["merged"], "written": len(r["written"])} for c, r in merged.items()},
        "tables_compacted": {t: r["merged"] for t, r in sides.items()},
        "vacuumed": deleted, "version": opened.version, "records": opened.count()}
    logger.info("compacted %d of %d categories; vacuum deleted %s; now version %s", len(merged), len(before),
                deleted or "nothing", opened.version)
    return out


def serve_compaction(store: str, *, cron: str | None = None, interval: float | None = None,
                     name: str = "robo-abc-compact", **params) -> None:
    """Serve the compaction flow on a schedule until interrupted (blocks; needs a Prefect server)."""
    from abc_memory.store.location import resolve_root
    from flows.schedule import schedule_kwargs

    sched = schedule_kwargs(cron, interval)
    compact_memory_flow.serve(name=name, parameters={"store": resolve_root(store), **params}, limit=1,
                              description=f"Compact and vacuum the memory store {store}", tags=["robo-abc"],
                              **sched)
