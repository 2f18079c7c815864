"""``robo-abc eval affordance``: SR / NSS / DTM of the query on AGD20K-layout data."""

from __future__ import annotations

import argparse

from abc_memory.store.cli import add_as_of_arg


def parse_ks(text: str) -> tuple[int, ...]:
    try:
        ks = tuple(int(p) for p in text.split(",") if p.strip())
    except ValueError:
        ks = ()
    if not ks or min(ks) < 1:
        raise argparse.ArgumentTypeError(f"--top-k is a comma-separated list of k >= 1, got {text!r}")
    return ks


def cmd_affordance(args) -> int:
    from dataclasses import replace

    from abc_memory.config import from_args
    from abc_memory.errors import UserError
    from runtime.eval.agd20k import open_dataset
    from runtime.eval.evaluate import evaluate
    from runtime.eval.report import write_report
    from runtime.query_cli import open_query, query_config

    config = from_args(args, "eval")  # [eval] of --config / --set, then the flags below where given
    changes = {k: v for k, v in (("top_k", args.top_k), ("seed", args.seed)) if v is not None}
    if args.main_k:  # 0 or absent: the config's, or 5 when --top-k leaves it out
        changes["main_k"] = args.main_k
    elif args.top_k is not None and config.main_k not in args.top_k:
        changes["main_k"] = 5 if 5 in args.top_k else max(args.top_k)
    if args.box_dilation is not None:
        changes["dataset"] = replace(config.dataset, box_dilation=args.box_dilation)
    try:
        config = replace(config, **changes)
    except ValueError as exc:
        raise UserError(str(exc)) from None
    dataset = open_dataset(args.data, boxes=args.boxes, config=config.dataset, actions=args.action)
    if args.limit:
        dataset.samples = dataset.samples[: args.limit]
    from_gt = sum(sm.box_source == "heatmap" for sm in dataset.samples)
    if from_gt and not args.box_from_gt:
        where = f"in {dataset.boxes_path}" if dataset.boxes_path else f"(no --boxes, no {config.dataset.boxes_file} in DATA)"
        raise UserError(f"{from_gt} of {len(dataset.samples)} images have no query box {where}; give --boxes FILE, "
                        "or --box-from-gt to take them from the ground-truth heat maps (an oracle input: the report "
                        "says so in its first line)")
    query = open_query(args, query_config(args, top_k=max(config.ks())))
    res = evaluate(dataset, query, config, progress=not args.quiet)
    paths = write_report(res, dataset, args.out)
    main = res["main_method"]
    for g in ("seen", "unseen", "overall"):
        a, c, r = (res["summary"][g][m] for m in (main, "box centre", "random in box"))
        if a["n"]:
            print(f"{g:<8} n={a['n']:<4} SR {a['sr']:.3f}  NSS {a['nss']:.3f}  DTM {a['dtm']:.3f}   "
                  f"(box centre SR {c['sr']:.3f}, random SR {r['sr']:.3f})")
    print(f"encoder {res['encoder_id']}; correspondence {res['backend_id']}; {res['n_skipped']} skipped")
    print(f"report: {paths['report']}")
    return 0


def register(subparsers) -> None:
    from abc_memory.config import add_config_args
    from runtime.query_cli import QUERY_STAGES, add_model_options

    p = subparsers.add_parser("eval", help="evaluate the affordance query (SR, NSS, DTM)")
    sub = p.add_subparsers(dest="eval_command", metavar="WHAT", required=True)
    a = sub.add_parser(
        "affordance",
        help="SR / NSS / DTM on AGD20K-layout data, seen and unseen, with floors and the top-k ablation",
        description="Query the memory for every image under DATA/egocentric/<action>/<object>/ and score the "
        "point against DATA/GT/... (Robo-ABC Sec. 4.1.2). Writes report.md, metrics.json and figures.",
    )
    a.add_argument("--data", required=True, metavar="DIR", help="AGD20K-layout folder (egocentric/, GT/)")
    a.add_argument("--store", required=True, metavar="DIR", help="memory store: a folder or s3://bucket/prefix")
    add_as_of_arg(a)
    a.add_argument("--out", required=True, metavar="REPORT_DIR", help="folder for report.md, metrics.json, plots")
    a.add_argument("--top-k", type=parse_ks, default=None, metavar="1,3,5",
                   help="the top-k ablation (default 1,3,5, the paper's; = eval.top_k)")
    a.add_argument("--main-k", type=int, default=None, help="k of the headline table (default 5)")
    a.add_argument("--boxes", metavar="FILE",
                   help="JSON {image key: [x1,y1,x2,y2]} (default DATA/boxes.json if present)")
    a.add_argument("--box-from-gt", action="store_true",
                   help="images without a box in the box file take one from their ground-truth heat map: an oracle "
                   "input, named in the report's first line (without it such images are an error)")
    a.add_argument("--box-dilation", type=float, default=None,
                   help="grow a box made from a heat map by this fraction per side (default: DatasetConfig's)")
    a.add_argument("--action", action="append", metavar="NAME",
                   help="evaluate only this action folder (repeatable; the paper uses 'hold'; default: all)")
    a.add_argument("--seed", type=int, default=None, help="seed of the random-in-box floor (default 0; = eval.seed)")
    a.add_argument("--limit", type=int, default=0, help="evaluate only the first N images (0: all)")
    a.add_argument("--quiet", action="store_true", help="no progress bar")
    add_model_options(a)
    add_config_args(a, ["eval", *QUERY_STAGES])
    a.set_defaults(func=cmd_affordance)
