"""``robo-abc serve``: the grasp query HTTP API on loopback (uvicorn)."""

from __future__ import annotations

import argparse


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "serve",
        help="serve the affordance / grasp query HTTP API (FastAPI + uvicorn, loopback by default)",
        description="POST /v1/affordance, POST /v1/grasp, GET /v1/health, GET /v1/memory/stats; "
        "OpenAPI docs at /docs. The store is opened read-only and new shards are picked up while running.",
    )
    p.add_argument("--store", required=True, help="memory store folder")
    p.add_argument("--host", default="127.0.0.1", help="bind address (default 127.0.0.1, loopback only)")
    p.add_argument("--port", type=int, default=8000)
    p.add_argument("--max-request-mb", type=float, default=None,
                   help="largest request body accepted (MB; default 20; = serve.max_request_bytes)")
    p.add_argument("--max-image-side", type=int, default=None,
                   help="largest image width/height accepted (px; default 4096; = serve.max_image_side)")
    p.add_argument("--log-level", default="info", choices=["critical", "error", "warning", "info", "debug"])
    from abc_memory.config import add_config_args

    add_config_args(p, ["serve", "query", "correspondence"])
    p.set_defaults(func=_run)


def _run(args: argparse.Namespace) -> int:
    from pathlib import Path

    from abc_memory.errors import UserError

    if not Path(args.store).is_dir():
        raise UserError(f"{args.store}: no such store folder")
    if not (0 < args.port < 65536):
        raise UserError(f"--port {args.port}: must be 1-65535")
    from dataclasses import replace

    import uvicorn

    from abc_memory.config import from_args
    from runtime.api.app import create_app
    from runtime.query_cli import open_query

    cfg = from_args(args, "serve")  # [serve] of --config / --set, then the flags where given
    if args.max_request_mb is not None:
        cfg = replace(cfg, max_request_bytes=int(args.max_request_mb * 1024 * 1024))
    if args.max_image_side is not None:
        cfg = replace(cfg, max_image_side=args.max_image_side)
    query = open_query(args)
    uvicorn.run(create_app(query.store, query=query, config=cfg), host=args.host, port=args.port,
                log_level=args.log_level)
    return 0
