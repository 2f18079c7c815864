"""Top-5 retrieval from the store against numpy brute force on an in-memory array, in the same run.

Stores of random unit vectors (512-d) spread over 50 categories; each query is
timed unfiltered and filtered to one category. The first query after opening a
store (which loads the embeddings) is reported separately as ``cold_ms``.
Writes benchmarks/results/retrieval.json and retrieval.md.

    python benchmarks/retrieval.py [--sizes 10000,100000] [--queries 200]
"""

from __future__ import annotations

import argparse
import shutil
import sys
import time
from pathlib import Path

import numpy as np
from support.common import WORK, machine, pct, write_results  # noqa: E402

from abc_memory.store import MemoryStore  # noqa: E402
from abc_memory.store.retrieval import topk_rows  # noqa: E402
from abc_memory.store.testing import random_records  # noqa: E402

DIM = 512
N_CATEGORIES = 50
K = 5


def build_store(root: Path, n: int, seed: int) -> tuple[MemoryStore, np.ndarray, list[str]]:
    if root.exists():
        shutil.rmtree(root)
    cats = [f"cat{i:02d}" for i in range(N_CATEGORIES)]
    store = MemoryStore.create(root, encoder_id="bench-random", embedding_dim=DIM)
    recs = random_records(n, dim=DIM, categories=cats, seed=seed, encoder_id="bench-random")
    for i in range(0, n, 20000):
        store.append(recs[i:i + 20000])
    mat = np.stack([r["embedding"] for r in recs])
    return store, mat, [r["category"] for r in recs]


def numpy_topk(mat: np.ndarray, q: np.ndarray, rows: np.ndarray | None) -> np.ndarray:
    sub = mat if rows is None else mat[rows]
    return topk_rows((q[None, :] @ sub.T), K)[0]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", default="10000,100000")
    ap.add_argument("--queries", type=int, default=200)
    args = ap.parse_args()
    rng = np.random.default_rng(0)
    rows_out = []
    for n in [int(s) for s in args.sizes.split(",")]:
        root = WORK / f"retrieval-{n}"
        t0 = time.perf_counter()
        _, mat, cats = build_store(root, n, seed=n)
        build_s = time.perf_counter() - t0
        cat_arr = np.array(cats)
        queries = rng.standard_normal((args.queries, DIM)).astype(np.float32)
        queries /= np.linalg.norm(queries, axis=1, keepdims=True)
        for filtered in (False, True):
            store = MemoryStore.open(root)
            category = "cat07" if filtered else None
            t0 = time.perf_counter()
            store.retrieve(queries[0], k=K, category=category)
            cold_ms = (time.perf_counter() - t0) * 1e3
            rows = np.flatnonzero(cat_arr == "cat07") if filtered else None
            store_ms, numpy_ms, agree = [], [], 0
            for q in queries:
                t0 = time.perf_counter()
                hits = store.retrieve(q, k=K, category=category)[0]
                store_ms.append((time.perf_counter() - t0) * 1e3)
                t0 = time.perf_counter()
                # numpy baseline: the filter as a boolean mask over an in-memory category array
                r = np.flatnonzero(cat_arr == category) if filtered else None
                top = numpy_topk(mat, q, r)
                numpy_ms.append((time.perf_counter() - t0) * 1e3)
                ids = top if rows is None else rows[top]
                agree += [h.score for h in hits] == [float(x) for x in (mat[ids] @ q)] or np.allclose(
                    [h.score for h in hits], mat[ids] @ q, atol=1e-5)
            row = {
                "n": n,
                "filtered": filtered,
                "store_p50_ms": round(pct(store_ms, 50), 3),
                "store_p95_ms": round(pct(store_ms, 95), 3),
                "numpy_p50_ms": round(pct(numpy_ms, 50), 3),
                "numpy_p95_ms": round(pct(numpy_ms, 95), 3),
                "ratio": round(pct(store_ms, 50) / pct(numpy_ms, 50), 3),
                "cold_ms": round(cold_ms, 1),
                "queries": args.queries,
                "same_results_as_numpy": agree == args.queries,
                "build_s": round(build_s, 1),
            }
            rows_out.append(row)
            print(row, flush=True)
    goal = next(r for r in rows_out if r["n"] == 100000 and not r["filtered"]) if any(
        r["n"] == 100000 for r in rows_out) else None
    md = ["# Retrieval benchmark", "", f"Machine: {machine()}", "",
          "| n | filtered | store p50 ms | numpy p50 ms | ratio | cold ms | same results |",
          "|---|---|---|---|---|---|---|"]
    for r in rows_out:
        md.append(f"| {r['n']} | {r['filtered']} | {r['store_p50_ms']} | {r['numpy_p50_ms']} | {r['ratio']} | "
                  f"{r['cold_ms']} | {r['same_results_as_numpy']} |")
    if goal:
        ok = goal["ratio"] <= 1.5 and goal["store_p50_ms"] <= 50
        md += ["", f"Goal at n=100,000 unfiltered (ratio <= 1.5, store p50 <= 50 ms): {'met' if ok else 'NOT met'}."]
    from support.common import provenance

    payload = {**provenance(None, "random records seeded by the store size n"), "rows": rows_out}
    write_results("retrieval", payload, "\n".join(md))
    return 0


if __name__ == "__main__":
    sys.exit(main())
