"""The grasp query HTTP API (FastAPI): where to hold an object, and the grasp pose to take it.

Endpoints (OpenAPI docs at ``/docs``):

- ``POST /v1/affordance``: an image (base64 PNG/JPEG in JSON, or a multipart upload)
  with a box or a mask, optional category and k -> the contact point and its provenance
  (``AffordanceAnswer.to_json()``).
- ``POST /v1/grasp``: RGB + depth + intrinsics (+ optional cam_to_world, box/mask,
  category, k, a GraspGroup candidate array, or a known 2-D point) -> the grasp pose.
  Depth is base64 of either a ``.npy`` file (float32/float64 metres, or uint16 millimetres)
  or a 16-bit PNG in millimetres (0 = no reading); the format is detected from the bytes.
  Candidates are an N x 17 list of lists or base64 ``.npy`` (graspnetAPI's layout).
- ``GET /v1/health`` (liveness, fast under load), ``GET /v1/ready`` (200 once the workers
  have loaded the memory), ``GET /v1/memory/stats``.

Queries run in a pool of workers (:mod:`runtime.api.workers`) behind a bounded queue:
a full queue or a missed deadline is ``503`` with ``Retry-After``. With a token set
(:mod:`runtime.api.auth`) every data route needs ``Authorization: Bearer <token>``.

The store is opened read-only; retrieval re-checks the part files, so shards added
while the server runs are seen. Every error is JSON ``{"error": {"code", "message"}}``
with a 4xx status that names the problem; anything unexpected is a 500 with the same
shape and no traceback. Request bodies over ``max_request_bytes`` get 413.
"""

from __future__ import annotations

from contextlib import asynccontextmanager

from fastapi import FastAPI

from abc_memory import __version__
from runtime.api.browser import router as browser_router
from runtime.api.config import ApiConfig
from runtime.api.errors import install_error_handlers
from runtime.api.limits import BodyLimit, EarlyBusy, StampArrival
from runtime.api.routes import router
from runtime.api.service import GraspService
from runtime.api.workers import QuerySpec

__all__ = ["ApiConfig", "QuerySpec", "create_app", "open_app"]


def create_app(store=None, query=None, planner=None, config: ApiConfig = ApiConfig(),
               spec: QuerySpec | None = None, token: bytes | None = None) -> FastAPI:
    """The FastAPI app over a read-only store.

    Queries run in ``config.workers`` workers that each open their own query from ``spec``
    (by default the weight-free query over ``store``); a ready ``query``/``planner`` (tests,
    fakes) runs on one worker thread instead. ``token``: the bearer token every data route
    requires (see :mod:`runtime.api.auth`); None: no access control.
    """
    if spec is None and query is None and planner is None and store is not None:
        from runtime.query import QueryConfig

        spec = QuerySpec(str(store.root), query_config=QueryConfig(workers=config.query_threads),
                         check_ik=config.check_ik)
    service = GraspService(store, query, planner, config, spec=spec)

    @asynccontextmanager
    async def lifespan(_app):
        service.pool.start()
        try:
            yield
        finally:
            service.pool.close()

    app = FastAPI(
        title="Robo-ABC grasp query API",
        version=__version__,
        description="Affordance memory query and grasp selection (Robo-ABC). Errors are "
        '`{"error": {"code", "message"}}`; 503s carry `Retry-After`.',
        lifespan=lifespan,
    )
    app.state.service = service
    app.state.token = token
    install_error_handlers(app)
    app.add_middleware(BodyLimit, max_bytes=config.max_request_bytes)
    app.add_middleware(EarlyBusy, pool=service.pool)
    if config.cors_origins:
        from fastapi.middleware.cors import CORSMiddleware

        app.add_middleware(CORSMiddleware, allow_origins=list(config.cors_origins), allow_methods=["GET", "POST"],
                           allow_headers=["Authorization", "Content-Type"])
    app.add_middleware(StampArrival)
    app.include_router(router)
    app.include_router(browser_router)  # the memory browser page at / and its read-only JSON
    return app


def open_app(store_root, config: ApiConfig = ApiConfig(), token: bytes | None = None) -> FastAPI:
    """The app over the store at ``store_root``, opened read-only."""
    from abc_memory.store import MemoryStore

    return create_app(MemoryStore.open(store_root, readonly=True), config=config, token=token)
