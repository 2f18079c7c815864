"""Helpers of the eval tests: a tiny hand-made AGD20K-layout dataset (not made by the project's generator) and the query fakes."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np

from tests.support import query_fakes as fakes


def _write(path: Path, img: np.ndarray) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    if img.ndim == 3:
        img = cv2.cvtColor(img, cv2.COLOR_RGB2BGR)
    assert cv2.imwrite(str(path), img)


def make_foreign_dataset(root: Path, with_boxes: bool = False) -> dict:
    """Images of 130x90 (not the generator's size), a nested name, a .DS_Store, a README, one image without GT.

    'mug' (stored in the fake store: seen) objects carry their heat on the handle (right fifth);
    'teapot' (not stored: unseen) likewise. Returns {key: (box, handle_box)}.
    """
    info = {}
    specs = [
        ("hold/mug/mug_000001.jpg", (20, 20), (60, 40), (200, 40, 40)),
        ("hold/mug/sub/mug_000002.jpg", (50, 30), (70, 44), (190, 45, 40)),
        ("hold/teapot/teapot_1.jpg", (30, 25), (64, 40), (180, 50, 50)),
    ]
    for key, at, size, body in specs:
        obj = fakes.object_image(body=body, size=size)
        img, box = fakes.scene_with(obj, at=at, size=(130, 90))
        _write(root / "egocentric" / key, img)
        heat = np.zeros((90, 130), np.uint8)
        x1, y1, x2, y2 = box
        hx1 = x1 + int(size[0] * 0.8)
        heat[y1:y2, hx1:x2] = 255
        heat[y1:y2, hx1 - 3:hx1] = 100  # a soft fringe below the threshold
        _write((root / "GT" / key).with_suffix(".png"), heat)
        info[key] = (box, (hx1, y1, x2, y2))
    # an image without ground truth, junk files
    img, _ = fakes.scene_with(fakes.object_image(), size=(130, 90))
    _write(root / "egocentric" / "hold" / "mug" / "mug_nogt.jpg", img)
    (root / "egocentric" / ".DS_Store").write_bytes(b"\x00\x01junk")
    (root / "egocentric" / "hold" / "mug" / ".DS_Store").write_bytes(b"\x00junk")
    (root / "egocentric" / "hold" / "mug" / "notes.txt").write_text("not an image")
    (root / "GT" / ".DS_Store").write_bytes(b"\x00junk")
    if with_boxes:
        (root / "boxes.json").write_text(json.dumps({k: list(v[0]) for k, v in info.items()}))
    return info
