"""The body of ``robo-abc demo`` (kept apart from the CLI module so ``--help`` stays fast)."""

from __future__ import annotations

import json
import os
import shutil
import time
from pathlib import Path

from rich.console import Console


def _step(console: Console, n: int, total: int, text: str) -> float:
    console.rule(f"[bold]{n}/{total}[/bold] {text}")
    return time.perf_counter()


def _with_progress(console: Console, label: str, total: int, fn):
    """Run ``fn(progress_callback)`` under a rich progress bar advanced by the callback."""
    from rich.progress import Progress

    with Progress(console=console) as prog:
        task = prog.add_task(label, total=total)
        return fn(lambda *_: prog.advance(task))


def run_demo(out: str | Path, cfg, use_flow: bool = True) -> int:
    from abc_memory.synth.objects import SEEN_CATEGORIES, UNSEEN_CATEGORIES

    console = Console()
    out = Path(out)
    if out.exists():
        shutil.rmtree(out)
    out.mkdir(parents=True)
    t_all = time.perf_counter()
    timings: dict[str, float] = {}
    total = 6

    # 1. synthetic egocentric clips of the seen categories
    t0 = _step(console, 1, total, f"synthetic egocentric clips: {len(SEEN_CATEGORIES)} seen categories "
               f"x {cfg.clips_per_category}")
    from abc_memory.synth.clips import generate_clips

    clips_dir = out / "clips"
    clips = _with_progress(console, "rendering clips", len(SEEN_CATEGORIES) * cfg.clips_per_category,
                           lambda cb: generate_clips(clips_dir, list(SEEN_CATEGORIES), cfg.clips_per_category,
                                                     cfg.seed, formats=("mp4", "frames"), progress=cb))
    timings["clips"] = time.perf_counter() - t0
    console.print(f"{len(clips)} clips in {clips_dir} ({timings['clips']:.0f} s)")

    # 2. memory: by the Prefect flow (ephemeral API), or a plain loop
    store_dir = out / "store"
    t0 = _step(console, 2, total, "affordance memory" + (" (Prefect flow)" if use_flow else " (plain build)"))
    detector = "hoa"  # precomputed hand-object detections, as EPIC-KITCHENS users have them
    if use_flow:
        os.environ.setdefault("PREFECT_HOME", str(out / ".prefect"))
        os.environ.setdefault("DO_NOT_TRACK", "1")
        os.environ.setdefault("PREFECT_SERVER_ANALYTICS_ENABLED", "false")
        os.environ.setdefault("PREFECT_SERVER_EPHEMERAL_STARTUP_TIMEOUT_SECONDS", "90")
        from flows.build_flow import build_memory_flow

        res = build_memory_flow(inbox=str(clips_dir), store=str(store_dir), runner="threads", detector=detector)
        console.print(f"flow report: {res['report']}")
    else:
        from abc_memory.build import build

        build([clips_dir], store_dir, labels="auto", detector=detector, progress=True)
    from abc_memory.store import MemoryStore

    store = MemoryStore.open(store_dir)
    stats = store.stats()
    timings["memory"] = time.perf_counter() - t0
    console.print(f"{stats['records']} memory records in {len(stats['categories'])} categories "
                  f"({timings['memory']:.0f} s); encoder {stats['encoder_id']}")

    # 3. contact sheets
    t0 = _step(console, 3, total, "contact sheets of the memory")
    from abc_memory.build_cli import inspect_records
    from abc_memory.viz import save_png

    sheets = out / "contact_sheets"
    sheets.mkdir()
    for cat in store.categories():
        save_png(sheets / f"{cat}.png", inspect_records(store_dir, category=cat, limit=24))
    console.print(f"{len(store.categories())} sheets in {sheets}")

    # 4. robot-view scenes of seen and unseen categories
    t0 = _step(console, 4, total, f"robot-view scenes: {len(SEEN_CATEGORIES)} seen + {len(UNSEEN_CATEGORIES)} "
               f"unseen categories x {cfg.scenes_per_category}")
    from abc_memory.synth.scenes import generate_scenes

    scenes_dir = out / "scenes"
    scene_cats = list(SEEN_CATEGORIES) + list(UNSEEN_CATEGORIES)
    scene_paths = _with_progress(console, "rendering scenes", len(scene_cats) * cfg.scenes_per_category,
                                 lambda cb: generate_scenes(scenes_dir, scene_cats, cfg.scenes_per_category,
                                                            cfg.seed + 1, progress=cb))
    timings["scenes"] = time.perf_counter() - t0
    console.print(f"{len(scene_paths)} scenes in {scenes_dir} ({timings['scenes']:.0f} s)")

    # 5. the paper's evaluation
    t0 = _step(console, 5, total, "affordance evaluation (SR / NSS / DTM, seen and unseen, with floors)")
    from runtime.eval.agd20k import open_dataset
    from runtime.eval.evaluate import EvalConfig, evaluate
    from runtime.eval.report import write_report
    from runtime.query import AffordanceQuery, QueryConfig

    query = AffordanceQuery(store, config=QueryConfig())
    econf = EvalConfig(seed=cfg.seed)
    dataset = open_dataset(scenes_dir / "agd20k", config=econf.dataset)
    ev = evaluate(dataset, query, econf, progress=True)
    paths = write_report(ev, dataset, out / "eval")
    timings["eval"] = time.perf_counter() - t0

    # 6. simulated grasps
    t0 = _step(console, 6, total, "simulated Franka grasps by the inferred contact point")
    from runtime.grasp.pipeline import ScenePipeline

    pipe = ScenePipeline(query)
    grasp_dir = out / "grasps"
    grasp_dir.mkdir()
    outcomes = []
    graspable = list(scene_paths)  # drawers and doors too: they are scored on a close-and-pull
    # videos of one scene each of several categories, seen and unseen alternately
    firsts = {}
    for p in graspable:
        firsts.setdefault(Path(p).parent.name, Path(p))
    seen_first = [firsts[c] for c in SEEN_CATEGORIES if c in firsts]
    unseen_first = [firsts[c] for c in UNSEEN_CATEGORIES if c in firsts]
    alternating = [p for pair in zip(seen_first, unseen_first) for p in pair]
    filmed = set(alternating[: cfg.grasp_videos])
    from rich.progress import Progress

    with Progress(console=console) as prog:
        task = prog.add_task("grasping", total=len(graspable))
        for scene in graspable:
            scene = Path(scene)
            video = grasp_dir / f"{scene.name}.mp4" if scene in filmed else None
            o = pipe.run(scene, video_path=video, frame_path=grasp_dir / f"{scene.name}.png")
            outcomes.append(o)
            prog.advance(task)
    (grasp_dir / "outcomes.json").write_text(json.dumps([o.to_json() for o in outcomes], indent=2, default=str))
    timings["grasps"] = time.perf_counter() - t0
    timings["total"] = time.perf_counter() - t_all

    # summary
    seen_set = set(SEEN_CATEGORIES)

    def rate(items, attr):
        items = list(items)
        return (sum(bool(getattr(o, attr)) for o in items) / len(items)) if items else float("nan")

    main = ev["main_method"]
    lines = ["# Robo-ABC demo summary", "",
             f"Backends: encoder `{ev['encoder_id']}`, correspondence `{ev['backend_id']}` (weight-free defaults).",
             "", f"Memory: {stats['records']} records, {len(stats['categories'])} categories, "
             f"from {len(clips)} synthetic clips (detector: {detector}).", "",
             "## Affordance (AGD20K-style synthetic scenes)", "",
             "| split | n | SR | NSS | DTM | box-centre SR | random SR |", "|---|---|---|---|---|---|---|"]
    for g in ("seen", "unseen", "overall"):
        a, c, r = (ev["summary"][g][m] for m in (main, "box centre", "random in box"))
        if a["n"]:
            lines.append(f"| {g} | {a['n']} | {a['sr']:.3f} | {a['nss']:.3f} | {a['dtm']:.3f} | {c['sr']:.3f} | "
                         f"{r['sr']:.3f} |")
    lines += ["", "## Simulated grasps (Franka Panda, PyBullet)", "",
              "| split | n | lift success (a pull for drawers and doors) | affordance hit |", "|---|---|---|---|"]
    for name, group in (("seen", [o for o in outcomes if o.category in seen_set]),
                        ("unseen", [o for o in outcomes if o.category not in seen_set]),
                        ("overall", outcomes)):
        if group:
            lines.append(f"| {name} | {len(group)} | {rate(group, 'lift_success'):.2f} | "
                         f"{rate(group, 'affordance_hit'):.2f} |")
    lines += ["", "## Files", "", f"- evaluation report: `{paths['report']}`",
              f"- contact sheets: `{sheets}/`", f"- grasp videos and frames: `{grasp_dir}/`",
              f"- memory store: `{store_dir}` (try `robo-abc stats --store {store_dir}`)", "",
              "Stage times (s): " + ", ".join(f"{k} {v:.0f}" for k, v in timings.items())]
    text = "\n".join(lines) + "\n"
    (out / "summary.md").write_text(text)
    from rich.markdown import Markdown

    console.rule("[bold green]done")
    console.print(Markdown(text))
    return 0
