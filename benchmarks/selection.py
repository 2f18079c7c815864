"""Selection study: which of the k retrieved memories should answer a query, measured on the tuning seeds.

The query maps each of its k retrieved memories' contact points onto the target and answers with one of
them (``runtime/query.py``): the paper's rule takes the memory of the highest correspondence similarity;
``consensus`` (a switch, not the paper's) takes the mapped point the others support most, within
``consensus_sigma`` of the crop diagonal; ``in_box_margin`` (the default, not the paper's) applies either rule
only among the memories whose mapped point lies inside the query's box shrunk by that share per side. The affordance benchmark reports one alternative beside its
headline; this study scores a grid of rules and k from the same mapped points, so that a default can be
chosen on tuning seeds and then checked once on the held-out seed with ``benchmarks/affordance.py``.

Per seed: the affordance benchmark's memory clips (6 per seen category, rendered once and shared with it)
built with the built-in detector, and its evaluation scenes (same seeds, so the same instances). Each scene
is queried once with the largest k; each rule's answer for a smaller k is its choice among the first k
memories (:func:`runtime.query.choose_among_first`, the query's own selection code). Beside the rules, in
the same run: the box centre (the floor the goals are measured against) and the best of the k mapped
points, an ORACLE upper bound that no rule can pass. Differences are against the paper's rule at the
paper's k = 5, per seed, with their mean and standard error over the seeds.

    PYTHONPATH=. .venv/bin/python benchmarks/selection.py                # tuning seeds 0, 3, 4
    PYTHONPATH=. .venv/bin/python benchmarks/selection.py --quick        # a smoke run (1 clip, 2 scenes)
"""

from __future__ import annotations

import argparse
import math
import shutil
import sys
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
TUNING_SEEDS = (0, 3, 4)
HELD_OUT_SEED = 1
PAPER_K = 5


def rules(sigmas, inner_margins=(), default_margin=None) -> dict:
    """Rule name -> QueryConfig overrides (the paper's rule first: every k memory, the highest similarity);
    then consensus among all k per sigma, then the paper's rule among the in-box memories per inner margin
    (the query's default margin named so)."""
    out = {"similarity (paper)": {"selection": "similarity", "in_box_margin": None}}
    for s in sigmas:
        out[f"consensus sigma={s:g}"] = {"selection": "consensus", "consensus_sigma": float(s), "in_box_margin": None}
    for m in inner_margins:
        name = f"in box, inner margin {m:g}" + (" (default)" if default_margin is not None
                                                 and math.isclose(m, default_margin) else "")
        out[name] = {"selection": "similarity", "in_box_margin": float(m)}
    return out


def _success(point, scale, heat) -> float:
    from runtime.eval import metrics as M

    hh, hw = heat.shape[:2]
    x, y = float(point[0]) * scale[0], float(point[1]) * scale[1]
    return M.success((min(max(x, 0.0), hw - 1), min(max(y, 0.0), hh - 1)), heat)


def score_seed(seed: int, args, work: Path) -> dict:
    """Every rule's SR at every k on one seed's memory and scenes (the mapped points computed once)."""
    from support.common import cached_clips

    from abc_memory.build import build
    from abc_memory.store import MemoryStore
    from abc_memory.synth.objects import SEEN_CATEGORIES, UNSEEN_CATEGORIES
    from abc_memory.synth.scenes import generate_scenes
    from runtime.eval.agd20k import open_dataset
    from runtime.query import AffordanceQuery, QueryConfig, choose_among_first

    seen, unseen = list(SEEN_CATEGORIES), list(UNSEEN_CATEGORIES)
    root = work / f"seed{seed}"
    if root.exists() and not args.reuse:
        shutil.rmtree(root)
    root.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    clips = cached_clips("affordance", seen, args.clips, seed)  # the affordance benchmark's clips
    store_root = root / "store"
    if not (args.reuse and store_root.exists()):
        build([clips], store_root, labels="auto", detector="builtin", encoder="default", progress=False)
    scenes = root / "scenes"
    if not (args.reuse and (scenes / "agd20k").exists()):
        generate_scenes(scenes, seen + unseen, args.scenes, seed + 1)  # as benchmarks/affordance.py draws them
    t1 = time.perf_counter()
    store = MemoryStore.open(store_root)
    query = AffordanceQuery(store)
    kmax = max(args.ks)
    table = rules(args.sigmas, args.inner_margins, QueryConfig().in_box_margin)
    configs = {name: QueryConfig(**kw) for name, kw in table.items()}
    per_scene = []
    for sample in open_dataset(scenes / "agd20k").samples:
        rgb, heat, box = sample.load()
        h, w = rgb.shape[:2]
        scale = (heat.shape[1] / w, heat.shape[0] / h)
        ans = query.query(rgb, box=box, category=sample.category, k=kmax)
        mem_sr = [_success(m.mapped_point, scale, heat) for m in ans.memories]
        row = {"key": sample.key, "category": sample.category, "seen": bool(ans.seen), "sr": {}}
        for k in args.ks:
            for name, cfg in configs.items():
                _, p = choose_among_first(ans, k, cfg)
                row["sr"][f"{name} k={k}"] = _success(p, scale, heat)
            row["sr"][f"ORACLE best of k={k}"] = max(mem_sr[:k]) if mem_sr else 0.0
        x1, y1, x2, y2 = ans.box
        row["sr"]["box centre"] = _success(((x1 + x2) / 2, (y1 + y2) / 2), scale, heat)
        per_scene.append(row)
    t2 = time.perf_counter()
    methods = list(per_scene[0]["sr"]) if per_scene else []
    groups = {"seen": [r for r in per_scene if r["seen"]], "unseen": [r for r in per_scene if not r["seen"]],
              "overall": per_scene}
    sr = {g: {m: (float(np.mean([r["sr"][m] for r in rows])) if rows else None) for m in methods}
          for g, rows in groups.items()}
    return {"seed": seed, "records": store.count(), "n": {g: len(rows) for g, rows in groups.items()},
            "sr": sr, "per_scene": per_scene, "timings_s": {"memory_and_scenes": t1 - t0, "queries": t2 - t1}}


def summarise(per_seed: list[dict]) -> dict:
    """Per rule and group: SR per seed, its mean, and the mean and standard error of its gain on the paper."""
    paper = f"similarity (paper) k={PAPER_K}"
    methods = list(per_seed[0]["sr"]["overall"])
    out = {}
    for g in ("seen", "unseen", "overall"):
        out[g] = {}
        for m in methods:
            vals = [s["sr"][g][m] for s in per_seed]
            gains = [s["sr"][g][m] - s["sr"][g][paper] for s in per_seed]
            se = float(np.std(gains, ddof=1) / math.sqrt(len(gains))) if len(gains) > 1 else None
            out[g][m] = {"per_seed": vals, "mean": float(np.mean(vals)),
                         "gain_vs_paper": float(np.mean(gains)), "gain_se": se}
    return out


def markdown(r: dict) -> str:
    seeds = r["seeds"]
    lines = [
        "# Selection study", "",
        f"Seeds {', '.join(map(str, seeds))} ({r['seed_role']}); commit `{r['commit']}`.", "",
        f"Memory: the affordance benchmark's clips ({r['params']['clips']} per seen category), built-in detector "
        f"(records per seed: {', '.join(str(s['records']) for s in r['per_seed'])}); scenes: "
        f"{r['params']['scenes']} per category. Each scene queried once at k = {max(r['params']['ks'])}; every "
        "rule below chooses among the same mapped points, mapped as the default query maps them (the object vote for "
        "seen queries, `QueryConfig.seen_vote`; the paper's 5-point vote for unseen ones). Gain: SR minus the paper's rule at k = 5, mean over "
        "the seeds +- its standard error. In-box rows: the paper's rule among the memories whose mapped point "
        "lies inside the query's box shrunk by the inner margin per side (`QueryConfig.in_box_margin`; all k "
        "when none does). ORACLE rows are upper bounds (the best of the k mapped points), not methods.", "",
    ]
    head = " | ".join(f"seed {s} seen / unseen" for s in seeds)
    lines += [f"| rule | {head} | mean seen | mean unseen | gain seen | gain unseen |",
              "| --- |" + " --- |" * (len(seeds) + 4)]
    summ = r["summary"]

    def gain(g, m):
        x = summ[g][m]
        return f"{x['gain_vs_paper']:+.3f}" + (f" +- {x['gain_se']:.3f}" if x["gain_se"] is not None else "")

    for m in summ["overall"]:
        cells = " | ".join(f"{summ['seen'][m]['per_seed'][i]:.3f} / {summ['unseen'][m]['per_seed'][i]:.3f}"
                           for i in range(len(seeds)))
        lines.append(f"| {m} | {cells} | {summ['seen'][m]['mean']:.3f} | {summ['unseen'][m]['mean']:.3f} | "
                     f"{gain('seen', m)} | {gain('unseen', m)} |")
    lines += ["", "A rule chosen here becomes a default only after one check on the held-out seed "
              f"{HELD_OUT_SEED} (`benchmarks/affordance.py --seed 1 --scenes 10`), reported beside the paper's "
              "rule in that run."]
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, nargs="+", default=list(TUNING_SEEDS),
                    help="seeds to score (default the tuning seeds 0 3 4; the held-out seed 1 only to check a choice)")
    ap.add_argument("--clips", type=int, default=6, help="memory clips per seen category (the affordance benchmark's 6)")
    ap.add_argument("--scenes", type=int, default=5, help="evaluation scenes per category")
    ap.add_argument("--ks", type=int, nargs="+", default=[3, 5, 10], help="k values to score (5 is the paper's)")
    ap.add_argument("--inner-margins", type=float, nargs="+", default=[0.0, 0.05, 0.1, 0.15, 0.2],
                    help="inner margins (fraction of the box per side) of the in-box rule (QueryConfig.in_box_margin)")
    ap.add_argument("--sigmas", type=float, nargs="+", default=[0.05, 0.1, 0.2, 0.3],
                    help="consensus_sigma values to score (fraction of the crop diagonal)")
    ap.add_argument("--work", default=str(HERE / "work" / "selection"), help="scratch folder (git-ignored)")
    ap.add_argument("--name", default=None, help="results name (default selection, or selection_seed<N>...)")
    ap.add_argument("--reuse", action="store_true", help="reuse each seed's memory and scenes in --work if present")
    ap.add_argument("--quick", action="store_true", help="a smoke run: 1 clip, 2 scenes per category, seed 0")
    args = ap.parse_args(argv)
    if args.quick:
        args.clips, args.scenes, args.seeds = 1, 2, [0]
    if PAPER_K not in args.ks:
        ap.error(f"--ks must include the paper's k = {PAPER_K} (every gain is measured against it)")
    if min(args.ks) < 1 or args.scenes < 1 or args.clips < 1 or min(args.sigmas) <= 0:
        ap.error("--ks, --scenes and --clips must be >= 1 and --sigmas > 0")
    if not all(0 <= m < 0.5 for m in args.inner_margins):
        ap.error("--inner-margins must be in [0, 0.5): a fraction of the box per side")
    held_out = HELD_OUT_SEED in args.seeds
    if held_out and len(args.seeds) > 1:
        ap.error(f"score the held-out seed {HELD_OUT_SEED} on its own, after a choice made on the tuning seeds")
    sys.path.insert(0, str(HERE))
    from support.common import machine, provenance, write_results

    work = Path(args.work)
    per_seed = [score_seed(s, args, work) for s in args.seeds]
    name = args.name or ("selection" + ("_quick" if args.quick else "")
                         + (f"_seed{HELD_OUT_SEED}" if held_out else ""))
    result = {
        **provenance(args.seeds if len(args.seeds) > 1 else args.seeds[0],
                     seeds="one memory and one scene set per seed; the rules share each seed's mapped points"),
        "benchmark": "selection",
        "seeds": args.seeds,
        "seed_role": "held out" if held_out else "tuning",
        "machine": machine(),
        "params": {"clips": args.clips, "scenes": args.scenes, "ks": args.ks, "sigmas": args.sigmas, "inner_margins": args.inner_margins,
                   "paper_k": PAPER_K, "memory_detector": "builtin"},
        "summary": summarise(per_seed),
        "per_seed": per_seed,
    }
    write_results(name, result, markdown(result))
    print(markdown(result))
    return 0


if __name__ == "__main__":
    sys.exit(main())
