"""The memory browser: a web page at ``/`` and the read-only JSON endpoints it needs.

The page (``static/index.html``, ``app.js``, ``style.css``: plain JS, nothing fetched from
elsewhere) shows the store's categories, each memory's crop with its contact points and its
provenance, the rejects by stage and reason, and a query playground that calls the same
``POST /v1/affordance`` robots call. It is served by the API's own process.

Endpoints (JSON ones need the bearer token when the app has one; the page itself stays open):

- ``GET /``, ``GET /static/{index.html,app.js,style.css}``: the page.
- ``GET /v1/memory/categories``: ``{"categories": [{name, count, sources, mean_blur, first_added,
  last_added}], "total"}``.
- ``GET /v1/memory/records?category=C&limit=50&offset=0``: ``{"category", "total", "limit", "offset",
  "records": [record]}``; a record is everything but the crop bytes and the embedding (see
  :data:`RECORD_COLUMNS`), with ``crop_size`` ``[w, h]``.
- ``GET /v1/memory/records/{id}``: one record.
- ``GET /v1/memory/records/{id}/crop.png?raw=0&size=256``: the crop with its contact points (dots)
  and their mean (cross) drawn, scaled so its longer side is ``size`` px; ``raw=1``: the stored crop
  as it is, no drawing, no scaling.
- ``GET /v1/memory/rejects?limit=50&stage=&reason=``: ``{"total", "by_stage": [{stage, count}],
  "by_reason": [{stage, reason, count}], "latest": [reject row]}`` (latest first, optionally of
  one stage and/or reason).

Store access goes through the service's store lock: the store's DuckDB connection is not
thread-safe (and, where the query runs in-process, shared with it). Record ids are
checked to be content hashes before they reach SQL, and every value goes in as a parameter.
"""

from __future__ import annotations

import re
from datetime import datetime
from importlib import resources

import numpy as np
from fastapi import APIRouter, Depends, Query
from fastapi.responses import HTMLResponse, Response

from runtime.api.auth import require_token
from runtime.api.errors import ApiError, user_errors
from runtime.api.routes import service
from runtime.api.service import GraspService

router = APIRouter()
api = APIRouter(dependencies=[Depends(require_token)], tags=["memory browser"])

#: A record id: the content hash ``abc_memory.store.schema.record_id`` makes (32 hex digits).
RECORD_ID = re.compile(r"[0-9a-f]{32}")

#: The record columns the browser gets (no crop bytes, no embedding).
RECORD_COLUMNS = (
    "id", "category", "crop_format", "crop_width", "crop_height", "crop_box", "contact_points", "contact_mean",
    "source_uri", "source_hash", "frame_contact", "frame_clear", "hand_side", "contact_state", "blur_score",
    "homography_inliers", "reprojection_error", "detector", "encoder_id", "pipeline_version", "config_hash",
    "created_at",
)
REJECT_COLUMNS = ("source_uri", "source_hash", "category", "stage", "reason", "frame", "detail", "created_at")

MAX_RECORDS = 500
MAX_REJECTS = 1000

_STATIC = {
    "index.html": "text/html; charset=utf-8",
    "app.js": "text/javascript; charset=utf-8",
    "style.css": "text/css; charset=utf-8",
}
# Nothing but this origin: no CDN, no external font; crops are blob: URLs, the heat map a data: URL.
_PAGE_HEADERS = {
    "Content-Security-Policy": "default-src 'self'; img-src 'self' blob: data:; script-src 'self'; "
    "style-src 'self'; connect-src 'self'; object-src 'none'; base-uri 'none'; frame-ancestors 'none'",
    "X-Content-Type-Options": "nosniff",
    "Cache-Control": "no-cache",
}


# ---------------------------------------------------------------- the page
def _static(name: str) -> bytes:
    return (resources.files("runtime.api") / "static" / name).read_bytes()


@router.get("/", include_in_schema=False)
def index() -> HTMLResponse:
    return HTMLResponse(_static("index.html"), headers=_PAGE_HEADERS)


@router.get("/static/{name}", include_in_schema=False)
def static(name: str) -> Response:
    media = _STATIC.get(name)  # a fixed list: no path ever reaches the file system
    if media is None:
        raise ApiError(404, "not_found", f"no static file {name!r}")
    return Response(_static(name), media_type=media, headers=_PAGE_HEADERS)


# ---------------------------------------------------------------- store access
def _store(svc: GraspService):
    if svc.store is None:
        raise ApiError(503, "no_store", "the server has no memory store")
    return svc.store


def _locked(svc: GraspService, fn, *a):
    """``fn(store, *a)`` under the service's store lock, library errors as API errors."""
    store = _store(svc)
    with svc.lock:  # the store's DuckDB connection is not thread-safe
        return user_errors(fn, store, *a)


def _sql(svc: GraspService, query: str, params: list | None = None) -> list[dict]:
    return _locked(svc, lambda store: store.sql(query, params).to_pylist())


def _category(svc: GraspService, name: str) -> str:
    cat = name.strip().lower()
    cats = _locked(svc, lambda store: store.categories())
    if cat not in cats:
        known = ", ".join(cats[:20]) or "none"
        raise ApiError(404, "unknown_category", f"no category {name!r} in the store (it has: {known})")
    return cat


def _record_id(rid: str) -> str:
    if not RECORD_ID.fullmatch(rid):
        raise ApiError(422, "bad_id", "a record id is 32 lower-case hex digits (a content hash)")
    return rid


def _round(v, nd: int = 4):
    if isinstance(v, float):
        return round(v, nd)
    if isinstance(v, list):
        return [_round(x, nd) for x in v]
    return v


def _jsonable_row(row: dict) -> dict:
    return {k: (v.isoformat() if isinstance(v, datetime) else _round(v)) for k, v in row.items()}


def _record_json(row: dict) -> dict:
    d = _jsonable_row(row)
    d["crop_size"] = [d.pop("crop_width"), d.pop("crop_height")]
    return d


_RECORD_SELECT = ", ".join(RECORD_COLUMNS)


# ---------------------------------------------------------------- JSON endpoints
@api.get("/v1/memory/categories")
def categories(svc: GraspService = Depends(service)) -> dict:
    """Every stored category with its number of memories (and sources, mean blur, first/last added)."""
    rows = _sql(svc, "SELECT name, records AS count, sources, mean_blur, first_added, last_added "
                     "FROM categories ORDER BY name")
    cats = [_jsonable_row(r) for r in rows]
    return {"categories": cats, "total": sum(c["count"] for c in cats)}


@api.get("/v1/memory/records")
def records(
    category: str | None = Query(None, max_length=200, description="one stored category; all when left out"),
    limit: int = Query(50, ge=1, le=MAX_RECORDS),
    offset: int = Query(0, ge=0),
    svc: GraspService = Depends(service),
) -> dict:
    """A page of memory records (without crop bytes and embedding), oldest first."""
    where, params = "", []
    if category is not None:
        category = _category(svc, category)
        where, params = "WHERE category = ?", [category]
    total = _sql(svc, f"SELECT count(*) AS n FROM memory_light {where}", params or None)[0]["n"]
    rows = _sql(svc, f"SELECT {_RECORD_SELECT} FROM memory_light {where} ORDER BY created_at, id LIMIT ? OFFSET ?",
                [*params, limit, offset])
    return {"category": category, "total": total, "limit": limit, "offset": offset,
            "records": [_record_json(r) for r in rows]}


def _one(svc: GraspService, rid: str, columns: str) -> dict:
    rows = _sql(svc, f"SELECT {columns} FROM memory WHERE id = ?", [_record_id(rid)])
    if not rows:
        raise ApiError(404, "unknown_record", f"no memory record {rid} in the store")
    return rows[0]


@api.get("/v1/memory/records/{rid}")
def record(rid: str, svc: GraspService = Depends(service)) -> dict:
    """One memory record (without crop bytes and embedding)."""
    return _record_json(_one(svc, rid, _RECORD_SELECT))


@api.get("/v1/memory/records/{rid}/crop.png", response_class=Response,
         responses={200: {"content": {"image/png": {}}}})
def crop_png(
    rid: str,
    raw: bool = Query(False, description="the stored crop, nothing drawn, not scaled"),
    size: int = Query(256, ge=32, le=1024, description="longer side of the drawn picture (px)"),
    svc: GraspService = Depends(service),
) -> Response:
    """The crop with its 5 contact points (dots) and their mean (cross); ``raw=1``: the crop alone."""
    import cv2

    from abc_memory.viz import draw_points

    row = _one(svc, rid, "crop, crop_format, contact_points, contact_mean")
    data = row["crop"]
    if raw and row["crop_format"] == "png":
        return Response(data, media_type="image/png", headers={"Cache-Control": "private, max-age=3600"})
    bgr = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
    if bgr is None:
        raise ApiError(500, "bad_crop", f"the stored crop of record {rid} cannot be decoded")
    if not raw:
        rgb = draw_points(bgr[..., ::-1], row["contact_points"], row["contact_mean"], size=size,
                          radius=max(2, size // 64))
        bgr = np.ascontiguousarray(rgb[..., ::-1])
    ok, buf = cv2.imencode(".png", bgr)
    if not ok:
        raise ApiError(500, "encode_failed", "could not encode the crop as PNG")
    return Response(buf.tobytes(), media_type="image/png", headers={"Cache-Control": "private, max-age=3600"})


@api.get("/v1/memory/rejects")
def rejects(
    limit: int = Query(50, ge=1, le=MAX_REJECTS, description="how many of the latest rows"),
    stage: str | None = Query(None, max_length=200, description="only the latest rows of this stage"),
    reason: str | None = Query(None, max_length=500, description="only the latest rows of this reason"),
    svc: GraspService = Depends(service),
) -> dict:
    """What the builds rejected: counts by stage and by (stage, reason), and the latest rows."""
    by_reason = _sql(svc, "SELECT stage, reason, count(*) AS count FROM rejects GROUP BY stage, reason "
                          "ORDER BY count DESC, stage, reason")
    by_stage = _sql(svc, "SELECT stage, count(*) AS count FROM rejects GROUP BY stage ORDER BY count DESC, stage")
    conds, params = [], []
    if stage is not None:
        conds.append("stage = ?")
        params.append(stage)
    if reason is not None:
        conds.append("reason = ?")
        params.append(reason)
    where = ("WHERE " + " AND ".join(conds)) if conds else ""
    latest = _sql(svc, f"SELECT {', '.join(REJECT_COLUMNS)} FROM rejects {where} "
                       "ORDER BY created_at DESC, source_uri LIMIT ?", [*params, limit])
    return {"total": sum(r["count"] for r in by_stage), "by_stage": by_stage, "by_reason": by_reason,
            "latest": [_jsonable_row(r) for r in latest]}


router.include_router(api)
