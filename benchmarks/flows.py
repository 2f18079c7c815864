"""Flows benchmark: wall time to build memory from synthetic clips, plain loop vs Prefect runners.

In one run, over the same inbox (``--clips`` synthetic clips, default 20, over 4
categories), each into a fresh store:

* ``loop``: the baseline, the task function called in a plain Python loop (no Prefect);
* ``threads``: the Prefect flow with the thread-pool task runner (``--workers``);
* ``dask``: the Prefect flow on a Dask LocalCluster of ``--workers`` worker processes;
* ``processes``: the Prefect flow with Prefect's process-pool task runner;
* ``threads (cached)``: the thread-runner flow again over the same inbox and store (every task cached).

Each store's records (all columns but created_at) are compared with the loop's,
so the figures are for the same work. Writes ``benchmarks/results/flows.json``
and ``.md``.

    PYTHONPATH=. .venv/bin/python benchmarks/flows.py
    PYTHONPATH=. .venv/bin/python benchmarks/flows.py --clips 4 --detector jsonl   # a smoke run
"""

from __future__ import annotations

import argparse
import hashlib
import os
import shutil
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
# Run as a script, this file's folder is first on sys.path and its name shadows the project's `flows`
# package: the project root goes first, the folder (for support.common) after everything else.
sys.path[:] = [str(HERE.parent)] + [p for p in sys.path if Path(p or ".").resolve() != HERE] + [str(HERE)]

CATEGORIES = ("cup", "mug", "knife", "bottle")
CLIP_KW = {"width": 456, "height": 256, "duration_s": 1.0, "texture_px": 256}


def _clips(work: Path, n: int, seed: int) -> Path:
    """``n`` clips over CATEGORIES laid out as an inbox, rendered once per generator version into ``work``."""
    import abc_memory.synth as synth
    from abc_memory.synth.clips import ClipConfig, generate_clips

    per = -(-n // len(CATEGORIES))
    h = hashlib.sha256(repr((CATEGORIES, per, seed, sorted(CLIP_KW.items()))).encode())
    for p in sorted(Path(synth.__file__).parent.glob("*.py")):
        h.update(p.read_bytes())
    target = work / f"clips-{h.hexdigest()[:16]}"
    if not (target / "DONE").exists():
        work.mkdir(parents=True, exist_ok=True)
        tmp = Path(tempfile.mkdtemp(prefix=".tmp-clips-", dir=work))
        t0 = time.perf_counter()
        generate_clips(tmp, list(CATEGORIES), per_category=per, seed=seed, formats=("mp4",),
                       config=ClipConfig(**CLIP_KW))
        print(f"rendered {per * len(CATEGORIES)} clips in {time.perf_counter() - t0:.0f} s")
        (tmp / "DONE").write_text("ok\n")
        os.rename(tmp, target)
    inbox = work / f"inbox-{n}-{target.name}"
    if not inbox.exists():
        picked = [(c, d) for i in range(per) for c in CATEGORIES
                  for d in sorted(p for p in (target / c).iterdir() if p.is_dir())[i:i + 1]][:n]
        for c, d in picked:
            shutil.copytree(d, inbox / c / d.name)
    return inbox


def _table(store: Path) -> list[dict]:
    from abc_memory.store import MemoryStore

    return MemoryStore.open(store).sql("SELECT * EXCLUDE (created_at) FROM memory ORDER BY id").to_pylist()


def _loop(inbox: Path, store: Path, detector: str) -> dict:
    """The baseline: the flow's task function, called in a plain loop."""
    from abc_memory.build import BuildConfig
    from abc_memory.store import MemoryStore
    from flows.build_flow import build_video, discover_inbox, load_encoder

    enc = load_encoder("default")
    MemoryStore.create(store, encoder_id=enc.id, embedding_dim=enc.dim)
    out = [build_video(j["path"], j["category"], str(store), detector=detector, encoder_id=enc.id,
                       config=BuildConfig()) for j in discover_inbox(inbox)]
    return {"counts": {"built": sum(1 for s in out if s["status"] == "built")}, "videos": out}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--clips", type=int, default=20)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--detector", choices=("builtin", "jsonl"), default="builtin",
                    help="builtin: the detector runs on every frame (the heavier, realistic case)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--runners", default="threads,dask,processes")
    ap.add_argument("--work", default=str(HERE / "work" / "flows"), help="scratch folder (git-ignored)")
    ap.add_argument("--name", default="flows", help="results name (benchmarks/results/<name>.json)")
    args = ap.parse_args(argv)

    os.environ.setdefault("DO_NOT_TRACK", "1")
    os.environ.setdefault("PREFECT_SERVER_ANALYTICS_ENABLED", "false")
    os.environ.setdefault("PREFECT_LOGGING_LEVEL", "WARNING")
    os.environ.setdefault("DASK_LOGGING__DISTRIBUTED", "warning")
    os.environ.setdefault("PREFECT_HOME", tempfile.mkdtemp(prefix="robo-abc-bench-prefect-"))
    from prefect.testing.utilities import prefect_test_harness
    from support.common import machine, write_results

    from flows.build_flow import build_memory_flow

    work = Path(args.work)
    inbox = _clips(work, args.clips, args.seed)
    load_start = os.getloadavg()
    n = sum(1 for c in inbox.iterdir() for _ in c.iterdir())
    stores = Path(tempfile.mkdtemp(prefix="stores-", dir=work))
    rows, tables = [], {}
    try:
        with prefect_test_harness(server_startup_timeout=120):
            def timed(name, fn, store):
                t0 = time.perf_counter()
                res = fn()
                wall = time.perf_counter() - t0
                tables[name] = _table(store)
                rows.append({"mode": name, "wall_s": round(wall, 2), "videos": n,
                             "built": res["counts"].get("built", 0), "cached": res["counts"].get("cached", 0),
                             "failed": res["counts"].get("failed", 0), "records": len(tables[name]),
                             "errors": [v.get("error") for v in res.get("videos", []) if v.get("status") == "failed"]})
                print(f"{name:18s} {wall:7.1f} s  {res['counts']}")

            timed("loop", lambda: _loop(inbox, stores / "loop", args.detector), stores / "loop")
            for r in [r for r in args.runners.split(",") if r]:
                s = stores / r
                timed(r, lambda r=r, s=s: build_memory_flow(str(inbox), str(s), runner=r, workers=args.workers,
                                                            detector=args.detector), s)
            s = stores / "threads-cached"
            shutil.copytree(stores / "threads", s)
            timed("threads (cached)", lambda: build_memory_flow(str(inbox), str(s), runner="threads",
                                                                workers=args.workers, detector=args.detector), s)
    finally:
        shutil.rmtree(stores, ignore_errors=True)
    base = rows[0]["wall_s"]
    for r in rows:
        r["speedup_vs_loop"] = round(base / r["wall_s"], 2) if r["wall_s"] else None
        r["same_memory_as_loop"] = tables[r["mode"]] == tables["loop"]
    load = {"start": [round(x, 1) for x in load_start], "end": [round(x, 1) for x in os.getloadavg()]}
    payload = {"benchmark": "flows", "seed": args.seed, "machine": {**machine(), "loadavg_1_5_15": load}, "clips": n, "workers": args.workers,
               "detector": args.detector, "clip_config": CLIP_KW, "results": rows}
    md = [f"# Flows benchmark: {n} synthetic clips, detector `{args.detector}`, {args.workers} workers",
          "", f"Machine: {payload['machine']}", "",
          "Wall time of one build of the whole inbox into a fresh store (flow runs include Prefect's own "
          "overhead: flow/task run records, result persistence, the run report; Dask includes starting "
          "the LocalCluster). Baseline: the same task function in a plain loop, in the same run. "
          f"Load average (1, 5, 15 min) at start {load['start']}, at end {load['end']}: on a shared 2-core "
          "machine other work competes, so parallel speed-ups are bounded by what is left.", "",
          "| mode | wall s | speed-up vs loop | built | cached | failed | records | same memory as loop |",
          "| --- | --- | --- | --- | --- | --- | --- | --- |"]
    md += [f"| {r['mode']} | {r['wall_s']} | {r['speedup_vs_loop']} | {r['built']} | {r['cached']} | "
           f"{r['failed']} | {r['records']} | {r['same_memory_as_loop']} |" for r in rows]
    for r in rows:  # a failed video is reported and rebuilt by the next run; say why it failed
        md += [f"- {r['mode']}: failed: {e}" for e in r["errors"]]
    write_results(args.name, payload, "\n".join(md))
    print("\n".join(md))
    return 0 if all(r["same_memory_as_loop"] for r in rows) else 1


if __name__ == "__main__":
    sys.exit(main())
