"""``robo-abc build`` (clips -> memory records in a store) and ``robo-abc inspect`` (pictures of records).

Top-level imports stay light (argparse only); the handlers import the pipeline.
"""

from __future__ import annotations

import argparse

from abc_memory.config import add_config_args
from abc_memory.detections.ids import DETECTORS


def register(subparsers) -> None:
    b = subparsers.add_parser(
        "build",
        help="extract affordance memory records from egocentric clips into a store",
        description="Extract affordance memory (object crop + contact points) from egocentric video of any "
        "length (video files, EPIC frame folders and frame tars, MCAP files, synthetic clip folders or folders "
        "of them) into a memory store. Only the frames around contact events are decoded. Sources already "
        "built with the same content, config and labels are skipped; an interrupted build resumes.",
    )
    b.add_argument("sources", nargs="+", metavar="SRC",
                   help="video, frame folder, EPIC frame .tar, .mcap, clip folder, or a folder of them")
    who = b.add_mutually_exclusive_group(required=True)
    who.add_argument("--category", help="object category of every source")
    who.add_argument("--labels", metavar="FILE",
                     help="CSV 'path,category' or JSON {path: category}; 'auto' reads each synthetic clip's gt.json")
    who.add_argument("--annotations", metavar="FILE",
                     help="label each contact event by the action segment containing its first contact frame: "
                     "an EPIC-KITCHENS-100 action CSV as published (EPIC_100_train.csv) or a plain CSV / JSON "
                     "Lines file of video,start_frame,stop_frame,category (schemas/annotations.v1.json)")
    b.add_argument("--nouns", metavar="LIST",
                   help="with --annotations: comma list of the categories (or EPIC noun keys) to keep; 'all' keeps "
                   "every noun (default: the paper's nine seen categories)")
    b.add_argument("--noun-classes", metavar="CSV",
                   help="with an EPIC CSV: the noun vocabulary EPIC_100_noun_classes.csv (default: beside the CSV)")
    b.add_argument("--video-column", metavar="NAME",
                   help="with --annotations: the column that names the video (default video_id for EPIC, video)")
    b.add_argument("--batch-events", type=int, default=64, metavar="N",
                   help="commit a long source every N contact events; an interrupted build resumes after the "
                   "last committed batch (default 64)")
    b.add_argument("--store", required=True, metavar="DIR", help="memory store: a folder or s3://bucket/prefix (created if missing)")
    b.add_argument("--detector", choices=DETECTORS, default="builtin",
                   help="hand-object detections: built-in detector, EPIC HOA pickle, or JSON Lines (default builtin)")
    b.add_argument("--detections", metavar="PATH",
                   help="detections file (one source) or folder of <name>.pkl/.jsonl files; synthetic clips "
                   "default to their own detections.jsonl / detections.pkl")
    b.add_argument("--encoder", choices=("default", "clip"), default="default", help="image encoder (default: default)")
    b.add_argument("--encoder-path", metavar="DIR", help="local folder with the CLIP weights (for --encoder clip)")
    b.add_argument("--seed", type=int, default=None, help="seed of the point sampling (default 0; = build.seed)")
    b.add_argument("--rebuild", action="store_true", help="build sources again even if already in the store")
    b.add_argument("--no-progress", action="store_true", help="no progress bar")
    b.add_argument("--json", action="store_true", help="print the summary as JSON")
    add_config_args(b, ["build"])
    b.set_defaults(func=run_build)

    i = subparsers.add_parser(
        "inspect",
        help="draw memory records: crops with their contact points (one record, or a category's contact sheet)",
    )
    i.add_argument("--store", required=True, metavar="DIR")
    what = i.add_mutually_exclusive_group(required=True)
    what.add_argument("--id", action="append", help="record id (repeatable; a unique prefix is enough)")
    what.add_argument("--category", help="contact sheet of one category")
    i.add_argument("--out", required=True, metavar="FILE.png")
    i.add_argument("--limit", type=int, default=48, help="most records on a sheet (default 48)")
    i.add_argument("--cols", type=int, default=6)
    i.add_argument("--size", type=int, default=200, help="tile size in px (default 200)")
    i.set_defaults(func=run_inspect)


def run_build(args: argparse.Namespace) -> int:
    import json

    from rich.console import Console

    from abc_memory.build import build, open_annotations
    from abc_memory.config import from_args
    from abc_memory.errors import UserError

    config = from_args(args, "build")  # [build] of --config, then --set, then --seed
    if args.seed is not None:
        config = config.with_seed(args.seed)

    if not args.annotations and (args.nouns or args.noun_classes or args.video_column):
        raise UserError("--nouns, --noun-classes and --video-column go with --annotations")
    if args.batch_events < 1:
        raise UserError(f"--batch-events must be >= 1, got {args.batch_events}")
    annotations = None
    if args.annotations:
        annotations = open_annotations(args.annotations, nouns=args.nouns, noun_classes=args.noun_classes,
                                       video_column=args.video_column)
    summary = build(
        args.sources,
        args.store,
        category=args.category,
        labels=args.labels,
        annotations=annotations,
        batch_events=args.batch_events,
        detector=args.detector,
        detections=args.detections,
        encoder=args.encoder,
        encoder_path=args.encoder_path,
        config=config,
        progress=not args.no_progress and not args.json,
        rebuild=args.rebuild,
    )
    if args.json:
        print(json.dumps(summary.to_json(), indent=2))
    else:
        Console().print(summary.to_text(), highlight=False)
    return 0


def inspect_records(store_root, *, ids=None, category=None, limit: int = 48, cols: int = 6, size: int = 200):
    """The picture ``robo-abc inspect`` writes, as an RGB array."""
    from abc_memory.errors import UserError
    from abc_memory.store import MemoryStore
    from abc_memory.viz import contact_sheet, record_tile

    store = MemoryStore.open(store_root, readonly=True)
    if ids:
        full = []
        for i in ids:
            t = store.sql("SELECT id FROM memory WHERE starts_with(id, ?) ORDER BY id", [i])
            found = t.column("id").to_pylist()
            if len(found) != 1:
                raise UserError(f"record id {i!r}: {'no record' if not found else f'{len(found)} records'} match")
            full.extend(found)
        records = store.get(full)
        title = None if len(records) == 1 else f"{len(records)} records"
    else:
        cat = category.strip().lower()
        if not store.has_category(cat):
            known = ", ".join(store.categories()) or "none"
            raise UserError(f"store {store_root} has no category {cat!r} (it has: {known})")
        t = store.sql(
            "SELECT id FROM memory WHERE category = ? ORDER BY source_uri, frame_contact, id LIMIT ?", [cat, int(limit)]
        )
        records = store.get(t.column("id").to_pylist())
        title = f"{cat}: {len(records)} of {store.count(cat)} records (red: contact points, green: mean)"
    tiles = [record_tile(r, store.load_crop(r), size=size) for r in records]
    return contact_sheet(tiles, cols=cols, title=title)


def run_inspect(args: argparse.Namespace) -> int:
    from abc_memory.viz import save_png

    img = inspect_records(args.store, ids=args.id, category=args.category, limit=args.limit, cols=args.cols,
                          size=args.size)
    path = save_png(args.out, img)
    print(f"wrote {path} ({img.shape[1]}x{img.shape[0]})")
    return 0
