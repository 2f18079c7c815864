"""The memory store: atomic commits, idempotent appends, category isolation, versions, corruption."""

from __future__ import annotations

import hashlib
import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from abc_memory.errors import StoreError, UserError
from abc_memory.store import MemoryStore, StoreConfig
from abc_memory.store.check import check_store, quarantine
from abc_memory.store.testing import random_records

DIM = 16
ENC = "test-encoder"


FORMATS = ["delta", "journal"]  # every general test runs on both table formats


def new_store(root, **cfg) -> MemoryStore:
    return MemoryStore.create(root, encoder_id=ENC, embedding_dim=DIM, config=StoreConfig(**cfg))


@pytest.fixture(params=FORMATS)
def fmt(request) -> str:
    return request.param


def digest_tree(folder: Path) -> dict[str, str]:
    return {
        str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(folder.rglob("*"))
        if p.is_file()
    }


def test_append_is_idempotent(tmp_path, fmt):
    store = new_store(tmp_path / "s", table_format=fmt)
    recs = random_records(40, dim=DIM, categories=["cup", "knife"])
    r1 = store.append(recs)
    assert (r1.added, r1.skipped) == (40, 0)
    before = digest_tree(tmp_path / "s" / "memory")
    r2 = store.append(recs)
    assert (r2.added, r2.skipped) == (0, 40)
    assert r2.files == []
    assert digest_tree(tmp_path / "s" / "memory") == before
    # duplicates inside one batch are stored once
    r3 = store.append(random_records(5, dim=DIM, seed=9) * 2)
    assert (r3.added, r3.skipped) == (5, 5)
    assert store.count() == 45


def test_new_category_leaves_existing_files_byte_identical(tmp_path, fmt):
    store = new_store(tmp_path / "s", table_format=fmt)
    store.append(random_records(30, dim=DIM, categories=["cup", "knife"]))
    before = digest_tree(tmp_path / "s" / "memory")
    store.append(random_records(10, dim=DIM, categories=["hammer"], seed=3))
    after = digest_tree(tmp_path / "s" / "memory")
    assert {k: v for k, v in after.items() if k in before} == before, "no existing file changed"
    # what is new: the hammer files, and (Delta) one more log entry
    assert all("category=hammer" in k or k.startswith("_delta_log/") for k in set(after) - set(before))
    assert any("category=hammer" in k for k in after)
    assert store.categories() == ["cup", "hammer", "knife"]


def test_rollover_and_compact(tmp_path, fmt):
    store = new_store(tmp_path / "s", part_max_bytes=4000, table_format=fmt)
    recs = random_records(60, dim=DIM, categories=["cup"])
    store.append(recs)
    parts = store.part_files("memory", "cup")
    assert len(parts) > 1, "a large batch rolls over into several part files"
    ids_before = sorted(r["id"] for r in store.sql("SELECT id FROM memory").to_pylist())
    store2 = new_store(tmp_path / "s", part_max_bytes=10**9, table_format=fmt)
    out = store2.compact("cup")
    assert out["merged"] == len(parts)
    assert len(store2.part_files("memory", "cup")) == 1
    assert sorted(r["id"] for r in store2.sql("SELECT id FROM memory").to_pylist()) == ids_before


def test_sources_and_rejects_tables(tmp_path, fmt):
    store = new_store(tmp_path / "s", table_format=fmt)
    store.append(
        random_records(4, dim=DIM),
        rejects=[{"source_uri": "/v/bad.mp4", "stage": "decode", "reason": "truncated", "frame": 12}],
        sources=[{"source_uri": "/v/good.mp4", "source_hash": "abc", "category": "cup", "records": 4,
                  "events": 5, "rejected": 1, "config_hash": "c", "pipeline_version": "p"}],
    )
    rej = store.rejects().to_pylist()
    assert rej[0]["reason"] == "truncated" and rej[0]["frame"] == 12 and rej[0]["created_at"] is not None
    assert store.seen_sources() == {"/v/good.mp4": "abc"}
    cats = store.sql("SELECT * FROM categories").to_pylist()
    assert cats[0]["name"] == "cup" and cats[0]["records"] == 4


def test_encoder_mismatch_refused(tmp_path, fmt):
    new_store(tmp_path / "s", table_format=fmt)
    with pytest.raises(StoreError, match="refusing"):
        MemoryStore.create(tmp_path / "s", encoder_id="other", embedding_dim=DIM)
    store = MemoryStore.open(tmp_path / "s", readonly=False)
    with pytest.raises(StoreError, match="embedded by"):
        store.append(random_records(2, dim=DIM, encoder_id="other"))
    store.append(random_records(2, dim=DIM))
    with pytest.raises(StoreError, match="cannot be compared"):
        store.retrieve(np.ones(DIM), encoder_id="other")
    with pytest.raises(StoreError, match="shape"):
        store.retrieve(np.ones(DIM + 1))


def test_newer_major_version_refused_with_instructions(tmp_path):
    new_store(tmp_path / "s")
    info = tmp_path / "s" / "meta" / "info.json"
    d = json.loads(info.read_text())
    d["format_version"], d["software_version"] = "3.0", "9.1.0"
    info.write_text(json.dumps(d))
    with pytest.raises(StoreError) as e:
        MemoryStore.open(tmp_path / "s")
    assert "format version 3.0" in str(e.value) and "9.1.0" in str(e.value) and "pip install" in str(e.value)


def test_missing_store_is_clear(tmp_path):
    with pytest.raises(StoreError, match="no memory store"):
        MemoryStore.open(tmp_path / "nothing")
    (tmp_path / "empty").mkdir()
    with pytest.raises(StoreError, match="meta/info.json"):
        MemoryStore.open(tmp_path / "empty")


def test_corrupt_part_named_and_quarantined(tmp_path, fmt):
    store = new_store(tmp_path / "s", table_format=fmt)
    store.append(random_records(10, dim=DIM, categories=["cup"]))
    store.append(random_records(10, dim=DIM, categories=["knife"], seed=2))
    bad = store.part_files("memory", "knife")[0]
    data = bad.read_bytes()
    bad.write_bytes(data[: len(data) // 2])  # truncated
    fresh = MemoryStore.open(tmp_path / "s")
    with pytest.raises(StoreError) as e:
        fresh.retrieve(np.ones(DIM), k=1)
    assert "category=knife" in str(e.value) and "robo-abc check" in str(e.value)
    good, bads = check_store(fresh)
    assert [b.path for b in bads] == [str(bad.relative_to(tmp_path / "s"))]
    moved = quarantine(MemoryStore.open(tmp_path / "s", readonly=False), bads)
    assert moved and (tmp_path / "s" / moved[0]).exists()
    after = MemoryStore.open(tmp_path / "s")
    assert after.count() == 10 and after.categories() == ["cup"]
    assert len(after.retrieve(np.ones(DIM), k=3)[0]) == 3


def test_retrieval_seen_unseen_and_exclusion(tmp_path, fmt):
    store = new_store(tmp_path / "s", table_format=fmt)
    recs = random_records(60, dim=DIM, categories=["cup", "knife", "mug"])
    store.append(recs)
    target = recs[7]
    hits = store.retrieve(target["embedding"], k=5)[0]
    assert hits[0].id == target["id"] and hits[0].score == pytest.approx(1.0, abs=1e-5)
    assert [h.score for h in hits] == sorted([h.score for h in hits], reverse=True)
    same = store.retrieve(target["embedding"], k=5, category="cup")[0]
    assert {h.category for h in same} == {"cup"}
    excl = store.retrieve(target["embedding"], k=5, exclude_sources=[target["source_uri"]])[0]
    assert target["source_uri"] not in {h.record["source_uri"] for h in excl}
    # brute force agrees
    mat = np.stack([r["embedding"] for r in recs])
    best = np.argsort(-(mat @ target["embedding"]))[:5]
    assert [h.id for h in hits] == [recs[i]["id"] for i in best]
    # batch of queries
    two = store.retrieve(np.stack([recs[1]["embedding"], recs[2]["embedding"]]), k=1)
    assert [h[0].id for h in two] == [recs[1]["id"], recs[2]["id"]]
    assert store.load_crop(hits[0]).shape == (16, 16, 3)


def test_reader_picks_up_new_commits(tmp_path, fmt):
    writer = new_store(tmp_path / "s", table_format=fmt)
    reader = MemoryStore.open(tmp_path / "s")
    assert reader.retrieve(np.ones(DIM), k=3) == [[]]
    writer.append(random_records(6, dim=DIM))
    assert len(reader.retrieve(np.ones(DIM), k=3)[0]) == 3
    reader.refresh()
    assert reader.count() == 6


def test_reader_reads_only_new_parts_and_reloads_after_compaction(tmp_path, fmt):
    writer = new_store(tmp_path / "s", table_format=fmt)
    reader = MemoryStore.open(tmp_path / "s", readonly=True)
    first = random_records(20, dim=DIM, categories=["cup", "knife"], seed=1)
    writer.append(first)
    q = np.stack([r["embedding"] for r in first[:3]])
    reader.retrieve(q, k=4)
    index = reader._index_obj()
    assert (index.loads, index.appends) == (1, 0)
    for i in range(3):  # three commits, one of them a new category
        writer.append(random_records(7, dim=DIM, categories=["cup", "mug" if i == 1 else "knife"], seed=10 + i))
        got = reader.retrieve(q, k=6, category="cup")
        assert index.loads == 1 and index.appends == i + 1, "a commit that only adds parts is read incrementally"
    fresh = MemoryStore.open(tmp_path / "s", readonly=True)
    for cat in (None, "cup", "mug"):
        a = reader.retrieve(q, k=6, category=cat)
        b = fresh.retrieve(q, k=6, category=cat)
        assert [[(h.id, round(h.score, 6)) for h in row] for row in a] == \
            [[(h.id, round(h.score, 6)) for h in row] for row in b]
    assert index.matrix.shape[0] == 41 and index.meta.num_rows == 41
    assert reader.load_crop(got[0][0]).shape == (16, 16, 3)
    new_store(tmp_path / "s", table_format=fmt).compact("cup")  # parts vanish: the next search reads everything again
    again = reader.retrieve(q, k=6)
    assert index.loads == 2
    assert [h.id for h in again[0]] == [h.id for h in fresh.retrieve(q, k=6)[0]]


def test_reader_bound_mid_commit_rebinds_when_the_writer_renames(tmp_path, monkeypatch):
    """A reader whose views were bound while a commit was between its journal and its renames
    (so to a part's temporary name) gets the committed rows, not a missing-file error."""
    import abc_memory.store.store as store_mod
    from abc_memory.store.sql import MissingPartError, run_sql

    writer = new_store(tmp_path / "s", table_format="journal")  # the journal's own rename race
    src = {"category": "cup", "records": 0, "events": 0, "rejected": 0, "config_hash": "c", "pipeline_version": "p"}
    writer.append(sources=[{**src, "source_uri": "/v/a.mp4", "source_hash": "a"}])
    reader = MemoryStore.open(tmp_path / "s")
    assert reader.seen_sources() == {"/v/a.mp4": "a"}
    bound = {}

    def at(name):
        if name == "after_journal":
            reader.connect()  # views bound now: the new part is still under its temporary name
            bound["con"] = reader._con
            bound["parts"] = [p.name for p in reader.part_files("sources")]

    monkeypatch.setattr(store_mod, "_crash_point", at)
    writer.append(sources=[{**src, "source_uri": "/v/b.mp4", "source_hash": "b"}])
    assert any(n.startswith(".tmp-") for n in bound["parts"])
    # the writer has renamed it since: those views now point at a file that is gone
    with pytest.raises(MissingPartError, match="No files found"):
        run_sql(bound["con"], "SELECT count(*) FROM sources")
    # the race window: the connection check passes on the stale views once
    real_connect, calls = reader.connect, []

    def stale_once():
        calls.append(1)
        return bound["con"] if len(calls) == 1 else real_connect()

    monkeypatch.setattr(reader, "connect", stale_once)
    assert reader.seen_sources() == {"/v/a.mp4": "a", "/v/b.mp4": "b"}
    assert len(calls) == 2


def test_bad_sql_is_a_user_error(tmp_path, fmt):
    store = new_store(tmp_path / "s", table_format=fmt)
    with pytest.raises(UserError, match="SQL error"):
        store.sql("SELEC 1")


# --------------------------------------------------------------- real processes
WRITER = textwrap.dedent(
    """
    import sys
    from abc_memory.store import MemoryStore, StoreConfig
    from abc_memory.store.testing import random_records
    root, fmt, seed, n, batches = sys.argv[1], sys.argv[2], int(sys.argv[3]), int(sys.argv[4]), int(sys.argv[5])
    store = MemoryStore.create(root, encoder_id="test-encoder", embedding_dim=16,
                               config=StoreConfig(part_max_bytes=3000, table_format=fmt))
    recs = random_records(n * batches, dim=16, categories=["cup", "knife", "mug"], seed=seed)
    for b in range(batches):
        store.append(recs[b * n:(b + 1) * n],
                     rejects=[{"source_uri": f"s{seed}-{b}", "stage": "decode", "reason": "test"}])
    print("done", flush=True)
    """
)


def run_writer(root, fmt, seed, n, batches, crash_at=None, wait=True):
    env = dict(os.environ)
    if crash_at:
        env["ROBO_ABC_STORE_CRASH_AT"] = crash_at
    p = subprocess.Popen([sys.executable, "-c", WRITER, str(root), fmt, str(seed), str(n), str(batches)], env=env,
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    if wait:
        p.wait(timeout=120)
    return p


@pytest.mark.parametrize("crash_at", ["after_tmp", "after_journal", "after_first_rename", "before_journal_delete"])
def test_sigkill_mid_append_is_all_or_nothing(tmp_path, crash_at):
    """Format 1.x (journal): a batch is all or nothing. Format 2.x's guarantee is tested in test_delta.py."""
    root = tmp_path / "s"
    new_store(root, table_format="journal").append(random_records(9, dim=DIM, categories=["cup"], seed=100))
    p = run_writer(root, "journal", seed=1, n=60, batches=1, crash_at=crash_at)
    assert p.returncode == -9, p.stderr.read().decode()
    reader = MemoryStore.open(root)
    n_mem = reader.count()
    n_rej = reader.rejects().num_rows
    all_or_none = {(9, 0), (69, 1)}
    assert (n_mem, n_rej) in all_or_none
    # what a reader sees before recovery is what the store holds after it
    writer = MemoryStore.open(root, readonly=False)
    assert (writer.count(), writer.rejects().num_rows) == (n_mem, n_rej)
    assert not list((root / "meta" / "txn").glob("*.json"))
    assert not list(root.rglob(".tmp-*"))
    if crash_at != "after_tmp":
        assert n_mem == 69  # the journal was written: the commit happened
    else:
        assert n_mem == 9
    # and the store keeps working
    run_writer(root, "journal", seed=1, n=60, batches=1)
    assert MemoryStore.open(root).count() == 69


def test_sigkill_at_random_time(tmp_path, fmt):
    import time

    root = tmp_path / "s"
    new_store(root, table_format=fmt)
    p = run_writer(root, fmt, seed=4, n=30, batches=40, wait=False)
    time.sleep(2.5)
    p.kill()
    p.wait()
    store = MemoryStore.open(root, readonly=False)
    n = store.count()
    assert n % 30 == 0, f"{n} records: a batch was half-stored"
    if fmt == "journal":
        assert store.rejects().num_rows == n // 30
    else:  # memory commits before its side rows: a kill between them leaves the last batch's reject out
        assert store.rejects().num_rows in (n // 30, n // 30 - 1)


def test_two_processes_appending_lose_nothing(tmp_path, fmt):
    root = tmp_path / "s"
    new_store(root, table_format=fmt)
    a = run_writer(root, fmt, seed=11, n=20, batches=6, wait=False)
    b = run_writer(root, fmt, seed=12, n=20, batches=6, wait=False)
    assert a.wait(timeout=120) == 0 and b.wait(timeout=120) == 0, (a.stderr.read(), b.stderr.read())
    store = MemoryStore.open(root)
    assert store.count() == 240
    assert store.sql("SELECT count(DISTINCT id) AS n FROM memory").column("n")[0].as_py() == 240
    assert store.rejects().num_rows == 12
