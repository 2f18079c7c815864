"""The store on S3-compatible object storage: a real S3 server (moto's server mode) on loopback, started
here; writers in separate processes, a SIGKILLed writer, DuckDB SQL and retrieval over ``s3://``."""

from __future__ import annotations

import os
import subprocess
import sys

import numpy as np
import pytest

from abc_memory.errors import StoreError
from abc_memory.store import MemoryStore, StoreConfig
from abc_memory.store.testing import random_records

DIM = 16


def new_store(root, **cfg) -> MemoryStore:
    return MemoryStore.create(root, encoder_id="test-encoder", embedding_dim=DIM, config=StoreConfig(**cfg))


def test_a_store_on_s3_appends_queries_and_travels_in_time(s3_root):
    store = new_store(s3_root)
    assert store.table_format == "delta" and str(store.root) == s3_root
    recs = random_records(30, dim=DIM, categories=["cup", "knife"], seed=1)
    store.append(recs[:20], rejects=[{"source_uri": "/v/a.mp4", "stage": "decode", "reason": "x"}],
                 sources=[{"source_uri": "/v/a.mp4", "source_hash": "h", "category": "cup", "records": 20,
                           "events": 21, "rejected": 1, "config_hash": "c", "pipeline_version": "p"}])
    store.append(recs[20:])
    assert store.append(recs).added == 0
    reader = MemoryStore.open(s3_root)
    assert reader.count() == 30 and reader.categories() == ["cup", "knife"]
    got = reader.sql("SELECT category, count(*) AS n FROM memory GROUP BY 1 ORDER BY 1").to_pylist()
    assert got == [{"category": c, "n": sum(r["category"] == c for r in recs)} for c in ("cup", "knife")]
    assert reader.seen_sources() == {"/v/a.mp4": "h"} and reader.rejects().num_rows == 1
    hits = reader.retrieve(recs[3]["embedding"], k=3)[0]
    assert hits[0].id == recs[3]["id"] and hits[0].score == pytest.approx(1.0, abs=1e-5)
    assert reader.load_crop(hits[0]).shape == (16, 16, 3)
    old = MemoryStore.open(s3_root, as_of=1)
    assert old.count() == 20
    assert [h["records"] for h in reader.history()[:2]] == [10, 20]
    store.save_config("abc", {"k": 1})
    assert reader.stored_configs()["abc"]["config"] == {"k": 1}


def test_journal_format_is_refused_on_s3(s3_root):
    with pytest.raises(StoreError, match="local folder"):
        new_store(s3_root, table_format="journal")


WRITER = """
import sys
from abc_memory.store import MemoryStore, StoreConfig
from abc_memory.store.testing import random_records
root, seed, batches = sys.argv[1], int(sys.argv[2]), int(sys.argv[3])
store = MemoryStore.create(root, encoder_id="test-encoder", embedding_dim=16, config=StoreConfig(part_max_bytes=4000))
recs = random_records(10 * batches, dim=16, categories=["cup", "knife"], seed=seed)
for b in range(batches):
    uri = f"/v/{seed}-{b}.mp4"
    store.append(recs[b * 10:(b + 1) * 10],
                 rejects=[{"source_uri": uri, "stage": "decode", "reason": "test"}],
                 sources=[{"source_uri": uri, "source_hash": "h", "category": "cup", "records": 10, "events": 11,
                           "rejected": 1, "config_hash": "c", "pipeline_version": "p"}])
print("done", flush=True)
"""


def _writer(root, seed, batches, crash_at=None):
    env = dict(os.environ)
    env.pop("ROBO_ABC_STORE_CRASH_AT", None)
    if crash_at:
        env["ROBO_ABC_STORE_CRASH_AT"] = crash_at
    return subprocess.Popen([sys.executable, "-c", WRITER, root, str(seed), str(batches)], env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE)


def test_writer_processes_at_once_on_s3_lose_nothing(s3_root):
    """No lock file exists on S3: the writers meet only in Delta's conditional-put commits. Two of them
    write the same records (seed 7): each record is stored once."""
    new_store(s3_root)
    procs = [_writer(s3_root, seed, 4) for seed in (7, 7, 8)]
    assert all(p.wait(timeout=300) == 0 for p in procs), [p.stderr.read().decode()[-1000:] for p in procs]
    store = MemoryStore.open(s3_root)
    assert store.count() == 80
    assert store.sql("SELECT count(DISTINCT id) AS n FROM memory").column("n")[0].as_py() == 80
    assert len(store.seen_sources()) == 8 and store.rejects().num_rows == 8


def test_a_sigkilled_writer_on_s3_then_a_rerun_completes(s3_root):
    new_store(s3_root)
    p = _writer(s3_root, 3, 1, crash_at="after_memory_commit")
    assert p.wait(timeout=120) == -9, p.stderr.read().decode()
    seen = MemoryStore.open(s3_root)
    assert seen.count() == 10 and seen.seen_sources() == {}
    assert _writer(s3_root, 3, 1).wait(timeout=120) == 0
    after = MemoryStore.open(s3_root)
    assert after.count() == 10 and after.rejects().num_rows == 1 and list(after.seen_sources()) == ["/v/3-0.mp4"]
    q = np.ones(DIM, np.float32)
    assert len(after.retrieve(q, k=20)[0]) == 10


def test_the_approximate_index_of_an_s3_store_lives_in_a_local_cache(s3_root, tmp_path, monkeypatch):
    """Segments are memory-mapped local files: for an s3:// store they go to $ROBO_ABC_INDEX_CACHE, and
    answer as exact search does."""
    monkeypatch.setenv("ROBO_ABC_INDEX_CACHE", str(tmp_path / "cache"))
    cfg = dict(ann_min_rows=300, ann_filter_exact_rows=50, ann_index="ivf")
    store = new_store(s3_root, **cfg)
    recs = random_records(900, dim=DIM, categories=["cup", "knife", "mug"], seed=5)
    for i in range(0, 900, 300):
        store.append(recs[i:i + 300])
    assert list((tmp_path / "cache").rglob("seg.json")), "the writer persisted segments locally"
    q = np.stack([r["embedding"] for r in recs[:10]])
    reader = MemoryStore.open(s3_root, config=StoreConfig(**cfg))
    got = reader.retrieve(q, k=5)
    assert reader._index_obj().ann is not None
    exact = MemoryStore.open(s3_root, config=StoreConfig(ann_index="exact")).retrieve(q, k=5)
    assert [row[0].id for row in got] == [r["id"] for r in recs[:10]]
    # forced IVF on structure-free random vectors is approximate (chance would be 5/900): most of the top-5 agree
    overlap = np.mean([len({h.id for h in a} & {h.id for h in b}) / 5 for a, b in zip(got, exact)])
    assert overlap >= 0.75
    assert reader.load_crop(got[0][0]).shape == (16, 16, 3)


def test_a_corrupt_object_is_named_and_quarantined_on_s3(s3_root):
    from abc_memory.store.check import check_store, quarantine

    store = new_store(s3_root)
    store.append(random_records(6, dim=DIM, categories=["cup"], seed=1))
    store.append(random_records(6, dim=DIM, categories=["knife"], seed=2))
    bad = store.part_files("memory", "knife")[0]
    bad.write_bytes(bad.read_bytes()[:100])  # truncated in place
    good, bads = check_store(MemoryStore.open(s3_root))
    assert [b.path for b in bads] == [str(bad.relative_to(store.root))] and len(good) == 1
    moved = quarantine(MemoryStore.open(s3_root, readonly=False), bads)
    assert moved and (store.root / moved[0]).exists() and not bad.exists()
    after = MemoryStore.open(s3_root)
    assert after.count() == 6 and after.categories() == ["cup"]
