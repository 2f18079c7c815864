"""``robo-abc serve``: the grasp query HTTP API on loopback (uvicorn)."""

from __future__ import annotations

import argparse

from abc_memory.store.cli import add_as_of_arg


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "serve",
        help="serve the affordance / grasp query HTTP API (FastAPI + uvicorn, loopback by default)",
        description="POST /v1/affordance, POST /v1/grasp, GET /v1/health, GET /v1/ready, GET /v1/memory/stats; "
        "OpenAPI docs at /docs. The store is opened read-only and new shards are picked up while running. "
        "Queries run in --workers processes behind a bounded queue: a full queue or a missed deadline is "
        "503 with Retry-After. Beyond loopback a bearer token is required (--token-file or env "
        "ROBO_ABC_API_TOKEN).",
    )
    p.add_argument("--store", required=True, help="memory store: a folder or s3://bucket/prefix")
    add_as_of_arg(p)
    p.add_argument("--host", default="127.0.0.1", help="bind address (default 127.0.0.1, loopback only)")
    p.add_argument("--port", type=int, default=8000)
    p.add_argument("--max-request-mb", type=float, default=None,
                   help="largest request body accepted (MB; default 20; = serve.max_request_bytes)")
    p.add_argument("--max-image-side", type=int, default=None,
                   help="largest image width/height accepted (px; default 4096; = serve.max_image_side)")
    p.add_argument("--workers", type=int, default=None,
                   help="queries run in parallel (default: one per CPU core; = serve.workers)")
    p.add_argument("--executor", choices=["process", "thread"], default=None,
                   help="workers are processes (default) or threads (= serve.executor)")
    p.add_argument("--max-queue", type=int, default=None,
                   help="requests that may wait beyond the running ones; more get 503 + Retry-After "
                   "(default 8; = serve.max_queue)")
    p.add_argument("--deadline-s", type=float, default=None,
                   help="a request not answered this long after it arrived gets 503 + Retry-After "
                   "(default 10; = serve.deadline_s)")
    p.add_argument("--token-file", metavar="FILE",
                   help="bearer token every data route requires (else env ROBO_ABC_API_TOKEN; "
                   "needed to serve beyond loopback)")
    p.add_argument("--cors-origin", action="append", default=None, metavar="ORIGIN",
                   help="allow this origin by CORS (repeatable; default: CORS off; = serve.cors_origins)")
    p.add_argument("--log-level", default="info", choices=["critical", "error", "warning", "info", "debug"])
    from runtime.query_cli import QUERY_STAGES, add_model_options

    add_model_options(p)
    from abc_memory.config import add_config_args

    add_config_args(p, ["serve", *QUERY_STAGES])
    p.set_defaults(func=_run)


def _run(args: argparse.Namespace) -> int:
    from pathlib import Path

    from abc_memory.errors import UserError
    from abc_memory.store.location import is_remote

    if not is_remote(args.store) and not Path(args.store).is_dir():
        raise UserError(f"{args.store}: no such store folder")
    if not (0 < args.port < 65536):
        raise UserError(f"--port {args.port}: must be 1-65535")
    from dataclasses import replace

    import uvicorn

    from abc_memory.config import from_args
    from runtime.api.app import create_app

    cfg = from_args(args, "serve")  # [serve] of --config / --set, then the flags where given
    flags = {"max_request_bytes": None if args.max_request_mb is None else int(args.max_request_mb * 1024 * 1024),
             "max_image_side": args.max_image_side, "workers": args.workers, "executor": args.executor,
             "max_queue": args.max_queue, "deadline_s": args.deadline_s,
             "cors_origins": None if args.cors_origin is None else tuple(args.cors_origin)}
    try:
        cfg = replace(cfg, **{k: v for k, v in flags.items() if v is not None})
    except ValueError as exc:
        raise UserError(str(exc)) from None
    from runtime.api.auth import check_bind, load_token

    token = load_token(args.token_file)
    check_bind(args.host, token)
    spec = serve_spec(args, cfg)
    from abc_memory.store import MemoryStore

    store = MemoryStore.open(args.store, readonly=True, as_of=args.as_of)  # a bad store fails here, in one line
    if spec.backend == "dift":
        from runtime.correspondence.dift import resolve_model_path

        resolve_model_path(spec.dift_path)  # so does a missing DIFT folder; the workers load the model
    uvicorn.run(create_app(store, config=cfg, spec=spec, token=token), host=args.host, port=args.port,
                log_level=args.log_level)
    return 0


def serve_spec(args, cfg):
    """The query every worker opens: the store, backend and configs the options name."""
    from runtime.api.workers import QuerySpec
    from runtime.query_cli import stage_config

    backend = getattr(args, "backend", "default")
    return QuerySpec(
        store_root=str(args.store), as_of=getattr(args, "as_of", None), backend=backend, dift_path=getattr(args, "dift_path", None),
        encoder_path=getattr(args, "encoder_path", None), query_config=_server_query_config(args, cfg),
        backend_config=stage_config(args, "dift" if backend == "dift" else "correspondence"),
        check_ik=cfg.check_ik,
    )


def _server_query_config(args, cfg):
    """``[query]`` as given, but mapping the k memories on ``serve.query_threads`` threads unless
    ``query.workers`` was set: the pool already runs queries side by side."""
    from dataclasses import replace

    from abc_memory.config import given_fields
    from runtime.query_cli import query_config

    q = query_config(args)
    if "workers" in given_fields(args, "query"):
        return q
    return replace(q, workers=cfg.query_threads)
