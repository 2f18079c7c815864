"""Long recordings: peak memory, build time against a plain decode, hit rate and yield, at real lengths.

Synthetic recordings (``abc_memory.synth.recording``) of 1, 10 and 30 minutes at
456x256 and one of 2 minutes at 1920x1080, with a grasp every 30 s and every 5 s
on average, are built as an EPIC user builds theirs: ``robo-abc build``'s code
path with precomputed detections (the EPIC HOA pickle; JSON Lines too) and the
EPIC-format action CSV for per-event labels (``--nouns all``). The built-in
detector runs on the shorter 30 s recordings (it decodes every frame; no goal).

Each build and each baseline runs in its own process, whose peak RSS is read
from the kernel (``wait4``): ``peak_rss_mb`` is the whole process (Python,
NumPy, OpenCV, PyArrow, DuckDB, the encoder), not only the frames.
``decode_all_seconds`` is a plain sequential decode of the same file in the same
run (the baseline); ``seconds`` and it are both timed inside their process,
after imports. ``frames_decoded`` counts frames decoded to images for the
events' windows (plus, for the built-in detector, its full pass).

Quality: every record is scored against the ground truth of the grasp it came
from (its F_j lies in that grasp's clip): ``hit_rate`` = records whose mean point
lies in the affordance mask of F_c, ``yield`` = records / ground-truth grasps.
The baseline builds each clip of the pool on its own from its own MP4 (what
``benchmarks/extraction.py`` does), weighted by how often the recording shows it.

Writes ``benchmarks/results/long_recording.json`` and ``.md``; recordings go to
``benchmarks/work/long_recording/`` (git-ignored). Run:
``python benchmarks/long_recording.py [--seed 1] [--quick]``.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from collections import Counter
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(Path(__file__).resolve().parent / "support"))
from common import WORK, commit, machine, write_results  # noqa: E402

CATEGORIES = ["bottle", "bowl", "cup", "drawer", "door_handle", "fork", "knife", "scissors", "mug", "pan",
              "wine_glass", "spatula"]
GOALS = {"rss_ratio_30_over_1": 1.2, "rss_mb_max": 1024.0, "rss_mb_max_hd": 2048.0, "time_ratio_30min": 0.5}


# ------------------------------------------------------------------------------------------- workers
def worker(argv: list[str]) -> int:
    """Run one measured job in this process and print its JSON (called through ``--worker``)."""
    ap = argparse.ArgumentParser()
    ap.add_argument("job", choices=("build", "decode"))
    ap.add_argument("--video", required=True)
    ap.add_argument("--detector")
    ap.add_argument("--detections")
    ap.add_argument("--annotations")
    ap.add_argument("--store")
    a = ap.parse_args(argv)
    if a.job == "decode":
        from abc_memory.sources import open_source

        t = time.perf_counter()
        n = 0
        with open_source(a.video) as src:
            for _ in src:
                n += 1
        print(json.dumps({"seconds": time.perf_counter() - t, "frames": n}))
        return 0
    from abc_memory.build import build, open_annotations

    ann = open_annotations(a.annotations, nouns="all")
    t = time.perf_counter()
    s = build([a.video], a.store, annotations=ann, detector=a.detector, detections=a.detections, progress=False)
    print(json.dumps({"seconds": time.perf_counter() - t, **s.to_json()}))
    return 0


def measured(args: list[str]) -> dict:
    """Run ``--worker args`` in a child process; its JSON plus its peak RSS (MB) from the kernel."""
    env = {**os.environ, "PYTHONPATH": f"{ROOT}{os.pathsep}" + os.environ.get("PYTHONPATH", "")}
    p = subprocess.Popen([sys.executable, __file__, "--worker", *args], stdout=subprocess.PIPE,
                         stderr=subprocess.PIPE, env=env, cwd=ROOT)
    out = p.stdout.read()
    err = p.stderr.read()
    _, status, usage = os.wait4(p.pid, 0)
    p.returncode = os.waitstatus_to_exitcode(status)
    if p.returncode != 0:
        raise RuntimeError(f"worker {args[:1]} failed ({p.returncode}): {err.decode()[-3000:]}")
    res = json.loads(out.decode().strip().splitlines()[-1])
    res["peak_rss_mb"] = round(usage.ru_maxrss / 1024.0, 1)
    return res


# ------------------------------------------------------------------------------------------- scoring
def score_store(store_root: Path, rec: Path) -> dict:
    from abc_memory.store import MemoryStore
    from abc_memory.synth.recording import load_events, score_record

    events = load_events(rec)
    store = MemoryStore.open(store_root)
    ids = store.sql("SELECT id FROM memory").column("id").to_pylist()
    recs = store.get(ids, with_crop=False)
    cache: dict = {}
    hits = matched = 0
    for r in recs:
        sc = score_record(r, events, rec, cache)
        if sc is not None:
            matched += 1
            hits += bool(sc["hit"])
    return {"records": len(recs), "matched": matched, "gt_events": len(events),
            "hit_rate": round(hits / len(recs), 4) if recs else 0.0,
            "yield": round(len(recs) / len(events), 4) if events else 0.0}


def per_clip_baseline(rec: Path, detector: str, cache: dict) -> dict:
    """Each of the recording's clips built on its own from its own MP4, weighted by how often it is shown."""
    from abc_memory.build import SourceSpec, build_clip
    from abc_memory.encoders import get_encoder
    from abc_memory.synth.gt import load_clip_gt
    from abc_memory.synth.recording import load_events

    enc = get_encoder("default")
    events = load_events(rec)
    uses = Counter(e["clip"] for e in events)
    hits = records = 0
    for clip, n in uses.items():
        d = (rec / clip).resolve()
        key = (str(d), detector)
        if key not in cache:
            res = build_clip(SourceSpec(d / "video.mp4", d), d.parent.name, detector=detector, encoder=enc)
            gt = load_clip_gt(d)
            h = 0
            for r in res.records:
                import numpy as np

                mask = np.asarray(gt.affordance_mask(r["frame_clear"])).astype(bool)
                x = int(r["contact_mean"][0] + r["crop_box"][0])
                y = int(r["contact_mean"][1] + r["crop_box"][1])
                h += bool(0 <= y < mask.shape[0] and 0 <= x < mask.shape[1] and mask[y, x])
            cache[key] = (len(res.records), h)
        r_n, h_n = cache[key]
        records += n * r_n
        hits += n * h_n
    return {"records": records, "gt_events": len(events), "hit_rate": round(hits / records, 4) if records else 0.0,
            "yield": round(records / len(events), 4) if events else 0.0}


# ------------------------------------------------------------------------------------------- main
def make_recording(work: Path, minutes: float, every: float, size: tuple[int, int] | None, seed: int,
                   per_category: int) -> Path:
    from abc_memory.synth.recording import RecordingConfig, generate_recording

    w, h = size or (456, 256)
    out = work / f"rec-{minutes:g}min-every{every:g}s-{w}x{h}"
    if (out / "recording.json").exists():
        return out
    t = time.perf_counter()
    generate_recording(out, CATEGORIES, seed=seed, formats=("mp4",), pool_dir=work / "pool", pool_formats=("mp4",),
                       config=RecordingConfig(minutes=minutes, grasp_every_s=every, clips_per_category=per_category,
                                              width=size[0] if size else None, height=size[1] if size else None))
    print(f"  composed {out.name} in {time.perf_counter() - t:.0f} s", flush=True)
    return out


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if argv[:1] == ["--worker"]:
        return worker(argv[1:])
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seed", type=int, default=1, help="seed of the clips and timelines (default 1: nothing of "
                    "the method was tuned on it)")
    ap.add_argument("--minutes", type=float, nargs="+", default=[1, 10, 30])
    ap.add_argument("--every", type=float, nargs="+", default=[30, 5], help="mean seconds between grasps")
    ap.add_argument("--hd-minutes", type=float, default=2.0, help="length of the 1920x1080 recording (0: none)")
    ap.add_argument("--builtin-minutes", type=float, nargs="*", default=[1, 10],
                    help="recordings (grasp every 30 s) also built with the built-in detector")
    ap.add_argument("--per-category", type=int, default=2)
    ap.add_argument("--quick", action="store_true", help="1 and 2 minutes only, no HD (a smoke run)")
    ap.add_argument("--name", default="long_recording")
    args = ap.parse_args(argv)
    if args.quick:
        args.minutes, args.hd_minutes, args.builtin_minutes, args.name = [1, 2], 0.0, [1], args.name + "_quick"
    work = WORK / "long_recording" / f"seed{args.seed}"
    work.mkdir(parents=True, exist_ok=True)
    jobs = []  # (minutes, every, size, detectors)
    for every in args.every:
        for m in args.minutes:
            dets = ["hoa"] + (["jsonl"] if every == args.every[0] else [])
            dets += ["builtin"] if every == args.every[0] and m in args.builtin_minutes else []
            jobs.append((m, every, None, dets))
    if args.hd_minutes:
        for every in args.every:
            jobs.append((args.hd_minutes, every, (1920, 1080), ["hoa"]))
    rows, baselines = [], {}
    t_all = time.perf_counter()
    for minutes, every, size, dets in jobs:
        rec = make_recording(work, minutes, every, size, args.seed, args.per_category)
        meta = json.loads((rec / "recording.json").read_text())
        video = rec / meta["files"]["mp4"]
        dec = measured(["decode", "--video", str(video)])
        for det in dets:
            store = rec / f"store-{det}"
            if store.exists():
                import shutil

                shutil.rmtree(store)
            detections = {"hoa": rec / "hand-objects", "jsonl": rec / "detections", "builtin": None}[det]
            cmd = ["build", "--video", str(video), "--detector", det, "--annotations",
                   str(rec / "EPIC_100_train.csv"), "--store", str(store)]
            if detections is not None:
                cmd += ["--detections", str(detections)]
            b = measured(cmd)
            q = score_store(store, rec)
            base = per_clip_baseline(rec, det, baselines.setdefault(("cache", det), {}))
            row = {"minutes": minutes, "grasp_every_s": every, "width": meta["width"], "height": meta["height"],
                   "frames": meta["frames"], "grasps": meta["grasps"], "detector": det,
                   "events": b["events"], "records": b["accepted"], "peak_rss_mb": b["peak_rss_mb"],
                   "seconds": round(b["seconds"], 2), "frames_decoded": b["frames_decoded"],
                   "decode_all_seconds": round(dec["seconds"], 2), "decode_all_peak_rss_mb": dec["peak_rss_mb"],
                   "time_ratio": round(b["seconds"] / dec["seconds"], 3),
                   "hit_rate": q["hit_rate"], "yield": q["yield"], "per_clip_hit_rate": base["hit_rate"],
                   "per_clip_yield": base["yield"], "rejected": b["rejected"],
                   "rejected_by_reason": b["rejected_by_reason"]}
            rows.append(row)
            print(f"{minutes:g} min every {every:g} s {meta['width']}x{meta['height']} {det}: "
                  f"{row['seconds']} s (decode all {row['decode_all_seconds']} s, ratio {row['time_ratio']}), "
                  f"peak {row['peak_rss_mb']} MB, {row['records']}/{row['grasps']} records, hit {row['hit_rate']} "
                  f"(per clip {row['per_clip_hit_rate']})", flush=True)
    res = {"benchmark": "long_recording", "commit": commit(), "seed": args.seed, "machine": machine(),
           "categories": CATEGORIES, "clips_per_category": args.per_category, "encoder": "default",
           "rows": rows, "seconds_total": round(time.perf_counter() - t_all, 1)}
    res["goals"] = goals(rows)
    write_results(args.name, res, render_md(res))
    print((ROOT / "benchmarks" / "results" / f"{args.name}.md").read_text())
    return 0


def goals(rows: list[dict]) -> dict:
    def pick(minutes, every, det="hoa", w=456):
        return next((r for r in rows if r["minutes"] == minutes and r["grasp_every_s"] == every
                     and r["detector"] == det and r["width"] == w), None)

    out = {}
    sd = [r for r in rows if r["width"] == 456]
    lo = min((r["minutes"] for r in sd), default=None)
    hi = max((r["minutes"] for r in sd), default=None)
    for every in sorted({r["grasp_every_s"] for r in rows}, reverse=True):
        for det in ("hoa", "jsonl", "builtin"):
            a, b = pick(lo, every, det), pick(hi, every, det)
            if a and b and a is not b:
                ratio = round(b["peak_rss_mb"] / a["peak_rss_mb"], 3)
                out[f"rss_{hi:g}min_over_{lo:g}min_every{every:g}s_{det}"] = {
                    "goal": GOALS["rss_ratio_30_over_1"], "got": ratio, "met": ratio <= GOALS["rss_ratio_30_over_1"]}
    worst = max((r["peak_rss_mb"] for r in sd), default=0)
    out["peak_rss_mb_456x256"] = {"goal": GOALS["rss_mb_max"], "got": worst, "met": worst <= GOALS["rss_mb_max"]}
    hd = [r for r in rows if r["width"] == 1920]
    if hd:
        w = max(r["peak_rss_mb"] for r in hd)
        out["peak_rss_mb_1920x1080"] = {"goal": GOALS["rss_mb_max_hd"], "got": w, "met": w <= GOALS["rss_mb_max_hd"]}
    for det in ("hoa", "jsonl"):
        r = pick(hi, 30.0, det)
        if r:
            out[f"time_ratio_{hi:g}min_every30s_{det}"] = {"goal": GOALS["time_ratio_30min"], "got": r["time_ratio"],
                                                           "met": r["time_ratio"] <= GOALS["time_ratio_30min"]}
    for r in rows:
        tag = f"{r['minutes']:g}min_every{r['grasp_every_s']:g}s_{r['width']}x{r['height']}_{r['detector']}"
        out[f"quality_{tag}"] = {"goal": "hit_rate and yield >= per-clip builds of the same clips",
                                 "got": [r["hit_rate"], r["yield"]],
                                 "baseline": [r["per_clip_hit_rate"], r["per_clip_yield"]],
                                 "met": r["hit_rate"] >= r["per_clip_hit_rate"] and r["yield"] >= r["per_clip_yield"]}
    return out


def render_md(r: dict) -> str:
    lines = ["# Long recordings", "",
             f"Synthetic recordings of {len(r['categories'])} categories ({r['clips_per_category']} clips each, "
             f"reused), seed {r['seed']}, commit `{r['commit'][:12]}`, encoder `{r['encoder']}` (weight-free); "
             f"{r['machine']['cpus']} CPUs. Each build and each plain decode ran in its own process; peak RSS is "
             "that whole process. Per-event labels from the EPIC-format action CSV (`--nouns all`).", "",
             "| minutes | grasp every | size | detector | frames | grasps | records | peak RSS MB | build s | "
             "decode-all s | ratio | frames decoded | hit rate (per clip) | yield (per clip) |",
             "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
    for x in r["rows"]:
        lines.append(f"| {x['minutes']:g} | {x['grasp_every_s']:g} s | {x['width']}x{x['height']} | {x['detector']} | "
                     f"{x['frames']} | {x['grasps']} | {x['records']} | {x['peak_rss_mb']:.0f} | {x['seconds']:.1f} | "
                     f"{x['decode_all_seconds']:.1f} | {x['time_ratio']:.3f} | {x['frames_decoded']} | "
                     f"{x['hit_rate']:.3f} ({x['per_clip_hit_rate']:.3f}) | {x['yield']:.3f} "
                     f"({x['per_clip_yield']:.3f}) |")
    lines += ["", "## Goals", ""]
    for k, g in r["goals"].items():
        if k.startswith("quality_"):
            continue
        lines.append(f"- {k}: {g['got']} (goal {'<=' if isinstance(g['goal'], float) else ''} {g['goal']}) "
                     f"{'met' if g['met'] else 'NOT met'}")
    q = [g for k, g in r["goals"].items() if k.startswith("quality_")]
    lines.append(f"- quality (hit rate and yield no worse than the per-clip builds): "
                 f"{sum(g['met'] for g in q)} of {len(q)} rows met")
    for k, g in r["goals"].items():
        if k.startswith("quality_") and not g["met"]:
            lines.append(f"  - {k[8:]}: {g['got']} against {g['baseline']}")
    lines += ["", "## Notes", "",
              "- `ratio` = build seconds / plain sequential decode seconds of the same MP4, same run. The build "
              "includes hashing the file, reading and indexing the detections, per-event labels, decoding the "
              "events' windows (seeks checked, short gaps grabbed), extraction, embedding and committing to the "
              "store in batches.",
              "- With a grasp every 5 s the windows cover about a third of the video and extraction dominates: no "
              "goal, reported as asked.",
              "- The built-in detector decodes every frame once at its work resolution (its `frames_decoded` "
              "includes that pass), then the events' windows again at full size.",
              "- Per-clip baselines build each clip from its own MP4; the recording is a fresh mp4v encode of the "
              "same frames (idle stretches between), so single records can differ by codec noise."]
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    raise SystemExit(main())
