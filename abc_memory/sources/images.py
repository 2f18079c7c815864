"""Decoding compressed image payloads, with a lenient PNG path for checksum-damaged files.

OpenCV (libpng) refuses a PNG whose chunk CRC or zlib Adler-32 is wrong. Some
recorders and hand-made samples write exactly that (the ROS 2 fixture under
``shared/fixtures`` has wrong IDAT CRCs and Adler-32 sums, and one spare byte per
row). :func:`decode_png_lenient` reads such a file when its structure is sound:
8-bit, non-interlaced grey/grey+alpha/RGB/RGBA, every row present. Callers count
the frames that needed it, so nobody mistakes them for clean data.
"""

from __future__ import annotations

import struct
import zlib

import numpy as np

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
_CHANNELS = {0: 1, 2: 3, 4: 2, 6: 4}


def decode_strict(data: bytes) -> np.ndarray | None:
    """BGR uint8 from JPEG/PNG/WebP/... bytes via OpenCV, or None."""
    import cv2

    if not data:
        return None
    return cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)


def _paeth(a: np.ndarray, b: np.ndarray, c: np.ndarray) -> np.ndarray:
    p = a.astype(np.int16) + b - c
    pa, pb, pc = np.abs(p - a), np.abs(p - b), np.abs(p - c)
    return np.where((pa <= pb) & (pa <= pc), a, np.where(pb <= pc, b, c)).astype(np.uint8)


def decode_png_lenient(data: bytes) -> np.ndarray:
    """Decode a structurally sound PNG ignoring CRC and Adler-32 checksums; BGR uint8. Raises ValueError."""
    import cv2

    if not data.startswith(PNG_MAGIC):
        raise ValueError("not a PNG")
    pos, ihdr, idat = 8, None, bytearray()
    while pos + 8 <= len(data):
        (length,) = struct.unpack(">I", data[pos : pos + 4])
        ctype = data[pos + 4 : pos + 8]
        body = data[pos + 8 : pos + 8 + length]
        if len(body) < length:
            raise ValueError(f"PNG chunk {ctype!r} is cut off")
        if ctype == b"IHDR":
            ihdr = struct.unpack(">IIBBBBB", body)
        elif ctype == b"IDAT":
            idat += body
        elif ctype == b"IEND":
            break
        pos += 12 + length
    if ihdr is None or not idat:
        raise ValueError("PNG has no IHDR or no IDAT")
    width, height, depth, colour, _comp, _filt, interlace = ihdr
    if depth != 8 or colour not in _CHANNELS or interlace != 0 or width == 0 or height == 0:
        raise ValueError(
            f"lenient PNG path handles 8-bit non-interlaced images only (depth {depth}, colour {colour})"
        )
    c = _CHANNELS[colour]
    raw = zlib.decompressobj(-15).decompress(bytes(idat[2:]))  # skip the zlib header; ignore Adler-32
    row_len = (len(raw) // height) if height else 0
    if row_len < 1 + width * c:
        raise ValueError(f"PNG image data too short: {len(raw)} bytes for {width}x{height}x{c}")
    rows = np.frombuffer(raw[: row_len * height], np.uint8).reshape(height, row_len)
    out = np.zeros((height, width * c), np.uint8)
    prev = np.zeros(width * c, np.uint8)
    for y in range(height):
        ftype, line = int(rows[y, 0]), rows[y, 1 : 1 + width * c].copy()
        if ftype == 0:
            cur = line
        elif ftype == 2:
            cur = (line + prev).astype(np.uint8)
        elif ftype in (1, 3, 4):
            cur = np.zeros_like(line)
            for x in range(width):  # left-dependent filters run per pixel
                s = slice(x * c, (x + 1) * c)
                a = cur[(x - 1) * c : x * c] if x else np.zeros(c, np.uint8)
                b = prev[s]
                cc = prev[(x - 1) * c : x * c] if x else np.zeros(c, np.uint8)
                if ftype == 1:
                    pred = a
                elif ftype == 3:
                    pred = ((a.astype(np.uint16) + b) // 2).astype(np.uint8)
                else:
                    pred = _paeth(a, b, cc)
                cur[s] = (line[s] + pred).astype(np.uint8)
        else:
            raise ValueError(f"PNG row {y} has unknown filter type {ftype}")
        out[y], prev = cur, cur
    img = out.reshape(height, width, c)
    conv = {1: cv2.COLOR_GRAY2BGR, 2: None, 3: cv2.COLOR_RGB2BGR, 4: cv2.COLOR_RGBA2BGR}[c]
    if c == 2:
        img = img[..., 0]
        conv = cv2.COLOR_GRAY2BGR
    return cv2.cvtColor(np.ascontiguousarray(img), conv)


def decode_image(data: bytes) -> tuple[np.ndarray, bool]:
    """``(bgr, lenient)``: OpenCV first; a PNG that only fails its checksums goes the lenient way."""
    img = decode_strict(data)
    if img is not None:
        return img, False
    if data.startswith(PNG_MAGIC):
        return decode_png_lenient(data), True
    raise ValueError("image bytes do not decode (not a valid JPEG/PNG/WebP)")
