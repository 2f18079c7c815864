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

import base64
import binascii
import io
import json
import logging
import threading
import time
from dataclasses import dataclass
from typing import Any

import numpy as np
from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from pydantic import BaseModel, ConfigDict, Field
from starlette.exceptions import HTTPException as StarletteHTTPException

from abc_memory import __version__
from abc_memory.errors import InputError, StoreError, UserError

log = logging.getLogger("robo_abc.api")


@dataclass(frozen=True)
class ApiConfig:
    max_request_bytes: int = 20 * 1024 * 1024
    max_image_side: int = 4096
    max_candidates: int = 20000
    max_k: int = 50
    check_ik: bool = True


class ApiError(Exception):
    def __init__(self, status: int, code: str, message: str):
        super().__init__(message)
        self.status, self.code, self.message = status, code, message


def _error(status: int, code: str, message: str) -> JSONResponse:
    return JSONResponse({"error": {"code": code, "message": message}}, status_code=status)


# ----------------------------------------------------------------------------- request models


class Intrinsics(BaseModel):
    model_config = ConfigDict(extra="forbid")
    fx: float = Field(gt=0)
    fy: float = Field(gt=0)
    cx: float
    cy: float


class AffordanceRequest(BaseModel):
    model_config = ConfigDict(extra="forbid")
    image: str = Field(description="base64 PNG or JPEG (RGB)")
    box: list[float] | None = Field(None, description="[x1, y1, x2, y2] pixels")
    mask: str | None = Field(None, description="base64 PNG, nonzero = object")
    category: str | None = None
    k: int | None = Field(None, ge=1)


class GraspRequest(BaseModel):
    model_config = ConfigDict(extra="forbid")
    rgb: str | None = Field(None, description="base64 PNG or JPEG; needed unless 'point' is given")
    depth: str = Field(description="base64 .npy (float metres or uint16 mm) or 16-bit PNG (mm)")
    intrinsics: Intrinsics
    cam_to_world: list[list[float]] | None = Field(None, description="4x4, OpenCV camera (x right, y down, z forward)")
    box: list[float] | None = None
    mask: str | None = None
    category: str | None = None
    k: int | None = Field(None, ge=1)
    point: list[float] | None = Field(None, description="known 2-D contact point (x, y); skips the affordance query")
    candidates: list[list[float]] | str | None = Field(
        None, description="GraspGroup array N x 17 (list of lists, or base64 .npy)"
    )


# ----------------------------------------------------------------------------- decoding


def _b64(data: str, field: str) -> bytes:
    if not isinstance(data, str) or not data:
        raise ApiError(422, "bad_base64", f"{field}: expected a non-empty base64 string")
    if data.startswith("data:") and "," in data:
        data = data.split(",", 1)[1]
    try:
        return base64.b64decode(data, validate=True)
    except (binascii.Error, ValueError):
        raise ApiError(422, "bad_base64", f"{field}: not valid base64") from None


def _check_dims(w: int, h: int, field: str, cfg: ApiConfig) -> None:
    if max(w, h) > cfg.max_image_side:
        raise ApiError(413, "image_too_large", f"{field}: {w}x{h} exceeds the {cfg.max_image_side} px limit per side")


def _image_dims(raw: bytes) -> tuple[int, int] | None:
    """Width, height from a PNG/JPEG header without decoding (guards decompression bombs)."""
    from PIL import Image

    try:
        with Image.open(io.BytesIO(raw)) as im:
            return im.size
    except Exception:
        return None


def decode_image(raw: bytes, field: str, cfg: ApiConfig, flags: str = "rgb") -> np.ndarray:
    import cv2

    dims = _image_dims(raw)
    if dims is None:
        raise ApiError(422, "not_an_image", f"{field}: the bytes are not a PNG or JPEG image")
    _check_dims(dims[0], dims[1], field, cfg)
    mode = {"rgb": cv2.IMREAD_COLOR, "gray": cv2.IMREAD_GRAYSCALE, "any": cv2.IMREAD_UNCHANGED}[flags]
    img = cv2.imdecode(np.frombuffer(raw, np.uint8), mode)
    if img is None:
        raise ApiError(422, "not_an_image", f"{field}: the image cannot be decoded")
    if flags == "rgb":
        img = cv2.cvtColor(img, cv2.COLOR_BGR2RGB)
    return img


def decode_depth(raw: bytes, cfg: ApiConfig) -> np.ndarray:
    """``.npy`` (float metres or uint16 mm) or a 16-bit PNG (mm) -> float32 metres (NaN = none)."""
    if raw[:6] == b"\x93NUMPY":
        try:
            arr = np.load(io.BytesIO(raw), allow_pickle=False)
        except Exception as exc:
            raise ApiError(422, "bad_depth", f"depth: not a readable .npy array ({exc})") from None
        if arr.ndim != 2:
            raise ApiError(422, "bad_depth", f"depth: must be a 2-D array, got shape {list(arr.shape)}")
        _check_dims(arr.shape[1], arr.shape[0], "depth", cfg)
        if np.issubdtype(arr.dtype, np.floating):
            return arr.astype(np.float32)
        if arr.dtype == np.uint16:
            d = arr.astype(np.float32) / 1000.0
            d[arr == 0] = np.nan
            return d
        raise ApiError(422, "bad_depth", f"depth: .npy must be float metres or uint16 millimetres, got {arr.dtype}")
    if raw[:8] == b"\x89PNG\r\n\x1a\n":
        img = decode_image(raw, "depth", cfg, flags="any")
        if img.dtype != np.uint16 or img.ndim != 2:
            raise ApiError(422, "bad_depth", "depth: a PNG depth must be single-channel 16-bit (millimetres)")
        d = img.astype(np.float32) / 1000.0
        d[img == 0] = np.nan
        return d
    raise ApiError(422, "bad_depth", "depth: expected base64 of a .npy file or a 16-bit PNG")


def decode_candidates(c, cfg: ApiConfig) -> np.ndarray:
    if isinstance(c, str):
        raw = _b64(c, "candidates")
        try:
            arr = np.load(io.BytesIO(raw), allow_pickle=False)
        except Exception:
            raise ApiError(422, "bad_candidates", "candidates: base64 is not a readable .npy array") from None
    else:
        lens = {len(r) for r in c}
        if len(lens) > 1:
            raise ApiError(422, "bad_candidates", f"candidates: rows have different lengths {sorted(lens)}")
        arr = np.asarray(c, dtype=np.float64)
        if arr.size == 0:
            arr = arr.reshape(0, 17)
    if arr.ndim != 2 or arr.shape[1] != 17:
        raise ApiError(
            422, "bad_candidates",
            f"candidates: must be N x 17 (graspnetAPI GraspGroup layout), got shape {list(arr.shape)}",
        )
    if len(arr) > cfg.max_candidates:
        raise ApiError(413, "too_many_candidates", f"candidates: {len(arr)} rows exceed the limit {cfg.max_candidates}")
    return arr


# ----------------------------------------------------------------------------- middleware


class _TooLarge(Exception):
    pass


class BodyLimit:
    """Reject bodies over ``max_bytes`` with 413, from Content-Length or while streaming."""

    def __init__(self, app, max_bytes: int):
        self.app, self.max_bytes = app, max_bytes

    async def __call__(self, scope, receive, send):
        if scope["type"] != "http":
            return await self.app(scope, receive, send)
        for k, v in scope.get("headers", []):
            if k == b"content-length":
                try:
                    n = int(v)
                except ValueError:
                    n = 0
                if n > self.max_bytes:
                    return await _send_json(send, 413, "request_too_large",
                                            f"request body of {n} bytes exceeds the limit of {self.max_bytes}")
        seen = 0
        started = False

        async def recv():
            nonlocal seen
            msg = await receive()
            if msg["type"] == "http.request":
                seen += len(msg.get("body", b""))
                if seen > self.max_bytes:
                    raise _TooLarge
            return msg

        async def snd(msg):
            nonlocal started
            if msg["type"] == "http.response.start":
                started = True
            await send(msg)

        try:
            await self.app(scope, recv, snd)
        except _TooLarge:
            if not started:
                await _send_json(send, 413, "request_too_large", f"request body exceeds the limit of {self.max_bytes} bytes")


async def _send_json(send, status, code, message):
    body = json.dumps({"error": {"code": code, "message": message}}).encode()
    await send({"type": "http.response.start", "status": status,
                "headers": [(b"content-type", b"application/json"), (b"content-length", str(len(body)).encode())]})
    await send({"type": "http.response.body", "body": body})


# ----------------------------------------------------------------------------- the service


class GraspService:
    """The store, one affordance query and one grasp planner, shared by all requests."""

    def __init__(self, store=None, query=None, planner=None, config: ApiConfig = ApiConfig()):
        self.store = store if store is not None else getattr(query, "store", None)
        self.config = config
        self._query = query
        self._planner = planner
        self._qlock = threading.Lock()
        self._plock = threading.Lock()

    @property
    def query(self):
        with self._qlock:
            if self._query is None:
                if self.store is None:
                    raise ApiError(503, "no_store", "the server has no memory store")
                from runtime.query import AffordanceQuery

                self._query = AffordanceQuery(self.store)
            return self._query

    @property
    def planner(self):
        with self._plock:
            if self._planner is None:
                from runtime.grasp.planner import GraspPlanner

                self._planner = GraspPlanner(check_ik=self.config.check_ik)
            return self._planner

    def affordance(self, rgb, box, mask, category, k):
        if k is not None and k > self.config.max_k:
            raise ApiError(422, "bad_k", f"k = {k} exceeds the limit {self.config.max_k}")
        q = self.query
        with self._qlock:  # the query's caches and the store's DuckDB connection are not thread-safe
            return q.query(rgb, box=box, mask=mask, category=category, k=k)


def _check_box(box, w, h, field="box"):
    if box is None:
        return None
    if len(box) != 4:
        raise ApiError(422, "bad_box", f"{field}: must be [x1, y1, x2, y2], got {len(box)} numbers")
    x1, y1, x2, y2 = box
    if not np.isfinite(box).all() or x2 <= x1 or y2 <= y1:
        raise ApiError(422, "bad_box", f"{field}: {box} is empty or not finite (need x2 > x1, y2 > y1)")
    if x1 < 0 or y1 < 0 or x2 > w or y2 > h:
        raise ApiError(422, "box_outside_image", f"{field}: {box} lies outside the {w}x{h} image")
    return [float(v) for v in box]


def _mask(b64: str | None, w: int, h: int, cfg: ApiConfig):
    if b64 is None:
        return None
    m = decode_image(_b64(b64, "mask"), "mask", cfg, flags="gray")
    if m.shape != (h, w):
        raise ApiError(422, "bad_mask", f"mask: {m.shape[1]}x{m.shape[0]} does not match the {w}x{h} image")
    if not (m > 0).any():
        raise ApiError(422, "bad_mask", "mask: empty (no nonzero pixel)")
    return m > 0


def create_app(store=None, query=None, planner=None, config: ApiConfig = ApiConfig()) -> FastAPI:
    """The FastAPI app over a read-only store (or a ready query/planner, e.g. in tests)."""
    svc = GraspService(store, query, planner, config)
    app = FastAPI(
        title="Robo-ABC grasp query API",
        version=__version__,
        description="Affordance memory query and grasp selection (Robo-ABC). Errors are "
        '`{"error": {"code", "message"}}`.',
    )
    app.state.service = svc

    @app.exception_handler(ApiError)
    async def _api_error(_req: Request, exc: ApiError):
        return _error(exc.status, exc.code, exc.message)

    @app.exception_handler(RequestValidationError)
    async def _validation(_req: Request, exc: RequestValidationError):
        parts = []
        for e in exc.errors()[:5]:
            loc = ".".join(str(x) for x in e.get("loc", ()) if x != "body")
            typ = e.get("type", "")
            msg = "unknown field" if typ == "extra_forbidden" else e.get("msg", "invalid")
            parts.append(f"{loc or 'body'}: {msg}")
        code = "unknown_field" if any(e.get("type") == "extra_forbidden" for e in exc.errors()) else "invalid_request"
        if any(e.get("type") == "json_invalid" for e in exc.errors()):
            code = "bad_json"
        return _error(422, code, "; ".join(parts) or "invalid request")

    @app.exception_handler(StarletteHTTPException)
    async def _http(_req: Request, exc: StarletteHTTPException):
        code = {404: "not_found", 405: "method_not_allowed"}.get(exc.status_code, "http_error")
        return _error(exc.status_code, code, str(exc.detail))

    @app.exception_handler(Exception)
    async def _unexpected(_req: Request, exc: Exception):
        log.exception("unexpected error")
        return _error(500, "internal_error", f"unexpected {type(exc).__name__}; see the server log")

    app.add_middleware(BodyLimit, max_bytes=config.max_request_bytes)

    def _user_errors(fn, *a, **kw):
        try:
            return fn(*a, **kw)
        except ApiError:
            raise
        except StoreError as exc:
            raise ApiError(503, "store_error", str(exc)) from None
        except (InputError, UserError, ValueError) as exc:
            raise ApiError(422, "bad_input", str(exc)) from None

    @app.get("/v1/health")
    def health() -> dict:
        out: dict[str, Any] = {"status": "ok", "version": __version__}
        if svc.store is not None:
            out["memories"] = svc.store.count()
            out["encoder_id"] = svc.store.info.encoder_id
        return out

    @app.get("/v1/memory/stats")
    def stats() -> dict:
        if svc.store is None:
            raise ApiError(503, "no_store", "the server has no memory store")
        svc.store.refresh()
        with svc._qlock:
            st = _user_errors(svc.store.stats)
        return json.loads(json.dumps(st, default=str))

    def _affordance(rgb, box, mask_b64, category, k):
        h, w = rgb.shape[:2]
        box = _check_box(box, w, h)
        mask = _mask(mask_b64, w, h, config)
        if box is None and mask is None:
            raise ApiError(422, "missing_box", "give the object's box or mask")
        ans = _user_errors(svc.affordance, rgb, box, mask, category, k)
        return ans

    @app.post("/v1/affordance")
    async def affordance(request: Request):
        """JSON ``AffordanceRequest`` or multipart (``image`` file, ``box`` JSON text, ``mask`` file,
        ``category``, ``k``)."""
        ctype = request.headers.get("content-type", "")
        if ctype.startswith("multipart/form-data"):
            form = await request.form()
            allowed = {"image", "box", "mask", "category", "k"}
            extra = set(form.keys()) - allowed
            if extra:
                raise ApiError(422, "unknown_field", f"unknown form field(s): {', '.join(sorted(extra))}")
            up = form.get("image")
            if up is None or not hasattr(up, "read"):
                raise ApiError(422, "missing_image", "multipart: an 'image' file is required")
            raw = await up.read()
            mask_b64 = None
            if form.get("mask") is not None and hasattr(form.get("mask"), "read"):
                mask_b64 = base64.b64encode(await form.get("mask").read()).decode()
            box = None
            if form.get("box"):
                try:
                    box = json.loads(form.get("box"))
                    box = [float(v) for v in box]
                except (ValueError, TypeError):
                    raise ApiError(422, "bad_box", "box: must be JSON [x1, y1, x2, y2]") from None
            k = None
            if form.get("k"):
                try:
                    k = int(form.get("k"))
                except ValueError:
                    raise ApiError(422, "bad_k", "k: must be an integer") from None
                if k < 1:
                    raise ApiError(422, "bad_k", "k: must be >= 1")
            category = form.get("category") or None
        else:
            try:
                body = AffordanceRequest.model_validate_json(await request.body())
            except Exception as exc:
                from pydantic import ValidationError

                if isinstance(exc, ValidationError):
                    raise RequestValidationError(exc.errors()) from None
                raise
            raw = _b64(body.image, "image")
            box, mask_b64, category, k = body.box, body.mask, body.category, body.k
        rgb = decode_image(raw, "image", config)
        t0 = time.perf_counter()
        from starlette.concurrency import run_in_threadpool

        ans = await run_in_threadpool(_affordance, rgb, box, mask_b64, category, k)
        out = ans.to_json()
        out["timings_s"]["request"] = round(time.perf_counter() - t0, 6)
        return out

    @app.post("/v1/grasp")
    def grasp(body: GraspRequest) -> dict:
        t0 = time.perf_counter()
        depth = decode_depth(_b64(body.depth, "depth"), config)
        h, w = depth.shape
        rgb = None
        if body.rgb is not None:
            rgb = decode_image(_b64(body.rgb, "rgb"), "rgb", config)
            if rgb.shape[:2] != (h, w):
                raise ApiError(422, "size_mismatch", f"rgb is {rgb.shape[1]}x{rgb.shape[0]} but depth is {w}x{h}")
        box = _check_box(body.box, w, h)
        mask = _mask(body.mask, w, h, config)
        if box is None and mask is None:
            raise ApiError(422, "missing_box", "give the object's box or mask")
        cam_d = {"width": w, "height": h, **body.intrinsics.model_dump(), "cam_to_world": body.cam_to_world}
        if body.cam_to_world is not None:
            m = np.asarray(body.cam_to_world, dtype=float) if all(len(r) == 4 for r in body.cam_to_world) else None
            if m is None or m.shape != (4, 4):
                raise ApiError(422, "bad_cam_to_world", "cam_to_world: must be a 4x4 matrix")
        from runtime.grasp.pointcloud import Camera

        camera = _user_errors(Camera.from_dict, cam_d, "intrinsics/cam_to_world")
        cands = decode_candidates(body.candidates, config) if body.candidates is not None else None
        timings: dict[str, float] = {"decode": time.perf_counter() - t0}
        answer = None
        if body.point is not None:
            from runtime.grasp.planner import check_point

            if len(body.point) != 2:
                raise ApiError(422, "bad_point", "point: must be [x, y]")
            point = _user_errors(check_point, body.point, w, h)
        else:
            if rgb is None:
                raise ApiError(422, "missing_rgb", "rgb is required unless a 2-D 'point' is given")
            ans = _user_errors(svc.affordance, rgb, box, mask, body.category, body.k)
            point, answer = ans.point, ans.to_json()
            for k, v in ans.timings.items():
                timings[f"query_{k}"] = float(v)
        plan = _user_errors(svc.planner.plan, depth, camera, point, box=box, mask=mask, candidates=cands, rgb=rgb)
        timings.update(plan.timings)
        timings["total"] = time.perf_counter() - t0
        d = plan.to_json()
        if plan.grasp is None:
            raise ApiError(422, "no_feasible_grasp", f"no feasible grasp: {plan.reason} (candidates {plan.counts})")
        g = d["grasp"]
        return {
            "rotation": g["rotation"],
            "translation": g["translation"],
            "width": g["width"],
            "score": g["score"],
            "convention": g["convention"],
            "frame": d["frame"],
            "contact_point_2d": d["contact_point_2d"],
            "contact_point_3d": d["contact_point_3d"],
            "candidates": d["candidates"],
            "candidate_source": d["candidate_source"],
            "timings_s": {k: round(float(v), 6) for k, v in timings.items()},
            "affordance": answer,
        }

    return app


def open_app(store_root, config: ApiConfig = ApiConfig()) -> FastAPI:
    """The app over the store at ``store_root``, opened read-only."""
    from abc_memory.store import MemoryStore

    return create_app(MemoryStore.open(store_root, readonly=True), config=config)
