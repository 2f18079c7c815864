"""Built-in detector quality on synthetic clips, against the per-frame-only variant in the same run.

For every clip (``abc_memory.synth.clips``; its ``detections.jsonl`` is ground truth):

* ``hand_iou``: mean IoU of the ground-truth hand box with the best-matching detected hand;
* ``side_acc`` / ``state_acc``: share of frames with the right hand side / in-contact flag;
* ``onset_err``: detected minus true first contact frame (None: no contact found);
* ``object_iou``: IoU of the matched object box with the true one where both say "contact";
* ``s_per_frame``: detection time per frame.

Baselines in the same run: ``before_hand_rest`` (``use_hand_rest=False``: the detector before the
hand-rest onset and reference-frame object, i.e. object-motion onset and moved-object hull) and
``baseline_per_frame`` (``use_motion=False``: texture saliency per frame only).
Seed 1 (the default) is held out: the detector's defaults were chosen on clips of seed 0, which
``--seed 0 --name detector_seed0`` measures beside it. Writes ``benchmarks/results/<name>.json``
and ``.md``. Run:
``python benchmarks/detector.py [--clips DIR] [--per-category 2] [--seed 1] [--name detector]``.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]

CATEGORIES = ["bottle", "bowl", "cup", "drawer", "door_handle", "fork", "knife", "scissors", "mug", "pan",
              "wine_glass", "spatula"]


def score_clip(gt: dict, det: dict) -> dict:
    from abc_memory.boxes import iou
    from abc_memory.detections import match_hands_to_objects

    hand_iou, side_ok, state_ok, obj_iou, n_hands = [], 0, 0, [], 0
    onset_gt = onset = None
    for f in sorted(gt):
        g, p = gt[f], det.get(f)
        gh = g.hands[0] if g.hands else None
        ph = None
        if p is not None and p.hands:
            ph = max(p.hands, key=lambda h: iou(h.box, gh.box)) if gh else p.hands[0]
        if gh:
            n_hands += 1
            hand_iou.append(iou(gh.box, ph.box) if ph else 0.0)
            side_ok += bool(ph and ph.side == gh.side)
        gs, ps = (gh.in_object_contact if gh else False), (ph.in_object_contact if ph else False)
        state_ok += gs == ps
        onset_gt = f if gs and onset_gt is None else onset_gt
        onset = f if ps and onset is None else onset
        if gs and ps:
            go = match_hands_to_objects(g)[0][1]
            po = next((o for h, o in match_hands_to_objects(p) if h is ph), None)
            obj_iou.append(iou(go.box, po.box) if go and po else 0.0)
    # before the contact: the object the hand will touch (the one matched at the true onset, followed
    # back through the ground-truth boxes by IoU) against the best detected box; F_c is sought there
    rest_iou = []
    if onset_gt is not None:
        target = next((o for _, o in match_hands_to_objects(gt[onset_gt]) if o is not None), None)
        for f in sorted((f for f in gt if f < onset_gt), reverse=True) if target is not None else ():
            if not gt[f].objects:
                continue
            target = max(gt[f].objects, key=lambda o, t=target: iou(o.box, t.box))
            p = det.get(f)
            rest_iou.append(max((iou(target.box, o.box) for o in p.objects), default=0.0) if p else 0.0)
    return {
        "object_iou_rest": float(np.mean(rest_iou)) if rest_iou else 0.0,
        "hand_iou": float(np.mean(hand_iou)) if hand_iou else 0.0,
        "side_acc": side_ok / max(n_hands, 1),
        "state_acc": state_ok / max(len(gt), 1),
        "onset_err": (onset - onset_gt) if onset is not None and onset_gt is not None else None,
        "object_iou": float(np.mean(obj_iou)) if obj_iou else 0.0,
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--clips", type=Path, default=None, help="existing clips root (else generated)")
    ap.add_argument("--per-category", type=int, default=2)
    ap.add_argument("--seed", type=int, default=1,
                    help="clips of this seed; 1 (default): held out, the headline; 0: the seed the defaults were "
                         "chosen on")
    ap.add_argument("--name", default="detector", help="results file name (OUT/NAME.json and .md)")
    ap.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results")
    args = ap.parse_args(argv)
    if args.seed < 0 or args.per_category < 1:
        ap.error(f"--seed must be >= 0 and --per-category >= 1, got {args.seed} and {args.per_category}")

    from abc_memory.detections.builtin import BuiltinDetector, BuiltinDetectorConfig
    from abc_memory.detections.loaders import load_jsonl
    from abc_memory.sources import open_source

    root = args.clips
    if root is None:
        from support.common import cached_clips

        # rendered once per generator version (a changed generator renders them again)
        root = cached_clips("detector", CATEGORIES, args.per_category, args.seed)
    clip_dirs = sorted(p.parent for p in root.rglob("gt.json"))
    variants = {
        "builtin": BuiltinDetectorConfig(),
        "before_hand_rest": BuiltinDetectorConfig(use_hand_rest=False),
        "baseline_per_frame": BuiltinDetectorConfig(use_motion=False),
    }
    rows = []
    for d in clip_dirs:
        gt = load_jsonl(d / "detections.jsonl")
        with open_source(d / "video.mp4") as src:
            frames = [f for _, _, f in src]
        for name, cfg in variants.items():
            t = time.perf_counter()
            det = BuiltinDetector(cfg).detect(frames)
            dt = time.perf_counter() - t
            row = {
                "clip": d.name,
                "category": json.loads((d / "gt.json").read_text())["category"],
                "variant": name,
            }
            row.update(score_clip(gt, det))
            row["s_per_frame"] = dt / len(frames)
            rows.append(row)
            print(row)
    summary = {}
    for name in variants:
        rs = [r for r in rows if r["variant"] == name]
        errs = [r["onset_err"] for r in rs]
        summary[name] = {
            "clips": len(rs),
            "hand_iou": round(float(np.mean([r["hand_iou"] for r in rs])), 4),
            "side_acc": round(float(np.mean([r["side_acc"] for r in rs])), 4),
            "state_acc": round(float(np.mean([r["state_acc"] for r in rs])), 4),
            "object_iou": round(float(np.mean([r["object_iou"] for r in rs])), 4),
            "object_iou_rest": round(float(np.mean([r["object_iou_rest"] for r in rs])), 4),
            "onset_within_8": round(sum(e is not None and abs(e) <= 8 for e in errs) / max(len(errs), 1), 4),
            "onset_within_2": round(sum(e is not None and abs(e) <= 2 for e in errs) / max(len(errs), 1), 4),
            "onset_median_err": float(np.median([e for e in errs if e is not None])) if any(
                e is not None for e in errs) else None,
            "onset_missing": sum(e is None for e in errs),
            "s_per_frame": round(float(np.median([r["s_per_frame"] for r in rs])), 4),
        }
    args.out.mkdir(parents=True, exist_ok=True)
    from support.common import commit, provenance

    role = "held out" if args.seed == 1 else ("tuning: the defaults were chosen on it" if args.seed == 0 else "other")
    if args.clips is not None:
        role = f"clips from {args.clips}"
    (args.out / f"{args.name}.json").write_text(
        json.dumps({**provenance(args.seed), "role": role, "summary": summary, "clips": rows}, indent=2))
    lines = [
        "# Built-in detector on synthetic clips",
        "",
        f"Seed {args.seed} ({role}); commit `{commit()}`.",
        "",
        f"{len(clip_dirs)} clips from `{root.name}`; ground truth = each clip's `detections.jsonl`.",
        "",
        "| variant | hand IoU | side acc | contact-state acc | onset within 8 frames | onset within 2 frames "
        "| median onset error | no onset | object IoU in contact | object IoU before contact | s/frame |",
        "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    for name, s in summary.items():
        lines.append(
            f"| {name} | {s['hand_iou']:.3f} | {s['side_acc']:.3f} | {s['state_acc']:.3f} | {s['onset_within_8']:.2f} "
            f"| {s['onset_within_2']:.2f} | {s['onset_median_err']} | {s['onset_missing']} | {s['object_iou']:.3f} "
            f"| {s['object_iou_rest']:.3f} | {s['s_per_frame']:.4f} |"
        )
    lines += [
        "",
        "| clip | variant | onset error | side acc | state acc | object IoU in contact | object IoU before contact |",
        "| --- | --- | --- | --- | --- | --- | --- |",
    ]
    lines += [
        f"| {r['clip']} | {r['variant']} | {r['onset_err']} | {r['side_acc']:.2f} | {r['state_acc']:.2f} "
        f"| {r['object_iou']:.2f} | {r['object_iou_rest']:.2f} |"
        for r in rows
    ]
    (args.out / f"{args.name}.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines[:8]))
    return 0


if __name__ == "__main__":
    sys.exit(main())
