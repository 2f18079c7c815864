"""Correspondence quality and speed of the weight-free default backend, against
trivial baselines in the same run, on synthetic object crops with ground truth.

Two tasks (objects from ``runtime.correspondence.synthetic``):

- ``warp``: a crop and the same crop under a random similarity (quarter-turn
  multiple plus +-10 deg, scale 0.7-1.4, flip half the time). 5 points within
  4 px of the handle's contact point are mapped; error is the distance to the
  warped truth over the target's long side (PCK at 5% and 10%).
- ``cross``: a crop of one instance mapped onto another instance (other shape
  parameters, colours, pose) of the same category, and onto other categories
  with a long handle (pan, knife, hammer). Hit = the mean mapped point lies on
  the target's handle (dilated by 2 px).

Seeds: ``--seed S`` draws every object, warp and point set from render seeds
``base + i + 100000 * S``. Seed 0 holds the pairs this benchmark showed while the
backend was developed (its weights were tuned on render seeds 3000+i / 4000+i
of the same space); seed 1, the default and the headline, is held out: none of its
pairs was looked at before its settings were fixed.

Methods: ``default`` (8 variants), ``default-rot0`` (no variants),
``default-canonical`` (both objects turned to their major axis first),
``default-appearance`` (DAISY on the grey image only, 8 variants), and the
trivial ``relative-position`` baseline (the same fraction of the crop box) and
``crop-centre``. Speed: ms per map of 5 points x 8 variants, p50 over the runs.

    python benchmarks/correspondence.py [--seed 1] [--pairs 40] [--quick] [--name correspondence]
"""

from __future__ import annotations

import argparse
import os
import time
from dataclasses import replace

import numpy as np
from support.common import commit, machine, pct, provenance, write_results  # noqa: E402

from runtime.correspondence import get_backend  # noqa: E402
from runtime.correspondence.default import DefaultConfig  # noqa: E402
from runtime.correspondence.synthetic import apply_affine, points_near, render_object, warp_pair  # noqa: E402

LONG_HANDLED = ("pan", "knife", "hammer")
#: render seeds of one benchmark seed lie this far apart (``base + i + SEED_STRIDE * seed``)
SEED_STRIDE = 100_000


def relative_position(src, pts, tgt):
    hs, ws = src.shape[:2]
    ht, wt = tgt.shape[:2]
    p = np.asarray(pts, np.float64)
    return np.stack([(p[:, 0] + 0.5) / ws * wt - 0.5, (p[:, 1] + 0.5) / hs * ht - 0.5], axis=1)


def crop_centre(src, pts, tgt):
    ht, wt = tgt.shape[:2]
    return np.tile([[(wt - 1) / 2, (ht - 1) / 2]], (len(pts), 1))


def methods():
    base = DefaultConfig()
    backends = {
        "default": get_backend("default"),
        "default-rot0": get_backend("default", config=replace(base, variants=("rot0",))),
        "default-canonical": get_backend("default", config=replace(base, canonical_orientation=True)),
        "default-appearance": get_backend(
            "default", config=replace(base, w_shape=0.0, w_thinness=0.0, w_position=0.0, w_foreground=0.0, w_colour=0.0)
        ),
    }
    out = {k: (lambda s, p, t, _b=b: _b.map_points(s, p, t).target_points) for k, b in backends.items()}
    out["relative-position"] = relative_position
    out["crop-centre"] = crop_centre
    return out


def speed(n: int = 20, offset: int = 0) -> dict:
    """ms per map: 8 variants vs 1 (the cost of the variants), both on a new source and target; a
    new source onto the last target (a query's 2nd..k-th memory, the first time it is retrieved: the
    target's descriptors are kept); and the same source and target again (a repeated query: the
    source's descriptors are kept too)."""
    load_before = os.getloadavg()[0]
    b8 = get_backend("default")
    b1 = get_backend("default", config=replace(DefaultConfig(), variants=("rot0",)))
    t8, t1, tc, tr = [], [], [], []
    cats = ("mug", "pan", "knife", "hammer")
    for i in range(n):
        src = render_object(cats[i % 4], seed=offset + 9000 + i)
        src2 = render_object(cats[(i + 2) % 4], seed=offset + 9250 + i)
        other = render_object(cats[(i + 1) % 4], seed=offset + 9500 + i)
        pts = points_near(src.contact, 5, 4.0, seed=offset + i, shape=src.rgb.shape)
        pts2 = points_near(src2.contact, 5, 4.0, seed=offset + 500 + i, shape=src2.rgb.shape)
        tgt = np.ascontiguousarray(other.rgb[:, ::-1])
        for b, out in ((b1, t1), (b8, t8)):
            t0 = time.perf_counter()
            b.map_points(src.rgb, pts, tgt if b is b8 else other.rgb)  # a new target each time
            out.append(1000 * (time.perf_counter() - t0))
        for (s_rgb, s_pts), out in (((src2.rgb, pts2), tc), ((src.rgb, pts), tr)):
            t0 = time.perf_counter()
            b8.map_points(s_rgb, s_pts, tgt)  # the same target: another source, then the first one again
            out.append(1000 * (time.perf_counter() - t0))
    return {
        "ms_per_map_8_variants_p50": pct(t8, 50),
        "ms_per_map_1_variant_p50": pct(t1, 50),
        "ms_per_map_8_variants_cached_target_p50": pct(tc, 50),
        "ms_per_map_8_variants_repeat_p50": pct(tr, 50),
        "ratio_8_to_1_variants": pct(t8, 50) / pct(t1, 50),
        "load_average_1min": max(load_before, os.getloadavg()[0]),
    }


def warp_task(n_pairs: int, meths, times, offset: int = 0):
    cats = ("mug", "pan", "knife", "hammer")
    errs = {k: [] for k in meths}
    for i in range(n_pairs):
        obj = render_object(cats[i % len(cats)], seed=offset + 1000 + i)
        pts = points_near(obj.contact, 5, 4.0, seed=offset + i, shape=obj.rgb.shape)
        tgt, M = warp_pair(obj, seed=offset + 2000 + i)
        truth = apply_affine(M, pts)
        long_side = max(tgt.shape[:2])
        for k, f in meths.items():
            t0 = time.perf_counter()
            got = f(obj.rgb, pts, tgt)
            if k == "default":
                times.append(time.perf_counter() - t0)
            errs[k].append(float(np.linalg.norm(np.asarray(got) - truth, axis=1).mean() / long_side))
    return {
        k: {
            "mean_err_frac": float(np.mean(v)),
            "median_err_frac": float(np.median(v)),
            "pck@0.05": float(np.mean(np.asarray(v) <= 0.05)),
            "pck@0.10": float(np.mean(np.asarray(v) <= 0.10)),
        }
        for k, v in errs.items()
    }


def _hit(mask: np.ndarray, pts: np.ndarray) -> bool:
    import cv2

    m = cv2.dilate(mask.astype(np.uint8), np.ones((5, 5), np.uint8)) > 0
    x, y = np.asarray(pts, np.float64).mean(axis=0)
    xi, yi = int(round(x)), int(round(y))
    return bool(0 <= yi < m.shape[0] and 0 <= xi < m.shape[1] and m[yi, xi])


def cross_task(n_pairs: int, meths, offset: int = 0):
    res = {}
    for kind in ("same-category", "cross-category"):
        hits = {k: [] for k in meths}
        for i in range(n_pairs):
            if kind == "same-category":
                c = ("mug", "pan", "knife", "hammer")[i % 4]
                cs, ct = c, c
            else:
                cs = LONG_HANDLED[i % 3]
                ct = LONG_HANDLED[(i + 1 + (i // 3) % 2) % 3]
            # never the render seeds the default's weights were tuned on (3000+i / 4000+i of seed 0)
            src = render_object(cs, seed=offset + 7000 + i)
            tgt = render_object(ct, seed=offset + 8000 + i)
            pts = points_near(src.contact, 5, 4.0, seed=offset + i, shape=src.rgb.shape)
            for k, f in meths.items():
                hits[k].append(_hit(tgt.handle_mask, f(src.rgb, pts, tgt.rgb)))
        res[kind] = {k: float(np.mean(v)) for k, v in hits.items()}
    return res


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--pairs", type=int, default=40, help="pairs per task")
    ap.add_argument("--quick", action="store_true", help="8 pairs per task (smoke run)")
    ap.add_argument("--seed", type=int, default=1,
                    help="pairs from render seeds base + i + 100000 * SEED; 1 (default): held out, the headline; "
                         "0: the pairs seen while the backend was developed")
    ap.add_argument("--name", default="correspondence", help="results file name (benchmarks/results/NAME.json)")
    args = ap.parse_args(argv)
    if args.seed < 0:
        ap.error(f"--seed must be >= 0, got {args.seed}")
    n = 8 if args.quick else args.pairs
    offset = SEED_STRIDE * args.seed
    meths = methods()
    times: list[float] = []
    sp = speed(8 if args.quick else 20, offset)
    warp = warp_task(n, meths, times, offset)
    cross = cross_task(n, meths, offset)
    role = "held out" if args.seed == 1 else ("tuning: seen while the backend was developed" if args.seed == 0
                                              else "not used in development")
    payload = {
        "machine": machine(),
        "pairs_per_task": n,
        "backend_id": get_backend("default").id,
        "warp": warp,
        "cross": cross,
        "default_ms_per_map_p50": pct([t * 1000 for t in times], 50),
        "default_ms_per_map_p90": pct([t * 1000 for t in times], 90),
        "speed": sp,
    }
    lines = [
        "# Correspondence benchmark (synthetic crops)",
        "",
        f"Seed {args.seed} ({role}; render seeds base + i + {SEED_STRIDE} x {args.seed}); commit `{commit()}`.",
        "",
        f"Machine: {payload['machine']}; {n} pairs per task; backend `{payload['backend_id']}`.",
        "",
        "## Speed (5 points per map; same run, so compare the ratios)",
        "",
        f"- 8 variants: p50 {sp['ms_per_map_8_variants_p50']:.1f} ms per map; 1 variant (rot0): "
        f"{sp['ms_per_map_1_variant_p50']:.1f} ms; ratio {sp['ratio_8_to_1_variants']:.2f}",
        f"- 8 variants, target already described (a query's 2nd..k-th memory, the first time it is "
        f"retrieved): {sp['ms_per_map_8_variants_cached_target_p50']:.1f} ms"
        + (f"; source and target both described (a repeated query): {sp['ms_per_map_8_variants_repeat_p50']:.1f} ms"
           if "ms_per_map_8_variants_repeat_p50" in sp else ""),
        f"- 1-min load average (higher of start and end of the timing): {sp['load_average_1min']:.1f} on {os.cpu_count()} CPUs "
        + ("(other jobs shared the machine; absolute times are inflated by it)"
           if sp["load_average_1min"] > (os.cpu_count() or 1) else "(no more load than the machine has CPUs)"),
        "",
        "## Warped pairs (same crop, rotation/scale/flip): error / target long side",
        "",
        "| method | mean | median | PCK@0.05 | PCK@0.10 |",
        "|---|---|---|---|---|",
    ]
    for k, v in warp.items():
        lines.append(f"| {k} | {v['mean_err_frac']:.3f} | {v['median_err_frac']:.3f} | {v['pck@0.05']:.2f} | "
                     f"{v['pck@0.10']:.2f} |")
    lines += ["", "## Other instances: mean mapped point on the target's handle (hit rate)", "",
              "| method | same category | cross category (pan/knife/hammer) |", "|---|---|---|"]
    for k in meths:
        lines.append(f"| {k} | {cross['same-category'][k]:.2f} | {cross['cross-category'][k]:.2f} |")
    lines += ["", "Synthetic flat-shaded parts on textured backgrounds: a test of the method's geometry, not a",
              "stand-in for real egocentric crops (where DIFT features are the paper's choice)."]
    payload = {**provenance(args.seed, f"render seeds base + i + {SEED_STRIDE} * seed (bases 1000, 2000, 7000, "
                                       "8000, 9000, 9500)"), "role": role, **payload}
    path = write_results(args.name, payload, "\n".join(lines))
    print("\n".join(lines))
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
