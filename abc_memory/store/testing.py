"""Synthetic memory records for tests and benchmarks of the store (not for real memory)."""

from __future__ import annotations

import cv2
import numpy as np

from abc_memory.store.schema import make_record

_CROP_CACHE: dict[int, bytes] = {}


def _tiny_png(seed: int) -> bytes:
    if seed not in _CROP_CACHE:
        rng = np.random.default_rng(seed)
        img = rng.integers(0, 255, size=(16, 16, 3), dtype=np.uint8)
        _CROP_CACHE[seed] = cv2.imencode(".png", img)[1].tobytes()
    return _CROP_CACHE[seed]


def random_records(
    n: int,
    *,
    dim: int = 16,
    categories: list[str] | tuple[str, ...] = ("cup",),
    seed: int = 0,
    encoder_id: str = "test-encoder",
    source_prefix: str = "synthetic://clip",
    crop_variants: int = 8,
) -> list[dict]:
    """``n`` valid records with random unit embeddings, spread over ``categories``, deterministic in ``seed``."""
    rng = np.random.default_rng(seed)
    emb = rng.standard_normal((n, dim)).astype(np.float32)
    emb /= np.linalg.norm(emb, axis=1, keepdims=True)
    out = []
    for i in range(n):
        cat = categories[i % len(categories)]
        pts = rng.uniform(2, 14, size=(5, 2))
        out.append(
            make_record(
                category=cat,
                crop=_tiny_png(i % crop_variants),
                crop_format="png",
                crop_size=(16, 16),
                crop_box=[10, 10, 26, 26],
                contact_points=pts,
                source_uri=f"{source_prefix}-{seed}-{i // 4}",
                source_hash=f"{seed:08x}{i:08x}",
                frame_contact=i % 100,
                frame_clear=i % 100 + 3,
                hand_side="right" if i % 2 else "left",
                contact_state="portable_object",
                blur_score=100.0 + i % 7,
                homography_inliers=50,
                reprojection_error=1.0,
                detector="test",
                embedding=emb[i],
                encoder_id=encoder_id,
                config_hash="test",
            )
        )
    return out
