"""Benchmark: synthetic clip frames rendered per second, against raw TinyRenderer in the same run.

Baseline: ``getCameraImage`` alone on each clip's own world (same scene, same
camera path, no segmentation, no masks, no artefacts, no encoding). Pipeline:
``generate_clips`` with every format (MP4, EPIC frames, MCAP) and all ground
truth. The ratio pipeline/baseline says what the GT and writers cost, and is
comparable across machines; absolute frames/s depend on the CPU and its load.

    PYTHONPATH=. .venv/bin/python benchmarks/synth.py [--clips 4] [--out benchmarks/results]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import tempfile
import time
from pathlib import Path

import numpy as np


def baseline_fps(categories, seed, config) -> tuple[float, int]:
    from abc_memory.synth.clips import ClipWorld, clip_seed, plan_clip

    frames, secs = 0, 0.0
    for cat in categories:
        s = clip_seed(seed, cat, 0)
        plan = plan_clip(cat, s, config)
        with tempfile.TemporaryDirectory() as tmp:
            w = ClipWorld(plan, config, np.random.default_rng([s, 3]), Path(tmp))
            try:
                t0 = time.perf_counter()
                for t in range(config.n_frames):
                    w.pose(plan, t)
                    w.render(plan.cams[t], config, plan.light, seg=False)
                secs += time.perf_counter() - t0
                frames += config.n_frames
            finally:
                w.close()
    return frames / secs, frames


def pipeline_fps(categories, seed, config) -> tuple[float, int, float]:
    from abc_memory.synth.clips import generate_clips

    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        paths = generate_clips(tmp, categories, 1, seed, config=config)
        secs = time.perf_counter() - t0
        size = sum(f.stat().st_size for p in paths for f in p.rglob("*") if f.is_file())
    frames = len(categories) * config.n_frames
    return frames / secs, frames, size / len(categories) / 1e6


def main() -> None:
    from abc_memory.synth.clips import ClipConfig
    from abc_memory.synth.objects import ALL_CATEGORIES

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--clips", type=int, default=4, help="clips (one per category) in each arm")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default=str(Path(__file__).parent / "results"))
    args = ap.parse_args()
    cats = list(ALL_CATEGORIES[:: max(1, len(ALL_CATEGORIES) // args.clips)])[: args.clips]
    cfg = ClipConfig()
    base, nb = baseline_fps(cats, args.seed, cfg)
    full, nf, mb = pipeline_fps(cats, args.seed, cfg)
    res = {
        "benchmark": "synth",
        "categories": cats,
        "frames_per_clip": cfg.n_frames,
        "resolution": [cfg.width, cfg.height],
        "baseline_render_only_fps": round(base, 2),
        "pipeline_fps": round(full, 2),
        "pipeline_over_baseline": round(full / base, 3),
        "frames_baseline": nb,
        "frames_pipeline": nf,
        "mb_per_clip_all_formats": round(mb, 2),
        "cpu_count": os.cpu_count(),
        "load_average_1min": round(os.getloadavg()[0], 2),
        "python": platform.python_version(),
    }
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    from support.common import provenance

    res = {**provenance(args.seed), **res}
    (out / "synth.json").write_text(json.dumps(res, indent=2) + "\n")
    md = [
        "# Synthetic clip rendering speed",
        "",
        f"{len(cats)} clips ({', '.join(cats)}), {cfg.n_frames} frames each at {cfg.width}x{cfg.height}, "
        f"{os.cpu_count()} CPUs, 1-min load average {res['load_average_1min']} when it finished.",
        "",
        "| arm | frames/s |",
        "| --- | ---: |",
        f"| baseline: TinyRenderer `getCameraImage` only, same scenes | {res['baseline_render_only_fps']} |",
        f"| pipeline: `generate_clips`, all formats + ground truth | {res['pipeline_fps']} |",
        f"| ratio pipeline / baseline | {res['pipeline_over_baseline']} |",
        "",
        f"Disk: {res['mb_per_clip_all_formats']} MB per clip (MP4 + JPEG frames + MCAP + masks + GT).",
        "Absolute numbers depend on the CPU and on what else runs; compare ratios.",
        "",
    ]
    (out / "synth.md").write_text("\n".join(md))
    print(json.dumps(res, indent=2))


if __name__ == "__main__":
    main()
