"""``robo-abc sql``, ``stats``, ``check`` and ``compact``: looking into the store and keeping it healthy."""

from __future__ import annotations

import argparse

DEFAULT_STORE = "warehouse"


def add_store_arg(p: argparse.ArgumentParser, help: str = "memory store: a folder or s3://bucket/prefix (default: warehouse/)") -> None:
    p.add_argument("--store", default=DEFAULT_STORE, metavar="DIR", help=help)


def add_as_of_arg(p: argparse.ArgumentParser) -> None:
    p.add_argument("--as-of", default=None, metavar="VERSION|TIME",
                   help="read the memory as it was at this table version or ISO timestamp (UTC unless a zone is "
                        "given); `robo-abc history` lists the versions (format 2.x stores)")


def register(sub) -> None:
    p = sub.add_parser("sql", help="run SQL over the memory (views: memory, memory_light, categories, sources, rejects)",
                       description="Run DuckDB SQL over the memory store. Views: memory (every record column), "
                       "memory_light (without crop and embedding), categories, sources, rejects. Cast embeddings "
                       "with embedding::FLOAT[D] in vector queries.")
    p.add_argument("query", help='SQL, e.g. "SELECT category, count(*) FROM memory GROUP BY 1"')
    add_store_arg(p)
    add_as_of_arg(p)
    p.add_argument("--format", choices=["table", "csv", "json"], default="table")
    p.add_argument("--max-rows", type=int, default=50, help="rows shown in table format (default 50)")
    p.set_defaults(func=cmd_sql)

    p = sub.add_parser("stats", help="summary of the memory store: categories, records, sources, rejects")
    add_store_arg(p)
    add_as_of_arg(p)
    p.add_argument("--json", action="store_true", help="print JSON instead of tables")
    p.set_defaults(func=cmd_stats)

    p = sub.add_parser("history", help="list the memory's versions and what each commit added",
                       description="List the memory table's versions, newest first: time, operation, records "
                       "and categories added, sources built. Read any of them with --as-of.")
    add_store_arg(p)
    p.add_argument("--limit", type=int, default=None, help="newest N versions only")
    p.add_argument("--json", action="store_true", help="print JSON lines instead of a table")
    p.set_defaults(func=cmd_history)

    p = sub.add_parser("migrate", help="convert a format 1.x store to Delta Lake tables (format 2.x), in place",
                       description="Convert a journalled store (format 1.x) to Delta Lake tables (format 2.x) in "
                       "place. No data file is rewritten; the switch is one rename of meta/info.json, so a killed "
                       "migration leaves the 1.x store as it was. Robo-abc before 2.x cannot read the result.")
    add_store_arg(p)
    p.set_defaults(func=cmd_migrate)

    p = sub.add_parser("vacuum", help="delete files no recent version references (Delta VACUUM)",
                       description="Delete data files that no version within the retention references: parts a "
                       "compaction replaced and files of killed writers. Time travel to versions older than the "
                       "retention ends with it.")
    add_store_arg(p)
    p.add_argument("--retention-hours", type=float, default=None,
                   help="keep what versions of the last N hours need (default: StoreConfig, 168)")
    p.add_argument("--dry-run", action="store_true", help="list what would be deleted")
    p.set_defaults(func=cmd_vacuum)

    p = sub.add_parser("check", help="read every part file; list (and optionally move aside) bad ones")
    add_store_arg(p)
    p.add_argument("--quarantine", action="store_true", help="move bad files to <store>/quarantine/")
    p.set_defaults(func=cmd_check)

    p = sub.add_parser("compact", help="merge one category's (or side table's) small part files (atomic)")
    add_store_arg(p)
    which = p.add_mutually_exclusive_group(required=True)
    which.add_argument("--category")
    which.add_argument("--table", choices=["sources", "rejects", "progress"], help="a side table (format 2.x)")
    p.set_defaults(func=cmd_compact)


def _open(args, readonly=True):
    from abc_memory.store import MemoryStore

    return MemoryStore.open(args.store, readonly=readonly, as_of=getattr(args, "as_of", None))


def _cell(v) -> str:
    from datetime import datetime

    if isinstance(v, datetime):
        return v.isoformat(sep=" ", timespec="seconds")
    if isinstance(v, (bytes, bytearray)):
        return f"<{len(v)} bytes>"
    if isinstance(v, float):
        return f"{v:.4g}"
    if isinstance(v, list) and len(v) > 6:
        return "[" + ", ".join(_cell(x) for x in v[:3]) + f", ... {len(v)} items]"
    if isinstance(v, list):
        return "[" + ", ".join(_cell(x) for x in v) + "]"
    return str(v)


def print_table(table, title: str | None = None, max_rows: int = 50) -> None:
    from rich.console import Console
    from rich.table import Table

    t = Table(title=title, show_lines=False)
    for name in table.column_names:
        t.add_column(name, overflow="fold")
    rows = table.slice(0, max_rows).to_pylist()
    for r in rows:
        t.add_row(*[_cell(r[c]) for c in table.column_names])
    c = Console()
    c.print(t)
    if table.num_rows > max_rows:
        c.print(f"[dim]... {table.num_rows - max_rows} more rows (use --max-rows or --format csv)[/dim]")


def cmd_sql(args) -> int:
    import csv
    import json
    import sys

    store = _open(args)
    table = store.sql(args.query)
    if args.format == "table":
        print_table(table, max_rows=args.max_rows)
    elif args.format == "csv":
        w = csv.writer(sys.stdout)
        w.writerow(table.column_names)
        for r in table.to_pylist():
            w.writerow([_cell(r[c]) if isinstance(r[c], (bytes, list)) else r[c] for c in table.column_names])
    else:
        for r in table.to_pylist():
            print(json.dumps({k: (_cell(v) if isinstance(v, bytes) else v) for k, v in r.items()}, default=str))
    return 0


def cmd_stats(args) -> int:
    import json

    import pyarrow as pa

    store = _open(args)
    s = store.stats()
    if args.json:
        print(json.dumps(s, indent=2, default=str))
        return 0
    from rich.console import Console

    c = Console()
    version = f"  version {s['version']}" if "version" in s else ""
    c.print(f"[bold]{s['root']}[/bold]  format {s['format_version']}{version}  encoder {s['encoder_id']} "
            f"(dim {s['embedding_dim']})")
    c.print(f"{s['records']} records in {len(s['categories'])} categories, {s['part_files']} part files "
            f"({s['bytes'] / 1e6:.1f} MB), {s['sources']} sources seen, updated {s['updated_at']}")
    if s["categories"]:
        print_table(pa.Table.from_pylist(s["categories"]), title="categories")
    if s["rejects"]:
        print_table(pa.Table.from_pylist(s["rejects"]), title="rejects by reason")
    return 0


def cmd_check(args) -> int:
    from abc_memory.store.check import check_store, quarantine

    store = _open(args, readonly=not args.quarantine)
    good, bad = check_store(store)
    print(f"{len(good)} part files OK, {len(bad)} bad")
    for b in bad:
        print(f"BAD {b.path}: {b.reason}")
    if bad and args.quarantine:
        for m in quarantine(store, bad):
            print(f"moved to {m}")
        return 0
    if bad:
        print(f"run `robo-abc check --store {args.store} --quarantine` to move them aside")
    return 1 if bad else 0


def cmd_compact(args) -> int:
    from abc_memory.errors import StoreError

    store = _open(args, readonly=False)
    if args.table:
        if store.table_format != "delta":
            raise StoreError(f"--table is for format 2.x stores; {args.store} is {store.info.format_version}")
        r = store.compact_table(args.table)
        print(f"{r['table']}: merged {r['merged']} part files into {len(r['written'])}")
        return 0
    r = store.compact(args.category)
    print(f"{r['category']}: merged {r['merged']} part files into {len(r['written'])}")
    return 0


def cmd_history(args) -> int:
    import json

    import pyarrow as pa

    from abc_memory.errors import StoreError

    store = _open(args)
    if store.table_format != "delta":
        raise StoreError(f"store {args.store} has format {store.info.format_version}, which keeps no versions; "
                         f"`robo-abc migrate --store {args.store}` converts it")
    rows = store.history(args.limit)
    if args.json:
        for r in rows:
            print(json.dumps(r))
        return 0
    shown = [{**r, "categories": ", ".join(r["categories"]), "sources": len(r["sources"])} for r in rows]
    shown = [{k: v for k, v in r.items() if k != "software_version"} for r in shown]
    print_table(pa.Table.from_pylist(shown), title=f"versions of {args.store}", max_rows=len(shown) or 1)
    return 0


def cmd_migrate(args) -> int:
    from abc_memory.store.migrate import migrate_to_delta

    out = migrate_to_delta(args.store)
    if not out["migrated"]:
        print(f"{out['root']} is already format {out['format_version']} (Delta Lake), version {out['version']}")
        return 0
    files = ", ".join(f"{n} {k}" for k, n in out["files"].items())
    print(f"{out['root']}: format {out['from_format']} -> {out['format_version']} (Delta Lake), "
          f"{out['records']} records; files taken over as they are: {files}; now version {out['version']}")
    return 0


def cmd_vacuum(args) -> int:
    from abc_memory.errors import StoreError

    store = _open(args, readonly=False)
    if store.table_format != "delta":
        raise StoreError(f"vacuum is for format 2.x stores; {args.store} is {store.info.format_version}")
    out = store.vacuum(args.retention_hours, dry_run=args.dry_run)
    verb = "would delete" if args.dry_run else "deleted"
    for table, files in out.items():
        print(f"{table}: {verb} {len(files)} files")
    return 0
