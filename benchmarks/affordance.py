"""Affordance benchmark: SR / NSS / DTM of the weight-free defaults on synthetic data, with floors.

Memory: synthetic egocentric clips of the seen categories (``--clips`` per category,
6 by default, rendered once per seed and generator and reused; default encoder), built twice from the same clips: with the built-in detector (the
headline: no renderer input reaches the memory) and with the renderer's exact
detections (``jsonl``; the row labelled ORACLE). Evaluation: synthetic AGD20K-layout
scenes of the seen and unseen categories (``--scenes`` per category), default
correspondence. Beside every figure, in the same run: the object-box centre and a
seeded random point in the box, the paper's selection among the k memories (the highest
correspondence similarity; the default is the consensus of the k mapped points) and the
correspondence backend's other variant vote. The headline seed is the held-out seed 1 (``make
bench``); the defaults were tuned on seeds 0, 3 and 4. Writes ``benchmarks/results/affordance.json`` and ``.md``, and the
full evaluation report (tables, plots, per-image metrics) in
``benchmarks/results/affordance/``.

    PYTHONPATH=. .venv/bin/python benchmarks/affordance.py            # the full run
    PYTHONPATH=. .venv/bin/python benchmarks/affordance.py --quick    # a smoke run (2 clips, 2 scenes)
"""

from __future__ import annotations

import argparse
import json
import platform
import shutil
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent

GOALS = {"sr_seen": 0.75, "sr_unseen": 0.50, "floor_ratio": 1.5, "query_p50_s": 2.0}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    # 6 clips per category: with 2, one bad record left a category with one memory or none, and a seen
    # query's top-5 had at most 2 candidates. On the tuning seed 0 (the paper's selection): 2 clips SR
    # 0.578 / 0.314, 3 clips 0.689 / 0.314, 6 clips 0.689 / 0.400 (seen / unseen).
    ap.add_argument("--clips", type=int, default=6, help="memory clips per seen category (default 6; >= 2)")
    ap.add_argument("--scenes", type=int, default=5, help="evaluation scenes per category (>= 5)")
    ap.add_argument("--seed", type=int, default=0,
                    help="1 is the held-out seed the README headlines; 0, 3 and 4 are the tuning seeds")
    ap.add_argument("--detector", default="builtin", choices=["builtin", "jsonl", "hoa"],
                    help="detector of the headline memory (default builtin; jsonl = the renderer's exact detections)")
    ap.add_argument("--name", default=None, help="results name (default affordance, or affordance_seed<N>)")
    ap.add_argument("--work", default=str(HERE / "work" / "affordance"), help="scratch folder (git-ignored)")
    ap.add_argument("--out", default=str(HERE / "results"), help="results folder")
    ap.add_argument("--quick", action="store_true", help="a smoke run: 1 clip, 2 scenes per category")
    ap.add_argument("--reuse", action="store_true", help="reuse the memory and scenes in --work if present")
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
    if args.quick:
        args.clips, args.scenes = 1, 2

    from abc_memory.build import build
    from abc_memory.store import MemoryStore
    from abc_memory.synth.objects import SEEN_CATEGORIES, UNSEEN_CATEGORIES
    from abc_memory.synth.scenes import generate_scenes
    from runtime.eval.agd20k import open_dataset
    from runtime.eval.evaluate import CENTRE, RANDOM, EvalConfig, evaluate
    from runtime.eval.report import write_report
    from runtime.query import AffordanceQuery

    work = Path(args.work)
    if work.exists() and not args.reuse:
        shutil.rmtree(work)
    work.mkdir(parents=True, exist_ok=True)
    seen, unseen = list(SEEN_CATEGORIES), list(UNSEEN_CATEGORIES)
    timings = {}

    from support.common import cached_clips

    t = time.perf_counter()
    store_root = work / "store"
    clips = cached_clips("affordance", seen, args.clips, args.seed)
    timings["synth_clips_s"] = time.perf_counter() - t
    if not (args.reuse and store_root.exists()):
        t = time.perf_counter()
        summary = build([clips], store_root, labels="auto", detector=args.detector, encoder="default",
                        progress=False)
        timings["build_s"] = time.perf_counter() - t
        print(f"memory ({args.detector}): {summary}")
    oracle_root = work / "store_oracle"
    if args.detector != "jsonl" and not (args.reuse and oracle_root.exists()):
        summary = build([clips], oracle_root, labels="auto", detector="jsonl", encoder="default", progress=False)
        print(f"memory (jsonl, oracle): {summary}")
    store = MemoryStore.open(store_root)
    t = time.perf_counter()
    scenes = work / "scenes"
    if not (args.reuse and (scenes / "agd20k").exists()):
        generate_scenes(scenes, seen + unseen, args.scenes, args.seed + 1)
    timings["synth_scenes_s"] = time.perf_counter() - t

    ds = open_dataset(scenes / "agd20k")
    query = AffordanceQuery(store)
    t = time.perf_counter()
    res = evaluate(ds, query, EvalConfig(seed=args.seed), progress=True)
    timings["evaluate_s"] = time.perf_counter() - t
    # Same run, same memory and scenes: the other variant votes -- the paper's (the 5 contact points) for
    # every query, and the object vote (the points plus a grid over the whole memory object) for every query;
    # the default takes the object vote for seen queries only (QueryConfig.seen_vote).
    from dataclasses import replace

    from runtime.correspondence.default import DefaultBackend, DefaultConfig
    from runtime.query import QueryConfig

    res_alt = evaluate(ds, AffordanceQuery(store, config=replace(QueryConfig(), seen_vote=None)),
                       EvalConfig(seed=args.seed, top_k=(5,)))
    obj_backend = DefaultBackend(DefaultConfig(variant_vote="object", similarity_of="object"))
    res_obj = evaluate(ds, AffordanceQuery(store, backend=obj_backend), EvalConfig(seed=args.seed, top_k=(5,)))
    # ... and the paper's rules throughout (selection among all k, the points vote): paper_config
    from abc_memory.config import paper_config

    sel_cfg = paper_config(QueryConfig())
    if sel_cfg == QueryConfig():
        sel_cfg = QueryConfig(selection="consensus")
    res_sel = evaluate(ds, AffordanceQuery(store, config=sel_cfg), EvalConfig(seed=args.seed, top_k=(5,)))
    res_oracle = None
    if oracle_root.exists() and args.detector != "jsonl":
        res_oracle = evaluate(ds, AffordanceQuery(MemoryStore.open(oracle_root)), EvalConfig(seed=args.seed, top_k=(5,)))
    out = Path(args.out)
    name = args.name or ("affordance" + (f"_seed{args.seed}" if args.seed != 1 else "") + ("_quick" if args.quick else ""))
    report_dir = out / name  # one report folder per results name: seeds do not overwrite each other
    write_report(res, ds, report_dir, title="Affordance benchmark (synthetic, weight-free defaults)")

    # one query picture per category (the first scene of each), to look at
    from runtime.query_cli import render_answer

    pics = report_dir / "queries"
    pics.mkdir(parents=True, exist_ok=True)
    firsts = {}
    for smp in ds.samples:
        firsts.setdefault(smp.category, smp)
    for cat, smp in firsts.items():
        rgb, _, box = smp.load()
        ans = query.query(rgb, box=box, category=cat, return_maps=True)
        render_answer(rgb, ans, store, pics / f"{cat}.png")

    main_m = res["main_method"]
    s = res["summary"]

    def fig(group, m, summary=s):
        a = summary[group][m]
        return {"n": a["n"], "sr": a["sr"], "nss": a["nss"], "dtm": a["dtm"]}

    def main_figs(other: dict) -> dict:
        """seen / unseen / overall figures of another run's headline method."""
        return {g: fig(g, other["main_method"], other["summary"]) for g in ("seen", "unseen", "overall")}

    lat = res["latency"]
    result = {
        "benchmark": "affordance",
        "machine": {"python": platform.python_version(), "platform": platform.platform(), "cpu": platform.processor()},
        "params": {"clips_per_category": args.clips, "scenes_per_category": args.scenes, "seed": args.seed,
                   "memory_detector": args.detector,
                   "seen_categories": seen, "unseen_categories": unseen},
        "memory": {"records": store.count(), "categories": store.categories()},
        "encoder_id": res["encoder_id"],
        "backend_id": res["backend_id"],
        "seen_backend_id": res["seen_backend_id"],
        "method": main_m,
        **{g: fig(g, main_m) for g in ("seen", "unseen", "overall")},
        "floors": {
            "box_centre": {g: fig(g, CENTRE) for g in ("seen", "unseen", "overall")},
            "random_in_box": {g: fig(g, RANDOM) for g in ("seen", "unseen", "overall")},
        },
        "other_vote": main_figs(res_alt) | {"backend_id": res_alt["backend_id"], "vote": "points", "seen_vote": None},
        "object_vote": main_figs(res_obj) | {"backend_id": res_obj["backend_id"], "vote": "object"},
        "default_vote": DefaultConfig().variant_vote,
        "default_seen_vote": QueryConfig().seen_vote,
        "other_selection": main_figs(res_sel) | {"selection": sel_cfg.selection, "in_box_margin": sel_cfg.in_box_margin,
                                                 "seen_vote": sel_cfg.seen_vote,
                                                 "paper": sel_cfg == paper_config(QueryConfig())},
        "default_selection": QueryConfig().selection,
        "default_in_box_margin": QueryConfig().in_box_margin,
        "oracle_detections": None if res_oracle is None else (
            main_figs(res_oracle)
            | {"records": MemoryStore.open(oracle_root).count(), "detector": "jsonl (renderer-exact)"}),
        "top_k": {str(k): {g: fig(g, f"robo-abc k={k}") for g in ("seen", "unseen", "overall")}
                  for k in res["config"]["top_k"]},
        "per_category": {c: {"seen": d["seen"], "sr": d[main_m]["sr"], "centre_sr": d[CENTRE]["sr"]}
                         for c, d in res["per_category"].items()},
        "diagnostics": res["diagnostics"],
        "unseen_chosen_categories": res["unseen_chosen_categories"],
        "latency_s": {
            "p50": lat["total"]["p50_s"], "p95": lat["total"]["p95_s"],
            "retrieval_p50": lat["retrieval"]["p50_s"], "retrieval_p95": lat["retrieval"]["p95_s"],
            "correspondence_p50": lat["correspondence"]["p50_s"],
            "correspondence_p95": lat["correspondence"]["p95_s"],
            "crop_embed_p50": lat["crop_embed"]["p50_s"], "crop_embed_p95": lat["crop_embed"]["p95_s"],
        },
        "timings_s": timings,
        "n_images": res["n_images"],
        "n_skipped": res["n_skipped"],
        "goals": GOALS,
        "report_dir": name,
    }
    cen = result["floors"]["box_centre"]
    ratio = {g: (result[g]["sr"] / cen[g]["sr"] if cen[g]["sr"] else float("inf")) for g in ("seen", "unseen")}
    result["ratio_to_box_centre"] = ratio
    result["goals_met"] = {
        "sr_seen": result["seen"]["sr"] >= GOALS["sr_seen"],
        "sr_unseen": result["unseen"]["sr"] >= GOALS["sr_unseen"],
        "seen_vs_centre": ratio["seen"] >= GOALS["floor_ratio"],
        "unseen_vs_centre": ratio["unseen"] >= GOALS["floor_ratio"],
        "query_p50": lat["total"]["p50_s"] <= GOALS["query_p50_s"],
    }
    from support.common import provenance

    result = {**provenance(args.seed), **result}
    (out / f"{name}.json").write_text(json.dumps(result, indent=1) + "\n")
    (out / f"{name}.md").write_text(markdown(result))
    print((out / f"{name}.md").read_text())
    return 0


def markdown(r: dict) -> str:
    from support.common import ci_text

    f = lambda v: "–" if v is None else f"{v:.3f}"  # noqa: E731
    rows = [
        "# Affordance benchmark (synthetic data, weight-free defaults)",
        "",
        f"Seed {r['params']['seed']} ({'held out' if r['params']['seed'] == 1 else 'tuning'}); commit "
        f"`{r.get('commit', '?')}`.",
        "",
        f"Memory: {r['memory']['records']} records from {r['params']['clips_per_category']} synthetic clip(s) "
        f"per seen category, detector `{r['params'].get('memory_detector', 'jsonl')}`; evaluation: {r['n_images']} synthetic AGD20K-layout scenes "
        f"({r['params']['scenes_per_category']} per category). Encoder `{r['encoder_id']}`, correspondence "
        f"`{r['backend_id']}`"
        + (f" (seen queries: `{r['seen_backend_id']}`, the object vote)"
           if r.get("seen_backend_id", r["backend_id"]) != r["backend_id"] else "")
        + ". Floors computed in the same run.",
        "",
        "| method | seen SR | seen NSS | seen DTM | unseen SR | unseen NSS | unseen DTM | all SR |",
        "|---|---:|---:|---:|---:|---:|---:|---:|",
    ]
    rows_in = [(r["method"], r)]
    if "other_vote" in r:
        o = r["other_vote"]
        if "seen_vote" in o:
            name = "the paper's 5-point vote for every query, seen ones too"
        else:  # results of earlier commits: the other vote for every query
            name = "the paper's 5-point vote" if o["vote"] == "points" else "object vote (not the paper's)"
        rows_in.append((f"{r['method']}, {name} (`{o['backend_id']}`)", o))
    if "object_vote" in r:
        o = r["object_vote"]
        rows_in.append((f"{r['method']}, the object vote for every query, unseen ones too (`{o['backend_id']}`)", o))
    if "other_selection" in r:
        o = r["other_selection"]
        name = ("the paper's selection (highest correspondence similarity among all k)" if o["paper"]
                else f"selection `{o['selection']}` (not the paper's)")
        if o["paper"] and "seen_vote" in o:
            name = "the paper's rules throughout (highest correspondence similarity among all k, 5-point vote)"
        rows_in.append((f"{r['method']}, {name}", o))
    if r.get("oracle_detections"):
        rows_in.append((f"{r['method']}, ORACLE memory (renderer-exact detections, "
                        f"{r['oracle_detections']['records']} records)", r["oracle_detections"]))
    for label, d in (*rows_in, ("box centre", r["floors"]["box_centre"]),
                     ("random in box", r["floors"]["random_in_box"])):
        rows.append(f"| {label} | {f(d['seen']['sr'])} | {f(d['seen']['nss'])} | {f(d['seen']['dtm'])} | "
                    f"{f(d['unseen']['sr'])} | {f(d['unseen']['nss'])} | {f(d['unseen']['dtm'])} | "
                    f"{f(d['overall']['sr'])} |")
    ci = lambda d, g: ci_text(d[g]["sr"], d[g].get("n"))  # noqa: E731
    cen = r["floors"]["box_centre"]
    rows += ["", f"95% intervals (Wilson, over images) of the headline SR: seen {ci(r, 'seen')} "
             f"(n = {r['seen'].get('n')}), unseen {ci(r, 'unseen')} (n = {r['unseen'].get('n')}); box centre: seen "
             f"{ci(cen, 'seen')}, unseen {ci(cen, 'unseen')}. Rows of the same run score the same images, so "
             "their differences are less noisy than these intervals suggest, but a gap of one or two images "
             "(0.02-0.05) is within the noise of the scene sample."]
    margin = r.get("default_in_box_margin")
    rows += ["", f"Default selection among the k memories: `{r.get('default_selection', 'similarity')}` "
             "(`QueryConfig.selection`: `consensus` answers with the mapped point the other memories' points, "
             "weighted by their similarity, support most; `similarity`, the paper's, with the memory of the "
             "highest correspondence similarity)"
             + (f", among the memories whose mapped point lies inside the query box less {margin:g} of it per "
                "side (`QueryConfig.in_box_margin`, not the paper's; all k when none does). " if margin is not None
                else ". ")
             + (f"Default vote: `{r.get('default_vote', 'object')}`. The second row is the same backend with the "
                "other vote: `points` (the paper) scores the 8 variants, and reports the similarity that ranks the "
                "memories, on the 5 contact points only; `object` on the points plus a grid over the whole source "
                "object (`DefaultConfig.variant_vote`, `similarity_of`)." if "default_seen_vote" not in r else
                f"Default vote: `{r['default_seen_vote']}` for seen queries (memories of the target's own category; "
                f"`QueryConfig.seen_vote`, not the paper's), `{r['default_vote']}` for unseen ones "
                "(`DefaultConfig.variant_vote`, `similarity_of`): `points` (the paper) scores the 8 variants, and "
                "reports the similarity that ranks the memories, on the 5 contact points only; `object` on the "
                "points plus a grid over the whole source object. The next two rows take one vote for every query.")
             , "", "Top-k ablation (SR seen / unseen / all):", ""]
    for k, d in r["top_k"].items():
        rows.append(f"- k={k}: {f(d['seen']['sr'])} / {f(d['unseen']['sr'])} / {f(d['overall']['sr'])}")
    lat = r["latency_s"]
    rows += [
        "",
        f"Query latency per image: p50 {f(lat['p50'])} s, p95 {f(lat['p95'])} s "
        f"(retrieval p50 {f(lat['retrieval_p50'])} s, correspondence p50 {f(lat['correspondence_p50'])} s, "
        f"crop+embed p50 {f(lat['crop_embed_p50'])} s).",
        "",
        f"Ratio to the box-centre floor: seen {r['ratio_to_box_centre']['seen']:.2f}x, "
        f"unseen {r['ratio_to_box_centre']['unseen']:.2f}x.",
        "",
        "Goals: " + ", ".join(f"{k} {'met' if v else 'MISSED'}" for k, v in r["goals_met"].items()),
        "",
        "Where it loses (SR of the chosen point; had the best retrieved memory been chosen; mean over the "
        "retrieved; the first retrieved; share answered from the own category):",
        "",
    ]
    for g, d in r["diagnostics"].items():
        rows.append(f"- {g}: chosen {f(d['sr_chosen'])}, best retrieved {f(d['sr_any_retrieved'])}, "
                    f"mean retrieved {f(d['sr_mean_retrieved'])}, first {f(d['sr_first_retrieved'])}, "
                    f"own category {f(d['chosen_same_category'])}")
    rep = r.get("report_dir", "affordance")
    rows += ["", f"Full report with per-category tables and plots: [{rep}/report.md]({rep}/report.md); "
             f"one query picture per category in `{rep}/queries/`.", ""]
    return "\n".join(rows)


if __name__ == "__main__":
    sys.exit(main())
