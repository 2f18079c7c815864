"""DIFT at robot speed: UNet images and CPU time per affordance query, without the
source-feature cache (today's path), with it cold and with it warm, and whether
the answers stay the same.

On the tiny random Stable Diffusion the tests use (``tests/support/tiny_sd.py``,
saved to a temporary folder and loaded through the user's loader), CPU, one
torch thread, ``DiftConfig(img_size=IMG)`` with the paper's ensemble of 8 and
8 variants. A store of random blurred crops with 5 contact points each; queries
on random scenes, unlabelled (retrieval over the whole store), for k = 1, 5, 10:

- ``uncached``: the query path before ``map_many``: one ``map_points`` per
  retrieved memory, (8 variants + target) x 8 draws = 72 UNet images each;
- ``cold``: ``map_many`` with an empty cache: the target once (8 images), each
  memory's 8 variants (64 images), written to the cache;
- ``warm``: the same query again, every memory's source vectors from the cache.

UNet images are counted by ``DiftModel.unet_images``, wall time by
``time.perf_counter`` around ``AffordanceQuery.query`` (median over the scenes;
the ratio is against ``uncached`` in the same run). Answers: ``cold``, ``warm``
and cache-off are compared bit for bit; against ``uncached`` the chosen memory,
the variants and similarities (max |difference|), the share of mapped points
that are the same pixel, and whether every point that differs is a tie (the old
map's value there within 1e-5 of its maximum: float kernels round differently at
another batch size). Also: the cost of ``warm_cache`` over the whole store.
Tiny-model times say how the work shrinks, not how long SD 2.1 takes
(``benchmarks/gpu/dift_speed.py`` times that on a GPU).

    python benchmarks/dift_cache.py [--seed 0] [--scenes 4] [--records 12] [--img 64]
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
KS = (1, 5, 10)
TIE_TOL = 1e-5


class MapPointsOnly:
    """The backend as the query used it before map_many: one map_points per memory."""

    def __init__(self, backend):
        self.inner, self.id, self.config = backend, backend.id, backend.config

    def map_points(self, *a, **k):
        return self.inner.map_points(*a, **k)


def _image(rng, h, w):
    import cv2

    return cv2.GaussianBlur((rng.random((h, w, 3)) * 255).astype(np.uint8), (0, 0), 1.5)


def _points(rng, img):
    h, w = img.shape[:2]
    c = np.array([rng.uniform(3, w - 4), rng.uniform(3, h - 4)])
    return (c + rng.uniform(-3, 3, (5, 2))).clip(0, [w - 1, h - 1]).astype(np.float32)


def build_store(root: Path, n: int, seed: int):
    from abc_memory.store import MemoryStore
    from tests.support.query_fakes import FakeEncoder, add_memory

    rng = np.random.default_rng(seed)
    enc = FakeEncoder()
    store = MemoryStore.create(root, encoder_id=enc.id, embedding_dim=enc.dim)
    recs = []
    for i in range(n):
        crop = _image(rng, int(rng.integers(40, 90)), int(rng.integers(40, 90)))
        add_memory(recs, ("mug", "bowl", "knife")[i % 3], crop, _points(rng, crop).tolist(), enc, f"r{i}")
    store.append(recs)
    return MemoryStore.open(root, readonly=True), enc


def scenes(n: int, seed: int):
    from tests.support.query_fakes import scene_with

    rng = np.random.default_rng(seed + 1000)
    return [scene_with(_image(rng, int(rng.integers(40, 80)), int(rng.integers(40, 80))), at=(20, 16),
                       size=(140, 110)) for _ in range(n)]


def bit_identical(a, b) -> bool:
    return (a.point == b.point and a.chosen == b.chosen and all(
        ma.id == mb.id and ma.variant == mb.variant and ma.correspondence_similarity == mb.correspondence_similarity
        and np.array_equal(ma.mapped_points, mb.mapped_points) for ma, mb in zip(a.memories, b.memories, strict=True)))


def compare_to_old(old, new, backend, store, target, crops) -> dict:
    """How ``new`` (map_many) differs from ``old`` (per-memory map_points) for one query."""
    out = {"chosen_same": old.chosen == new.chosen, "point_same": old.point == new.point,
           "variants_same": all(a.variant == b.variant for a, b in zip(old.memories, new.memories)),
           "max_abs_sim_diff": max(abs(a.correspondence_similarity - b.correspondence_similarity)
                                   for a, b in zip(old.memories, new.memories)),
           "points": 0, "points_same": 0, "differing_points_all_ties": True}
    for a, b in zip(old.memories, new.memories):
        same = np.all(a.mapped_points == b.mapped_points, axis=1)
        out["points"] += int(same.size)
        out["points_same"] += int(same.sum())
        if same.all():
            continue
        # the per-point maps of this memory, both ways, to see whether each difference is a tie
        src, pts = crops[a.id], np.asarray(a.record["contact_points"], np.float32).reshape(-1, 2)
        ref = backend.map_points(src, pts, target, category=new.category, return_maps=True)
        got = backend.map_many([(None, src, pts)], target, category=new.category, return_maps=True)[0]
        for r, g, m, best in zip(ref.target_points, got.target_points, ref.maps, ref.point_similarities):
            if not np.array_equal(r, g) and m[int(g[1]), int(g[0])] < best - TIE_TOL:
                out["differing_points_all_ties"] = False
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seed", type=int, default=0, help="seed of the store's crops and the scenes (default 0)")
    ap.add_argument("--scenes", type=int, default=4, help="query scenes per k (default 4)")
    ap.add_argument("--records", type=int, default=12, help="memory records in the store (>= 10; default 12)")
    ap.add_argument("--img", type=int, default=64, help="DiftConfig.img_size for the tiny model (default 64)")
    args = ap.parse_args(argv)
    if args.records < max(KS):
        ap.error(f"--records must be at least {max(KS)}")
    sys.path.insert(0, str(ROOT))  # tests.support: the tiny model and the store helpers, as the tests build them
    import torch
    from support.common import commit, machine, write_results

    from runtime.correspondence import get_backend
    from runtime.correspondence.dift import DiftConfig
    from runtime.correspondence.dift_cache import SourceFeatureCache, warm_cache
    from runtime.query import AffordanceQuery, QueryConfig
    from tests.support.tiny_sd import build_tiny_sd

    torch.set_num_threads(1)  # tiny models: one thread is fastest, and steadier on a shared machine
    with tempfile.TemporaryDirectory(prefix="dift-cache-bench-") as tmp:
        tmp = Path(tmp)
        model = build_tiny_sd(tmp / "sd", seed=args.seed)
        cfg = DiftConfig(img_size=args.img)
        backend = get_backend("dift", model_path=model, config=cfg, device="cpu")
        store, enc = build_store(tmp / "store", args.records, args.seed)
        crops = {}
        for r in store.sql("SELECT id FROM memory").to_pylist():
            crops[r["id"]] = store.load_crop(r["id"])
        targets = scenes(args.scenes, args.seed)
        m = backend.model

        def run(q, img, box):
            i0, c0, t0 = m.unet_images, m.unet_calls, time.perf_counter()
            ans = q.query(img, box=box, category=None)
            return ans, m.unet_images - i0, m.unet_calls - c0, time.perf_counter() - t0

        # one query first, so that model and code warm-up (first-call costs) count for no path
        AffordanceQuery(store, encoder=enc, backend=backend, feature_cache=None).query(*targets[0], k=1)
        rows = []
        for k in KS:
            qc = QueryConfig(top_k=k, workers=1)
            old_q = AffordanceQuery(store, encoder=enc, backend=MapPointsOnly(backend), config=qc, feature_cache=None)
            off_q = AffordanceQuery(store, encoder=enc, backend=backend, config=qc, feature_cache=None)
            row = {"k": k, "unet_images": {}, "unet_calls": {}, "time_s": {}}
            times = {"uncached": [], "cold": [], "warm": [], "off": []}
            images = {p: set() for p in times}
            calls = {p: set() for p in times}
            same_cache = True
            cmp = []
            for si, (img, box) in enumerate(targets):
                cache = SourceFeatureCache(tmp / "caches" / f"k{k}-s{si}")  # empty: cold
                q = AffordanceQuery(store, encoder=enc, backend=backend, config=qc, feature_cache=cache)
                res = {}
                for path, qq in (("uncached", old_q), ("off", off_q), ("cold", q), ("warm", q)):
                    res[path], n_img, n_call, dt = run(qq, img, box)
                    times[path].append(dt)
                    images[path].add(n_img)
                    calls[path].add(n_call)
                same_cache &= bit_identical(res["cold"], res["off"]) and bit_identical(res["warm"], res["off"])
                cmp.append(compare_to_old(res["uncached"], res["warm"], backend, store, img, crops))
            for path in times:
                row["unet_images"][path] = sorted(images[path]) if len(images[path]) > 1 else images[path].pop()
                row["unet_calls"][path] = sorted(calls[path]) if len(calls[path]) > 1 else calls[path].pop()
                row["time_s"][path] = round(statistics.median(times[path]), 4)
            base = row["time_s"]["uncached"]
            row["time_ratio_vs_uncached"] = {p: round(row["time_s"][p] / base, 3) for p in ("off", "cold", "warm")}
            row["identical_cold_warm_off_bitwise"] = bool(same_cache)
            pts = sum(c["points"] for c in cmp)
            row["vs_uncached"] = {
                "chosen_same": all(c["chosen_same"] for c in cmp),
                "answer_point_same": sum(c["point_same"] for c in cmp),
                "queries": len(cmp),
                "variants_same": all(c["variants_same"] for c in cmp),
                "max_abs_similarity_diff": float(max(c["max_abs_sim_diff"] for c in cmp)),
                "mapped_points_same_pixel": round(sum(c["points_same"] for c in cmp) / pts, 4),
                "differing_points_all_ties": all(c["differing_points_all_ties"] for c in cmp),
            }
            rows.append(row)
            print(json.dumps(row), flush=True)

        wc = SourceFeatureCache(tmp / "caches" / "warm-up")
        i0, t0 = m.unet_images, time.perf_counter()
        w = warm_cache(store, backend, unlabelled=True, cache=wc)
        warm_up = {"entries": w["entries"], "unet_images": m.unet_images - i0,
                   "seconds": round(time.perf_counter() - t0, 3),
                   "bytes_per_record": int(np.mean([f.stat().st_size for f in wc.folder.rglob("*.npy")]))}

    result = {
        "benchmark": "dift_cache", "commit": commit(), "seed": args.seed, "machine": machine(),
        "model": "tiny random SD (tests/support/tiny_sd.py), CPU fp32, 1 torch thread",
        "backend_id": backend.id, "config": {"img_size": cfg.img_size, "ensemble_size": cfg.ensemble_size,
                                             "variants": len(cfg.variants), "t": cfg.t, "up_ft_index": cfg.up_ft_index},
        "records": args.records, "scenes_per_k": args.scenes, "query_label": None,
        "rows": rows, "warm_up": warm_up,
    }
    md = [
        "# DIFT source-feature cache",
        "",
        f"Tiny random Stable Diffusion (the tests' model), CPU fp32, 1 torch thread, img_size {cfg.img_size}, "
        f"ensemble {cfg.ensemble_size}, {len(cfg.variants)} variants; {args.records} records, {args.scenes} "
        "unlabelled query scenes per k. `uncached` is the query path before this change (one `map_points` per "
        "memory); `off` is `map_many` with the cache disabled; `cold` the first query on an empty cache; `warm` "
        "the same query again. Times: median per query; ratio against `uncached` in the same run. Tiny-model "
        "times show how the work shrinks, not SD 2.1's speed (see `benchmarks/gpu/dift_speed.py`).",
        "",
        "| k | UNet images uncached | off | cold | warm | time uncached (s) | off / uncached | cold / uncached "
        "| warm / uncached | cold = warm = off (bitwise) | vs uncached: chosen same | answer point same "
        "| mapped points same pixel | max abs sim diff | differing points all ties |",
        "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    for r in rows:
        u, t, v = r["unet_images"], r["time_ratio_vs_uncached"], r["vs_uncached"]
        md.append(
            f"| {r['k']} | {u['uncached']} | {u['off']} | {u['cold']} | {u['warm']} | {r['time_s']['uncached']:.3f} "
            f"| {t['off']:.3f} | {t['cold']:.3f} | {t['warm']:.3f} | {'yes' if r['identical_cold_warm_off_bitwise'] else 'NO'} "
            f"| {'yes' if v['chosen_same'] else 'NO'} | {v['answer_point_same']}/{v['queries']} "
            f"| {v['mapped_points_same_pixel']:.3f} | {v['max_abs_similarity_diff']:.1e} "
            f"| {'yes' if v['differing_points_all_ties'] else 'NO'} |")
    md += [
        "",
        f"Warm-up (`warm_cache`, every record under its own category and unlabelled): {warm_up['entries']} entries, "
        f"{warm_up['unet_images']} UNet images, {warm_up['seconds']:.1f} s; {warm_up['bytes_per_record']} bytes "
        f"per record file (float32 {len(cfg.variants)} x 5 x C).",
        "",
        "Against `uncached` the answers agree to float rounding, not bit for bit: float kernels round differently "
        "at another batch size (the target alone vs with the 8 variants), about 1e-7 in a similarity here, and "
        "where two target pixels tie to that precision (the tiny model's upsampled 8x8 feature maps have many "
        "such plateaus) the argmax can take the other pixel. `differing points all ties` checks that every point "
        "that moved lies where the old map is within 1e-5 of its maximum.",
        "",
        f"Seed {args.seed}, commit `{result['commit'][:12]}`.",
    ]
    write_results("dift_cache", result, "\n".join(md))
    print(json.dumps({k: result[k] for k in ("commit", "seed", "backend_id", "warm_up")}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
