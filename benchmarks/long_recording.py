"""Long recordings: peak memory, build time against a plain decode, hit rate and yield, at real lengths.

Synthetic recordings (``abc_memory.synth.recording``) of 1, 10 and 30 minutes at
456x256 and one of 2 minutes at 1920x1080, with a grasp every 30 s and every 5 s
on average, are built as an EPIC user builds theirs: ``robo-abc build``'s code
path with precomputed detections (the EPIC HOA pickle; JSON Lines too) and the
EPIC-format action CSV for per-event labels (``--nouns all``). The built-in
detector runs on the shorter 30 s recordings (it decodes every frame; no goal).

Each build and each baseline runs in its own process, which reports its own
peak RSS (``VmHWM``): ``peak_rss_mb`` is the whole process (Python, NumPy,
OpenCV, PyArrow, DuckDB, the encoder), not only the frames.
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
``benchmarks/work/long_recording/seed<S>-g<generator key>/`` (git-ignored; composed again when the
generator changes). Run:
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
from support.common import WORK, commit, generator_key, machine, write_results  # noqa: E402

CATEGORIES = ["bottle", "bowl", "cup", "drawer", "door_handle", "fork", "knife", "scissors", "mug", "pan",
              "wine_glass", "spatula"]
GOALS = {"rss_ratio_30_over_1": 1.2, "rss_mb_max": 1024.0, "rss_mb_max_hd": 2048.0, "time_ratio_30min": 0.5}


# ------------------------------------------------------------------------------------------- workers
def peak_rss_mb() -> float:
    """This process's peak resident set since it started (``VmHWM``). Not ``wait4``'s ``ru_maxrss``: that
    keeps the high-water mark of the parent image the child was forked from, before its ``exec``."""
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith("VmHWM:"):
                return round(int(line.split()[1]) / 1024.0, 1)
    raise RuntimeError("no VmHWM in /proc/self/status")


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
        print(json.dumps({"seconds": time.perf_counter() - t, "frames": n, "peak_rss_mb": peak_rss_mb()}))
        return 0
    from abc_memory.build import build, open_annotations

    ann = open_annotations(a.annotations, nouns="all")
    t = time.perf_counter()
    s = build([a.video], a.store, annotations=ann, detector=a.detector, detections=a.detections, progress=False)
    print(json.dumps({"seconds": time.perf_counter() - t, **s.to_json(), "peak_rss_mb": peak_rss_mb()}))
    return 0


def measured(args: list[str]) -> dict:
    """Run ``--worker args`` in a fresh process; its JSON, with its own peak RSS (MB)."""
    env = {**os.environ, "PYTHONPATH": f"{ROOT}{os.pathsep}" + os.environ.get("PYTHONPATH", "")}
    p = subprocess.run([sys.executable, __file__, "--worker", *args], capture_output=True, text=True, env=env,
                       cwd=ROOT)
    if p.returncode != 0:
        raise RuntimeError(f"worker {args[:1]} failed ({p.returncode}): {p.stderr[-3000:]}")
    return json.loads(p.stdout.strip().splitlines()[-1])


def repeated(args: list[str], runs: int, store: Path | None = None) -> dict:
    """:func:`measured` ``runs`` times (a fresh ``store`` each time): the last run's JSON with the median
    seconds and peak RSS, and every run's figures beside them. Builds are deterministic, so every run
    writes the same records; only time and memory vary."""
    import shutil
    import statistics

    outs = []
    for _ in range(max(1, int(runs))):
        if store is not None and store.exists():
            shutil.rmtree(store)
        outs.append(measured(args))
    out = dict(outs[-1])
    out["runs"] = len(outs)
    out["seconds_runs"] = [round(o["seconds"], 3) for o in outs]
    out["peak_rss_mb_runs"] = [o["peak_rss_mb"] for o in outs]
    out["seconds"] = statistics.median(o["seconds"] for o in outs)
    out["peak_rss_mb"] = round(statistics.median(o["peak_rss_mb"] for o in outs), 1)
    return out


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


def cut_clip_baseline(rec: Path, video: Path, detector: str) -> dict:
    """Each grasp's clip cut out of the recording (its frames from the recording's own video as lossless PNG,
    its detections from the recording's own file at full precision, renumbered from 0) and built on its own:
    the same pixels and detections as the long build saw, so any difference is the pipeline's."""
    import shutil
    import tempfile

    import cv2

    from abc_memory.build import SourceSpec, build_clip
    from abc_memory.detections.track import open_track
    from abc_memory.encoders import get_encoder
    from abc_memory.sources import open_source
    from abc_memory.synth.recording import load_events, score_record

    enc = get_encoder("default")
    events = load_events(rec)
    meta = json.loads((rec / "recording.json").read_text())
    det_file = rec / meta["files"]["detections_jsonl" if detector == "jsonl" else "hoa"]
    track = open_track(detector, det_file, meta["width"], meta["height"]).index()
    hits = records = 0

    def line(d, frame: int) -> str:  # full float precision (FrameDetections.to_line rounds)
        return json.dumps({"frame": frame, "width": d.width, "height": d.height,
                           "hands": [{"box": list(h.box), "score": h.score, "side": h.side, "state": h.state,
                                      "offset": list(h.offset)} for h in d.hands],
                           "objects": [{"box": list(o.box), "score": o.score} for o in d.objects]})

    with tempfile.TemporaryDirectory(prefix="cut-", dir=rec) as tmp, open_source(video) as src:
        for ev in events:
            d = Path(tmp) / f"grasp{ev['grasp']:04d}"
            (d / "frames").mkdir(parents=True)
            lines = []
            for i, _, bgr in src.iter_frames(ev["offset"], ev["offset"] + ev["clip_frames"]):
                u = i - ev["offset"]
                cv2.imwrite(str(d / "frames" / f"frame_{u + 1:010d}.png"), bgr, [cv2.IMWRITE_PNG_COMPRESSION, 1])
                if i in track:
                    lines.append(line(track[i], u))
            (d / "detections.jsonl").write_text("\n".join(lines) + "\n")
            res = build_clip(SourceSpec(d / "frames"), ev["category"], detector="jsonl",
                             detections_path=d / "detections.jsonl", encoder=enc)
            broken = [r for r in res.rejects if r["stage"] in ("decode", "detections")]
            if broken:  # a baseline that cannot read its own input measures nothing
                raise RuntimeError(f"cut clip of grasp {ev['grasp']}: {broken[0]['reason']}: {broken[0]['detail']}")
            for r in res.records:  # back in recording frames, scored like the long build's records
                r = {**r, "frame_contact": r["frame_contact"] + ev["offset"], "frame_clear": r["frame_clear"]
                     + ev["offset"]}
                sc = score_record(r, events, rec)
                records += 1
                hits += bool(sc and sc["hit"])
            shutil.rmtree(d)
    return {"records": records, "gt_events": len(events), "hit_rate": round(hits / records, 4) if records else 0.0,
            "yield": round(records / len(events), 4) if events else 0.0}


def per_clip_baseline(rec: Path, detector: str, cache: dict) -> dict:
    """Each of the recording's clips built on its own from its own MP4 (rendered straight to video, not
    through the composer's JPEG frames), weighted by how often it is shown: what the extraction benchmark
    measures."""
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
    ap.add_argument("--repeats", type=int, default=3,
                    help="runs of each decode and each HOA / JSON Lines build (median reported, every run kept): "
                         "the peak RSS of one build varies by some 20 MB from run to run; the built-in detector's "
                         "builds (minutes each) run once")
    ap.add_argument("--quick", action="store_true", help="1 and 2 minutes only, no HD (a smoke run)")
    ap.add_argument("--name", default="long_recording")
    ap.add_argument("--render", action="store_true",
                    help="measure nothing: recompute the goals and the Markdown from the saved results JSON")
    args = ap.parse_args(argv)
    if args.render:
        path = ROOT / "benchmarks" / "results" / f"{args.name}.json"
        res = json.loads(path.read_text())
        res["goals"] = goals(res["rows"])
        res["rendered_at_commit"] = commit()  # the figures stay those of res["commit"]
        write_results(args.name, res, render_md(res))
        print((ROOT / "benchmarks" / "results" / f"{args.name}.md").read_text())
        return 0
    if args.quick:
        args.minutes, args.hd_minutes, args.builtin_minutes, args.name = [1, 2], 0.0, [1], args.name + "_quick"
    # keyed by the generator's source, as every clip cache here: recordings and their pool composed by an
    # older generator are never reused (a results file once mixed them)
    work = WORK / "long_recording" / f"seed{args.seed}-g{generator_key()}"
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
        dec = repeated(["decode", "--video", str(video)], args.repeats)
        for det in dets:
            store = rec / f"store-{det}"
            detections = {"hoa": rec / "hand-objects", "jsonl": rec / "detections", "builtin": None}[det]
            cmd = ["build", "--video", str(video), "--detector", det, "--annotations",
                   str(rec / "EPIC_100_train.csv"), "--store", str(store)]
            if detections is not None:
                cmd += ["--detections", str(detections)]
            b = repeated(cmd, 1 if det == "builtin" else args.repeats, store)
            q = score_store(store, rec)
            base = per_clip_baseline(rec, det, baselines.setdefault(("cache", det), {})) if size is None else None
            cut = cut_clip_baseline(rec, video, det) if det != "builtin" else None
            row = {"minutes": minutes, "grasp_every_s": every, "width": meta["width"], "height": meta["height"],
                   "frames": meta["frames"], "grasps": meta["grasps"], "detector": det,
                   "events": b["events"], "records": b["accepted"], "peak_rss_mb": b["peak_rss_mb"],
                   "seconds": round(b["seconds"], 2), "frames_decoded": b["frames_decoded"],
                   "runs": b["runs"], "peak_rss_mb_runs": b["peak_rss_mb_runs"], "seconds_runs": b["seconds_runs"],
                   "decode_all_seconds": round(dec["seconds"], 2), "decode_all_peak_rss_mb": dec["peak_rss_mb"],
                   "decode_all_seconds_runs": dec["seconds_runs"],
                   "time_ratio": round(b["seconds"] / dec["seconds"], 3),
                   "hit_rate": q["hit_rate"], "yield": q["yield"],
                   "cut_clip_hit_rate": cut["hit_rate"] if cut else None,
                   "cut_clip_yield": cut["yield"] if cut else None,
                   "own_mp4_hit_rate": base["hit_rate"] if base else None,
                   "own_mp4_yield": base["yield"] if base else None, "rejected": b["rejected"],
                   "rejected_by_reason": b["rejected_by_reason"]}
            rows.append(row)
            print(f"{minutes:g} min every {every:g} s {meta['width']}x{meta['height']} {det}: "
                  f"{row['seconds']} s (decode all {row['decode_all_seconds']} s, ratio {row['time_ratio']}), "
                  f"peak {row['peak_rss_mb']} MB, {row['records']}/{row['grasps']} records, hit {row['hit_rate']} "
                  f"(cut clips {row['cut_clip_hit_rate']}, own MP4s {row['own_mp4_hit_rate']})", flush=True)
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
                # the goal is set for one grasp every 30 s; the 5 s figures are asked for with no goal
                goal = GOALS["rss_ratio_30_over_1"] if every == 30 else None
                out[f"rss_{hi:g}min_over_{lo:g}min_every{every:g}s_{det}"] = {
                    "goal": goal, "got": ratio, "met": None if goal is None else ratio <= goal}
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
        if r["cut_clip_hit_rate"] is None:
            continue
        tag = f"{r['minutes']:g}min_every{r['grasp_every_s']:g}s_{r['width']}x{r['height']}_{r['detector']}"
        out[f"quality_{tag}"] = {"goal": "hit_rate and yield >= the same clips built one by one",
                                 "got": [r["hit_rate"], r["yield"]],
                                 "baseline": [r["cut_clip_hit_rate"], r["cut_clip_yield"]],
                                 "met": r["hit_rate"] >= r["cut_clip_hit_rate"] and r["yield"] >= r["cut_clip_yield"]}
    return out


def render_md(r: dict) -> str:
    lines = ["# Long recordings", "",
             f"Synthetic recordings of {len(r['categories'])} categories ({r['clips_per_category']} clips each, "
             f"reused), seed {r['seed']}, commit `{r['commit'][:12]}`, encoder `{r['encoder']}` (weight-free); "
             f"{r['machine']['cpus']} CPUs. Each build and each plain decode ran in its own process; peak RSS is "
             "that whole process. Per-event labels from the EPIC-format action CSV (`--nouns all`). Each decode "
             f"and each HOA / JSON Lines build ran {max(x.get('runs', 1) for x in r['rows'])} times: the median "
             "is given, the lowest and highest peak RSS beside it; the built-in detector's builds ran once.", "",
             "| minutes | grasp every | size | detector | frames | grasps | records | peak RSS MB (runs) | build s | "
             "decode-all s | ratio | frames decoded | hit rate | yield | cut clips: hit / yield | "
             "own MP4s: hit / yield |",
             "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |"]

    def pair(a, b) -> str:
        return "—" if a is None else f"{a:.3f} / {b:.3f}"

    def rss(x) -> str:
        runs = x.get("peak_rss_mb_runs") or [x["peak_rss_mb"]]
        return f"{x['peak_rss_mb']:.0f}" + (f" ({min(runs):.0f}-{max(runs):.0f})" if len(runs) > 1 else "")

    for x in r["rows"]:
        lines.append(f"| {x['minutes']:g} | {x['grasp_every_s']:g} s | {x['width']}x{x['height']} | {x['detector']} | "
                     f"{x['frames']} | {x['grasps']} | {x['records']} | {rss(x)} | {x['seconds']:.1f} | "
                     f"{x['decode_all_seconds']:.1f} | {x['time_ratio']:.3f} | {x['frames_decoded']} | "
                     f"{x['hit_rate']:.3f} | {x['yield']:.3f} | {pair(x['cut_clip_hit_rate'], x['cut_clip_yield'])} | "
                     f"{pair(x['own_mp4_hit_rate'], x['own_mp4_yield'])} |")
    lines += ["", "## Goals", ""]
    for k, g in r["goals"].items():
        if k.startswith("quality_"):
            continue
        if g["goal"] is None:
            lines.append(f"- {k}: {g['got']} (reported, no goal)")
            continue
        lines.append(f"- {k}: {g['got']} (goal {'<=' if isinstance(g['goal'], float) else ''} {g['goal']}) "
                     f"{'met' if g['met'] else 'NOT met'}")
    q = [g for k, g in r["goals"].items() if k.startswith("quality_")]
    lines.append(f"- quality (hit rate and yield no worse than the same clips built one by one): "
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
              "- Quality baselines, same run: *cut clips* = each grasp's clip cut out of the recording (its frames "
              "from the recording's own MP4 as lossless PNG, its detections from the recording's own file at full "
              "precision) and built alone, i.e. the same pixels and detections as the long build saw (the goal: "
              "any difference would be the pipeline's); *own MP4s* = each clip built from "
              "the MP4 the clip renderer wrote straight from its renders, what `benchmarks/extraction.py` measures. "
              "The recording's MP4 is an mp4v encode of the clips' JPEG frames (two lossy steps), so it scores "
              "below the own MP4s: that gap is the composer's, not the pipeline's.",
              "- The built-in detector's rows have no cut-clip baseline (its spans are not the clips).",
              "- Peak RSS grows little with length once warm: the first events and the first two commits of a "
              "build take one-time steps (OpenCV and allocator buffers, DuckDB and Arrow start-up), which a "
              "1-minute recording with one or two grasps does not all reach. The peak of one 30-minute build "
              "varies by about 20 MB between identical runs (278-297 MB in three runs at d336cc8), as much as "
              "the margin of the 1.2 ratio goal: hence the repeats and the median."]
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    raise SystemExit(main())
