"""Extraction benchmark: how often the memory builder puts the contact point on the part people hold.

Synthetic clips of at least 8 categories (``abc_memory.synth.clips``) carry ground
truth: contact events and per-frame affordance masks. Every clip is built three
times: with ground-truth detections as JSON Lines (``jsonl``) and as an EPIC HOA
pickle (``hoa``), and with the built-in detector (``builtin``). The generator's skin
is its own optical model, not the detectors' rule, and a share of clips is
*skin-like* (a skin-coloured table, held part, sleeve or distractor; ``gt.json``
``look``): every figure is also given on the skin-like clips and on the rest.
Figures:

* ``hit_rate``: accepted records whose mean point lies in the affordance mask of F_c
  (crop coordinates mapped back with ``crop_box``);
* ``points_in_mask``: records whose 5 points all lie in the mask (and, as
  ``point_fraction``, the share of single points that do);
* ``yield``: accepted records / ground-truth contact events;
* throughput: seconds per clip for the build with precomputed detections against a
  plain decode of the same clip in the same run (``ratio``; the baseline is the
  decode, so machine noise cancels).

Writes ``benchmarks/results/extraction.json`` and ``.md``; clips go to
``benchmarks/work/extraction/`` (git-ignored; one folder per seed, size and generator source, so
clips of an older generator are never reused). Run:
``python benchmarks/extraction.py [--per-category 3] [--seed 0] [--sheets]``.
``--compare-builtin`` also builds with the built-in detector's defaults of the round before
(``PREVIOUS_BUILTIN``), as ``builtin@previous``, and ``--compare-candidate`` with a change measured but
not made a default (``CANDIDATE_BUILTIN``), as ``builtin@candidate``, in the same run.
"""

from __future__ import annotations

import argparse
import json
import platform
import statistics
import time
from collections import Counter, defaultdict
from pathlib import Path

import numpy as np
from support.common import generator_key, wilson

ROOT = Path(__file__).resolve().parents[1]

DEFAULT_CATEGORIES = ["bottle", "bowl", "cup", "drawer", "door_handle", "fork", "knife", "scissors", "mug", "pan",
                      "wine_glass", "spatula"]
# Categories whose ground-truth affordance masks are suspect; their records are scored like the
# others and the figures are also given without them. The drawer / door_handle masks that marked the
# cabinet / door rim were fixed in abc_memory.synth (clips generated before the fix are stale).
GT_SUSPECT: list[str] = []
# The build defaults of the round before (``--compare-previous`` builds the precomputed detectors with
# these too, in the same run, as ``<detector>@previous``): keeping only the points on the part the hand's
# footprint hides (``part_coverage`` 0.5; now the paper's plain mean) and the sharpest clear frame of the
# window (``sharpness_tolerance`` 0; now the nearest to F_j of those at least 0.7 times as sharp).
PREVIOUS_DEFAULTS = {"postprocess": {"part_coverage": 0.5}, "clear_frame": {"sharpness_tolerance": 0.0}}
# The built-in detector's and the skin step's defaults of the round before (``--compare-builtin`` builds the
# built-in detector with these too, as ``builtin@previous``): {"detector": BuiltinDetectorConfig fields,
# "build": BuildConfig parts}. Filled in with every default this round changed. (The rounds before, each
# measured against its own predecessor: the skin-like round, builtin 0.579 against 0.200 on seed 1, commit
# b1d460d; ``single_grasp_one_hand`` with the build defaults of PREVIOUS_DEFAULTS, 0.679 against 0.696 on
# seed 1 and 0.733 against 0.594 on seed 0, commit 7812d49.)
PREVIOUS_BUILTIN: dict = {
    # the round before: of the reaches of at least 0.7 of the largest (at most 3), the first whose rest had a
    # moved object next to it was the grasp (``reach_rel``, ``max_reaches``, ``rest_choice``); a pause short
    # of the object, or the rest after the lift, passed for it. (The round before that, measured the same way
    # at 0939c4a: the hand-tip bound, ``hand_tip_px`` 0 and the held part's colours against the ring only.)
    "detector": {"reach_rel": 0.7, "max_reaches": 3, "rest_choice": "first"},
    "build": {},
}
# A change to the built-in detector measured but not made a default (``--compare-candidate``, on by default
# while it holds a field: the row ``builtin@candidate``, same run): "the largest reach" as the largest local
# maximum of the hand-mask change, not the largest change of any frame (the falling edge after a hand that
# enters far into the view at once; then no reach is found and the clip falls back to the object's motion).
# On tuning seed 0 it found 3 more grasps (yield 0.83 -> 0.92), all three with a wrong object box (the arm, or
# the table next to the object), so hits per event stayed 22 of 36 and the hit rate per record fell. With the
# hand-tip bound (0939c4a) it finds 2 more hits on seed 0 (25 of 36 events against 23, yield 0.81 -> 0.89) at
# a per-record rate of 0.781 against 0.793: not re-decided (its held-out row has been seen since). Since the
# rest choice (``rest_choice``, e46fbc5) the row is that change on top of the new defaults.
CANDIDATE_BUILTIN: dict = {"reach_top_of_peaks": True}
# The skin step's defaults before the skin-like round, for the precomputed detectors (``--compare-gate``, on by
# default: the rows ``<detector>@gate-off``, same run): the occlusion gate is a changed default.
PREVIOUS_SKIN: dict = {"skin": {"occlusion_gate": False}}
GOALS = {
    "precomputed": {"hit_rate": 0.95, "yield": 0.95},
    "builtin": {"hit_rate": 0.85, "yield": 0.85, "skin_like_hit_rate": 0.75},
    "time_ratio_max": 2.0,
}


def _mask_at(mask: np.ndarray, x: float, y: float) -> bool:
    h, w = mask.shape[:2]
    xi, yi = int(np.floor(x)), int(np.floor(y))
    return 0 <= xi < w and 0 <= yi < h and bool(mask[yi, xi])


def _distance_to(mask: np.ndarray, x: float, y: float) -> float | None:
    """Distance (px) from (x, y) to the nearest pixel of ``mask`` (0 inside it; None: empty mask or off the frame)."""
    import cv2

    h, w = mask.shape[:2]
    xi, yi = int(np.floor(x)), int(np.floor(y))
    if not mask.any() or not (0 <= xi < w and 0 <= yi < h):
        return None
    return float(cv2.distanceTransform((~mask).astype(np.uint8), cv2.DIST_L2, 5)[yi, xi])


def score_records(records: list[dict], gt) -> dict:
    """Hits of one clip's records against its ground truth (``load_clip_gt`` object), and per record where its
    mean landed (``details``: the frames, the distance to the affordance mask, on the object or not)."""
    hits = all_in = pts_in = pts = 0
    events = gt.meta.get("contact_events") or [{}]
    details = []
    for r in records:
        mask = np.asarray(gt.affordance_mask(r["frame_clear"])).astype(bool)
        ox, oy = r["crop_box"][0], r["crop_box"][1]
        mx, my = r["contact_mean"]
        hit = _mask_at(mask, mx + ox, my + oy)
        hits += hit
        inside = [_mask_at(mask, x + ox, y + oy) for x, y in r["contact_points"]]
        all_in += all(inside)
        pts_in += sum(inside)
        pts += len(inside)
        onset = min((e["start_frame"] for e in events if "start_frame" in e), default=None,
                    key=lambda f: abs(f - r["frame_contact"]))
        dist = _distance_to(mask, mx + ox, my + oy)
        details.append({"frame_contact": int(r["frame_contact"]), "gt_onset": onset,
                        "frame_clear": int(r["frame_clear"]), "mean_xy": [round(mx + ox, 1), round(my + oy, 1)],
                        "hit": bool(hit), "px_to_affordance": None if dist is None else round(dist, 1),
                        "on_object": _mask_at(np.asarray(gt.object_mask(r["frame_clear"])).astype(bool),
                                              mx + ox, my + oy)})
    return {"records": len(records), "hits": hits, "all_points_in": all_in, "points_in": pts_in, "points": pts,
            "details": details}


def plain_decode(path: Path) -> float:
    """Seconds to decode every frame of ``path`` into memory (the throughput baseline)."""
    from abc_memory.sources import open_source

    t = time.perf_counter()
    with open_source(path) as src:
        frames = [bgr for _, _, bgr in src]
    assert frames
    return time.perf_counter() - t


def summarise(rows: list[dict], gt_events: int) -> dict:
    rec = sum(r["records"] for r in rows)
    hits = sum(r["hits"] for r in rows)
    all_in = sum(r["all_points_in"] for r in rows)
    pin, pts = sum(r["points_in"] for r in rows), sum(r["points"] for r in rows)
    return {
        "records": rec,
        "gt_events": gt_events,
        "hit_rate": round(hits / rec, 4) if rec else 0.0,
        "hits": hits,
        # 95 % Wilson interval of the hit rate over the records (support.common.wilson)
        "hit_rate_ci95": [round(v, 4) for v in wilson(hits, rec)] if rec else None,
        "points_in_mask": round(all_in / rec, 4) if rec else 0.0,
        "point_fraction": round(pin / pts, 4) if pts else 0.0,
        "yield": round(rec / gt_events, 4) if gt_events else 0.0,
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--categories", nargs="+", default=DEFAULT_CATEGORIES)
    ap.add_argument("--per-category", type=int, default=3)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--work", type=Path, default=ROOT / "benchmarks" / "work" / "extraction")
    ap.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results")
    ap.add_argument("--detectors", nargs="+", default=["jsonl", "hoa", "builtin"])
    ap.add_argument("--name", default="extraction")
    ap.add_argument("--sheets", action="store_true", help="also write a contact sheet per category (work folder)")
    ap.add_argument("--compare-previous", action="store_true",
                    help="also build jsonl/hoa with PREVIOUS_DEFAULTS (reported as <detector>@previous)")
    ap.add_argument("--compare-builtin", action=argparse.BooleanOptionalAction,
                    default=bool(PREVIOUS_BUILTIN["detector"] or PREVIOUS_BUILTIN["build"]),
                    help="also build with the built-in detector and skin step of PREVIOUS_BUILTIN (reported as "
                         "builtin@previous); on by default while PREVIOUS_BUILTIN holds a changed default")
    ap.add_argument("--compare-candidate", action=argparse.BooleanOptionalAction, default=bool(CANDIDATE_BUILTIN),
                    help="also build with the built-in detector changed by CANDIDATE_BUILTIN (a change measured, "
                         "not a default), reported as builtin@candidate")
    ap.add_argument("--compare-gate", action=argparse.BooleanOptionalAction, default=True,
                    help="also build jsonl/hoa with PREVIOUS_SKIN (the skin step without its occlusion gate), "
                         "reported as <detector>@gate-off")
    ap.add_argument("--compare-paper", action=argparse.BooleanOptionalAction, default=True,
                    help="also build every detector with the paper's rule for each build default that is not the "
                         "paper's (abc_memory.config.paper_config), reported as <detector>@paper")
    ap.add_argument("--gt-suspect", nargs="*", default=GT_SUSPECT,
                    help="categories also left out in the 'without suspect ground truth' figures")
    args = ap.parse_args(argv)

    from abc_memory.build import BuildConfig, build_clip, config_hash, resolve_sources
    from abc_memory.config import paper_config
    from abc_memory.encoders import get_encoder
    from abc_memory.synth.clips import generate_clips
    from abc_memory.synth.gt import load_clip_gt

    clips_root = args.work / f"clips-seed{args.seed}-n{args.per_category}-g{generator_key()}"
    have = {p.parent.parent.name for p in clips_root.glob("*/*/masks.npz")} if clips_root.exists() else set()
    missing = [c for c in args.categories if c not in have]
    if missing:  # generated once per seed and size, then reused
        t = time.perf_counter()
        generate_clips(clips_root, missing, args.per_category, args.seed)
        print(f"generated {len(missing)} categories in {time.perf_counter() - t:.1f} s -> {clips_root}")
    specs = [s for s in resolve_sources([clips_root]) if s.gt_category() in set(args.categories)]
    encoder = get_encoder("default")
    config = BuildConfig(seed=args.seed)
    runs = [(det, det, config, None) for det in args.detectors]  # (label, detector, config, builtin config)
    if args.compare_previous:
        prev = previous_config(config)
        runs += [(f"{det}@previous", det, prev, None) for det in args.detectors if det != "builtin"]
    if args.compare_gate:
        gate_off = replace_parts(config, PREVIOUS_SKIN)
        runs += [(f"{det}@gate-off", det, gate_off, None) for det in args.detectors if det != "builtin"]
    if args.compare_paper:
        runs += [(f"{det}@paper", det, paper_config(config), None) for det in args.detectors]
    if args.compare_builtin and "builtin" in args.detectors:
        bcfg, bbuild = previous_builtin(config)
        runs.append(("builtin@previous", "builtin", bbuild, bcfg))
    if args.compare_candidate and "builtin" in args.detectors:
        from dataclasses import replace as _replace

        from abc_memory.detections.builtin_config import BuiltinDetectorConfig

        runs.append(("builtin@candidate", "builtin", config, _replace(BuiltinDetectorConfig(), **CANDIDATE_BUILTIN)))
    labels = [label for label, _, _, _ in runs]

    per_det: dict[str, list[dict]] = defaultdict(list)
    per_det_cat: dict[str, dict[str, list[dict]]] = defaultdict(lambda: defaultdict(list))
    # rows by subset: "skin_like" / "not_skin_like", and "part:<name>" for each skin-like part
    per_det_sub: dict[str, dict[str, list[dict]]] = defaultdict(lambda: defaultdict(list))
    gt_events_sub: Counter = Counter()
    clip_looks: list[dict] = []
    reasons: dict[str, Counter] = defaultdict(Counter)
    build_s: dict[str, list[float]] = defaultdict(list)
    stage_s: dict[str, dict[str, list[float]]] = defaultdict(lambda: defaultdict(list))
    decode_s: list[float] = []
    gt_events_total = 0
    gt_events_cat: Counter = Counter()
    sheets: dict[str, list] = defaultdict(list)
    # warm-up: imports and first-call costs are not per-clip costs
    build_clip(specs[0], specs[0].gt_category(), detector="jsonl", encoder=encoder, config=config)
    for i, spec in enumerate(specs):
        cat = spec.gt_category()
        gt_json = json.loads((spec.clip_dir / "gt.json").read_text())
        n_ev = len(gt_json.get("contact_events", []))
        gt_events_total += n_ev
        gt_events_cat[cat] += n_ev
        look = gt_json.get("look") or {}
        subs = ["skin_like" if look.get("skin_like") else "not_skin_like"]
        subs += [f"part:{p}" for p in look.get("skin_like_parts", [])]
        for sub in subs:
            gt_events_sub[sub] += n_ev
        clip_looks.append({"clip": f"{cat}/{spec.clip_dir.name}", "skin_like_parts": look.get("skin_like_parts", []),
                           "ita_deg": (look.get("skin") or {}).get("ita_deg"),
                           "cct_k": (look.get("illuminant") or {}).get("cct_k")})
        gt = load_clip_gt(spec.clip_dir)
        decode_s.append(plain_decode(spec.path))
        for det, detector, cfg, bcfg in runs:
            t = time.perf_counter()
            res = build_clip(spec, cat, detector=detector, encoder=encoder, config=cfg, builtin_config=bcfg)
            build_s[det].append(time.perf_counter() - t)
            for k, v in res.timings.items():
                stage_s[det][k].append(v)
            row = score_records(res.records, gt)
            for dt in row["details"]:
                dt["clip"] = f"{cat}/{spec.clip_dir.name}"
            per_det[det].append(row)
            per_det_cat[det][cat].append(row)
            for sub in subs:
                per_det_sub[det][sub].append(row)
            reasons[det].update(f"{r['stage']}:{r['reason']}" for r in res.rejects)
            if args.sheets and det == "jsonl":
                sheets[cat].extend(res.records)
        print(f"[{i + 1}/{len(specs)}] {cat} {spec.clip_dir.name} {'+'.join(look.get('skin_like_parts', [])) or '-'}: "
              + ", ".join(f"{d} {per_det[d][-1]['hits']}/{per_det[d][-1]['records']}/{n_ev}" for d in labels))

    results: dict = {
        "benchmark": "extraction",
        "clips": len(specs),
        "categories": sorted({s.gt_category() for s in specs}),
        "per_category": args.per_category,
        "seed": args.seed,
        "gt_events": gt_events_total,
        "encoder_id": encoder.id,
        "config_hash": config_hash(config),
        "previous_config_hash": config_hash(previous_config(config)) if args.compare_previous else None,
        "previous_defaults": PREVIOUS_DEFAULTS if args.compare_previous else None,
        "paper_config_hash": config_hash(paper_config(config)) if args.compare_paper else None,
        "previous_builtin": PREVIOUS_BUILTIN if args.compare_builtin else None,
        "candidate_builtin": CANDIDATE_BUILTIN if args.compare_candidate else None,
        "previous_skin": PREVIOUS_SKIN if args.compare_gate else None,
        "generator": {"key": generator_key(), "skin_model": "two-layer melanin/haemoglobin reflectance "
                      "(abc_memory.synth.skin_optics), not the detectors' rule",
                      "skin_like_clips": sum(1 for c in clip_looks if c["skin_like_parts"]),
                      "ita_deg_range": [min(c["ita_deg"] for c in clip_looks if c["ita_deg"] is not None),
                                        max(c["ita_deg"] for c in clip_looks if c["ita_deg"] is not None)]
                      if any(c["ita_deg"] is not None for c in clip_looks) else None,
                      "clips": clip_looks},
        "machine": {"python": platform.python_version(), "platform": platform.platform()},
        "detectors": {},
    }
    for det in labels:
        d = summarise(per_det[det], gt_events_total)
        d["by_category"] = {c: summarise(rows, gt_events_cat[c]) for c, rows in sorted(per_det_cat[det].items())}
        d["by_subset"] = {k: summarise(rows, gt_events_sub[k]) for k, rows in sorted(per_det_sub[det].items())}
        d["skin_like_hit_rate"] = d["by_subset"].get("skin_like", {}).get("hit_rate")
        keep = [c for c in per_det_cat[det] if c not in set(args.gt_suspect)]
        if len(keep) < len(per_det_cat[det]):
            d["without_suspect_gt"] = summarise([r for c in keep for r in per_det_cat[det][c]],
                                                sum(gt_events_cat[c] for c in keep))
            d["without_suspect_gt"]["categories"] = sorted(keep)
        d["rejects"] = dict(reasons[det].most_common())
        d["records_detail"] = [dt for row in per_det[det] for dt in row["details"]]
        d["seconds_per_clip"] = round(statistics.mean(build_s[det]), 4)
        d["stage_seconds_per_clip"] = {k: round(statistics.mean(v), 4) for k, v in stage_s[det].items()}
        results["detectors"][det] = d
    dec = statistics.mean(decode_s)
    pre = [d for d in ("jsonl", "hoa") if d in args.detectors]
    thr = {"decode_seconds_per_clip": round(dec, 4)}
    for det in labels:
        thr[f"{det}_seconds_per_clip"] = results["detectors"][det]["seconds_per_clip"]
        thr[f"{det}_ratio"] = round(results["detectors"][det]["seconds_per_clip"] / dec, 3)
        emb = results["detectors"][det]["stage_seconds_per_clip"].get("embed", 0.0)
        thr[f"{det}_ratio_without_embedding"] = round((results["detectors"][det]["seconds_per_clip"] - emb) / dec, 3)
    if pre:
        thr["ratio"] = max(thr[f"{d}_ratio"] for d in pre)
    results["throughput"] = thr
    goals = {}
    for det in args.detectors:
        g = GOALS["builtin" if det == "builtin" else "precomputed"]
        r = results["detectors"][det]
        goals[det] = {k: {"goal": v, "got": r[k], "met": r[k] is not None and r[k] >= v} for k, v in g.items()}
    if pre:
        goals["time_ratio"] = {"goal": GOALS["time_ratio_max"], "got": thr["ratio"],
                               "met": thr["ratio"] <= GOALS["time_ratio_max"]}
    results["goals"] = goals
    args.out.mkdir(parents=True, exist_ok=True)
    from support.common import provenance

    results = {**provenance(args.seed), **results}
    (args.out / f"{args.name}.json").write_text(json.dumps(results, indent=2) + "\n")
    (args.out / f"{args.name}.md").write_text(render_md(results))
    print((args.out / f"{args.name}.md").read_text())
    if args.sheets:
        write_sheets(sheets, args.work / "sheets")
    return 0


def replace_parts(config, parts: dict):
    """``config`` with the fields of ``parts`` (``{part: {field: value}}``) set."""
    from dataclasses import replace

    return replace(config, **{part: replace(getattr(config, part), **fields) for part, fields in parts.items()})


def previous_builtin(config):
    """``(BuiltinDetectorConfig, BuildConfig)`` with the fields of ``PREVIOUS_BUILTIN`` set back."""
    from dataclasses import replace

    from abc_memory.detections.builtin_config import BuiltinDetectorConfig

    det = replace(BuiltinDetectorConfig(), **PREVIOUS_BUILTIN["detector"])
    build = replace(config, **{part: replace(getattr(config, part), **fields)
                               for part, fields in PREVIOUS_BUILTIN["build"].items()})
    return det, build


def previous_config(config):
    """``config`` with the fields of ``PREVIOUS_DEFAULTS`` set back."""
    from dataclasses import replace

    return replace(config, **{part: replace(getattr(config, part), **fields)
                              for part, fields in PREVIOUS_DEFAULTS.items()})


def write_sheets(sheets: dict, folder: Path) -> None:
    import cv2

    from abc_memory.viz import contact_sheet, record_tile, save_png

    for cat, recs in sheets.items():
        tiles = []
        for r in recs[:24]:
            crop = cv2.imdecode(np.frombuffer(r["crop"], np.uint8), cv2.IMREAD_COLOR)[:, :, ::-1]
            tiles.append(record_tile(r, crop, size=160))
        if tiles:
            save_png(folder / f"{cat}.png", contact_sheet(tiles, cols=6, title=f"{cat} (jsonl detections)"))


def _ci(d: dict) -> str:
    """``[lo, hi]`` of a summary's hit rate (recomputed from its records for files written before the field)."""
    ci = d.get("hit_rate_ci95")
    if ci is None and d.get("records"):
        ci = wilson(int(round(d["hit_rate"] * d["records"])), d["records"])
    return "-" if ci is None else f"[{ci[0]:.2f}, {ci[1]:.2f}]"


def render_md(r: dict) -> str:
    lines = [
        "# Extraction benchmark",
        "",
        f"{r['clips']} synthetic clips, {len(r['categories'])} categories ({', '.join(r['categories'])}), "
        f"{r['gt_events']} ground-truth contact events, seed {r['seed']}, encoder `{r['encoder_id']}`.",
        "",
        "| detector | records | hit_rate | hit_rate 95% CI | points_in_mask | point_fraction | yield | s/clip |",
        "| --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    for det, d in r["detectors"].items():
        lines.append(f"| {det} | {d['records']} | {d['hit_rate']:.3f} | {_ci(d)} | {d['points_in_mask']:.3f} | "
                     f"{d['point_fraction']:.3f} | {d['yield']:.3f} | {d['seconds_per_clip']:.3f} |")
    lines += ["", "The 95% interval (Wilson) of a hit rate is over its records: on samples of this size, two rows "
              "whose intervals overlap widely are not told apart by this run."]
    g = r.get("generator") or {}
    subs = sorted({k for d in r["detectors"].values() for k in d.get("by_subset", {})},
                  key=lambda k: (k != "skin_like", k != "not_skin_like", k))
    if subs:
        rng_ita = g.get("ita_deg_range") or [float("nan"), float("nan")]
        lines += ["", f"Skin-like clips: {g.get('skin_like_clips')} of {r['clips']} (a skin-coloured table, held "
                  f"part, sleeve or distractor; `part:` rows count a clip once per skin-like part). Skin tones "
                  f"of this run: ITA {rng_ita[0]:.0f}° to {rng_ita[1]:.0f}°.", "",
                  "| detector | " + " | ".join(f"{k} (hit_rate [95% CI] / yield, n)" for k in subs) + " |",
                  "| --- |" + " --- |" * len(subs)]
        for det, d in r["detectors"].items():
            cells = []
            for k in subs:
                c = d.get("by_subset", {}).get(k)
                cells.append(f"{c['hit_rate']:.3f} {_ci(c)} / {c['yield']:.3f}, {c['gt_events']}" if c else "-")
            lines.append(f"| {det} | " + " | ".join(cells) + " |")
    sus = [(det, d["without_suspect_gt"]) for det, d in r["detectors"].items() if "without_suspect_gt" in d]
    if sus:
        left = sorted(set(r["categories"]) - set(sus[0][1]["categories"]))
        lines += ["", f"Without the categories whose ground truth is suspect ({', '.join(left)}: their affordance "
                  "masks mark the wrong part, see below):", "",
                  "| detector | records | hit_rate | points_in_mask | yield |", "| --- | --- | --- | --- | --- |"]
        for det, d in sus:
            lines.append(f"| {det} | {d['records']} | {d['hit_rate']:.3f} | {d['points_in_mask']:.3f} | "
                         f"{d['yield']:.3f} |")
    t = r["throughput"]
    lines += ["", f"Plain decode: {t['decode_seconds_per_clip']:.3f} s/clip (baseline, same run)."]
    for det in r["detectors"]:
        lines.append(f"- `{det}` build / decode = {t[f'{det}_ratio']:.2f} "
                     f"(without the embedding: {t[f'{det}_ratio_without_embedding']:.2f})")
    lines += ["", "## Goals", ""]
    for k, g in r["goals"].items():
        if "goal" in g:
            lines.append(f"- {k}: {g['got']} (goal <= {g['goal']}) {'met' if g['met'] else 'NOT met'}")
        else:
            for m, v in g.items():
                lines.append(f"- {k} {m}: {v['got']} (goal >= {v['goal']}) {'met' if v['met'] else 'NOT met'}")
    lines += ["", "## Rejects", ""]
    for det, d in r["detectors"].items():
        rej = ", ".join(f"{k} x{v}" for k, v in d["rejects"].items()) or "none"
        lines.append(f"- {det}: {rej}")
    heads = [det for det in r["detectors"] if "@" not in det]
    lines += ["", "## Where it loses", "",
              "Every missed record of the headline rows: F_j against the ground-truth onset, F_c, how far the mean "
              "lies from the affordance mask of F_c (px, full frame) and whether it is on the object at all. "
              "All records are in the JSON (`records_detail`).", "",
              "| detector | clip | F_j | onset | F_c | px to mask | on object |", "| --- | --- | --- | --- | --- | --- | --- |"]
    for det in heads:
        for dt in r["detectors"][det].get("records_detail", []):
            if not dt["hit"]:
                lines.append(f"| {det} | {dt['clip']} | {dt['frame_contact']} | {dt['gt_onset']} | {dt['frame_clear']} "
                             f"| {dt['px_to_affordance']} | {'yes' if dt['on_object'] else 'no'} |")
    lines += ["", "## Notes", "",
              "- The generator's world is its own (abc_memory.synth.skin_optics, .materials, .look): skin tones "
              "from a two-layer melanin/haemoglobin reflectance model (ITA about +60 to -45) under a Planckian "
              "illuminant of 2700-6500 K, white balanced in part; object, table and sleeve colours from "
              "material palettes, never checked against the detectors' YCrCb box (a warm light puts greys, "
              "whites, pinks and beiges into it). A share of clips (30 %) is skin-like: a wooden / cork / "
              "cardboard table, a held part of wood, beige plastic or bread colour, a sleeve or a distractor "
              "near the clip's own skin tone; the other clips hold nothing skin-like by the generator's own "
              "model. Figures of this file are not comparable with those made on the generator before.",
              "- `builtin@previous`: the same clips built with the built-in detector's and the build's defaults "
              f"of the round before (`PREVIOUS_BUILTIN`: {json.dumps(PREVIOUS_BUILTIN)}), in the same run.",
              "- `builtin@candidate`: the same clips built with a change to the built-in detector that was "
              f"measured but not made a default (`CANDIDATE_BUILTIN`: {json.dumps(CANDIDATE_BUILTIN)}: the largest "
              "reach is the largest local maximum of the hand-mask change, so a hand entering far into the view "
              "at once no longer hides the reach), in the same run.",
              "- `<detector>@gate-off` rows: jsonl / hoa built without the skin step's occlusion gate "
              "(`PREVIOUS_SKIN`, `skin.occlusion_gate=false`: skin colour alone, the rule before this round), "
              "same run.",
              "- `<detector>@paper` rows: the same clips and detections built with the paper's rule for every "
              "build default that is not the paper's (`abc_memory.config.paper_config`: no amodal object box, no "
              "occlusion gate, frame-to-frame homographies at full resolution, the plain mean of the mapped "
              "points), same run.",
              "- `hit_rate` counts records; with a low yield it says little: the yield (records / ground-truth "
              "events) is beside it in every table.",
              "- Timing ratios were measured on a machine shared with other work (2 cores): hit rates are "
              "deterministic, the ratios are not.",
              "- Scoring is strict: a record counts as a hit only when its mean point lies inside the ground-truth "
              "affordance mask of F_c (no tolerance). Misses on thin parts (wine-glass stem, mug-handle root) are "
              "often 1-3 px off the mask.",
              "- `<detector>@previous` rows: same clips and detections, built with the defaults before this "
              "round (`PREVIOUS_DEFAULTS`, `--compare-previous`).",
              "- This round's defaults were chosen on tuning clips of seed 0 only (these 36 and 72 more of the "
              "same seed, clip indices 3-8): `part_coverage` 0.5 -> 0 (the paper's plain mean; 0.886 against "
              "0.838 with jsonl, 0.721 against 0.698 built-in), `sharpness_tolerance` 0 -> 0.3 and the built-in "
              "detector's `single_grasp_one_hand`. Seed 1 is the held-out check. `skin.fingertip_quantile` "
              "stays off: it raised the hit rate on neither seed.",
              "- Synthetic data changes of this round: the hand's thumb opposes the fingers (it used to point "
              "up along a held cylinder, over a cup's opening or a glass's bowl), and a bottle's label and a "
              "cup's band are part of the body in the ground truth (they are where people hold them).",
              "- Throughput: `ratio` = build time / plain decode time of the same clip, same run; both include "
              "opening the container; the build adds hashing, detections, features on the chain frames only, "
              "the crop PNG and the embedding.",
              "- Contact sheets (jsonl detections; red: the 5 points, green: their mean): "
              "`benchmarks/results/extraction_sheets/*.png` (copied from `--sheets` output in the work folder).",
              "- `builtin` figures measure the built-in detector as much as the extraction (with ground-truth "
              "boxes the same clips score the rows above): contact onset from the hand coming to rest "
              "(typically 1-4 frames early, see `detector.md`), object boxes from the object at rest. With "
              "ground-truth boxes, moving the onset by one frame costs 0.06-0.11 of hit rate on these clips."]
    lines += ["", "## By category (hit_rate / yield)", "", "| category | " + " | ".join(r["detectors"]) + " |",
              "| --- |" + " --- |" * len(r["detectors"])]
    for cat in r["categories"]:
        cells = []
        for d in r["detectors"].values():
            c = d["by_category"].get(cat, {"hit_rate": 0, "yield": 0})
            cells.append(f"{c['hit_rate']:.2f} / {c['yield']:.2f}")
        lines.append(f"| {cat} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    raise SystemExit(main())
