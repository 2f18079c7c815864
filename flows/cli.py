"""``robo-abc flows run|add-category|serve``: the Prefect flows from the command line.

Top-level imports stay light (argparse only); Prefect is imported by the handlers.
Inputs are checked before a flow starts, so bad input is one line on stderr, not
a failed flow run with a traceback.
"""

from __future__ import annotations

import argparse

from abc_memory.config import add_config_args
from abc_memory.detections.ids import DETECTORS


def _common(p: argparse.ArgumentParser, *, json_flag: bool = True, annotations: bool = True) -> None:
    p.add_argument("--store", required=True, metavar="DIR", help="memory store: a folder or s3://bucket/prefix (created if missing)")
    p.add_argument("--runner", choices=("threads", "processes", "dask"), default="threads",
                   help="Prefect task runner (default: threads)")
    p.add_argument("--dask-address", metavar="ADDR",
                   help="scheduler of an existing Dask cluster, e.g. tcp://10.0.0.5:8786 (with --runner dask; "
                   "default: a LocalCluster of --workers workers)")
    p.add_argument("--workers", type=int, default=None,
                   help="parallel tasks / LocalCluster workers (default 2; = flows.workers)")
    p.add_argument("--detector", choices=DETECTORS, default="builtin",
                   help="hand-object detections: built-in detector, or each clip's JSONL / EPIC HOA file")
    p.add_argument("--detections", metavar="PATH",
                   help="detections file or folder (default: the clip folder's detections.jsonl / .pkl)")
    p.add_argument("--encoder", choices=("default", "clip"), default="default", help="image encoder")
    p.add_argument("--encoder-path", metavar="DIR", help="local folder with the CLIP weights (for --encoder clip)")
    p.add_argument("--seed", type=int, default=None, help="seed of the point sampling (default 0; = build.seed)")
    p.add_argument("--retries", type=int, default=None,
                   help="retries of a video that failed with an I/O error (default 3; = flows.retries)")
    p.add_argument("--rebuild", action="store_true",
                   help="build every video again, ignoring the cache (records are still deduplicated by id)")
    p.add_argument("--batch-events", type=int, default=64, metavar="N",
                   help="commit a long video every N contact events; a killed run resumes after the last "
                   "committed batch (default 64)")
    if annotations:
        p.add_argument("--annotations", metavar="FILE",
                       help="label each contact event by its action segment (EPIC_100_train.csv as published, or "
                       "a plain video,start_frame,stop_frame,category file); the inbox may then hold videos in "
                       "any layout")
        p.add_argument("--nouns", metavar="LIST", help="with --annotations: categories / EPIC noun keys to keep "
                       "('all'; default: the paper's nine seen categories)")
        p.add_argument("--noun-classes", metavar="CSV", help="with an EPIC CSV: EPIC_100_noun_classes.csv "
                       "(default: beside it)")
        p.add_argument("--video-column", metavar="NAME", help="with --annotations: the column naming the video")
    if json_flag:
        p.add_argument("--json", action="store_true", help="print the run summary as JSON")
    add_config_args(p, ["build", "flows"])


def register(subparsers) -> None:
    flows = subparsers.add_parser(
        "flows", help="Prefect flows: build memory now, add a category, or serve a scheduled inbox build",
        description="Prefect flows over the memory builder. One task per video, cached by the video's content "
        "hash, build config and code version: unchanged videos are never built twice.",
    )
    sub = flows.add_subparsers(dest="flows_command", metavar="SUBCOMMAND")

    run = sub.add_parser("run", help="build every new or changed video of an inbox now",
                         description="Build <inbox>/<category>/<video> into the store, once.")
    run.add_argument("--inbox", required=True, metavar="DIR", help="folder laid out as <inbox>/<category>/<video>")
    _common(run)
    run.add_argument("--settle", type=float, default=None, metavar="SECONDS",
                     help="skip entries modified less than this long ago (still being copied; default 0; "
                     "= flows.settle_seconds)")
    run.set_defaults(func=cmd_run)

    add = sub.add_parser("add-category", help="add one category's memories; other categories stay untouched",
                         description="Build the given videos as category NAME. Only memory/category=NAME is written.")
    add.add_argument("name", metavar="NAME", help="category name")
    add.add_argument("sources", nargs="+", metavar="SRC",
                     help="video, frame folder, EPIC frame .tar, .mcap, clip folder, or a folder")
    _common(add, annotations=False)
    add.set_defaults(func=cmd_add_category)

    serve = sub.add_parser("serve", help="serve a scheduled build of an inbox (needs a Prefect server)",
                           description="Register a deployment with a cron or interval schedule on PREFECT_API_URL "
                           "and run its flow runs until interrupted.")
    serve.add_argument("--inbox", required=True, metavar="DIR")
    when = serve.add_mutually_exclusive_group(required=True)
    when.add_argument("--cron", metavar="EXPR", help='cron schedule, e.g. "*/5 * * * *"')
    when.add_argument("--interval", type=float, metavar="SECONDS", help="run every SECONDS")
    serve.add_argument("--name", default="robo-abc-inbox", help="deployment name (default robo-abc-inbox)")
    serve.add_argument("--settle", type=float, default=None, metavar="SECONDS",
                       help="skip entries modified less than this long ago (default 5 here; = flows.settle_seconds)")
    _common(serve, json_flag=False)
    serve.set_defaults(func=cmd_serve)

    comp = sub.add_parser("compact", help="merge small part files and vacuum, now or on a schedule",
                          description="Merge the small part files of every category that has --min-files of them "
                          "(one Delta commit per category: readers never see a half-compacted state), then vacuum "
                          "files no version of the last --retention-hours needs. With --cron or --interval, serve "
                          "it on that schedule (needs a Prefect server).")
    comp.add_argument("--store", required=True, metavar="DIR|s3://BUCKET/PREFIX")
    comp.add_argument("--min-files", type=int, default=8, help="compact a category with this many small files (8)")
    comp.add_argument("--retention-hours", type=float, default=None,
                      help="vacuum files unreferenced this long (default StoreConfig's 168); time travel before it ends")
    comp.add_argument("--no-vacuum", action="store_true", help="merge only; delete nothing")
    cwhen = comp.add_mutually_exclusive_group()
    cwhen.add_argument("--cron", metavar="EXPR", help='serve on a cron schedule, e.g. "0 3 * * *"')
    cwhen.add_argument("--interval", type=float, metavar="SECONDS", help="serve every SECONDS")
    comp.add_argument("--name", default="robo-abc-compact", help="deployment name when served")
    comp.add_argument("--json", action="store_true", help="print the run summary as JSON")
    comp.set_defaults(func=cmd_compact)
    flows.set_defaults(func=lambda args: (flows.print_help(), 0)[1])


# A scheduled inbox is copied into while it is watched: entries this fresh wait for the next run.
SERVE_SETTLE_S = 5.0

# A one-off run with no PREFECT_API_URL starts Prefect's ephemeral API; on a busy machine that takes a while.
EPHEMERAL_STARTUP_TIMEOUT_S = "90"


def _prefect_env() -> None:
    """Settings Prefect reads when it is first imported (so: before any handler imports it)."""
    import os

    os.environ.setdefault("PREFECT_SERVER_EPHEMERAL_STARTUP_TIMEOUT_SECONDS", EPHEMERAL_STARTUP_TIMEOUT_S)


def _options(args) -> dict:
    """The flow's parameters from the command line: [build] and [flows] of --config / --set, then the flags."""
    from abc_memory.config import from_args
    from abc_memory.errors import UserError

    _prefect_env()
    build_config = from_args(args, "build")
    if args.seed is not None:
        build_config = build_config.with_seed(args.seed)
    fc = from_args(args, "flows")
    if args.workers is not None or args.retries is not None:
        from dataclasses import replace

        fc = replace(fc, **{k: v for k, v in (("workers", args.workers), ("retries", args.retries))
                            if v is not None})
    if fc.workers < 1:
        raise UserError(f"--workers must be at least 1, got {fc.workers}")
    if fc.retries < 0:
        raise UserError(f"--retries must be 0 or more, got {fc.retries}")
    settle = getattr(args, "settle", None)
    if settle is not None:
        if settle < 0:
            raise UserError(f"--settle must be 0 or more, got {settle}")
        fc = replace_settle(fc, settle)
    if args.dask_address and args.runner != "dask":
        raise UserError("--dask-address needs --runner dask")
    if args.batch_events < 1:
        raise UserError(f"--batch-events must be at least 1, got {args.batch_events}")
    opts = {
        "runner": args.runner, "dask_address": args.dask_address, "detector": args.detector,
        "detections": args.detections, "encoder": args.encoder, "encoder_path": args.encoder_path,
        "build_config": build_config, "flow_config": fc, "rebuild": args.rebuild,
        "batch_events": args.batch_events,
    }
    annotations = getattr(args, "annotations", None)
    if not annotations and any(getattr(args, k, None) for k in ("nouns", "noun_classes", "video_column")):
        raise UserError("--nouns, --noun-classes and --video-column go with --annotations")
    if annotations:
        from pathlib import Path

        from flows.build_flow import load_annotations

        spec = {"path": str(Path(annotations).resolve()), "nouns": args.nouns,
                "noun_classes": str(Path(args.noun_classes).resolve()) if args.noun_classes else None,
                "video_column": args.video_column}
        load_annotations(spec)  # a bad file is one line here, not a failed flow run
        opts["annotations"] = spec
    return opts


def replace_settle(fc, seconds: float):
    from dataclasses import replace

    return replace(fc, settle_seconds=float(seconds))


def _preflight(store: str, options: dict) -> None:
    """Check what would otherwise fail inside the flow run: encoder/store match, config fields."""
    from pathlib import Path

    from abc_memory.errors import UserError
    from abc_memory.store import MemoryStore
    from flows.build_flow import build_config_from, load_encoder

    build_config_from(options.get("build_config"))
    if options.get("detections") and not Path(options["detections"]).exists():
        raise UserError(f"{options['detections']}: no such detections file or folder")
    enc = load_encoder(options["encoder"], options.get("encoder_path"))
    from abc_memory.store.location import store_location

    if (store_location(store) / "meta" / "info.json").exists():
        MemoryStore.create(store, encoder_id=enc.id, embedding_dim=enc.dim)  # StoreError on mismatch


def _print_result(result: dict, as_json: bool) -> int:
    import json

    failed = result["counts"].get("failed", 0)
    if as_json:
        print(json.dumps(result, indent=2, default=str))
        return 1 if failed else 0
    from rich.console import Console
    from rich.table import Table

    table = Table(title=f"memory build -> {result['store']}")
    cols = ["category", "videos", "built", "cached", "in-store", "failed", "events", "accepted", "added",
            "rejected"]
    for c in cols:
        table.add_column(c, justify="left" if c == "category" else "right")
    for row in result["categories"]:
        table.add_row(*[str(row.get(c, "")) for c in cols])
    console = Console(width=max(Console().width, 120))  # ten columns: do not squeeze them into 80
    console.print(table)
    for v in result["videos"]:
        if v["status"] == "failed":
            console.print(f"[red]failed[/] {v['source_uri']}: {v.get('error')}")
    console.print(f"report: {result['report']}")
    return 1 if failed else 0


def _call_flow(flow_fn, **params) -> dict:
    from abc_memory.errors import UserError

    try:
        state = flow_fn(**params, return_state=True)
    except RuntimeError as exc:
        if "ephemeral" in str(exc).lower():
            raise UserError(f"{exc} Start one with `prefect server start` and set "
                            "PREFECT_API_URL=http://127.0.0.1:4200/api") from None
        raise
    if state.is_failed() or state.is_crashed():
        exc = state.result(raise_on_failure=False)
        if isinstance(exc, UserError):
            raise exc
        raise UserError(f"flow run {state.name.lower()}: {state.message or exc}")
    return state.result()


def cmd_run(args) -> int:
    from flows.build_flow import build_memory_flow, discover_inbox, discover_videos

    opts = _options(args)
    # InputError for a missing inbox, before any flow run (with annotations: any layout)
    jobs = discover_videos(args.inbox) if opts.get("annotations") else discover_inbox(args.inbox, strict=True)
    if opts.get("annotations"):
        from abc_memory.build import clip_spec, source_names_of
        from flows.build_flow import load_annotations, video_labels

        ann = load_annotations(opts["annotations"])
        ann.check_known([source_names_of(clip_spec(j["path"])) for j in jobs])
        for j in jobs:
            video_labels(j["path"], j.get("clip_dir"), opts["annotations"])
    _preflight(args.store, opts)
    result = _call_flow(build_memory_flow, inbox=args.inbox, store=args.store, **opts)
    return _print_result(result, args.json)


def cmd_add_category(args) -> int:
    from flows.build_flow import add_category_flow, jobs_from_paths, validate_category

    opts = _options(args)
    jobs_from_paths(args.sources, validate_category(args.name))  # bad paths fail here, with their names
    _preflight(args.store, opts)
    result = _call_flow(add_category_flow, name=args.name, sources=[str(s) for s in args.sources], store=args.store,
                        **opts)
    return _print_result(result, args.json)


def cmd_serve(args) -> int:
    from abc_memory.config import given_fields
    from abc_memory.errors import UserError
    from flows.build_flow import discover_inbox
    from flows.schedule import schedule_kwargs, serve_inbox

    opts = _options(args)
    if opts.pop("rebuild"):
        raise UserError("--rebuild would rebuild the whole inbox on every scheduled run; use `flows run --rebuild`")
    if args.settle is None and "settle_seconds" not in given_fields(args, "flows"):
        opts["flow_config"] = replace_settle(opts["flow_config"], SERVE_SETTLE_S)
    schedule_kwargs(args.cron, args.interval)
    discover_inbox(args.inbox, strict=True)  # a badly named folder is named now, not in every scheduled run
    _preflight(args.store, opts)
    serve_inbox(args.inbox, args.store, cron=args.cron, interval=args.interval, name=args.name, **opts)
    return 0


def cmd_compact(args) -> int:
    import json

    from abc_memory.errors import UserError
    from abc_memory.store import MemoryStore
    from flows.compact_flow import compact_memory_flow, serve_compaction

    _prefect_env()
    if args.min_files < 2:
        raise UserError(f"--min-files must be at least 2, got {args.min_files}")
    MemoryStore.open(args.store, readonly=False)  # a missing or foreign store is one line here
    params = {"min_files": args.min_files, "vacuum": not args.no_vacuum, "retention_hours": args.retention_hours}
    if args.cron or args.interval:
        serve_compaction(args.store, cron=args.cron, interval=args.interval, name=args.name, **params)
        return 0
    from abc_memory.store.location import resolve_root

    out = _call_flow(compact_memory_flow, store=resolve_root(args.store), **params)
    if args.json:
        print(json.dumps(out, indent=2, default=str))
        return 0
    merged = ", ".join(f"{c}: {r['merged']} files" for c, r in out["compacted"].items()) or "none due"
    print(f"{out['store']}: compacted {len(out['compacted'])} of {len(out['small_files_before'])} categories "
          f"({merged}); vacuum deleted {sum(out['vacuumed'].values())} files; version {out['version']}, "
          f"{out['records']} records")
    return 0
