"""Closed-loop grasp benchmark: memory from synthetic clips of the seen categories, then
query -> grasp -> simulated Franka on synthetic robot-view scenes of every category.

Rows on the same scenes, so each loss is visible:
- ``query`` (the headline): Robo-ABC's contact point from a memory built with the
  built-in detector, object points from the query box only (no renderer mask);
- ``query_oracle_detections``: the same, memory built from the renderer's exact
  detections (HOA pickles) - ORACLE;
- ``query_object_mask``: the headline memory, object points from the renderer's
  object mask - ORACLE;
- ``ground_truth``: the affordance mask's centroid (snapped onto the mask), box only,
  the baseline; ``ground_truth_object_mask`` the same with the renderer's mask.

The headline seed is the held-out seed 1 (``make bench``); the grasp defaults were
tuned on seed 0.

Writes ``benchmarks/results/grasp.json`` and ``grasp.md``: lift_success and affordance_hit
(overall, seen, unseen, per category) for both sources, and latency p50/p95 of the whole
grasp query (affordance query + grasp planning) and of each stage.

    python benchmarks/grasp.py            # 5 scenes per category
    python benchmarks/grasp.py --quick    # 2 scenes per category, fewer clips
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _rate(rows, key):
    return round(sum(bool(r[key]) for r in rows) / len(rows), 4) if rows else None


def summarise(rows: list[dict], seen_cats: set[str]) -> dict:
    cats = sorted({r["category"] for r in rows})
    out = {}
    for key in ("lift_success", "affordance_hit"):
        out[key] = {
            "overall": _rate(rows, key),
            "seen": _rate([r for r in rows if r["category"] in seen_cats], key),
            "unseen": _rate([r for r in rows if r["category"] not in seen_cats], key),
            "per_category": {c: _rate([r for r in rows if r["category"] == c], key) for c in cats},
        }
    out["no_grasp"] = sum(r["grasp"] is None or r["grasp"].get("grasp") is None for r in rows)
    out["scenes"] = len(rows)
    return out


def latency(rows: list[dict]) -> dict:
    import numpy as np

    stages = sorted({k for r in rows for k in r["timings_s"]})
    out = {}
    for s in stages:
        v = np.array([r["timings_s"][s] for r in rows if s in r["timings_s"]])
        out[s] = {"p50": round(float(np.percentile(v, 50)), 4), "p95": round(float(np.percentile(v, 95)), 4),
                  "n": len(v)}
    return out


def memory_key() -> str:
    """A short hash of the build defaults and the built-in detector's defaults (the memory's recipe)."""
    import dataclasses
    import hashlib

    from abc_memory.contact.config import BuildConfig, config_hash
    from abc_memory.detections.builtin_config import BuiltinDetectorConfig

    recipe = [config_hash(BuildConfig()), dataclasses.asdict(BuiltinDetectorConfig())]
    return hashlib.sha256(json.dumps(recipe, sort_keys=True, default=str).encode()).hexdigest()[:10]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="2 scenes per category and fewer memory clips")
    ap.add_argument("--per-category", type=int, default=None, help="scenes per category (default 5, quick 2)")
    ap.add_argument("--clips-per-category", type=int, default=None, help="memory clips per seen category (6, quick 3)")
    ap.add_argument("--categories", default=None, help="comma-separated subset of categories")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--work", default=str(ROOT / "benchmarks" / "work" / "grasp"))
    ap.add_argument("--out", default=str(ROOT / "benchmarks" / "results"))
    ap.add_argument("--name", default="grasp")
    ap.add_argument("--videos", type=int, default=0, help="record a video of the first scene of N categories")
    ap.add_argument("--workers", type=int, default=2, help="worker processes (scenes run in parallel)")
    ap.add_argument("--markdown-only", type=Path, default=None, metavar="JSON",
                    help="only write the Markdown of an existing results JSON again (a change of presentation; "
                         "the figures and their commit stay those of the JSON)")
    args = ap.parse_args(argv)
    if args.markdown_only is not None:
        if not args.markdown_only.is_file():
            ap.error(f"--markdown-only: no results file at {args.markdown_only}")
        md = args.markdown_only.with_suffix(".md")
        md.write_text(markdown(json.loads(args.markdown_only.read_text())))
        print(f"wrote {md}")
        return 0

    from rich.console import Console

    from abc_memory.build import build
    from abc_memory.store import MemoryStore
    from abc_memory.synth.clips import generate_clips
    from abc_memory.synth.objects import ALL_CATEGORIES, SEEN_CATEGORIES
    from abc_memory.synth.scenes import render_scene, scene_seed

    con = Console()
    per = args.per_category or (2 if args.quick else 5)
    clips_per = args.clips_per_category or (3 if args.quick else 6)
    cats = args.categories.split(",") if args.categories else list(ALL_CATEGORIES)
    # one folder per seed and memory size: a run never reuses another seed's clips, memory or scenes
    work = Path(args.work) / f"{'quick' if args.quick else 'full'}_seed{args.seed}_clips{clips_per}"
    work.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()

    # the memory is built once per build config and built-in detector config: a changed default builds anew
    # rather than reusing a memory of the defaults before
    key = memory_key()
    store_dir, oracle_dir = work / f"store-{key}", work / f"store_oracle-{key}"
    if not (work / "clips" / "index.json").exists():
        generate_clips(work / "clips", list(SEEN_CATEGORIES), clips_per, args.seed, formats=("mp4",))
    for d, det in ((store_dir, "builtin"), (oracle_dir, "hoa")):
        if not (d / "meta" / "info.json").exists():
            con.print(f"[bold]memory[/] ({det}): {clips_per} clips x {len(SEEN_CATEGORIES)} seen categories")
            build([work / "clips"], d, labels="auto", detector=det, progress=False)
    store = MemoryStore.open(store_dir, readonly=True)
    con.print(f"store: {store.count()} memories in {len(store.categories())} categories")
    scenes_dir = work / "scenes"
    con.print(f"[bold]scenes[/]: {per} x {len(cats)} categories")
    scenes, scene_failures = [], []
    for cat in cats:
        # a scene whose part is out of view is re-drawn with the next index (recorded)
        i = n = 0
        while n < per and i < per + 5:
            sid = f"{cat}_s{i:03d}"
            d = scenes_dir / cat / sid
            i += 1
            if not (d / "scene.json").exists():
                try:
                    render_scene(cat, scene_seed(args.seed + 1, cat, i - 1), d, sid)
                except RuntimeError as exc:
                    scene_failures.append({"scene": sid, "reason": str(exc)})
                    continue
            scenes.append(d)
            n += 1
    t_setup = time.perf_counter() - t0

    seen_cats = set(store.categories())
    rows = {v: [] for v in VARIANTS}
    vids = work / "videos"
    vids.mkdir(exist_ok=True)
    # videos for the first scene of the first ``--videos`` categories, final frames for all
    firsts = [sd for sd in scenes if sd.name.endswith("_s000")][: args.videos]
    jobs = [(str(store_dir), str(oracle_dir), str(sd), str(vids), sd in firsts) for sd in scenes]
    out_dir = Path(args.out)
    out_dir.mkdir(parents=True, exist_ok=True)
    backend_id = "default"
    import multiprocessing as mp

    ctx = mp.get_context("spawn")
    worker_modules: set[str] = set()
    with ctx.Pool(max(args.workers, 1)) as pool:
        for i, (pair, bid, mods) in enumerate(pool.imap(_run_scene, jobs)):
            backend_id = bid
            worker_modules.update(mods)
            for v in VARIANTS:
                rows[v].append(pair[v])
            q, g = pair["query"], pair["ground_truth"]
            con.print(f"[{i + 1}/{len(scenes)}] {Path(jobs[i][2]).name}: query lift={q['lift_success']} "
                      f"hit={q['affordance_hit']} | gt lift={g['lift_success']} hit={g['affordance_hit']}  "
                      f"{q.get('reason') or ''}")
            if (i + 1) % 5 == 0 or i + 1 == len(scenes):
                res = _result(args, per, clips_per, store, seen_cats, rows, backend_id, scene_failures, t0, t_setup)
                res["partial"] = i + 1 < len(scenes)
                (out_dir / f"{args.name}.json").write_text(json.dumps(res, indent=2))
    import importlib

    for mod in sorted(worker_modules):  # already importable; see _run_scene
        importlib.import_module(mod)
    res = _result(args, per, clips_per, store, seen_cats, rows, backend_id, scene_failures, t0, t_setup)
    (out_dir / f"{args.name}.json").write_text(json.dumps(res, indent=2))
    (out_dir / f"{args.name}.md").write_text(markdown(res))
    con.print(markdown(res))
    return 0


# variant -> (memory: "builtin" | "oracle", object points from the renderer's mask, point source)
VARIANTS = {
    "query": ("builtin", False, "query"),
    "query_oracle_detections": ("oracle", False, "query"),
    "query_object_mask": ("builtin", True, "query"),
    "query_paper_choice": ("builtin", False, "query"),  # the paper's rules: query selection and grasp choice
    "ground_truth": ("builtin", False, "ground_truth"),
    "ground_truth_object_mask": ("builtin", True, "ground_truth"),
}
_PIPES: dict = {}


def _run_scene(job):
    """One scene, every variant (in a worker process; one pipeline per memory and mask setting)."""
    from abc_memory.config import paper_config
    from abc_memory.store import MemoryStore
    from runtime.grasp.pipeline import PipelineConfig, ScenePipeline
    from runtime.query import AffordanceQuery, QueryConfig

    store_dir, oracle_dir, sd, vids, with_video = job
    sd = Path(sd)
    out = {}
    for name, (memory, use_mask, src) in VARIANTS.items():
        paper = name == "query_paper_choice"
        key = (memory, use_mask, paper)
        if key not in _PIPES:
            root = store_dir if memory == "builtin" else oracle_dir
            cfg = PipelineConfig(use_object_mask=use_mask)
            store = MemoryStore.open(root, readonly=True)
            if paper:  # the memory of the highest similarity; argmin ||t(g) - p*|| over the feasible: no part,
                # no score weight (every default that is not the paper's set to the paper's, paper_config)
                _PIPES[key] = ScenePipeline(AffordanceQuery(store, config=paper_config(QueryConfig())), paper_config(cfg))
            else:
                _PIPES[key] = ScenePipeline(store, cfg)
        pipe = _PIPES[key]
        video = Path(vids) / f"{sd.name}_{name}.mp4" if with_video and name in ("query", "ground_truth") else None
        frame = Path(vids) / f"{sd.name}_{name}.png" if name in ("query", "ground_truth") else None
        try:
            d = pipe.run(sd, video_path=video, frame_path=frame, point_source=src).to_json()
        except Exception as exc:  # a benchmark records failures instead of stopping
            d = {"scene": str(sd), "category": sd.parent.name, "lift_success": False, "affordance_hit": False,
                 "grasp": None, "timings_s": {}, "reason": f"{type(exc).__name__}: {exc}", "seen": None}
        d.pop("answer", None)
        out[name] = d
    import sys

    # the project modules this worker ran: the parent imports them, so that tools/bench_run.py, which sees
    # only the parent's modules, records the query and grasp code as code these results depend on
    mods = sorted(n for n in sys.modules if n.split(".")[0] in ("abc_memory", "runtime"))
    return out, str(getattr(_PIPES[("builtin", False, False)].query.backend, "id", "default")), mods


def _commit() -> str:
    from support.common import commit

    return commit()


def _result(args, per, clips_per, store, seen_cats, rows, backend_id, scene_failures, t0, t_setup) -> dict:
    from abc_memory.store import MemoryStore

    key = memory_key()

    res = {
        "benchmark": "grasp",
        "commit": _commit(),
        "quick": bool(args.quick),
        "seed": int(args.seed),
        "scenes_per_category": per,
        "memory": {"key": key, "clips_per_category": clips_per, "records": store.count(), "categories": store.categories(),
                   "encoder_id": store.info.encoder_id, "detector": "builtin",
                   "oracle_records": MemoryStore.open(Path(args.work) / f"{'quick' if args.quick else 'full'}"
                                                      f"_seed{args.seed}_clips{clips_per}" / f"store_oracle-{key}",
                                                      readonly=True).count()},
        "object_points": "query box minus the table (no renderer mask) unless the row says object_mask",
        "backends": {"encoder": store.info.encoder_id, "correspondence": backend_id,
                     "grasp_candidates": "built-in antipodal sampler", "simulator": "pybullet DIRECT, Franka Panda"},
        "seen_categories": sorted(seen_cats),
        "query": summarise(rows["query"], seen_cats),
        "ground_truth_baseline": summarise(rows["ground_truth"], seen_cats),
        "oracle_rows": {v: summarise(rows[v], seen_cats) for v in VARIANTS if v not in ("query", "ground_truth")},
        "latency_s": latency(rows["query"]),
        "latency_ground_truth_s": latency(rows["ground_truth"]),
        "goals": {"lift_success_overall": 0.85, "affordance_hit_seen": 0.70, "affordance_hit_unseen": 0.50,
                  "grasp_query_p50_s": 2.0},
        "scene_generation_failures": scene_failures,
        "setup_s": round(t_setup, 1),
        "total_s": round(time.perf_counter() - t0, 1),
        "machine": {"python": platform.python_version(), "platform": platform.platform()},
        "scenes": rows,
    }
    # the headline numbers at the top level, as the issue names them
    res["lift_success"] = res["query"]["lift_success"]
    res["affordance_hit"] = res["query"]["affordance_hit"]
    return res


_ORACLE_LABELS = {
    "query_oracle_detections": "query, ORACLE memory (renderer-exact detections)",
    "query_object_mask": "query, ORACLE object mask (renderer)",
    "query_paper_choice": "query, the paper's rules (memory of the highest similarity; nearest feasible grasp to p*, no part, no score)",
    "ground_truth_object_mask": "ground truth point, ORACLE object mask",
}


def _lift_intervals(r: dict) -> str:
    """95 % Wilson intervals of the query's lift success (over scenes: every category has the same number)."""
    from support.common import ci_text

    q = r["query"]
    cats = list(q["lift_success"]["per_category"])
    n_seen = r["scenes_per_category"] * sum(c in r["seen_categories"] for c in cats)
    n = {"overall": q["scenes"], "seen": n_seen, "unseen": q["scenes"] - n_seen}
    parts = [f"{g} {ci_text(q['lift_success'][g], n[g])} (n = {n[g]})" for g in ("overall", "seen", "unseen")]
    return ("95% intervals (Wilson, over scenes) of the query's lift success: " + ", ".join(parts) + ". A gap "
            "of a few scenes between rows of the same run is within the noise of the scene sample.")


def markdown(r: dict) -> str:
    q, b, lat = r["query"], r["ground_truth_baseline"], r["latency_s"]

    def f(v):
        return "-" if v is None else f"{v:.2f}"

    lines = [
        f"# Grasp benchmark{' (quick)' if r['quick'] else ''}",
        "",
        f"Seed {r.get('seed', 0)} ({'held out' if r.get('seed') == 1 else 'tuning'}); commit `{r.get('commit')}`.",
        "",
        f"{r['query']['scenes']} synthetic scenes ({r['scenes_per_category']} per category, seed "
        f"{r.get('seed', 0)}); memory of "
        f"{r['memory']['records']} records from {r['memory']['clips_per_category']} clips per seen category; "
        f"encoder `{r['backends']['encoder']}`, correspondence `{r['backends']['correspondence']}` "
        "(weight-free defaults); PyBullet Franka Panda.",
        "",
        "| metric | query (Robo-ABC) | ground-truth point | goal |",
        "| --- | --- | --- | --- |",
        f"| lift success, overall | {f(q['lift_success']['overall'])} | {f(b['lift_success']['overall'])} | >= 0.85 |",
        f"| lift success, seen | {f(q['lift_success']['seen'])} | {f(b['lift_success']['seen'])} | |",
        f"| lift success, unseen | {f(q['lift_success']['unseen'])} | {f(b['lift_success']['unseen'])} | |",
        f"| affordance hit, overall | {f(q['affordance_hit']['overall'])} | {f(b['affordance_hit']['overall'])} | |",
        f"| affordance hit, seen | {f(q['affordance_hit']['seen'])} | {f(b['affordance_hit']['seen'])} | >= 0.70 |",
        f"| affordance hit, unseen | {f(q['affordance_hit']['unseen'])} | {f(b['affordance_hit']['unseen'])} | >= 0.50 |",
        f"| no feasible grasp (scenes) | {q['no_grasp']} | {b['no_grasp']} | |",
        "",
        _lift_intervals(r),
        "",
        "Query: memory built with the built-in detector, object points from the query box only. Beside it, "
        "labelled, the rows with ORACLE inputs (same scenes, same run):",
        "",
        "| row | lift overall | lift seen | lift unseen | hit seen | hit unseen | no grasp |",
        "| --- | --- | --- | --- | --- | --- | --- |",
        *[f"| {name} | {f(v['lift_success']['overall'])} | {f(v['lift_success']['seen'])} | "
          f"{f(v['lift_success']['unseen'])} | {f(v['affordance_hit']['seen'])} | {f(v['affordance_hit']['unseen'])} | "
          f"{v['no_grasp']} |"
          for name, v in (("query (headline)", q), *((_ORACLE_LABELS.get(k, k), v)
                                                     for k, v in r.get("oracle_rows", {}).items()),
                          ("ground truth point, box only", b))],
        "",
        "Per category (lift / hit; query vs ground truth):",
        "",
        "| category | seen | query lift | query hit | gt lift | gt hit |",
        "| --- | --- | --- | --- | --- | --- |",
    ]
    for c in q["lift_success"]["per_category"]:
        lines.append(
            f"| {c} | {'yes' if c in r['seen_categories'] else 'no'} | {f(q['lift_success']['per_category'][c])} | "
            f"{f(q['affordance_hit']['per_category'][c])} | {f(b['lift_success']['per_category'].get(c))} | "
            f"{f(b['affordance_hit']['per_category'].get(c))} |"
        )
    lines += ["", "Latency of the grasp query (s; `grasp_query_total` = affordance query + grasp planning):", "",
              "| stage | p50 | p95 |", "| --- | --- | --- |"]
    for s, v in lat.items():
        lines.append(f"| {s} | {v['p50']:.3f} | {v['p95']:.3f} |")
    lines += ["", f"Total run {r['total_s']:.0f} s (setup {r['setup_s']:.0f} s). Drawers and doors are scored by a "
              "real close-and-pull (the handle must move >= 3 cm while both fingers hold it; they face the "
              "robot and are seen by a camera beside its base), reported as lift success."]
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    sys.exit(main())
