"""``robo-abc sql``, ``stats``, ``check`` and ``compact``: looking into the store and keeping it healthy."""

from __future__ import annotations

import argparse

DEFAULT_STORE = "warehouse"


def add_store_arg(p: argparse.ArgumentParser, help: str = "memory store folder (default: warehouse/)") -> None:
    p.add_argument("--store", default=DEFAULT_STORE, metavar="DIR", help=help)


def register(sub) -> None:
    p = sub.add_parser("sql", help="run SQL over the memory (views: memory, memory_light, categories, sources, rejects)",
                       description="Run DuckDB SQL over the memory store. Views: memory (every record column), "
                       "memory_light (without crop and embedding), categories, sources, rejects. Cast embeddings "
                       "with embedding::FLOAT[D] in vector queries.")
    p.add_argument("query", help='SQL, e.g. "SELECT category, count(*) FROM memory GROUP BY 1"')
    add_store_arg(p)
    p.add_argument("--format", choices=["table", "csv", "json"], default="table")
    p.add_argument("--max-rows", type=int, default=50, help="rows shown in table format (default 50)")
    p.set_defaults(func=cmd_sql)

    p = sub.add_parser("stats", help="summary of the memory store: categories, records, sources, rejects")
    add_store_arg(p)
    p.add_argument("--json", action="store_true", help="print JSON instead of tables")
    p.set_defaults(func=cmd_stats)

    p = sub.add_parser("check", help="read every part file; list (and optionally move aside) bad ones")
    add_store_arg(p)
    p.add_argument("--quarantine", action="store_true", help="move bad files to <store>/quarantine/")
    p.set_defaults(func=cmd_check)

    p = sub.add_parser("compact", help="merge one category's small part files (atomic)")
    add_store_arg(p)
    p.add_argument("--category", required=True)
    p.set_defaults(func=cmd_compact)


def _open(args, readonly=True):
    from abc_memory.store import MemoryStore

    return MemoryStore.open(args.store, readonly=readonly)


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
    c.print(f"[bold]{s['root']}[/bold]  format {s['format_version']}  encoder {s['encoder_id']} "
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
    store = _open(args, readonly=False)
    r = store.compact(args.category)
    print(f"{r['category']}: merged {r['merged']} part files into {len(r['written'])}")
    return 0
