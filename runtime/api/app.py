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
- ``GET /v1/health``, ``GET /v1/memory/stats``.

The store is opened read-only; retrieval re-checks the part files, so shards added
while the server runs are seen. Every error is JSON ``{"error": {"code", "message"}}``
with a 4xx status that names the problem; anything unexpected is a 500 with the same
shape and no traceback. Request bodies over ``max_request_bytes`` get 413.
"""

from __future__ import annotations

from fastapi import FastAPI

from abc_memory import __version__
from runtime.api.config import ApiConfig
from runtime.api.errors import install_error_handlers
from runtime.api.limits import BodyLimit
from runtime.api.routes import router
from runtime.api.service import GraspService

__all__ = ["ApiConfig", "create_app", "open_app"]


def create_app(store=None, query=None, planner=None, config: ApiConfig = ApiConfig()) -> FastAPI:
    """The FastAPI app over a read-only store (or a ready query/planner, e.g. in tests)."""
    app = FastAPI(
        title="Robo-ABC grasp query API",
        version=__version__,
        description="Affordance memory query and grasp selection (Robo-ABC). Errors are "
        '`{"error": {"code", "message"}}`.',
    )
    app.state.service = GraspService(store, query, planner, config)
    install_error_handlers(app)
    app.add_middleware(BodyLimit, max_bytes=config.max_request_bytes)
    app.include_router(router)
    return app


def open_app(store_root, config: ApiConfig = ApiConfig()) -> FastAPI:
    """The app over the store at ``store_root``, opened read-only."""
    from abc_memory.store import MemoryStore

    return create_app(MemoryStore.open(store_root, readonly=True), config=config)
