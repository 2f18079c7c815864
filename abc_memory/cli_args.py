"""What the command lines read from their arguments, in one place: boxes, points, images and masks.

Every error is a one-line message naming the argument or the file (argparse's own error for a
malformed value, :class:`~abc_memory.errors.InputError` for a file).
"""

from __future__ import annotations

import argparse


def _numbers(text: str, n: int, what: str, example: str) -> tuple[float, ...]:
    parts = [p for p in text.replace(";", ",").replace(" ", ",").split(",") if p.strip()]
    try:
        vals = tuple(float(p) for p in parts)
    except ValueError:
        vals = ()
    if len(vals) != n:
        raise argparse.ArgumentTypeError(f"a {what} is {example} ({n} numbers), got {text!r}")
    return vals


def parse_box(text: str) -> tuple[float, float, float, float]:
    """``"x1,y1,x2,y2"`` (commas or spaces) as four floats."""
    return _numbers(text, 4, "box", "x1,y1,x2,y2")  # type: ignore[return-value]


def parse_point(text: str) -> tuple[float, float]:
    """``"x,y"`` as two floats."""
    return _numbers(text, 2, "point", "x,y")  # type: ignore[return-value]


def _read(path, flags, what: str):
    import cv2
    import numpy as np

    from abc_memory.errors import InputError

    try:
        data = np.fromfile(str(path), dtype=np.uint8)
    except OSError as exc:
        raise InputError(f"{path}: cannot read ({exc.strerror or exc})") from None
    img = cv2.imdecode(data, flags) if data.size else None
    if img is None:
        raise InputError(f"{path}: not a readable {what} (PNG/JPEG expected)")
    return img


def read_image(path):
    """An image file as RGB ``uint8``."""
    import cv2

    return cv2.cvtColor(_read(path, cv2.IMREAD_COLOR, "image"), cv2.COLOR_BGR2RGB)


def read_mask(path):
    """A mask image as booleans: non-zero is the object (above 127 for an 8-bit grey image)."""
    import cv2

    m = _read(path, cv2.IMREAD_GRAYSCALE, "mask image")
    return m > 127 if m.max() > 1 else m > 0
