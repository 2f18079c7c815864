"""Helpers for the API tests: a real store record from a crop (weight-free default encoder), base64."""

from __future__ import annotations

import base64
import io

import cv2
import numpy as np

from abc_memory.store.schema import make_record


def crop_record(encoder, rgb, box, points, category, tag):
    x1, y1, x2, y2 = (int(v) for v in box)
    crop = np.ascontiguousarray(rgb[y1:y2, x1:x2])
    png = cv2.imencode(".png", cv2.cvtColor(crop, cv2.COLOR_RGB2BGR))[1].tobytes()
    pts = np.asarray(points, np.float32) - np.array([x1, y1], np.float32)
    return make_record(
        category=category, crop=png, crop_format="png", crop_size=(crop.shape[1], crop.shape[0]),
        crop_box=[x1, y1, x2, y2], contact_points=pts, source_uri=f"test://{tag}", source_hash=f"{tag:0>16}",
        frame_contact=0, frame_clear=1, hand_side="right", contact_state="portable_object", blur_score=100.0,
        homography_inliers=50, reprojection_error=0.5, detector="test", embedding=encoder.encode([crop])[0],
        encoder_id=encoder.id, config_hash="test",
    )


def handle_points(scene, n=5, seed=0):
    ys, xs = np.nonzero(scene.affordance_mask)
    rng = np.random.default_rng(seed)
    cx, cy = xs.mean(), ys.mean()
    return np.stack([cx + rng.uniform(-2, 2, n), cy + rng.uniform(-2, 2, n)], 1)


def b64_png(img) -> str:
    ok, buf = cv2.imencode(".png", img if img.ndim == 2 else cv2.cvtColor(img, cv2.COLOR_RGB2BGR))
    assert ok
    return base64.b64encode(buf.tobytes()).decode()


def b64_npy(arr) -> str:
    bio = io.BytesIO()
    np.save(bio, arr)
    return base64.b64encode(bio.getvalue()).decode()


# Tests that are not about the deadline give queries all the time they need: on a loaded machine the first
# query waits for worker processes to spawn and import, and a 10 s deadline would make such tests flaky.
TEST_DEADLINE_S = 600.0
