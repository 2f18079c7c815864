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
from runtime.api.decoding import (
    b64_bytes,
    check_box,
    decode_candidates,
    decode_depth,
    decode_image,
    decode_mask,
)
from runtime.api.errors import ApiError, user_errors
from runtime.api.models import AffordanceRequest, GraspRequest
from runtime.api.service import GraspService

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


FORM_FIELDS = {"image", "box", "mask", "category", "k"}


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
        return AffordanceInput(raw, box, mask_b64, form.get("category") or None, k)
    from pydantic import ValidationError

    try:
        body = AffordanceRequest.model_validate_json(await request.body())
    except ValidationError as exc:
        raise RequestValidationError(exc.errors()) from None
    return AffordanceInput(b64_bytes(body.image, "image"), body.box, body.mask, body.category, body.k)


@router.get("/v1/health")
def health(svc: GraspService = Depends(service)) -> dict:
    out: dict[str, Any] = {"status": "ok", "version": __version__}
    if svc.store is not None:
        out["memories"] = svc.store.count()
        out["encoder_id"] = svc.store.info.encoder_id
    return out


@router.get("/v1/memory/stats")
def stats(svc: GraspService = Depends(service)) -> dict:
    return json.loads(json.dumps(user_errors(svc.stats), default=str))


def _affordance(svc: GraspService, rgb, box, mask_b64, category, k):
    h, w = rgb.shape[:2]
    box = check_box(box, w, h)
    mask = decode_mask(mask_b64, w, h, svc.config)
    if box is None and mask is None:
        raise ApiError(422, "missing_box", "give the object's box or mask")
    return user_errors(svc.affordance, rgb, box, mask, category, k)


@router.post("/v1/affordance")
async def affordance(inp: AffordanceInput = Depends(affordance_input), svc: GraspService = Depends(service)):
    """Where to hold the object in the image: the contact point and the memories behind it."""
    rgb = decode_image(inp.image, "image", svc.config)
    t0 = time.perf_counter()
    ans = await run_in_threadpool(_affordance, svc, rgb, inp.box, inp.mask_b64, inp.category, inp.k)
    out = ans.to_json()
    out["timings_s"]["request"] = round(time.perf_counter() - t0, 6)
    return out


@router.post("/v1/grasp")
def grasp(body: GraspRequest, svc: GraspService = Depends(service)) -> dict:
    """The grasp pose for the object: RGB-D in, the chosen grasp (and the affordance answer) out."""
    config = svc.config
    t0 = time.perf_counter()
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
    timings: dict[str, float] = {"decode": time.perf_counter() - t0}
    answer = None
    if body.point is not None:
        from runtime.grasp.planner import check_point

        if len(body.point) != 2:
            raise ApiError(422, "bad_point", "point: must be [x, y]")
        point = user_errors(check_point, body.point, w, h)
    else:
        if rgb is None:
            raise ApiError(422, "missing_rgb", "rgb is required unless a 2-D 'point' is given")
        ans = user_errors(svc.affordance, rgb, box, mask, body.category, body.k)
        point, answer = ans.point, ans.to_json()
        for k, v in ans.timings.items():
            timings[f"query_{k}"] = float(v)
    plan = user_errors(svc.planner.plan, depth, camera, point, box=box, mask=mask, candidates=cands, rgb=rgb)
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
