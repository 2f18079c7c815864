"""Format 2.x (Delta Lake tables): versions, time travel, history, reruns after SIGKILL, lock-free writers,
compaction and vacuum, migration of a 1.x store."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap
import time
from datetime import UTC, datetime

import numpy as np
import pytest

from abc_memory.errors import StoreError
from abc_memory.store import MemoryStore, StoreConfig
from abc_memory.store.migrate import migrate_to_delta
from abc_memory.store.testing import random_records

DIM = 16
ENC = "test-encoder"


def new_store(root, **cfg) -> MemoryStore:
    return MemoryStore.create(root, encoder_id=ENC, embedding_dim=DIM, config=StoreConfig(**cfg))


def test_a_new_store_is_delta_tables_any_delta_reader_opens(tmp_path):
    from deltalake import DeltaTable

    store = new_store(tmp_path / "s")
    assert store.table_format == "delta" and store.info.format_version == "2.0"
    store.append(random_records(12, dim=DIM, categories=["cup", "mug"]))
    dt = DeltaTable(str(tmp_path / "s" / "memory"))
    assert dt.metadata().partition_columns == ["category"]
    assert dt.to_pyarrow_dataset().count_rows() == 12
    # every data file is a plain Parquet file that carries its own category
    import pyarrow.parquet as pq

    for p in store.part_files("memory"):
        assert set(pq.read_table(p, columns=["category"]).column("category").to_pylist()) == \
            {p.parent.name.split("=", 1)[1]}


def test_versions_as_of_and_history(tmp_path):
    store = new_store(tmp_path / "s")
    v0 = store.version
    a = random_records(5, dim=DIM, categories=["cup"], seed=1)
    store.append(a)
    mid = datetime.now(UTC)
    # deltalake resolves a time to a version at a coarser grain than datetime.now: once, on a fresh-clone CI
    # run, `as_of=mid` read the commit made right after `mid` (12 records, not 5). 50 ms apart, the two
    # commits are told apart whatever that grain (milliseconds, file times)
    time.sleep(0.05)
    store.append(random_records(7, dim=DIM, categories=["knife"], seed=2))
    assert store.version == v0 + 2
    old = MemoryStore.open(tmp_path / "s", as_of=v0 + 1)
    assert old.count() == 5 and old.categories() == ["cup"] and old.version == v0 + 1
    assert old.sql("SELECT count(*) AS n FROM memory").column("n")[0].as_py() == 5
    hits = old.retrieve(a[0]["embedding"], k=20)[0]
    assert {h.category for h in hits} == {"cup"} and len(hits) == 5
    assert MemoryStore.open(tmp_path / "s", as_of=mid.isoformat()).count() == 5
    assert MemoryStore.open(tmp_path / "s", as_of=str(v0)).count() == 0
    with pytest.raises(StoreError, match="read-only"):
        old.append(random_records(1, dim=DIM, seed=9))
    with pytest.raises(StoreError, match="no version 99"):
        MemoryStore.open(tmp_path / "s", as_of=99)
    with pytest.raises(StoreError, match="did not exist at"):
        MemoryStore.open(tmp_path / "s", as_of="2020-01-01")
    with pytest.raises(StoreError, match="neither a version"):
        MemoryStore.open(tmp_path / "s", as_of="last tuesday")
    hist = store.history()
    assert [h["version"] for h in hist[:2]] == [v0 + 2, v0 + 1]
    assert hist[0]["operation"] == "append" and hist[0]["records"] == 7 and hist[0]["categories"] == ["knife"]
    assert hist[1]["records"] == 5 and hist[1]["sources"]


def test_a_commit_of_side_rows_only_reaches_readers(tmp_path):
    writer = new_store(tmp_path / "s")
    reader = MemoryStore.open(tmp_path / "s")
    assert reader.seen_sources() == {}
    src = {"source_uri": "/v/a.mp4", "source_hash": "h", "category": "cup", "records": 0, "events": 1,
           "rejected": 1, "config_hash": "c", "pipeline_version": "p"}
    writer.append(sources=[src])
    assert reader.seen_sources() == {"/v/a.mp4": "h"}


def test_same_rows_twice_add_nothing_anywhere(tmp_path):
    store = new_store(tmp_path / "s")
    recs = random_records(8, dim=DIM)
    side = dict(rejects=[{"source_uri": "/v/a.mp4", "stage": "decode", "reason": "x", "frame": 3}],
                sources=[{"source_uri": "/v/a.mp4", "source_hash": "h", "category": "cup", "records": 8,
                          "events": 9, "rejected": 1, "config_hash": "c", "pipeline_version": "p"}])
    store.append(recs, **side)
    v = store.version
    again = store.append(recs, **side)
    assert again.added == 0 and again.skipped == 8 and again.rejects == 0 and again.sources == 0
    assert store.version == v and store.rejects().num_rows == 1 and store.sources().num_rows == 1


# --------------------------------------------------------------- real processes
BATCH = textwrap.dedent(
    """
    import sys
    from abc_memory.store import MemoryStore, StoreConfig
    from abc_memory.store.testing import random_records
    root, seed = sys.argv[1], int(sys.argv[2])
    store = MemoryStore.create(root, encoder_id="test-encoder", embedding_dim=16,
                               config=StoreConfig(part_max_bytes=3000))
    uri = f"/v/clip{seed}.mp4"
    recs = random_records(40, dim=16, categories=["cup", "knife"], seed=seed)
    for r in recs:
        r["source_uri"] = uri
    store.append(
        recs,
        rejects=[{"source_uri": uri, "stage": "contact", "reason": "no_clear_frame", "frame": f} for f in (3, 3, 9)],
        progress=[{"source_uri": uri, "source_hash": "h", "category": "cup", "config_hash": "c",
                   "pipeline_version": "p", "detector": "d", "encoder_id": "test-encoder", "labels_hash": "l",
                   "upto_frame": 100, "events_done": 4, "events": 4, "records": 40, "rejected": 3}],
        sources=[{"source_uri": uri, "source_hash": "h", "category": "cup", "records": 40, "events": 43,
                  "rejected": 3, "config_hash": "c", "pipeline_version": "p"}],
    )
    print("done", flush=True)
    """
)


def run_batch(root, seed, crash_at=None, wait=True):
    env = dict(os.environ)
    env.pop("ROBO_ABC_STORE_CRASH_AT", None)
    if crash_at:
        env["ROBO_ABC_STORE_CRASH_AT"] = crash_at
    p = subprocess.Popen([sys.executable, "-c", BATCH, str(root), str(seed)], env=env,
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    if wait:
        p.wait(timeout=120)
    return p


def snapshot(store) -> dict:
    def rows(t):
        return sorted(json.dumps({k: v for k, v in r.items() if k != "created_at"}, default=str, sort_keys=True)
                      for r in t.to_pylist())

    return {"ids": sorted(store.sql("SELECT id FROM memory").column("id").to_pylist()),
            "rejects": rows(store.rejects()), "sources": rows(store.sources()),
            "progress": rows(store.sql("SELECT * FROM progress"))}


@pytest.fixture(scope="module")
def clean_batch(tmp_path_factory):
    root = tmp_path_factory.mktemp("clean") / "s"
    new_store(root).append(random_records(9, dim=DIM, categories=["cup"], seed=100))
    assert run_batch(root, seed=1).returncode == 0
    return snapshot(MemoryStore.open(root))


@pytest.mark.parametrize("crash_at", ["after_files", "after_memory_commit", "after_rejects_commit",
                                      "after_progress_commit"])
def test_sigkill_at_every_step_then_a_rerun_completes_without_duplicates(tmp_path, crash_at, clean_batch):
    root = tmp_path / "s"
    new_store(root).append(random_records(9, dim=DIM, categories=["cup"], seed=100))
    p = run_batch(root, seed=1, crash_at=crash_at)
    assert p.returncode == -9, p.stderr.read().decode()
    seen = MemoryStore.open(root)
    assert seen.count() in (9, 49), "memory is one commit: all of the batch's records or none"
    assert "/v/clip1.mp4" not in seen.seen_sources(), "the sources row comes last: the clip is not done"
    assert seen.count() == (9 if crash_at == "after_files" else 49)
    # the builder's rerun of an unfinished source: the same append again
    assert run_batch(root, seed=1).returncode == 0
    assert snapshot(MemoryStore.open(root)) == clean_batch
    assert MemoryStore.open(root).sql("SELECT count(*) - count(DISTINCT id) AS d FROM memory").column("d")[0] \
        .as_py() == 0


def test_writers_of_one_category_at_once_conflict_and_retry_without_duplicates(tmp_path):
    """No lock file: the two writers' commits to the same categories conflict in Delta's own check, and
    the loser re-reads the committed ids and retries. Overlapping batches (the same seed) end once each."""
    root = tmp_path / "s"
    new_store(root)
    procs = [run_batch(root, seed=s, wait=False) for s in (5, 5, 6, 6)]
    assert all(p.wait(timeout=180) == 0 for p in procs), [p.stderr.read().decode()[-800:] for p in procs]
    store = MemoryStore.open(root)
    assert store.count() == 80
    assert store.sql("SELECT count(DISTINCT id) AS n FROM memory").column("n")[0].as_py() == 80
    assert sorted(store.seen_sources()) == ["/v/clip5.mp4", "/v/clip6.mp4"]


def test_compact_keeps_old_versions_until_vacuum(tmp_path):
    store = new_store(tmp_path / "s", part_max_bytes=3000)
    for s in range(3):
        store.append(random_records(10, dim=DIM, categories=["cup"], seed=s))
    before = store.version
    files_before = store.part_files("memory", "cup")
    q = random_records(1, dim=DIM, seed=0)[0]["embedding"]
    hits_before = [h.id for h in store.retrieve(q, k=5)[0]]
    out = new_store(tmp_path / "s", part_max_bytes=10**9).compact("cup")
    store.refresh()
    assert out["merged"] == len(files_before) > 1 and len(store.part_files("memory", "cup")) == 1
    assert store.history(1)[0]["operation"] == "compact"
    assert [h.id for h in MemoryStore.open(tmp_path / "s").retrieve(q, k=5)[0]] == hits_before
    old = MemoryStore.open(tmp_path / "s", as_of=before)
    assert old.count() == 30 and all(p.exists() for p in old.part_files("memory"))
    deleted = store.vacuum(retention_hours=0)
    assert len(deleted["memory"]) == len(files_before)
    assert MemoryStore.open(tmp_path / "s").count() == 30
    assert not any(p.exists() for p in files_before)


def test_migrate_a_journal_store_in_place(tmp_path):
    root = tmp_path / "s"
    old = new_store(root, table_format="journal", part_max_bytes=3000)
    recs = random_records(30, dim=DIM, categories=["cup", "knife"], seed=3)
    old.append(recs[:20], rejects=[{"source_uri": "/v/a.mp4", "stage": "decode", "reason": "x"}],
               sources=[{"source_uri": "/v/a.mp4", "source_hash": "h", "category": "cup", "records": 20,
                         "events": 21, "rejected": 1, "config_hash": "c", "pipeline_version": "p"}])
    old.append(recs[20:])
    q = np.stack([r["embedding"] for r in recs[:3]])
    want = [[h.id for h in row] for row in old.retrieve(q, k=4)]
    files = sorted(str(p) for p in old.all_part_files())
    want_sql = old.sql("SELECT category, count(*) AS n FROM memory GROUP BY 1 ORDER BY 1").to_pylist()
    with pytest.raises(StoreError, match="migrate"):
        MemoryStore.open(root, as_of=0)
    out = migrate_to_delta(root)
    assert out["migrated"] and out["records"] == 30 and out["files"]["sources"] == 1
    new = MemoryStore.open(root, readonly=False)
    assert new.table_format == "delta" and new.info.format_version == "2.0"
    assert sorted(str(p) for p in new.all_part_files()) == files, "no data file copied or rewritten"
    assert [[h.id for h in row] for row in new.retrieve(q, k=4)] == want
    assert new.sql("SELECT category, count(*) AS n FROM memory GROUP BY 1 ORDER BY 1").to_pylist() == want_sql
    assert new.seen_sources() == {"/v/a.mp4": "h"} and new.rejects().num_rows == 1
    assert new.history()[0]["operation"] == "migrate"
    assert new.append(recs).added == 0  # ids carried over: nothing twice
    assert migrate_to_delta(root)["migrated"] is False


def test_a_killed_migration_leaves_the_old_store(tmp_path):
    root = tmp_path / "s"
    new_store(root, table_format="journal").append(random_records(10, dim=DIM, categories=["cup"]))
    code = ("import sys; from abc_memory.store.migrate import migrate_to_delta; migrate_to_delta(sys.argv[1])")
    env = {**os.environ, "ROBO_ABC_STORE_CRASH_AT": "migrate_after_memory"}
    p = subprocess.run([sys.executable, "-c", code, str(root)], env=env, capture_output=True, timeout=120)
    assert p.returncode == -9
    store = MemoryStore.open(root)
    assert store.table_format == "journal" and store.count() == 10
    assert migrate_to_delta(root)["migrated"] and MemoryStore.open(root).count() == 10


def test_files_another_delta_engine_wrote_read_the_same(tmp_path):
    """delta-rs's own OPTIMIZE writes files without the partition column (and with other string types):
    the store reads the category from the log and the path, and answers as before."""
    from deltalake import DeltaTable

    from abc_memory.store.check import check_store

    store = new_store(tmp_path / "s")
    recs = random_records(24, dim=DIM, categories=["cup", "knife"], seed=8)
    for i in range(0, 24, 6):
        store.append(recs[i:i + 6])
    q = np.stack([r["embedding"] for r in recs[:4]])
    want = [[h.id for h in row] for row in store.retrieve(q, k=4, category="cup")]
    want_sql = store.sql("SELECT category, count(*) AS n FROM memory GROUP BY 1 ORDER BY 1").to_pylist()
    DeltaTable(str(tmp_path / "s" / "memory")).optimize.compact()
    other = MemoryStore.open(tmp_path / "s")
    import pyarrow.parquet as pq

    assert all("category" not in pq.read_schema(p).names for p in other.part_files("memory"))
    assert other.count() == 24 and other.categories() == ["cup", "knife"]
    assert other.sql("SELECT category, count(*) AS n FROM memory GROUP BY 1 ORDER BY 1").to_pylist() == want_sql
    assert [[h.id for h in row] for row in other.retrieve(q, k=4, category="cup")] == want
    assert {h.category for h in other.retrieve(q[0], k=10)[0]} <= {"cup", "knife"}
    assert check_store(other)[1] == []
    assert MemoryStore.open(tmp_path / "s", readonly=False).append(recs).added == 0
