"""Encoder throughput and retrieval sanity: the default descriptor against a plain-resize baseline.

Speed: crops/s of ``get_encoder("default")`` on random-size crops, against the cost of just
resizing the same crops to 64x64 in the same run (``ratio``: how many resizes one encode costs).
Quality: top-1 shape retrieval across colours on drawn objects (disc / bar / mug-with-handle), and
top-1 category retrieval of posed objects (random pose, scale, flip, colours, textured backgrounds),
each against raw 16x16 thumbnails as the baseline descriptor.
Seed 1 (the default) is the headline; seed 0 holds the crops and shapes the encoder was developed
on (``--seed 0 --name encoders_seed0``). Writes ``benchmarks/results/<name>.json`` and ``.md``. Run:
``python benchmarks/encoders.py [--seed 1] [--name encoders]``.
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import cv2
import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def main(argv: list[str] | None = None) -> int:
    import argparse

    from support.common import commit, machine, write_results

    from abc_memory.encoders import get_encoder
    from abc_memory.synth.shapes import shape_crop

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seed", type=int, default=1,
                    help="seed of the crops and the drawn objects; 1 (default): held out, 0: the encoder's "
                         "development seed")
    ap.add_argument("--name", default="encoders", help="results file name (benchmarks/results/NAME.json)")
    args = ap.parse_args(argv)
    if args.seed < 0:
        ap.error(f"--seed must be >= 0, got {args.seed}")
    enc = get_encoder("default")
    rng = np.random.default_rng(args.seed)
    crops = [
        rng.integers(0, 255, (int(rng.integers(32, 256)), int(rng.integers(32, 256)), 3), dtype=np.uint8)
        for _ in range(2000)
    ]
    enc.encode(crops[:10])
    t = time.perf_counter()
    enc.encode(crops)
    t_enc = time.perf_counter() - t
    t = time.perf_counter()
    for c in crops:
        cv2.resize(c, (64, 64), interpolation=cv2.INTER_AREA)
    t_resize = time.perf_counter() - t

    kinds = ["disc", "bar", "mug"]
    colours = [(200, 30, 30), (30, 160, 40), (40, 60, 200), (220, 200, 40), (150, 40, 160), (20, 20, 20)]
    gallery, labels, queries, qlabels = [], [], [], []
    for k in kinds:
        for ci, c in enumerate(colours):
            for r in range(3):
                img = shape_crop(
                    k, c, size=(int(rng.integers(70, 130)), int(rng.integers(90, 160))), seed=10_000 * args.seed + 100 * ci + r
                )
                (gallery if ci < 3 else queries).append(img)
                (labels if ci < 3 else qlabels).append(k)

    def thumb(ims):
        v = np.stack(
            [cv2.resize(i, (16, 16), interpolation=cv2.INTER_AREA).astype(np.float32).ravel() for i in ims]
        )
        v -= v.mean(axis=1, keepdims=True)
        return v / np.linalg.norm(v, axis=1, keepdims=True)

    def top1(g, q):
        best = np.argmax(q @ g.T, axis=1)
        return float(np.mean([labels[b] == ql for b, ql in zip(best, qlabels)]))

    # posed objects (the correspondence benchmark's mug / pan / knife / hammer: random pose, scale, flip, colours,
    # textured backgrounds): category top-1 of 10 queries per category against 5 gallery crops per category
    from runtime.correspondence.synthetic import CATEGORIES as POSED
    from runtime.correspondence.synthetic import render_object

    base = 10_000 * args.seed
    pg = [render_object(c, seed=base + 5000 + 100 * ci + i).rgb for ci, c in enumerate(POSED) for i in range(5)]
    pq = [render_object(c, seed=base + 6000 + 100 * ci + i).rgb for ci, c in enumerate(POSED) for i in range(10)]
    pg_lab = [c for c in POSED for _ in range(5)]
    pq_lab = [c for c in POSED for _ in range(10)]

    def top1_posed(g, q):
        best = np.argmax(q @ g.T, axis=1)
        return float(np.mean([pg_lab[b] == lab for b, lab in zip(best, pq_lab)]))

    result = {
        "benchmark": "encoders", "commit": commit(), "seed": args.seed, "machine": machine(),
        "encoder_id": enc.id,
        "dim": enc.dim,
        "crops": len(crops),
        "crops_per_s": round(len(crops) / t_enc, 1),
        "resize_per_s": round(len(crops) / t_resize, 1),
        "ratio_encode_over_resize": round(t_enc / t_resize, 2),
        "shape_top1_default": top1(enc.encode(gallery), enc.encode(queries)),
        "shape_top1_thumbnail_baseline": top1(thumb(gallery), thumb(queries)),
        "queries": len(queries),
        "posed_category_top1_default": top1_posed(enc.encode(pg), enc.encode(pq)),
        "posed_category_top1_thumbnail_baseline": top1_posed(thumb(pg), thumb(pq)),
        "posed_queries": len(pq),
        "posed_gallery": len(pg),
    }
    md = [
        "# Default encoder",
        "",
        f"`{enc.id}` (dim {enc.dim}): **{result['crops_per_s']} crops/s** on {len(crops)} random-size crops "
        f"(a bare 64x64 resize of the same crops: {result['resize_per_s']}/s; ratio {result['ratio_encode_over_resize']}).",
        "",
        f"Shape retrieval across unseen colours (top-1, {len(queries)} queries): default "
        f"{result['shape_top1_default']:.3f} vs 16x16 thumbnail baseline {result['shape_top1_thumbnail_baseline']:.3f}.",
        "",
        f"Category retrieval of posed objects (mug / pan / knife / hammer at random pose, scale, flip and colours on "
        f"textured backgrounds; top-1 of {len(pq)} queries against {len(pg)} gallery crops): default "
        f"{result['posed_category_top1_default']:.3f} vs 16x16 thumbnail baseline "
        f"{result['posed_category_top1_thumbnail_baseline']:.3f} (chance 0.25).",
    ]
    role = "held out" if args.seed == 1 else ("development seed" if args.seed == 0 else "other")
    result["role"] = role
    md += ["", f"Seed {args.seed} ({role}), commit `{result['commit'][:12]}`."]
    write_results(args.name, result, "\n".join(md))
    print(json.dumps(result, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
