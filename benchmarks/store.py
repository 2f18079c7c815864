"""Store write and scan speed: Delta Lake tables (format 2.x) locally and on an S3 server, against the
journalled store (format 1.x) in the same run.

The workload is memory building's: one commit per video (``--batch`` records, 512-d embeddings and a
small PNG crop each, 10 categories, a sources row and a reject row with each commit), ``--records`` in
all. Then SQL over the result, each in a fresh store handle (cold: open + bind + run) and repeated on it
(warm): a group-by over the light columns, and a full scan that touches every embedding.

Backends: ``journal-local`` (the baseline) and ``delta-local``, interleaved commit by commit and SQL run
by SQL run (a shared machine's load falls on both), then ``delta-s3`` (a moto S3 server this script
starts on loopback; skipped with --no-s3). The S3 row pays an HTTP round trip per object, so it measures
the client and a local server, not a network.

    python benchmarks/store.py [--records 20000] [--batch 200] [--no-s3]

Writes benchmarks/results/store.json and store.md.
"""

from __future__ import annotations

import argparse
import os
import shutil
import socket
import subprocess
import sys
import time
import uuid
from pathlib import Path

from support.common import WORK, machine, pct, provenance, write_results  # noqa: E402

from abc_memory.store import MemoryStore, StoreConfig  # noqa: E402
from abc_memory.store.testing import random_records  # noqa: E402

DIM = 512
CATS = [f"cat{i}" for i in range(10)]
GOAL_RATIO = 1.5  # Delta locally no worse than 1.5x the journalled store (issue 15)
QUERIES = {
    "group_by": "SELECT category, count(*) AS n, avg(blur_score) AS b FROM memory GROUP BY 1 ORDER BY 1",
    "embedding_scan": "SELECT count(*) AS n FROM memory WHERE list_extract(embedding, 1) > 0",
    "sources_join": "SELECT s.category, count(*) AS n FROM memory_light m JOIN sources s USING (source_uri) "
                    "GROUP BY 1",
}


def start_s3() -> tuple[subprocess.Popen, dict]:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    proc = subprocess.Popen([str(Path(sys.executable).with_name("moto_server")), "-H", "127.0.0.1", "-p", str(port)],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    env = {"AWS_ENDPOINT_URL": f"http://127.0.0.1:{port}", "AWS_ACCESS_KEY_ID": "bench",
           "AWS_SECRET_ACCESS_KEY": "bench", "AWS_REGION": "us-east-1", "AWS_ALLOW_HTTP": "true"}
    os.environ.update(env)
    import boto3

    client = boto3.client("s3", endpoint_url=env["AWS_ENDPOINT_URL"])
    for _ in range(200):
        try:
            client.create_bucket(Bucket="robo-abc-bench")
            return proc, env
        except Exception:  # noqa: BLE001 - still starting
            time.sleep(0.1)
    proc.kill()
    raise RuntimeError("moto_server did not start")


def batches(n: int, batch: int, seed: int):
    for b, i in enumerate(range(0, n, batch)):
        m = min(batch, n - i)
        uri = f"synthetic://video-{seed}-{b}"
        recs = random_records(m, dim=DIM, categories=CATS, seed=seed * 100_000 + b, encoder_id="bench",
                              source_prefix=uri)
        for r in recs:
            r["source_uri"] = uri
        yield recs, [{"source_uri": uri, "stage": "contact", "reason": "no_clear_frame", "frame": 7}], \
            [{"source_uri": uri, "source_hash": f"h{b}", "category": recs[0]["category"], "records": m,
              "events": m + 1, "rejected": 1, "config_hash": "c", "pipeline_version": "p"}]


def bench(backends: list[tuple[str, object]], n: int, batch: int, seed: int, reps: int) -> list[dict]:
    """One row per ``(name, root)`` of ``backends``, measured interleaved: every commit and every SQL run goes
    to each backend in turn (the order alternating), so a load that comes and goes on a shared machine falls
    on all of them alike rather than on whichever ran while it lasted."""
    work = list(batches(n, batch, seed))  # records made before the clock starts
    cfgs = {name: StoreConfig(table_format="journal" if name.startswith("journal") else "delta", ann_index="exact")
            for name, _ in backends}
    roots = dict(backends)
    stores = {name: MemoryStore.create(root, encoder_id="bench", embedding_dim=DIM, config=cfgs[name])
              for name, root in backends}

    def turns(i: int) -> list[str]:
        names = [name for name, _ in backends]
        return names if i % 2 == 0 else names[::-1]

    commit_s: dict[str, list[float]] = {name: [] for name in roots}
    for i, (recs, rej, src) in enumerate(work):
        for name in turns(i):
            t = time.perf_counter()
            stores[name].append(recs, rejects=rej, sources=src)
            commit_s[name].append(time.perf_counter() - t)
    rows = {}
    for name in roots:
        total = sum(commit_s[name])
        rows[name] = {"backend": name, "records": n, "batch": batch, "commits": len(work),
                      "append_records_per_s": round(n / total, 1), "append_s": round(total, 2),
                      "commit_p50_ms": round(pct(commit_s[name], 50) * 1e3, 1),
                      "commit_p95_ms": round(pct(commit_s[name], 95) * 1e3, 1),
                      "last_commit_ms": round(commit_s[name][-1] * 1e3, 1)}
        # a second writer process's view: re-appending the last batch adds nothing (ids merged)
        t = time.perf_counter()
        again = MemoryStore.open(roots[name], readonly=False, config=cfgs[name]).append(work[-1][0])
        rows[name]["reappend_ms"] = round((time.perf_counter() - t) * 1e3, 1)
        assert again.added == 0, again
    for qname, q in QUERIES.items():
        cold: dict[str, list[float]] = {name: [] for name in roots}
        warm: dict[str, list[float]] = {name: [] for name in roots}
        got = {}
        for rep in range(reps):
            for name in turns(rep):
                t = time.perf_counter()
                s = MemoryStore.open(roots[name], config=cfgs[name])
                got[name] = s.sql(q)
                cold[name].append(time.perf_counter() - t)
                for _ in range(3):
                    t = time.perf_counter()
                    s.sql(q)
                    warm[name].append(time.perf_counter() - t)
        for name in roots:
            rows[name][f"sql_{qname}_cold_ms"] = round(pct(cold[name], 50) * 1e3, 1)
            rows[name][f"sql_{qname}_warm_ms"] = round(pct(warm[name], 50) * 1e3, 1)
            rows[name][f"sql_{qname}_rows"] = got[name].num_rows
    for name in roots:
        s = MemoryStore.open(roots[name], config=cfgs[name])
        assert s.count() == n, (name, s.count())
        rows[name]["data_files"] = len(s.all_part_files())
    return [rows[name] for name, _ in backends]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--records", type=int, default=20_000)
    ap.add_argument("--batch", type=int, default=200, help="records per commit (one video's)")
    ap.add_argument("--reps", type=int, default=3, help="cold SQL runs per query")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--no-s3", action="store_true", help="skip the S3 row")
    args = ap.parse_args()
    base = WORK / "store-bench"
    shutil.rmtree(base, ignore_errors=True)
    base.mkdir(parents=True)
    rows = []
    proc = None
    try:
        # the goal's two local backends interleaved; the S3 row (no goal, slow) after them
        groups = [[("journal-local", base / "journal"), ("delta-local", base / "delta")]]
        if not args.no_s3:
            proc, _ = start_s3()
            groups.append([("delta-s3", f"s3://robo-abc-bench/{uuid.uuid4().hex[:8]}/store")])
        for group in groups:
            print(f"{' + '.join(name for name, _ in group)}: {args.records} records in commits of {args.batch} "
                  "...", flush=True)
            rows += bench(group, args.records, args.batch, args.seed, args.reps)
            for r in rows[-len(group):]:
                print(f"  {r}", flush=True)
    finally:
        if proc is not None:
            proc.kill()
        shutil.rmtree(base, ignore_errors=True)
    ref = rows[0]
    goals = []
    for r in rows[1:]:
        r["append_vs_journal"] = round(ref["append_records_per_s"] / r["append_records_per_s"], 2)
        for name in QUERIES:
            r[f"sql_{name}_cold_vs_journal"] = round(r[f"sql_{name}_cold_ms"] / ref[f"sql_{name}_cold_ms"], 2)
        if r["backend"] == "delta-local":
            worst = max([r["append_vs_journal"], *[r[f"sql_{q}_cold_vs_journal"] for q in QUERIES]])
            goals.append(f"- delta-local no worse than {GOAL_RATIO}x journal-local (append time, cold SQL): "
                         f"{'met' if worst <= GOAL_RATIO else 'NOT met'} (worst ratio {worst}).")
    md = ["# Store benchmark: Delta Lake tables vs the journalled store", "",
          f"Machine: {machine()}", "",
          f"{args.records} records of 512-d embeddings + 16x16 PNG crops in commits of {args.batch} (one video "
          "each, with a sources and a reject row), 10 categories. SQL: fresh store handle each cold run "
          "(open + bind views + query); warm = the same handle again. Ratios are time against journal-local "
          "(> 1: slower). The two local backends run interleaved (each commit and each SQL run to both in turn, "
          "alternating which goes first): a passing load falls on both. records/s is over the time in "
          "append calls. The S3 server is moto on loopback: client cost, no network.", "",
          "| backend | records/s | commit p50 ms | p95 ms | last commit ms | re-append ms | files "
          + "".join(f"| {q} cold ms | warm ms " for q in QUERIES) + "| append x journal |",
          "|---" * (7 + 2 * len(QUERIES) + 1) + "|"]
    for r in rows:
        md.append(f"| {r['backend']} | {r['append_records_per_s']} | {r['commit_p50_ms']} | {r['commit_p95_ms']} | "
                  f"{r['last_commit_ms']} | {r['reappend_ms']} | {r['data_files']} "
                  + "".join(f"| {r[f'sql_{q}_cold_ms']} | {r[f'sql_{q}_warm_ms']} " for q in QUERIES)
                  + f"| {r.get('append_vs_journal', 1.0)} |")
    md += ["", "Goals:", *goals]
    payload = {**provenance(args.seed, "records: seed * 100000 + commit index"), "machine": machine(),
               "records": args.records, "batch": args.batch, "rows": rows}
    write_results("store", payload, "\n".join(md))
    print("\n".join(md))
    return 0


if __name__ == "__main__":
    sys.exit(main())
