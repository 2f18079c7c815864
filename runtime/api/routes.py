"""The API's routes: health and memory stats, the affordance query, the grasp pose.

Each route gets the shared :class:`~runtime.api.service.GraspService` as a FastAPI
dependency (:func:`service`); the affordance route also gets its input from one
(:func:`affordance_input`), which reads either a JSON body or a multipart upload.
"""

from __future__ import annotations

import base64
import json
import time
from dataclasses import dataclass
from typing import Any

import numpy as np
from fastapi import APIRouter, Depends, Request
from fastapi.exceptions import RequestValidationError
from starlette.concurrency import run_in_threadpool

from abc_memory import __version__
from runtime.api.auth import authorized, require_token
from runtime.api.decoding import (
    b64_bytes,
    check_box,
    decode_candidates,
    decode_depth,
    decode_image,
    decode_mask,
)
from runtime.api.errors import ApiError, user_errors
from runtime.api.limits import arrival
from runtime.api.models import AffordanceRequest, GraspRequest
from runtime.api.service import GraspService
from runtime.api.workers import GraspJob

router = APIRouter()


def service(request: Request) -> GraspService:
    """The app's one service (made by ``create_app``)."""
    return request.app.state.service


@dataclass
class AffordanceInput:
    image: bytes
    box: list[float] | None
    mask_b64: str | None
    category: str | None
    k: int | None
    return_map: bool = False


FORM_FIELDS = {"image", "box", "mask", "category", "k", "return_map"}


async def affordance_input(request: Request) -> AffordanceInput:
    """The affordance request as JSON (``AffordanceRequest``) or multipart (``image`` file, ``box`` JSON
    text, ``mask`` file, ``category``, ``k``), checked field by field with the API's error codes."""
    if request.headers.get("content-type", "").startswith("multipart/form-data"):
        form = await request.form()
        extra = set(form.keys()) - FORM_FIELDS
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
                box = [float(v) for v in json.loads(form.get("box"))]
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
        return_map = str(form.get("return_map") or "").strip().lower() in ("1", "true", "yes")
        return AffordanceInput(raw, box, mask_b64, form.get("category") or None, k, return_map)
    from pydantic import ValidationError

    try:
        body = AffordanceRequest.model_validate_json(await request.body())
    except ValidationError as exc:
        raise RequestValidationError(exc.errors()) from None
    return AffordanceInput(b64_bytes(body.image, "image"), body.box, body.mask, body.category, body.k,
                           body.return_map)


@router.get("/v1/health")
def health(request: Request, svc: GraspService = Depends(service)) -> dict:
    """Liveness: answers at once, also under load (queries run in the workers, not here). What the
    memory holds is told only to a request that may see data."""
    out: dict[str, Any] = {"status": "ok", "version": __version__, "ready": svc.pool.ready}
    if svc.store is not None and authorized(request):
        out["memories"] = svc.count()
        out["encoder_id"] = svc.store.info.encoder_id
    return out


@router.get("/v1/ready")
def ready(request: Request, svc: GraspService = Depends(service)):
    """Readiness: 200 once every query worker has loaded the memory, else 503 with the reason."""
    from fastapi.responses import JSONResponse

    body = {"ready": svc.pool.ready, "error": svc.pool.error, **svc.pool.status()}
    if svc.pool.ready:
        if authorized(request):
            body["memories"] = sum(w.get("memories", 0) for w in svc.pool.workers_seen[:1])
            body["worker_pids"] = sorted({w["pid"] for w in svc.pool.workers_seen})
        return body
    return JSONResponse(body, status_code=503, headers={"Retry-After": "1"})


@router.get("/v1/memory/stats", dependencies=[Depends(require_token)])
def stats(svc: GraspService = Depends(service)) -> dict:
    return json.loads(json.dumps(user_errors(svc.stats), default=str))


def _affordance_args(svc: GraspService, inp: AffordanceInput):
    rgb = decode_image(inp.image, "image", svc.config)
    h, w = rgb.shape[:2]
    box = check_box(inp.box, w, h)
    mask = decode_mask(inp.mask_b64, w, h, svc.config)
    if box is None and mask is None:
        raise ApiError(422, "missing_box", "give the object's box or mask")
    return rgb, box, mask


@router.post("/v1/affordance", dependencies=[Depends(require_token)])
async def affordance(request: Request, inp: AffordanceInput = Depends(affordance_input),
                     svc: GraspService = Depends(service)):
    """Where to hold the object in the image: the contact point and the memories behind it.

    With ``return_map`` the answer also carries ``similarity_map_png``: the chosen memory's
    similarity over the target crop, a base64 PNG heat map of ``crop_box``'s size."""
    t0 = arrival(request)
    svc.check_k(inp.k)
    svc.pool.admit()
    try:
        rgb, box, mask = await run_in_threadpool(_affordance_args, svc, inp)
    except BaseException:
        svc.pool.release()
        raise
    out = await svc.pool.run(t0, "affordance", rgb, box, mask, inp.category, inp.k, inp.return_map)
    out["timings_s"]["request"] = round(time.perf_counter() - t0, 6)
    return out


def _grasp_job(svc: GraspService, body: GraspRequest) -> GraspJob:
    config = svc.config
    depth = decode_depth(b64_bytes(body.depth, "depth"), config)
    h, w = depth.shape
    rgb = None
    if body.rgb is not None:
        rgb = decode_image(b64_bytes(body.rgb, "rgb"), "rgb", config)
        if rgb.shape[:2] != (h, w):
            raise ApiError(422, "size_mismatch", f"rgb is {rgb.shape[1]}x{rgb.shape[0]} but depth is {w}x{h}")
    box = check_box(body.box, w, h)
    mask = decode_mask(body.mask, w, h, config)
    if box is None and mask is None:
        raise ApiError(422, "missing_box", "give the object's box or mask")
    cam_d = {"width": w, "height": h, **body.intrinsics.model_dump(), "cam_to_world": body.cam_to_world}
    if body.cam_to_world is not None:
        m = np.asarray(body.cam_to_world, dtype=float) if all(len(r) == 4 for r in body.cam_to_world) else None
        if m is None or m.shape != (4, 4):
            raise ApiError(422, "bad_cam_to_world", "cam_to_world: must be a 4x4 matrix")
    from runtime.grasp.pointcloud import Camera

    camera = user_errors(Camera.from_dict, cam_d, "intrinsics/cam_to_world")
    cands = decode_candidates(body.candidates, config) if body.candidates is not None else None
    point = None
    if body.point is not None:
        from runtime.grasp.planner import check_point

        if len(body.point) != 2:
            raise ApiError(422, "bad_point", "point: must be [x, y]")
        point = user_errors(check_point, body.point, w, h)
    elif rgb is None:
        raise ApiError(422, "missing_rgb", "rgb is required unless a 2-D 'point' is given")
    return GraspJob(depth, camera, rgb, box, mask, body.category, body.k, point, cands)


@router.post("/v1/grasp", dependencies=[Depends(require_token)])
async def grasp(request: Request, body: GraspRequest, svc: GraspService = Depends(service)) -> dict:
    """The grasp pose for the object: RGB-D in, the chosen grasp (and the affordance answer) out."""
    t0 = arrival(request)
    svc.check_k(body.k)
    svc.pool.admit()
    try:
        job = await run_in_threadpool(_grasp_job, svc, body)
    except BaseException:
        svc.pool.release()
        raise
    decoded = time.perf_counter()
    out = await svc.pool.run(t0, "grasp", job)
    out["timings_s"] = {"decode": round(decoded - t0, 6), **out["timings_s"],
                        "total": round(time.perf_counter() - t0, 6)}
    return out
