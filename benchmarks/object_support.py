"""Where the extraction's hit rate is lost after the contact frame: the object's mask in F_c.

The post-processing (``abc_memory.contact.postprocess``) keeps the mapped contact
points that land on the object and snaps their mean onto it; "the object" is a
colour model of the object box of F_c against a ring around it (``object_support``).
This benchmark builds synthetic clips with the built-in detector (``--detector``: or
the clips' JSON Lines / HOA detections), records what
each event's post-processing was given (the mapped points, F_c, the object box),
and replays that step with other object masks in the same run:

* ``colour`` - the default colour model (the replay must give the build's own hits);
* ``ORACLE`` - the renderer's object mask of F_c inside the box (an upper bound, not a method);
* ``ORACLE box`` - the default colour model, in the renderer's box of the object at F_c rather than the
  detector's (what a tight object box would give; an upper bound too);
* ``grabcut`` - OpenCV's GrabCut initialised with the box;
* ``border`` - the correspondence backend's foreground from the crop's border colours;
* ``none`` - the plain mean of the mapped points (the paper's rule);
* ``largest`` - the colour model's largest connected piece (table decals that pass the colour test are
  separate pieces);
* ``refined`` - the colour model again, in the box of its own support (pieces of 30 px or more, grown by
  a tenth): a tighter box, a ring closer to the object;
* ``under-hand`` - colours under the mapped points (what the hand covered at F_j is the object at F_c)
  that are twice as dense there as in the ring.

The records are also split by how much of the box the object fills (from the renderer's mask: a
diagnosis, not an input): a loose box is where the colour model loses.

Each row gives the hit rate of the records' means (inside the affordance mask of
F_c) and the mask's IoU with the renderer's object mask inside the box. Nothing of
the method is tuned here: the ORACLE row says how much a better object mask could
give, the others how far the masks at hand are from it.

Writes ``benchmarks/results/object_support.json`` and ``.md``; clips are cached in
``benchmarks/work/extraction/`` (those of ``extraction.py``). Run:
``python benchmarks/object_support.py [--seed 0] [--per-category 9]``.
"""

from __future__ import annotations

import argparse
import sys
import time
from contextlib import contextmanager
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))
from support.common import ci_text, commit, generator_key, machine, provenance, wilson, write_results  # noqa: E402

CATEGORIES = ["bottle", "bowl", "cup", "door_handle", "drawer", "fork", "knife", "mug", "pan", "scissors",
              "spatula", "wine_glass"]
MASKS = ("colour", "ORACLE", "ORACLE box", "grabcut", "border", "none", "largest", "refined", "under-hand")
#: the object's share of the box below which a record counts as a loose box (the split of the hit rate)
LOOSE_BOX = 0.25


@contextmanager
def recording_postprocess(calls: list):
    """Record every call of the post-processing (its inputs and the mean it chose) while building."""
    import abc_memory.contact.postprocess as pp

    original = pp.postprocess

    def recorded(mapped_points, clear_bgr, object_box, config, rng):
        out = original(mapped_points, clear_bgr, object_box, config, rng)
        mean = None if out.mean is None else np.asarray(out.mean, np.float64) + np.asarray(out.crop_box[:2])
        calls.append({"mapped": np.asarray(mapped_points, np.float64).reshape(-1, 2).copy(),
                      "clear": clear_bgr.copy(), "box": tuple(float(v) for v in object_box), "mean": mean})
        return out

    pp.postprocess = recorded  # extract_event imports it at call time
    try:
        yield
    finally:
        pp.postprocess = original


def int_box(box, shape) -> tuple[int, int, int, int]:
    h, w = shape[:2]
    return (int(max(0, np.floor(box[0]))), int(max(0, np.floor(box[1]))),
            int(min(w, np.ceil(box[2]))), int(min(h, np.ceil(box[3]))))


def mask_at(mask: np.ndarray, x: float, y: float) -> bool:
    xi, yi = int(np.floor(x)), int(np.floor(y))
    return 0 <= yi < mask.shape[0] and 0 <= xi < mask.shape[1] and bool(mask[yi, xi])


def object_mask(kind: str, call: dict, gt_object: np.ndarray, config) -> np.ndarray | None:
    """The object's mask inside the integer box, by ``kind`` (None: no mask, the plain mean)."""
    import cv2

    import abc_memory.contact.postprocess as pp

    x1, y1, x2, y2 = int_box(call["box"], call["clear"].shape)
    if kind == "colour":
        return pp.object_support(call["clear"], call["box"], config)[0]
    if kind == "ORACLE":
        return gt_object[y1:y2, x1:x2].copy()
    if kind == "grabcut":
        if x2 - x1 < 4 or y2 - y1 < 4:
            return np.ones((y2 - y1, x2 - x1), bool)
        m = np.zeros(call["clear"].shape[:2], np.uint8)
        cv2.setRNGSeed(0)  # GrabCut's k-means start draws from OpenCV's generator: the same each record
        bg, fg = np.zeros((1, 65), np.float64), np.zeros((1, 65), np.float64)
        cv2.grabCut(call["clear"], m, (x1, y1, x2 - x1, y2 - y1), bg, fg, 3, cv2.GC_INIT_WITH_RECT)
        return ((m == cv2.GC_FGD) | (m == cv2.GC_PR_FGD))[y1:y2, x1:x2]
    if kind == "border":
        from runtime.correspondence.foreground import estimate_foreground

        return estimate_foreground(call["clear"][y1:y2, x1:x2][:, :, ::-1].copy()) > 0.5
    if kind == "largest":
        colour = pp.object_support(call["clear"], call["box"], config)[0]
        n, labels, stats, _ = cv2.connectedComponentsWithStats(colour.astype(np.uint8), connectivity=8)
        return colour if n <= 2 else labels == 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))
    if kind == "refined":
        return refined_support(call, config)
    if kind == "under-hand":
        return under_hand(call, config)
    return None


def refined_support(call: dict, config, min_piece: int = 30, grow: float = 0.1) -> np.ndarray:
    """The colour model recomputed in the box of its own support, pasted back into the detector's box."""
    import cv2

    import abc_memory.contact.postprocess as pp

    img = call["clear"]
    first, origin = pp.object_support(img, call["box"], config)
    n, labels, stats, _ = cv2.connectedComponentsWithStats(first.astype(np.uint8), connectivity=8)
    big = [k for k in range(1, n) if stats[k, cv2.CC_STAT_AREA] >= min_piece]
    if not big:
        return first
    ys, xs = np.nonzero(np.isin(labels, big))
    bx1, by1, bx2, by2 = xs.min() + origin[0], ys.min() + origin[1], xs.max() + 1 + origin[0], ys.max() + 1 + origin[1]
    gw, gh = grow * (bx2 - bx1), grow * (by2 - by1)
    H, W = img.shape[:2]
    mask, org = pp.object_support(img, (max(0, bx1 - gw), max(0, by1 - gh), min(W, bx2 + gw), min(H, by2 + gh)),
                                  config)
    out = np.zeros(first.shape, bool)
    ox, oy = org[0] - origin[0], org[1] - origin[1]
    X1, Y1 = max(0, ox), max(0, oy)
    X2, Y2 = min(first.shape[1], ox + mask.shape[1]), min(first.shape[0], oy + mask.shape[0])
    if X2 > X1 and Y2 > Y1:
        out[Y1:Y2, X1:X2] = mask[Y1 - oy : Y2 - oy, X1 - ox : X2 - ox]
    return out


def under_hand(call: dict, config, ratio: float = 2.0) -> np.ndarray:
    """Pixels of the box whose colour is ``ratio`` times denser under the mapped points than in the ring."""
    import cv2

    import abc_memory.contact.postprocess as pp

    img = call["clear"]
    H, W = img.shape[:2]
    x1, y1, x2, y2 = int_box(call["box"], img.shape)
    r, b = int(config.support_ring_px), config.support_bins
    X1, Y1, X2, Y2 = max(0, x1 - r), max(0, y1 - r), min(W, x2 + r), min(H, y2 + r)
    q = (img[Y1:Y2, X1:X2].astype(np.int32) * b) // 256
    code = (q[..., 0] * b + q[..., 1]) * b + q[..., 2]
    inside = np.zeros(code.shape, bool)
    inside[y1 - Y1 : y2 - Y1, x1 - X1 : x2 - X1] = True
    p = np.floor(call["mapped"] - np.array([X1, Y1])).astype(int)
    p = p[(p[:, 0] >= 0) & (p[:, 0] < code.shape[1]) & (p[:, 1] >= 0) & (p[:, 1] < code.shape[0])]
    if len(p) < config.support_min_points or (~inside).sum() == 0:
        return pp.object_support(img, call["box"], config)[0]
    h_pts = np.bincount(code[p[:, 1], p[:, 0]], minlength=b**3) / len(p)
    h_ring = np.bincount(code[~inside], minlength=b**3) / (~inside).sum()
    mask = (h_pts > ratio * h_ring)[code[y1 - Y1 : y2 - Y1, x1 - X1 : x2 - X1]]
    return cv2.morphologyEx(mask.astype(np.uint8), cv2.MORPH_OPEN, np.ones((3, 3), np.uint8)).astype(bool)


def replay(call: dict, mask: np.ndarray | None, config, origin: tuple | None = None) -> np.ndarray:
    """The mean the post-processing gives with ``mask`` as the object (its own steps, in its order);
    ``origin``: the mask's top-left pixel in F_c (default: the detector box's)."""
    import abc_memory.contact.postprocess as pp

    pts = call["mapped"]
    if mask is None:
        return pts.mean(axis=0)
    if origin is None:
        origin = int_box(call["box"], call["clear"].shape)[:2]
    pts = pp.keep_on_object(pts, mask, origin, config)
    pts = pp.covered_part(pts, call["clear"], mask, origin, config)
    return pp.snap_to_object(pts.mean(axis=0), mask, origin, config)


def gt_box(gt_object: np.ndarray) -> tuple[int, int, int, int] | None:
    """The renderer's box of the object in F_c (None: the object is not in view)."""
    ys, xs = np.nonzero(gt_object)
    return None if len(xs) == 0 else (int(xs.min()), int(ys.min()), int(xs.max()) + 1, int(ys.max()) + 1)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seed", type=int, default=0, help="clip seed (default 0, the tuning seed of extraction.py)")
    ap.add_argument("--per-category", type=int, default=9)
    ap.add_argument("--categories", nargs="+", default=CATEGORIES)
    ap.add_argument("--work", type=Path, default=ROOT / "benchmarks" / "work" / "extraction")
    ap.add_argument("--detector", default="builtin", choices=("builtin", "jsonl", "hoa"),
                    help="detections of the build (jsonl / hoa: the clips' own files, the renderer's boxes with noise)")
    ap.add_argument("--name", default="object_support")
    args = ap.parse_args(argv)

    import abc_memory.contact.postprocess as pp
    from abc_memory.build import BuildConfig, build_clip, resolve_sources
    from abc_memory.encoders import get_encoder
    from abc_memory.synth.clips import generate_clips
    from abc_memory.synth.gt import load_clip_gt

    clips_root = args.work / f"clips-seed{args.seed}-n{args.per_category}-g{generator_key()}"
    have = {p.parent.parent.name for p in clips_root.glob("*/*/masks.npz")} if clips_root.exists() else set()
    missing = [c for c in args.categories if c not in have]
    if missing:
        generate_clips(clips_root, missing, args.per_category, args.seed)
    specs = [s for s in resolve_sources([clips_root]) if s.gt_category() in set(args.categories)]
    config = BuildConfig(seed=args.seed)
    pconf = config.postprocess
    encoder = get_encoder("default")
    hits = {k: 0 for k in MASKS}
    ious: dict[str, list[float]] = {k: [] for k in MASKS if k != "none"}
    seconds = {k: 0.0 for k in MASKS}
    built_hits = records = gt_events = 0
    by_fill = {"loose": [0, 0], "tight": [0, 0]}  # colour row: [hits, records] by the object's share of the box
    mismatch = []
    t0 = time.perf_counter()
    for i, spec in enumerate(specs):
        calls: list = []
        with recording_postprocess(calls):
            res = build_clip(spec, spec.gt_category(), detector=args.detector, encoder=encoder, config=config)
        gt = load_clip_gt(spec.clip_dir)
        gt_events += len(gt.meta.get("contact_events") or [])
        # a record is the call whose mean it holds (rejected events made calls too)
        by_mean = {tuple(np.round(c["mean"], 3)): c for c in calls if c["mean"] is not None}
        for r in res.records:
            mean = np.asarray(r["contact_mean"], np.float64) + np.asarray(r["crop_box"][:2])
            call = by_mean.get(tuple(np.round(mean, 3)))
            if call is None:
                raise RuntimeError(f"{spec.clip_dir.name}: no recorded post-processing call for a record")
            aff = np.asarray(gt.affordance_mask(r["frame_clear"])).astype(bool)
            obj = np.asarray(gt.object_mask(r["frame_clear"])).astype(bool)
            records += 1
            built_hits += mask_at(aff, *mean)
            x1, y1, x2, y2 = int_box(call["box"], call["clear"].shape)
            for kind in MASKS:
                t = time.perf_counter()
                origin, g = None, obj[y1:y2, x1:x2]
                if kind == "ORACLE box":
                    box = gt_box(obj) or call["box"]
                    m, origin = pp.object_support(call["clear"], box, pconf)
                    g = obj[origin[1] : origin[1] + m.shape[0], origin[0] : origin[0] + m.shape[1]]
                else:
                    m = object_mask(kind, call, obj, pconf)
                seconds[kind] += time.perf_counter() - t
                hit = mask_at(aff, *replay(call, m, pconf, origin))
                hits[kind] += hit
                if kind == "colour" and hit != mask_at(aff, *mean):
                    mismatch.append(spec.clip_dir.name)
                if kind == "colour":
                    fill = by_fill["loose" if obj[y1:y2, x1:x2].mean() < LOOSE_BOX else "tight"]
                    fill[0] += hit
                    fill[1] += 1
                if m is not None:
                    union = (m | g).sum() if m.shape == g.shape else 0
                    if union:
                        ious[kind].append(float((m & g).sum() / union))
        print(f"[{i + 1}/{len(specs)}] {spec.clip_dir.name}: {len(res.records)} records", flush=True)
    if mismatch:  # the replay must be the post-processing itself
        raise RuntimeError(f"the colour replay differs from the build on {mismatch}")
    rows = {k: {"hits": hits[k], "records": records, "hit_rate": round(hits[k] / records, 4) if records else None,
                "hit_rate_ci95": [round(v, 4) for v in wilson(hits[k], records)] if records else None,
                "mask_iou_mean": round(float(np.mean(ious[k])), 4) if ious.get(k) else None,
                "ms_per_record": round(1000 * seconds[k] / max(1, records), 2)} for k in MASKS}
    out = {"benchmark": "object_support", "commit": commit(), "seed": args.seed, **provenance(args.seed),
           "detector": args.detector,
           "machine": machine(), "clips": len(specs), "per_category": args.per_category,
           "categories": args.categories, "gt_events": gt_events, "records": records, "built_hits": built_hits,
           "generator": generator_key(), "rows": rows, "loose_box_share": LOOSE_BOX,
           "colour_by_box_fill": {k: {"hits": v[0], "records": v[1],
                                      "hit_rate": round(v[0] / v[1], 4) if v[1] else None} for k, v in by_fill.items()}, "seconds_total": round(time.perf_counter() - t0, 1)}
    lines = [f"# Object mask in F_c: the extraction's hit rate with other masks (seed {args.seed})", "",
             f"{len(specs)} synthetic clips ({args.per_category} per category, seed {args.seed}), built with the "
             f"`{args.detector}` detections at commit `{out['commit'][:12]}`: {records} records of {gt_events} ground-truth "
             f"events, {built_hits} hits. Each record's post-processing replayed with another object mask (same "
             "mapped points, F_c and box).", "",
             "| object mask | hits | hit rate | 95% CI | mask IoU in the box | ms / record |",
             "| --- | --- | --- | --- | --- | --- |"]
    label = {"colour": "colour model (the default)", "ORACLE": "ORACLE: renderer's object mask",
             "ORACLE box": "ORACLE box: colour model in the renderer's object box",
             "grabcut": "GrabCut from the box", "border": "border-colour foreground (runtime)",
             "none": "none: plain mean (the paper)", "largest": "colour model, largest piece",
             "refined": "colour model in its own support's box", "under-hand": "colours under the mapped points"}
    for k in MASKS:
        r = rows[k]
        iou = "-" if r["mask_iou_mean"] is None else f"{r['mask_iou_mean']:.3f}"
        lines.append(f"| {label[k]} | {r['hits']} | {r['hit_rate']:.3f} | {ci_text(r['hit_rate'], records)} | "
                     f"{iou} | {r['ms_per_record']:.1f} |")
    lines += ["", "The ORACLE rows are upper bounds for a better object mask or box, not methods. The colour row "
              "replays the build's own step and must equal its hits (checked)."]
    fills = out["colour_by_box_fill"]
    lines += ["", f"Colour row by how much of the detector's box the object fills (renderer's mask; a diagnosis): "
              f"under {LOOSE_BOX:.2f} (a loose box) {fills['loose']['hits']} of {fills['loose']['records']} hits, "
              f"at least {LOOSE_BOX:.2f} {fills['tight']['hits']} of {fills['tight']['records']}."]
    write_results(args.name, out, "\n".join(lines))
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
