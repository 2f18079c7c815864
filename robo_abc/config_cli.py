"""``robo-abc config defaults`` (every field, its default and where it comes from) and ``config show``.

A config file is one TOML (or YAML) file of stage tables that every command
reads its own tables from (``--config FILE``); ``--set`` overrides one field.
See :mod:`abc_memory.config`.
"""

from __future__ import annotations

import argparse


def register(sub) -> None:
    p = sub.add_parser("config", help="config fields and their defaults; the configs a store was built with",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    cs = p.add_subparsers(dest="config_command", metavar="SUBCOMMAND", required=True)
    d = cs.add_parser("defaults", help="every config field with its default and its source (paper, not the "
                      "paper's, paper: not given, project)")
    d.add_argument("--stage", help="one stage (build, query, correspondence, dift, eval, grasp, serve, flows)")
    fmt = d.add_mutually_exclusive_group()
    fmt.add_argument("--json", action="store_true", help="as JSON rows")
    fmt.add_argument("--toml", action="store_true", help="as a TOML config file of the defaults, to edit")
    d.set_defaults(func=cmd_defaults)
    s = cs.add_parser("show", help="the build configs a store's memory was made with, by config hash")
    s.add_argument("--store", required=True, metavar="DIR")
    s.add_argument("--hash", metavar="H", help="one config (a unique prefix is enough); default: list them")
    s.add_argument("--toml", action="store_true", help="print the config as a TOML file (to build with again)")
    s.set_defaults(func=cmd_show)


def _stages(stage: str | None) -> list[str]:
    import flows  # noqa: F401  (each layer registers its stages when imported)
    import runtime  # noqa: F401
    from abc_memory.config import STAGES, stage_class

    if stage is not None:
        stage_class(stage)  # names the valid stages when it is not one
        return [stage]
    return sorted(STAGES)


def cmd_defaults(args) -> int:
    import json

    from abc_memory.config import describe_stage, stage_class, to_dict, to_toml

    stages = _stages(args.stage)
    if args.toml:
        print(to_toml({st: to_dict(stage_class(st)()) for st in stages}), end="")
        return 0
    rows = [dict(stage=st, **row) for st in stages for row in describe_stage(st)]
    if args.json:
        print(json.dumps(rows, indent=2))
        return 0
    from rich.console import Console
    from rich.table import Table

    table = Table(show_lines=False, expand=False)
    for col in ("stage", "field", "default", "source", "paper / note"):
        table.add_column(col, overflow="fold")
    for r in rows:
        text = r["paper"] if r["paper"] else r["note"]
        table.add_row(r["stage"], r["field"], json.dumps(r["default"]), r["source"], text)
    console = Console(width=max(Console().width, 140))
    console.print(table)
    counts = {s: sum(r["source"] == s for r in rows) for s in ("paper", "not the paper's", "paper: not given",
                                                               "project")}
    console.print(", ".join(f"{n} {s}" for s, n in counts.items()) + f" ({len(rows)} fields)")
    return 0


def cmd_show(args) -> int:
    import json

    from abc_memory.config import to_toml
    from abc_memory.errors import UserError
    from abc_memory.store import MemoryStore

    store = MemoryStore.open(args.store, readonly=True)
    saved = store.stored_configs()
    t = store.sql("SELECT config_hash, count(*) AS n, count(DISTINCT source_uri) AS sources FROM memory "
                  "GROUP BY 1 ORDER BY 1")
    used = {h: (n, s) for h, n, s in zip(*(t.column(c).to_pylist() for c in ("config_hash", "n", "sources")))}
    if args.hash is None:
        if not used and not saved:
            print(f"store {args.store} holds no records and no configs")
            return 0
        for h in sorted(set(used) | set(saved)):
            n, s = used.get(h, (0, 0))
            kept = "config kept" if h in saved else "config not kept (built before configs were saved)"
            print(f"{h}  {n} records from {s} sources  {kept}")
        return 0
    match = sorted(h for h in set(saved) | set(used) if h.startswith(args.hash))
    if len(match) != 1:
        raise UserError(f"config hash {args.hash!r}: {'no config' if not match else f'{len(match)} configs'} "
                        f"match in store {args.store}")
    h = match[0]
    if h not in saved:
        raise UserError(f"store {args.store} has records of config {h} but not the config itself "
                        "(they were built before stores kept their configs)")
    doc = saved[h]
    print(to_toml({doc.get("stage", "build"): doc["config"]}) if args.toml else json.dumps(doc, indent=2), end="")
    if not args.toml:
        print()
    return 0
