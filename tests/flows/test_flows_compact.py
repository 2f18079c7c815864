"""The compaction flow: small files merged per category while a writer appends, readers never see a
half-compacted state, vacuum after it, and the command line around it."""

from __future__ import annotations

import subprocess
import sys
import textwrap

import numpy as np

from abc_memory.store import MemoryStore, StoreConfig
from abc_memory.store.testing import random_records

DIM = 16
WRITER = textwrap.dedent(
    """
    import sys
    from abc_memory.store import MemoryStore
    from abc_memory.store.testing import random_records
    store = MemoryStore.open(sys.argv[1], readonly=False)
    for b in range(12):
        store.append(random_records(5, dim=16, categories=["cup"], seed=1000 + b))
    """
)


def _small_store(root, commits=10):
    store = MemoryStore.create(root, encoder_id="test-encoder", embedding_dim=DIM, config=StoreConfig())
    for s in range(commits):
        recs = random_records(6, dim=DIM, categories=["cup", "knife"], seed=s)
        store.append(recs, rejects=[{"source_uri": recs[0]["source_uri"], "stage": "decode", "reason": "x"}],
                     sources=[{"source_uri": recs[0]["source_uri"], "source_hash": f"h{s}", "category": "cup",
                               "records": 6, "events": 7, "rejected": 1, "config_hash": "c",
                               "pipeline_version": "p"}])
    return store


def test_compaction_flow_while_a_writer_appends(prefect_api, tmp_path):
    from flows.compact_flow import compact_memory_flow, small_files

    store = _small_store(tmp_path / "s")
    n0 = store.count()
    reader = MemoryStore.open(tmp_path / "s", as_of=store.version)  # a reader holding the version before
    q = np.stack([r["embedding"] for r in random_records(3, dim=DIM, seed=4)])
    want = [[h.id for h in row] for row in reader.retrieve(q, k=5)]
    assert min(small_files(store).values()) >= 8
    writer = subprocess.Popen([sys.executable, "-c", WRITER, str(tmp_path / "s")], stderr=subprocess.PIPE)
    out = compact_memory_flow(str(tmp_path / "s"), min_files=8, vacuum=False)
    assert writer.wait(timeout=180) == 0, writer.stderr.read().decode()[-1500:]
    assert set(out["compacted"]) == {"cup", "knife"}
    assert out["tables_compacted"] == {"sources": 10, "rejects": 10}
    after = MemoryStore.open(tmp_path / "s")
    assert after.count() == n0 + 60, "nothing the writer added was lost to the merge"
    assert after.sql("SELECT count(*) - count(DISTINCT id) AS d FROM memory").column("d")[0].as_py() == 0
    assert len(after.part_files("memory", "knife")) == 1 and len(after.part_files("sources")) == 1
    assert len(after.seen_sources()) == 10 and after.rejects().num_rows == 10
    # the old version is still whole: its files stay until vacuum
    assert [[h.id for h in row] for row in reader.retrieve(q, k=5)] == want
    ops = [h["operation"] for h in after.history()]
    assert ops.count("compact") == 2 and ops.count("append") == 10 + 12
    # vacuum with no retention: the merged-away files go, the latest version reads the same
    out2 = compact_memory_flow(str(tmp_path / "s"), min_files=100, vacuum=True, retention_hours=0)
    assert out2["compacted"] == {} and out2["vacuumed"]["memory"] >= 20
    assert MemoryStore.open(tmp_path / "s").count() == n0 + 60


def test_compact_command_help_and_errors(tmp_path):
    from robo_abc.cli import main

    assert main(["flows", "compact", "--store", str(tmp_path / "none")]) == 2
    _small_store(tmp_path / "s", commits=2)
    assert main(["flows", "compact", "--store", str(tmp_path / "s"), "--min-files", "1"]) == 2
