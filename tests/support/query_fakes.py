"""Small fakes for the query tests: a colour-statistics encoder, a proportional backend, a tiny store.

They stand in for the real encoder and correspondence backend so that the query's
own logic (validation, retrieval scope, averaging, choice, coordinates) is tested
in isolation; the integration tests use the real ones.
"""

from __future__ import annotations

from types import SimpleNamespace

import cv2
import numpy as np

from abc_memory.store import MemoryStore
from abc_memory.store.schema import make_record


class FakeEncoder:
    """Mean and spread of each colour channel plus a constant, L2-normalised: similar colours, similar vectors."""

    id = "fake-encoder-v1"
    dim = 7

    def encode(self, images):
        out = []
        for img in images:
            f = img.reshape(-1, 3).astype(np.float32) / 255.0
            v = np.concatenate([f.mean(0), f.std(0), [0.2]]).astype(np.float32)
            out.append(v / np.linalg.norm(v))
        return np.stack(out)


class FakeResult(tuple):
    variant = "identity"


class FakeBackend:
    """Maps points by their relative position in the crop; similarity = 1 - mean colour difference."""

    id = "fake-backend-v1"

    def __init__(self):
        self.calls = 0

    def map_points(self, source_rgb, source_points, target_rgb, category=None, return_maps=False):
        self.calls += 1
        sh, sw = source_rgb.shape[:2]
        th, tw = target_rgb.shape[:2]
        pts = np.asarray(source_points, np.float32) * np.array([tw / sw, th / sh], np.float32)
        a = cv2.resize(source_rgb, (32, 32)).astype(np.float32)
        b = cv2.resize(target_rgb, (32, 32)).astype(np.float32)
        sim = float(1.0 - np.abs(a - b).mean() / 255.0)
        maps = None
        if return_maps:
            yy, xx = np.mgrid[0:th, 0:tw]
            maps = np.stack([np.exp(-((xx - x) ** 2 + (yy - y) ** 2) / 50.0) for x, y in pts]).astype(np.float32)
        return FakeResult((pts.astype(np.float32), sim, maps))


def object_image(body=(200, 40, 40), handle=(30, 30, 30), size=(60, 40)):
    """A 'mug': a coloured body with a dark handle strip on its right fifth."""
    w, h = size
    img = np.zeros((h, w, 3), np.uint8)
    img[:] = body
    img[:, int(w * 0.8):] = handle
    return img


def add_memory(records, category, crop, points, encoder, tag):
    ok, png = cv2.imencode(".png", cv2.cvtColor(crop, cv2.COLOR_RGB2BGR))
    records.append(
        make_record(
            category=category,
            crop=png.tobytes(),
            crop_format="png",
            crop_size=(crop.shape[1], crop.shape[0]),
            crop_box=[0, 0, crop.shape[1], crop.shape[0]],
            contact_points=points,
            source_uri=f"synthetic://{tag}",
            source_hash=f"hash-{tag}",
            frame_contact=1,
            frame_clear=2,
            hand_side="right",
            contact_state="portable_object",
            blur_score=100.0,
            homography_inliers=40,
            reprojection_error=0.5,
            detector="test",
            embedding=encoder.encode([crop])[0],
            encoder_id=encoder.id,
            config_hash="test",
        )
    )


def handle_points(w, h):
    return [(w * 0.9, h * 0.5 + d) for d in (-2, -1, 0, 1, 2)]


def build_fake_store(tmp_path):
    """A store of 3 red 'mugs' (points on the handle), 1 blue 'bowl' (points on the left), 1 green 'knife'."""
    enc = FakeEncoder()
    store = MemoryStore.create(tmp_path / "store", encoder_id=enc.id, embedding_dim=enc.dim)
    recs = []
    for i, size in enumerate([(60, 40), (50, 50), (80, 40)]):
        crop = object_image(body=(200 - 10 * i, 40, 40), size=size)
        add_memory(recs, "mug", crop, handle_points(*size), enc, f"mug{i}")
    bowl = object_image(body=(40, 40, 200), handle=(40, 40, 200), size=(50, 30))
    add_memory(recs, "bowl", bowl, [(5, 15 + d) for d in range(-2, 3)], enc, "bowl0")
    knife = object_image(body=(40, 200, 40), handle=(90, 60, 20), size=(90, 20))
    add_memory(recs, "knife", knife, handle_points(90, 20), enc, "knife0")
    store.append(recs)
    return SimpleNamespace(store=store, encoder=enc, backend=FakeBackend(), root=tmp_path / "store")


def scene_with(obj, at=(30, 20), size=(160, 120), bg=(120, 120, 120)):
    """A full image with ``obj`` pasted at ``at``; returns (image, box)."""
    w, h = size
    img = np.zeros((h, w, 3), np.uint8)
    img[:] = bg
    x, y = at
    img[y:y + obj.shape[0], x:x + obj.shape[1]] = obj
    return img, (x, y, x + obj.shape[1], y + obj.shape[0])
