"""Top-5 retrieval from the store (exact and approximate index) against numpy brute force, in the same run.

For each store size ``n`` and data kind, a store of 512-d unit vectors over 50
categories is built once (reused from benchmarks/work when its marker matches),
its approximate index is built from scratch (``build_s``), and the queries run
unfiltered and filtered to the query's category in a *fresh process* per
(index, filter): ``cold_ms`` is open + first query there (OS page cache warm,
except for ``store-ann-uncached``), ``rss_mb`` its peak resident memory (VmHWM; pages
of memory-mapped index files it touched count). ``recall_at_5`` is against the
numpy baseline on the same vectors.

Data kinds:

* ``uniform``: i.i.d. random unit vectors, random queries (today's benchmark). No
  neighbour structure at all: a query's 5th neighbour is barely closer than a
  random row (cosine ~0.19 vs 0 +- 0.044 at 1M), the worst case for any index.
* ``clustered``: a CLIP-like model: a common direction (cosine ~0.5 between any
  two rows), a direction per category, within-category variation on a rank-16
  latent, small isotropic noise; queries are fresh draws (unseen objects of known
  categories; top-1 cosine ~0.91, median 0.5).

Indexes: ``numpy`` (in-memory matrix, the baseline), ``store-exact``
(``ann_index="exact"``: the in-memory matrix loaded from Parquet, as before),
``store-ann`` (``ann_index="auto"``: the persisted index of abc_memory/store/ann.py),
``store-ann-uncached`` (the same, its files evicted from the OS page cache first).
Writes benchmarks/results/retrieval.json and retrieval.md.

    python benchmarks/retrieval.py [--sizes 10000,100000] [--queries 200] [--data uniform,clustered]
"""

from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
from support.common import WORK, machine, pct, provenance, write_results  # noqa: E402

from abc_memory.store import MemoryStore, StoreConfig  # noqa: E402
from abc_memory.store.retrieval import topk_rows  # noqa: E402
from abc_memory.store.testing import random_records  # noqa: E402

DIM = 512
N_CATEGORIES = 50
K = 5
CHUNK = 20000  # records per append (a multiple of N_CATEGORIES: chunk row i is category i % 50)
STORE_FORMAT = 3  # 3: Delta Lake tables (store format 2.x). Bump when the way a benchmark store is made changes (its marker then no longer matches)
GOAL_P50_MS, GOAL_RECALL, GOAL_COLD_MS = 5.0, 0.95, 1000.0
GOAL_COMMIT_SLOWDOWN_MS = 50.0  # a commit of 100 records makes the next query at most this much slower
COMMIT_RECORDS, COMMIT_REPS = 100, 3
ORIGIN: dict[tuple[str, int], str] = {}  # how each benchmark store was made (its build_s means that)


# ---------------------------------------------------------------- data
def clustered_embeddings(cats: np.ndarray, seed: int, rank: int = 16) -> np.ndarray:
    """CLIP-like unit vectors: shares of squared norm 0.5 common, 0.25 category, 0.2 rank-16 latent, 0.05 noise."""
    model = np.random.default_rng(12345)  # the model itself, the same for every store and every query
    g = model.standard_normal(DIM)
    g *= np.sqrt(0.5) / np.linalg.norm(g)
    mu = model.standard_normal((N_CATEGORIES, DIM))
    mu *= np.sqrt(0.25) / np.linalg.norm(mu, axis=1, keepdims=True)
    basis = model.standard_normal((N_CATEGORIES, DIM, rank)) * np.sqrt(0.2 / (DIM * rank))
    rng = np.random.default_rng(seed)
    z = rng.standard_normal((len(cats), rank))
    out = np.empty((len(cats), DIM), np.float32)
    for c in np.unique(cats):
        m = cats == c
        out[m] = g + mu[c] + z[m] @ basis[c].T + rng.standard_normal((int(m.sum()), DIM)) * np.sqrt(0.05 / DIM)
    out /= np.linalg.norm(out, axis=1, keepdims=True)
    return out


def ensure_store(data: str, n: int) -> tuple[Path, float]:
    """The benchmark store for (data, n), built unless a finished one with the same recipe is there."""
    root = WORK / f"retrieval-{data}-{n}"
    marker = WORK / f"retrieval-{data}-{n}.json"
    want = {"format": STORE_FORMAT, "data": data, "n": n, "seed": n, "dim": DIM, "categories": N_CATEGORIES,
            "chunk": CHUNK}
    if marker.exists() and root.exists():
        got = json.loads(marker.read_text())
        if {k: got.get(k) for k in want} == want:
            print(f"reusing {root} (built in {got['build_s']} s)", flush=True)
            ORIGIN[(data, n)] = (f"format {got['migrated_from']} appends, migrated in place in {got['migrate_s']} s"
                                 if got.get("migrated_from") else "Delta appends")
            return root, got["build_s"]
    shutil.rmtree(root, ignore_errors=True)
    marker.unlink(missing_ok=True)
    cats = [f"cat{i:02d}" for i in range(N_CATEGORIES)]
    # the index is built (and timed) separately below
    store = MemoryStore.create(root, encoder_id="bench-random", embedding_dim=DIM,
                               config=StoreConfig(ann_index="exact"))
    t0 = time.perf_counter()
    for c, i in enumerate(range(0, n, CHUNK)):
        m = min(CHUNK, n - i)
        recs = random_records(m, dim=DIM, categories=cats, seed=n + c, encoder_id="bench-random")
        if data == "clustered":
            emb = clustered_embeddings(np.arange(m) % N_CATEGORIES, seed=n + c)
            for r, e in zip(recs, emb):
                r["embedding"] = e
        store.append(recs)
        print(f"  {data} n={n}: {i + m} records, {time.perf_counter() - t0:.0f} s", flush=True)
    build_s = round(time.perf_counter() - t0, 1)
    ORIGIN[(data, n)] = "Delta appends"
    marker.write_text(json.dumps({**want, "build_s": build_s}) + "\n")
    return root, build_s


def read_matrix(root: Path) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(embeddings, ids, categories) straight from the part files: the baseline's in-memory array."""
    import duckdb

    store = MemoryStore.open(root)
    parts = [str(p) for p in store.part_files("memory")]
    t = duckdb.connect().sql(
        f"SELECT id, category, embedding::FLOAT[{DIM}] AS e FROM read_parquet({parts!r})").to_arrow_table()
    mat = t.column("e").combine_chunks().values.to_numpy(zero_copy_only=False).reshape(-1, DIM)
    return (np.ascontiguousarray(mat, np.float32), np.array(t.column("id").to_pylist()),
            np.array(t.column("category").to_pylist()))


def make_queries(data: str, nq: int, seed: int) -> tuple[np.ndarray, list[str]]:
    rng = np.random.default_rng(seed)
    qcat = rng.integers(0, N_CATEGORIES, nq)
    if data == "clustered":
        q = clustered_embeddings(qcat, seed=10_000_000 + seed)
    else:
        q = rng.standard_normal((nq, DIM)).astype(np.float32)
        q /= np.linalg.norm(q, axis=1, keepdims=True)
    return q, [f"cat{c:02d}" for c in qcat]


# ---------------------------------------------------------------- workers (fresh processes)
def peak_rss_mb(field: str = "VmHWM") -> float:
    """VmHWM (peak resident) of this process; ru_maxrss would include the parent's high-water mark, kept
    across exec. Resident pages of memory-mapped files count: this kernel maps page-cache folios of up
    to 2 MB per touched row. ``RssAnon``: private memory now."""
    for line in open("/proc/self/status"):
        if line.startswith(field + ":"):
            return round(int(line.split()[1]) / 1024, 1)
    return float("nan")


def worker_build(root: str) -> dict:
    shutil.rmtree(Path(root) / "index", ignore_errors=True)
    t0 = time.perf_counter()
    info = MemoryStore.open(root, readonly=False).build_index()
    return {"build_s": round(time.perf_counter() - t0, 2), "build_rss_mb": peak_rss_mb(), **info}


def drop_cached(folder: Path) -> None:
    """Evict one folder's files from the OS page cache (clean pages only; nothing else is touched)."""
    import os

    for p in folder.rglob("*"):
        if p.is_file():
            fd = os.open(p, os.O_RDONLY)
            try:
                os.posix_fadvise(fd, 0, 0, os.POSIX_FADV_DONTNEED)
            finally:
                os.close(fd)


def worker_query(root: str, mode: str, qfile: str, filtered: bool) -> dict:
    d = np.load(qfile)
    q, cats = d["q"], list(d["cats"])
    if mode == "auto-uncached":
        drop_cached(Path(root) / "index")
        mode = "auto"
    t0 = time.perf_counter()
    store = MemoryStore.open(root, readonly=True, config=StoreConfig(ann_index=mode))
    store.retrieve(q[0], k=K, category=cats[0] if filtered else None)
    cold_ms = (time.perf_counter() - t0) * 1e3
    times, ids = [], []
    for qi, c in zip(q, cats):
        t = time.perf_counter()
        hits = store.retrieve(qi, k=K, category=c if filtered else None)[0]
        times.append((time.perf_counter() - t) * 1e3)
        ids.append([h.id for h in hits])
        if filtered:
            assert all(h.category == c for h in hits)
    return {"cold_ms": round(cold_ms, 1), "times": times, "ids": ids, "rss_mb": peak_rss_mb(),
            "load_avg": round(__import__("os").getloadavg()[0], 2),
            "anon_mb": peak_rss_mb("RssAnon")}


def worker_commit(root: str, qfile: str) -> dict:
    """A serving reader and a writer on one store: the reader's query just before a commit of 100 records
    and the first one after it (the reader picks the commit up on that query)."""
    d = np.load(qfile)
    q = d["q"]
    reader = MemoryStore.open(root, readonly=True, config=StoreConfig(ann_index="auto"))
    writer = MemoryStore.open(root, readonly=False, config=StoreConfig(ann_index="auto"))
    for qi in q[:20]:
        reader.retrieve(qi, k=K)
    cats = [f"cat{i:02d}" for i in range(N_CATEGORIES)]
    reps = []
    for rep in range(COMMIT_REPS):
        before = []
        for qi in q[20 + 10 * rep:25 + 10 * rep]:
            t = time.perf_counter()
            reader.retrieve(qi, k=K)
            before.append((time.perf_counter() - t) * 1e3)
        recs = random_records(COMMIT_RECORDS, dim=DIM, categories=cats, seed=10**9 + rep, encoder_id="bench-random")
        t = time.perf_counter()
        writer.append(recs)
        commit_s = time.perf_counter() - t
        after = []
        for qi in q[25 + 10 * rep:27 + 10 * rep]:
            t = time.perf_counter()
            hits = reader.retrieve(qi, k=K)[0]
            after.append((time.perf_counter() - t) * 1e3)
        assert reader.count() == writer.count(), "the reader saw the commit"
        reps.append({"before_ms": round(before[-1], 2), "after_ms": round(after[0], 2),
                     "second_after_ms": round(after[1], 2), "commit_s": round(commit_s, 3),
                     "slowdown_ms": round(after[0] - before[-1], 2), "hits": len(hits)})
    return {"reps": reps, "version": getattr(reader, "version", None)}


def run_worker(*args: str) -> dict:
    out = subprocess.run([sys.executable, __file__, "--worker", *args], capture_output=True, text=True)
    if out.returncode != 0:
        raise RuntimeError(f"worker {args} failed:\n{out.stderr[-4000:]}")
    return json.loads(out.stdout.strip().splitlines()[-1])


# ---------------------------------------------------------------- the run
def recall(got: list[list[str]], truth: list[list[str]]) -> float:
    return float(np.mean([len(set(g) & set(t)) / K for g, t in zip(got, truth)]))


def bench_one(data: str, n: int, nq: int, seed: int) -> list[dict]:
    root, store_build_s = ensure_store(data, n)
    mat, ids, cat_arr = read_matrix(root)
    q, qcats = make_queries(data, nq, seed)
    qfile = WORK / f"retrieval-queries-{data}-{n}.npz"
    np.savez(qfile, q=q, cats=np.array(qcats))
    by_cat = {c: np.flatnonzero(cat_arr == c) for c in set(qcats)}
    sub = {c: np.ascontiguousarray(mat[r]) for c, r in by_cat.items()}
    truth, numpy_ms = {}, {}
    for filtered in (False, True):
        ms, tr = [], []
        for qi, c in zip(q, qcats):
            t = time.perf_counter()
            top = topk_rows(qi[None, :] @ (sub[c] if filtered else mat).T, K)[0]
            ms.append((time.perf_counter() - t) * 1e3)
            tr.append(list(ids[by_cat[c][top]] if filtered else ids[top]))
        truth[filtered], numpy_ms[filtered] = tr, ms
    del mat, sub
    built = run_worker("build", str(root))
    print(f"  {data} n={n}: index built in {built['build_s']} s: {built}", flush=True)
    rows = []
    for filtered in (False, True):
        rows.append({"data": data, "n": n, "index": "numpy", "kind": "exact", "filtered": filtered,
                     "recall_at_5": 1.0, "p50_ms": round(pct(numpy_ms[filtered], 50), 3),
                     "p95_ms": round(pct(numpy_ms[filtered], 95), 3), "cold_ms": None, "rss_mb": None,
                     "anon_mb": None,
                     "build_s": None, "queries": nq})
        # the index first, while its files are as fresh in the page cache as after any build; then the same
        # with its files evicted from the page cache (a server started after a reboot); then the exact path
        for index, mode in (("store-ann", "auto"), ("store-ann-uncached", "auto-uncached"),
                            ("store-exact", "exact")):
            w = run_worker("query", str(root), mode, str(qfile), "1" if filtered else "0")
            ann = index.startswith("store-ann")
            rows.append({
                "data": data, "n": n, "index": index,
                "kind": (built["kind"] if ann and n > StoreConfig().ann_min_rows else "exact"),
                "nprobe": built.get("nprobe") if ann else None,
                "filtered": filtered, "recall_at_5": round(recall(w["ids"], truth[filtered]), 4),
                "p50_ms": round(pct(w["times"], 50), 3), "p95_ms": round(pct(w["times"], 95), 3),
                "cold_ms": w["cold_ms"], "rss_mb": w["rss_mb"], "anon_mb": w["anon_mb"],
                "build_s": built["build_s"] if ann else store_build_s, "queries": nq,
                "load_avg": w["load_avg"],
            })
            print(f"  {rows[-1]}", flush=True)
    for r in rows:
        if r["index"].startswith("store-ann"):
            r["build_rss_mb"] = built["build_rss_mb"]
            r["nlist"] = built.get("nlist")
    # a commit while serving, on a hard-linked copy of the store (its files are immutable: the copy costs no
    # data, and the benchmark store stays as its marker says)
    copy = WORK / f"retrieval-{data}-{n}-commit"
    shutil.rmtree(copy, ignore_errors=True)
    subprocess.run(["cp", "-al", str(root), str(copy)], check=True)
    try:
        w = run_worker("commit", str(copy), str(qfile))
    finally:
        shutil.rmtree(copy, ignore_errors=True)
    slow = sorted(r["slowdown_ms"] for r in w["reps"])
    rows.append({"data": data, "n": n, "index": "store-ann+commit", "kind": built["kind"], "filtered": False,
                 "commit_records": COMMIT_RECORDS, "commit_reps": w["reps"],
                 "slowdown_ms_median": slow[len(slow) // 2], "slowdown_ms_max": slow[-1],
                 "commit_s_median": sorted(r["commit_s"] for r in w["reps"])[len(slow) // 2]})
    print(f"  {rows[-1]}", flush=True)
    for r in rows:
        r["store_origin"] = ORIGIN.get((data, n), "")
    return rows


def goal_lines(rows: list[dict]) -> list[str]:
    out = []
    for data in dict.fromkeys(r["data"] for r in rows):
        g = [r for r in rows if r["data"] == data and r["n"] == 1_000_000 and r["index"] == "store-ann"]
        un = next((r for r in g if not r["filtered"]), None)
        if un is None:
            out.append(f"- {data}: n = 1,000,000 not measured in this run.")
            continue
        ok = un["p50_ms"] <= GOAL_P50_MS and un["recall_at_5"] >= GOAL_RECALL
        cold = max(r["cold_ms"] for r in g) <= GOAL_COLD_MS
        out.append(f"- {data}, 1M unfiltered p50 <= {GOAL_P50_MS:g} ms at recall@5 >= {GOAL_RECALL}: "
                   f"{'met' if ok else 'NOT met'} (p50 {un['p50_ms']} ms, recall {un['recall_at_5']}, "
                   f"index {un['kind']}).")
        out.append(f"- {data}, 1M cold open + first query <= {GOAL_COLD_MS:g} ms: {'met' if cold else 'NOT met'} "
                   f"({', '.join(str(r['cold_ms']) for r in g)} ms unfiltered, filtered).")
        u = [r for r in rows if r["data"] == data and r["n"] == 1_000_000 and r["index"] == "store-ann-uncached"]
        if u:
            ok_u = max(r["cold_ms"] for r in u) <= GOAL_COLD_MS
            out.append(f"- {data}, the same with the index files out of the page cache: "
                       f"{'met' if ok_u else 'NOT met'} ({', '.join(str(r['cold_ms']) for r in u)} ms; "
                       f"p50 {', '.join(str(r['p50_ms']) for r in u)} ms).")
    for r in rows:
        if r["index"] == "store-ann+commit" and r["n"] == 1_000_000:
            ok = r["slowdown_ms_max"] <= GOAL_COMMIT_SLOWDOWN_MS
            out.append(f"- {r['data']}, 1M: a commit of {COMMIT_RECORDS} records makes the next query <= "
                       f"{GOAL_COMMIT_SLOWDOWN_MS:g} ms slower: {'met' if ok else 'NOT met'} "
                       f"(max {r['slowdown_ms_max']} ms over {len(r['commit_reps'])} commits).")
    return out


def main() -> int:
    if len(sys.argv) > 1 and sys.argv[1] == "--worker":
        kind, rest = sys.argv[2], sys.argv[3:]
        if kind == "build":
            res = worker_build(*rest)
        elif kind == "commit":
            res = worker_commit(*rest)
        else:
            res = worker_query(rest[0], rest[1], rest[2], rest[3] == "1")
        print(json.dumps(res))
        return 0
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", default="10000,100000")
    ap.add_argument("--queries", type=int, default=200)
    ap.add_argument("--data", default="uniform,clustered")
    ap.add_argument("--seed", type=int, default=0, help="query seed")
    args = ap.parse_args()
    rows = []
    for data in args.data.split(","):
        for n in [int(s) for s in args.sizes.split(",")]:
            rows += bench_one(data, n, args.queries, args.seed)
    md = ["# Retrieval benchmark", "", f"Machine: {machine()}", "",
          "Top-5, 512-d, 50 categories; filtered = the query's category. cold = fresh process: open + first "
          "query (OS page cache warm). rss = that process's peak resident memory, mapped index files "
          "included; anon = its private memory at the end. build_s: store-ann = index build from scratch, "
          "store-exact = the store's appends. Another engineer's jobs shared the 2 CPUs (1-min load average "
          "at the end of each run in the JSON, `load_avg`).", "",
          "| data | n | index | kind | filtered | recall@5 | p50 ms | p95 ms | cold ms | rss MB | anon MB "
          "| build s |",
          "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    commits = [r for r in rows if r["index"] == "store-ann+commit"]
    for r in [r for r in rows if r["index"] != "store-ann+commit"]:
        kind = r["kind"] + (f" nprobe {r['nprobe']}/{r.get('nlist')}" if r.get("nprobe") else "")
        md.append(f"| {r['data']} | {r['n']} | {r['index']} | {kind} | {r['filtered']} | {r['recall_at_5']} | "
                  f"{r['p50_ms']} | {r['p95_ms']} | {r['cold_ms'] if r['cold_ms'] is not None else '-'} | "
                  f"{r['rss_mb'] if r['rss_mb'] is not None else '-'} | "
                  f"{r['anon_mb'] if r['anon_mb'] is not None else '-'} | "
                  f"{r['build_s'] if r['build_s'] is not None else '-'} |")
    md += ["", f"A commit of {COMMIT_RECORDS} records while serving (a reader and a writer process on a "
           "hard-linked copy of the store; the reader's last query before each commit against its first after):",
           "", "| data | n | kind | commit s (median) | slowdown ms median | max | before / after ms per rep |",
           "|---|---|---|---|---|---|---|"]
    for r in commits:
        reps = "; ".join(f"{x['before_ms']} / {x['after_ms']}" for x in r["commit_reps"])
        md.append(f"| {r['data']} | {r['n']} | {r['kind']} | {r['commit_s_median']} | {r['slowdown_ms_median']} | "
                  f"{r['slowdown_ms_max']} | {reps} |")
    md += ["", "Goals (store-ann):", *goal_lines(rows)]
    payload = {**provenance(args.seed, "store records: seed n + append index; queries: --seed"),
               "machine": machine(), "rows": rows}
    write_results("retrieval", payload, "\n".join(md))
    print("\n".join(md))
    return 0


if __name__ == "__main__":
    sys.exit(main())
