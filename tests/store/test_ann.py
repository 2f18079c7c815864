"""The approximate index beside the table: recall, filters, incremental appends, persistence, rebuilds."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
import textwrap

import numpy as np
import pytest

from abc_memory.store import MemoryStore, StoreConfig
from abc_memory.store.testing import random_records

DIM = 32
ENC = "test-encoder"
CATS = ["cup", "knife", "mug", "pan"]
MIN_ROWS = 1000  # small thresholds: the tests' few thousand records use the approximate index
FILTER_ROWS = 250


def clustered(n: int, seed: int, cats=None) -> np.ndarray:
    """Unit vectors with neighbour structure (common + category + rank-4 latent + noise), like CLIP's."""
    model = np.random.default_rng(7)
    g = model.standard_normal(DIM) * np.sqrt(0.5 / DIM)
    mu = model.standard_normal((len(CATS), DIM)) * np.sqrt(0.25 / DIM)
    basis = model.standard_normal((len(CATS), DIM, 4)) * np.sqrt(0.2 / (DIM * 4))
    rng = np.random.default_rng(seed)
    cats = np.arange(n) % len(CATS) if cats is None else np.asarray(cats)
    out = g + mu[cats] + np.einsum("ndr,nr->nd", basis[cats], rng.standard_normal((n, 4)))
    out += rng.standard_normal((n, DIM)) * np.sqrt(0.05 / DIM)
    return (out / np.linalg.norm(out, axis=1, keepdims=True)).astype(np.float32)


def records(n: int, seed: int, structured: bool = True) -> list[dict]:
    recs = random_records(n, dim=DIM, categories=CATS, seed=seed)
    if structured:
        for r, e in zip(recs, clustered(n, seed=1000 + seed)):
            r["embedding"] = e
    return recs


def cfg(**kw) -> StoreConfig:
    return StoreConfig(**{"ann_min_rows": MIN_ROWS, "ann_filter_exact_rows": FILTER_ROWS, **kw})


def writer(root, **kw) -> MemoryStore:
    return MemoryStore.create(root, encoder_id=ENC, embedding_dim=DIM, config=cfg(**kw))


def reader(root, **kw) -> MemoryStore:
    return MemoryStore.open(root, readonly=True, config=cfg(**kw))


def exact_topk(recs: list[dict], q: np.ndarray, k: int = 5, category=None, exclude=()) -> list[list[str]]:
    keep = [r for r in recs if (category is None or r["category"] == category) and r["source_uri"] not in exclude]
    mat = np.stack([r["embedding"] for r in keep])
    q = q / np.linalg.norm(q, axis=1, keepdims=True)
    top = np.argsort(-(q @ mat.T), axis=1, kind="stable")[:, :k]
    return [[keep[j]["id"] for j in row] for row in top]


def recall(hits, truth) -> float:
    return float(np.mean([len({h.id for h in hs} & set(t)) / len(t) for hs, t in zip(hits, truth)]))


def queries(n: int = 60, seed: int = 99) -> np.ndarray:
    return clustered(n, seed=seed, cats=np.random.default_rng(seed).integers(0, len(CATS), n))


@pytest.fixture
def built(tmp_path):
    """6000 structured records in 3 commits, indexed by the writer as it commits (trained on the first 3000:
    calibration picks an IVF nprobe there; on fewer rows it may keep the search exact)."""
    root = tmp_path / "s"
    w = writer(root)
    recs = []
    for b, n in enumerate((3000, 1500, 1500)):
        batch = records(n, seed=b)
        w.append(batch)
        recs += batch
    return root, w, recs


def test_below_threshold_is_the_exact_path(tmp_path):
    root = tmp_path / "s"
    recs = records(600, seed=1)
    writer(root).append(recs)
    q = queries(20)
    a = reader(root).retrieve(q, k=5, category=None)
    b = MemoryStore.open(root, config=StoreConfig(ann_index="exact")).retrieve(q, k=5)
    assert [[(h.id, h.score, h.record) for h in r] for r in a] == [[(h.id, h.score, h.record) for h in r] for r in b]
    s = reader(root)
    s.retrieve(q, k=5, category="cup", exclude_sources=[recs[0]["source_uri"]])
    assert s._index_obj().ann is None and s._index_obj().loads == 1
    assert not (root / "index").exists()


def test_recall_against_exact_and_the_same_records(built):
    root, _, recs = built
    s = reader(root)
    q = queries(100)
    hits = s.retrieve(q, k=5)
    ann = s._index_obj().ann
    assert ann is not None and not ann.family.exact and ann.family.nprobe >= 1
    assert s._index_obj().loads == 0, "no matrix is loaded above the threshold"
    # measured 1.0 on these vectors; the calibration target is 0.98
    assert recall(hits, exact_topk(recs, q)) >= 0.95
    by_id = {r["id"]: r for r in recs}
    for h in hits[0]:
        assert h.score == pytest.approx(float(by_id[h.id]["embedding"] @ (q[0] / np.linalg.norm(q[0]))), abs=1e-5)
    exact = MemoryStore.open(root, config=StoreConfig(ann_index="exact")).retrieve(q[:1], k=5)[0]
    got = {h.id: h.record for h in hits[0]}
    for h in exact:
        if h.id in got:
            assert got[h.id] == h.record, "a hit carries the same record as on the exact path"
    assert s.load_crop(hits[0][0]).shape == (16, 16, 3)
    assert s._index_obj().crop_bytes(recs[-1]["id"]) == recs[-1]["crop"]  # not a recent hit: found by scan


def test_category_filter_and_exclusion(built):
    root, _, recs = built
    q = queries(30)
    # 1500 rows per category, above the threshold: IVF with a row-range selector
    s = reader(root)
    hits = s.retrieve(q, k=5, category="mug")
    assert all(h.category == "mug" for row in hits for h in row) and all(len(row) == 5 for row in hits)
    assert recall(hits, exact_topk(recs, q, category="mug")) >= 0.95
    excl = tuple(sorted({h.record["source_uri"] for row in hits[:3] for h in row}))
    again = s.retrieve(q, k=5, category="mug", exclude_sources=excl)
    assert not {h.record["source_uri"] for row in again for h in row} & set(excl)
    assert all(h.category == "mug" for row in again for h in row)
    un = s.retrieve(q, k=5, exclude_sources=excl)
    assert not {h.record["source_uri"] for row in un for h in row} & set(excl)
    assert recall(un, exact_topk(recs, q, exclude=excl)) >= 0.95
    # a threshold above the category's rows: exact over its contiguous rows, the same ids as brute force
    small = reader(root, ann_filter_exact_rows=1600)
    got = small.retrieve(q, k=5, category="cup", exclude_sources=excl)
    assert [[h.id for h in row] for row in got] == exact_topk(recs, q, category="cup", exclude=excl)
    assert small.retrieve(q[:1], k=5, category="nothing") == [[]]


def test_incremental_append_reads_only_new_parts(built):
    root, w, recs = built
    wi = w._index_obj().ann
    assert wi.trains == 1 and wi.rows_read == 6000, "trained once when the threshold was crossed"
    assert not wi.family.exact
    long_lived = reader(root)
    long_lived.retrieve(queries(1), k=5)
    li = long_lived._index_obj().ann
    assert (li.rows_read, li.trains) == (0, 0), "a reader opens the persisted segments, reads no Parquet"
    more = records(500, seed=7)
    w.append(more)
    assert wi.rows_read == 6500 and wi.trains == 1, "a commit reads and indexes its own rows only"
    target = more[3]
    hit = long_lived.retrieve(target["embedding"], k=1)[0][0]
    assert hit.id == target["id"] and hit.score == pytest.approx(1.0, abs=1e-5)
    assert li.rows_read == 0, "the writer persisted the new segment; the reader maps it"
    assert long_lived._index_obj().loads == 0


def test_persisted_index_reused_by_fresh_open(built):
    root, _, recs = built
    s = reader(root)
    hits = s.retrieve(queries(20), k=5)
    ann = s._index_obj().ann
    assert (ann.rows_read, ann.trains, ann.segments_built) == (0, 0, 0)
    assert ann.segments_loaded == len(ann.segments) >= 1
    assert all(seg.path is not None and isinstance(seg.emb, np.memmap) for seg in ann.segments)
    assert recall(hits, exact_topk(recs, queries(20))) >= 0.95


def test_readonly_reader_builds_in_memory_and_writes_nothing(tmp_path):
    root = tmp_path / "s"
    recs = records(3000, seed=3)
    writer(root, ann_index="exact").append(recs)  # a store made without an index
    s = reader(root)
    hits = s.retrieve(queries(30), k=5)
    ann = s._index_obj().ann
    assert ann.rows_read == 3000 and ann.trains == 1 and not ann.persist
    assert not (root / "index").exists()
    assert recall(hits, exact_topk(recs, queries(30))) >= 0.95
    # "always": a read-only opener may keep the derived index where the folder is writable
    r2 = reader(root, ann_persist="always")
    r2.retrieve(queries(1), k=5)
    assert (root / "index").is_dir()
    r3 = reader(root)
    r3.retrieve(queries(1), k=5)
    assert r3._index_obj().ann.rows_read == 0


def test_reader_merges_what_it_holds_in_memory(tmp_path):
    root = tmp_path / "s"
    w = writer(root, ann_persist="never")
    recs = records(1500, seed=80)
    w.append(recs)
    r = reader(root, ann_max_segments=2)
    for b in range(5):
        batch = records(300, seed=81 + b)
        w.append(batch)
        recs += batch
        r.retrieve(queries(1), k=5)
    ann = r._index_obj().ann
    assert len(ann.segments) <= 2 and ann.merges >= 1 and ann.rows_read == 3000
    assert not (root / "index").exists()
    q = queries(30)
    assert recall(r.retrieve(q, k=5), exact_topk(recs, q)) >= 0.95


def _segments(root):
    return sorted(p for p in (root / "index").glob("*/seg-*") if p.is_dir())


def _assert_right(root, recs):
    s = reader(root)
    q = queries(40)
    assert recall(s.retrieve(q, k=5), exact_topk(recs, q)) >= 0.95
    return s._index_obj().ann


def test_deleted_index_is_rebuilt(built):
    root, w, recs = built
    shutil.rmtree(root / "index")
    ann = _assert_right(root, recs)
    assert ann.rows_read == 6000 and ann.trains == 1
    writer(root).build_index()
    assert _segments(root), "a writer persists it again"
    assert _assert_right(root, recs).rows_read == 0
    # the writer that built it first still maps the deleted files: it writes them back without reading Parquet
    shutil.rmtree(root / "index")
    before = w._index_obj().ann.rows_read
    info = w.build_index()
    assert info["kind"] == "ivf" and info["rows"] == 6000 and w._index_obj().ann.rows_read == before
    assert _assert_right(root, recs).rows_read == 0


@pytest.mark.parametrize("damage", ["truncate_emb", "garbage_ivf", "bad_seg_json", "bad_quantizer"])
def test_corrupt_index_is_not_trusted(built, damage):
    root, _, recs = built
    seg = _segments(root)[-1]
    if damage == "truncate_emb":
        data = (seg / "emb.npy").read_bytes()
        (seg / "emb.npy").write_bytes(data[: len(data) // 2])
    elif damage == "garbage_ivf":
        data = bytearray((seg / "ivf.faiss").read_bytes())
        data[:64] = b"\xff" * 64
        (seg / "ivf.faiss").write_bytes(bytes(data))
    elif damage == "bad_seg_json":
        (seg / "seg.json").write_text("{not json")
    else:
        q = seg.parent / "quantizer.faiss"
        q.write_bytes(b"\0" * q.stat().st_size)
    rows = json.loads((seg / "seg.json").read_text())["rows"] if damage != "bad_seg_json" else None
    ann = _assert_right(root, recs)
    if damage == "bad_quantizer":
        assert ann.trains == 1 and ann.rows_read == 6000, "a family that fails its check is retrained"
    else:
        assert ann.trains == 0 and ann.rows_read == (rows if rows is not None else ann.rows_read) > 0
        assert ann.rows_read < 6000, "only the damaged segment's parts are read again"
    w = writer(root)
    w.build_index()
    if damage != "bad_quantizer":
        assert not seg.exists() or json.loads((seg / "seg.json").read_text()).get("rows"), "cleaned or rewritten"
    assert _assert_right(root, recs).rows_read == 0


def test_compaction_makes_covering_segments_stale(tmp_path):
    root = tmp_path / "s"
    w = writer(root)
    recs = []
    for b in range(4):
        batch = records(700, seed=20 + b)
        w.append(batch)
        recs += batch
    before = {p.name for p in _segments(root)}
    read_before = w._index_obj().ann.rows_read
    out = w.compact("cup")
    assert out["merged"] == 4
    ann = w._index_obj().ann
    assert ann.rows_read > read_before, "the stale segments' parts were read again from the table"
    assert ann.trains == 1
    after = {p.name for p in _segments(root)}
    assert after and not (after & before), "every old segment covered a compacted part: none is kept"
    fresh = _assert_right(root, recs)
    assert fresh.rows_read == 0


def test_merges_bound_the_number_of_segments(tmp_path):
    root = tmp_path / "s"
    w = writer(root, ann_max_segments=3)
    recs = []
    for b in range(8):
        batch = records(400, seed=40 + b)
        w.append(batch)
        recs += batch
    ann = w._index_obj().ann
    assert len(ann.segments) <= 3 and ann.merges >= 1
    assert ann.rows_read == 3200 and ann.trains == 1, "merges read the float32 copies, not Parquet"
    assert len(_segments(root)) == len(ann.segments)
    _assert_right(root, recs)


def test_growth_retrains_and_structureless_data_stays_exact(tmp_path):
    root = tmp_path / "s"
    w = writer(root)
    w.append(records(1200, seed=60))
    assert w._index_obj().ann.trains == 1
    w.append(records(4000, seed=61))
    assert w._index_obj().ann.trains == 2, "4x the rows it was trained on: trained again"
    assert len({p.parent for p in _segments(root)}) == 1, "the old family is removed"
    # uniform random vectors have no neighbour structure: calibration keeps the search exact
    u = tmp_path / "u"
    uw = writer(u)
    recs = records(3000, seed=62, structured=False)
    uw.append(recs)
    ann = uw._index_obj().ann
    assert ann.family.exact and all(s.ivf is None for s in ann.segments)
    q = np.random.default_rng(0).standard_normal((20, DIM)).astype(np.float32)
    got = reader(u).retrieve(q, k=5)
    assert [[h.id for h in row] for row in got] == exact_topk(recs, q)


def test_forced_ivf_and_nprobe(tmp_path, built):
    root, _, recs = built
    s = reader(root, ann_nprobe=1)  # fewer lists than calibrated: fewer right, never fewer hits
    hits = s.retrieve(queries(30), k=5)
    assert all(len(row) == 5 for row in hits)
    assert recall(hits, exact_topk(recs, queries(30))) > 0.3
    # "ivf" keeps the IVF where calibration would fall back to exact (no structure in uniform vectors)
    u = tmp_path / "u"
    w = writer(u, ann_index="ivf")
    w.append(records(3000, seed=70, structured=False))
    ann = w._index_obj().ann
    assert not ann.family.exact and all(seg.ivf is not None for seg in ann.segments)
    assert ann.family.nprobe == max(1, ann.family.nlist // 8)
    assert all(len(row) == 5 for row in reader(u, ann_index="ivf").retrieve(queries(5), k=5))


def test_opening_and_small_stores_do_not_import_faiss(tmp_path):
    root = tmp_path / "s"
    writer(root).append(records(50, seed=5))
    code = textwrap.dedent(f"""
        import sys, numpy as np
        from abc_memory.store import MemoryStore
        s = MemoryStore.open({str(root)!r})
        s.count()
        s.retrieve(np.ones({DIM}), k=3)
        print("faiss" in sys.modules)
    """)
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"
