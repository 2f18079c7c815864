"""Request payloads to arrays: base64, images (size-checked before decoding), depth, masks, boxes, candidates."""

from __future__ import annotations

import base64
import binascii
import io

import numpy as np

from runtime.api.config import ApiConfig
from runtime.api.errors import ApiError


def b64_bytes(data: str, field: str) -> bytes:
    if not isinstance(data, str) or not data:
        raise ApiError(422, "bad_base64", f"{field}: expected a non-empty base64 string")
    if data.startswith("data:") and "," in data:
        data = data.split(",", 1)[1]
    try:
        return base64.b64decode(data, validate=True)
    except (binascii.Error, ValueError):
        raise ApiError(422, "bad_base64", f"{field}: not valid base64") from None


def check_dims(w: int, h: int, field: str, cfg: ApiConfig) -> None:
    if max(w, h) > cfg.max_image_side:
        raise ApiError(413, "image_too_large", f"{field}: {w}x{h} exceeds the {cfg.max_image_side} px limit per side")


def image_dims(raw: bytes) -> tuple[int, int] | None:
    """Width, height from a PNG/JPEG header without decoding (guards decompression bombs)."""
    from PIL import Image

    try:
        with Image.open(io.BytesIO(raw)) as im:
            return im.size
    except Exception:
        return None


def decode_image(raw: bytes, field: str, cfg: ApiConfig, flags: str = "rgb") -> np.ndarray:
    import cv2

    dims = image_dims(raw)
    if dims is None:
        raise ApiError(422, "not_an_image", f"{field}: the bytes are not a PNG or JPEG image")
    check_dims(dims[0], dims[1], field, cfg)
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
        check_dims(arr.shape[1], arr.shape[0], "depth", cfg)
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
        raw = b64_bytes(c, "candidates")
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


def check_box(box, w, h, field="box"):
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


def decode_mask(b64: str | None, w: int, h: int, cfg: ApiConfig):
    if b64 is None:
        return None
    m = decode_image(b64_bytes(b64, "mask"), "mask", cfg, flags="gray")
    if m.shape != (h, w):
        raise ApiError(422, "bad_mask", f"mask: {m.shape[1]}x{m.shape[0]} does not match the {w}x{h} image")
    if not (m > 0).any():
        raise ApiError(422, "bad_mask", "mask: empty (no nonzero pixel)")
    return m > 0
