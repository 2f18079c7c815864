"""The DIFT source-feature cache and the batched query path (DiftBackend.map_many),
on the tiny random Stable Diffusion loaded through the user's loader."""

import json
from dataclasses import replace

import numpy as np
import pytest

from abc_memory.errors import UserError
from abc_memory.store import MemoryStore
from runtime.correspondence import get_backend
from runtime.correspondence.dift import DiftCacheConfig, DiftConfig
from runtime.correspondence.dift_cache import (
    SourceFeatureCache,
    cache_folder,
    cache_info,
    key_hash,
    open_feature_cache,
    warm_cache,
)
from runtime.query import AffordanceQuery, QueryConfig
from tests.support.query_fakes import FakeEncoder, add_memory, scene_with

# Small images, 2 noise draws (the paper's t, up-block, 8 variants); the UNet-image test uses all 8 draws.
CFG = DiftConfig(img_size=32, ensemble_size=2)
# Agreement with the old single-batch path: float kernels round differently at another batch size.
TOL = 1e-5


@pytest.fixture(scope="module", autouse=True)
def one_torch_thread():
    """Tiny models run fastest on one thread (see test_corr_dift.py)."""
    import torch

    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)


@pytest.fixture(scope="module")
def backend(tiny_sd_path):
    return get_backend("dift", model_path=tiny_sd_path, config=CFG, device="cpu")


@pytest.fixture(scope="module")
def backend8(tiny_sd_path):
    return get_backend("dift", model_path=tiny_sd_path, config=DiftConfig(img_size=32), device="cpu")


def _image(rng, h, w):
    import cv2

    return cv2.GaussianBlur((rng.random((h, w, 3)) * 255).astype(np.uint8), (0, 0), 1.5)


def _points(rng, img):
    h, w = img.shape[:2]
    c = np.array([rng.uniform(3, w - 4), rng.uniform(3, h - 4)])
    return (c + rng.uniform(-3, 3, (5, 2))).clip(0, [w - 1, h - 1]).astype(np.float32)


def _store(root, n=12, seed=0):
    """``n`` random crops with 5 contact points each: 'mug' and 'bowl' alternately."""
    rng = np.random.default_rng(seed)
    enc = FakeEncoder()
    store = MemoryStore.create(root, encoder_id=enc.id, embedding_dim=enc.dim)
    recs = []
    for i in range(n):
        crop = _image(rng, int(rng.integers(20, 44)), int(rng.integers(20, 44)))
        add_memory(recs, "mug" if i % 2 == 0 else "bowl", crop, _points(rng, crop).tolist(), enc, f"r{i}")
    store.append(recs)
    return MemoryStore.open(root, readonly=True), enc


def _scene(seed=7):
    rng = np.random.default_rng(seed)
    return scene_with(_image(rng, 30, 36), at=(20, 14), size=(90, 70))


class MapPointsOnly:
    """The backend as the query used it before map_many: one map_points per memory."""

    def __init__(self, backend):
        self.inner, self.id, self.config = backend, backend.id, backend.config

    def map_points(self, *a, **k):
        return self.inner.map_points(*a, **k)


def assert_same_mapping(ref, got, tol=TOL):
    """``got`` is ``ref`` up to float rounding: same variant, similarities within ``tol``, and each
    point the same, or (a tie to ``tol``) a pixel where ``ref``'s own map is as high as its maximum."""
    assert got.variant == ref.variant
    assert abs(got.similarity - ref.similarity) <= tol
    np.testing.assert_allclose(got.point_similarities, ref.point_similarities, atol=tol)
    for r, g, m, best in zip(ref.target_points, got.target_points, ref.maps, ref.point_similarities):
        if not np.array_equal(r, g):
            x, y = int(g[0]), int(g[1])
            assert m[y, x] >= best - tol, (r, g, float(best - m[y, x]))


def _same_answers(a, b):
    """Bit-identical query answers."""
    assert a.point == b.point and a.chosen == b.chosen and a.backend_id == b.backend_id
    for ma, mb in zip(a.memories, b.memories, strict=True):
        assert ma.id == mb.id and ma.variant == mb.variant
        assert ma.correspondence_similarity == mb.correspondence_similarity
        assert np.array_equal(ma.mapped_points, mb.mapped_points)
        assert (ma.map is None and mb.map is None) or np.array_equal(ma.map, mb.map)


def test_map_many_agrees_with_map_points_cold_warm_and_off(backend, tmp_path):
    rng = np.random.default_rng(1)
    srcs = [_image(rng, int(rng.integers(18, 50)), int(rng.integers(18, 50))) for _ in range(4)]
    pts = [_points(rng, s) for s in srcs]
    tgt = _image(rng, 33, 41)
    ref = [backend.map_points(s, p, tgt, category="mug", return_maps=True) for s, p in zip(srcs, pts)]
    items = [(f"rec{i}", s, p) for i, (s, p) in enumerate(zip(srcs, pts))]
    cache = SourceFeatureCache(tmp_path / "c")
    off = backend.map_many(items, tgt, category="mug", return_maps=True)
    cold = backend.map_many(items, tgt, category="mug", return_maps=True, cache=cache)
    assert cache.stats["misses"] == 4 and cache.stats["writes"] == 4
    warm = backend.map_many(items, tgt, category="mug", return_maps=True, cache=cache)
    assert cache.stats["memory_hits"] == 4
    disk = backend.map_many(items, tgt, category="mug", return_maps=True, cache=SourceFeatureCache(tmp_path / "c"))
    for r, o, c, w, d in zip(ref, off, cold, warm, disk):
        assert_same_mapping(r, o)
        for x in (c, w, d):  # the cache changes nothing, not even a rounding
            assert np.array_equal(x.target_points, o.target_points) and x.variant == o.variant
            assert x.similarity == o.similarity and x.variant_scores == o.variant_scores
            assert np.array_equal(x.point_similarities, o.point_similarities) and np.array_equal(x.maps, o.maps)
    assert backend.map_many([], tgt) == []


def test_source_features_are_the_vectors_map_points_compares(backend):
    rng = np.random.default_rng(2)
    src = _image(rng, 26, 34)
    p = _points(rng, src)
    v = backend.source_features(src, p, category="cup")
    assert v.dtype == np.float32 and v.shape == (8, 5, backend.feature_channels())
    np.testing.assert_allclose(np.linalg.norm(v, axis=-1), 1.0, atol=1e-5)
    # matched with itself, the rot0 vectors are the target's own features at the points
    res = backend.map_many([(None, src, p)], src, category="cup", return_maps=True)[0]
    assert res.variant == "rot0" and res.similarity == pytest.approx(1.0, abs=1e-5)
    assert not np.allclose(v[0], v[1], atol=1e-3)  # the variants differ


def test_query_answers_are_the_same_cold_warm_off_and_as_before(backend, tmp_path):
    store, enc = _store(tmp_path / "store")
    img, box = _scene()
    cfg = QueryConfig(top_k=5)
    old = AffordanceQuery(store, encoder=enc, backend=MapPointsOnly(backend), config=cfg, feature_cache=None)
    q = AffordanceQuery(store, encoder=enc, backend=backend, config=cfg)  # "auto": <store>/cache/dift
    assert q.feature_cache is not None and q.feature_cache.folder == store.root / "cache" / "dift"
    off = AffordanceQuery(store, encoder=enc, backend=backend, config=cfg, feature_cache=None)
    for category in ("mug", None, "teapot"):  # seen, unlabelled, unseen
        ref = old.query(img, box=box, category=category, return_maps=True)
        a_off = off.query(img, box=box, category=category, return_maps=True)
        cold = q.query(img, box=box, category=category, return_maps=True)
        warm = q.query(img, box=box, category=category, return_maps=True)
        _same_answers(cold, a_off)
        _same_answers(warm, a_off)
        assert ref.chosen == cold.chosen and [m.id for m in ref.memories] == [m.id for m in cold.memories]
        for mr, mc in zip(ref.memories, cold.memories):
            assert mr.variant == mc.variant
            assert abs(mr.correspondence_similarity - mc.correspondence_similarity) <= TOL
    # one key folder per prompt actually used, each holding the 5 retrieved records
    info = cache_info(q.feature_cache.folder)
    assert sorted(r["prompt"] for r in info) == ["a photo of a mug", "a photo of a teapot", "a photo of an object"]
    assert all(r["records"] == 5 and r["dtype"] == "float32" for r in info)


@pytest.mark.parametrize("k", [1, 5, 10])
def test_after_warm_up_a_query_runs_the_unet_on_its_target_only(backend8, tmp_path, k):
    store, enc = _store(tmp_path / "store")
    img, box = _scene()
    q = AffordanceQuery(store, encoder=enc, backend=backend8, config=QueryConfig(top_k=k))
    m = backend8.model
    before = m.unet_images
    q.query(img, box=box, category=None)  # cold: the target + k records x 8 variants, x 8 draws
    assert m.unet_images - before == 8 + k * 8 * 8
    out = warm_cache(store, backend8, unlabelled=True)  # every record: own category and no label
    assert out["records"] == 12 and out["entries"] == 24
    assert out["already_cached"] == k and out["computed"] == 24 - k and out["unet_images"] == (24 - k) * 64
    fresh = AffordanceQuery(store, encoder=enc, backend=backend8, config=QueryConfig(top_k=k))
    for category in (None, "mug"):
        before, calls = m.unet_images, m.unet_calls
        ans = fresh.query(img, box=box, category=category)
        assert len(ans.memories) == (k if category is None else min(k, 6))
        assert m.unet_images - before == 8 and m.unet_calls - calls == 1  # ensemble_size, whatever k
    assert fresh.feature_cache.stats["misses"] == 0 and fresh.feature_cache.stats["rejected"] == 0
    again = warm_cache(store, backend8, unlabelled=True)
    assert again["computed"] == 0 and again["unet_images"] == 0


def _truncate(p):
    p.write_bytes(p.read_bytes()[: p.stat().st_size // 2])


def _garbage(p):
    p.write_bytes(b"\x93NUMPY not really")


def _wrong_shape(p):
    np.save(p, np.load(p)[:, :4])


def _not_unit(p):
    np.save(p, np.load(p) * 3.0)


def _fp16(p):
    np.save(p, np.load(p).astype(np.float16))


def _nan(p):
    a = np.load(p)
    a[0, 0, 0] = np.nan
    np.save(p, a)


@pytest.mark.parametrize("spoil", [_truncate, _garbage, _wrong_shape, _not_unit, _fp16, _nan])
def test_a_corrupt_cache_file_is_recomputed_not_trusted(backend, tmp_path, spoil):
    store, enc = _store(tmp_path / "store", n=6)
    img, box = _scene()
    q = AffordanceQuery(store, encoder=enc, backend=backend, config=QueryConfig(top_k=3))
    want = q.query(img, box=box, category="mug", return_maps=True)
    folder = q.feature_cache.folder
    (key_dir,) = [d for d in folder.iterdir() if d.is_dir()]
    victim = key_dir / f"{want.memories[1].id}.npy"
    good = np.load(victim)
    spoil(victim)
    q2 = AffordanceQuery(store, encoder=enc, backend=backend, config=QueryConfig(top_k=3))  # a fresh process's LRU
    before = backend.model.unet_images
    got = q2.query(img, box=box, category="mug", return_maps=True)
    _same_answers(got, want)
    assert q2.feature_cache.stats["rejected"] == 1 and q2.feature_cache.stats["disk_hits"] == 2
    assert backend.model.unet_images - before == 2 + 8 * 2  # the target and the one record recomputed
    assert np.array_equal(np.load(victim), good)  # rewritten whole
    assert not [f for f in key_dir.iterdir() if f.name.startswith(".tmp-")]


def test_key_covers_prompt_config_and_dtype_not_batching(backend, tiny_sd_path):
    doc = backend.cache_key(CFG.prompt("mug"))
    assert doc["prompt"] == "a photo of a mug" and doc["dtype"] == "float32" and doc["backend_id"] == backend.id
    k = key_hash(doc)
    assert key_hash(backend.cache_key(CFG.prompt("cup"))) != k
    assert key_hash(backend.cache_key(CFG.prompt(None))) != k
    assert key_hash({**doc, "dtype": "float16"}) != k
    assert key_hash({**doc, "weights": "0" * 16}) != k
    for change in ({"t": 200}, {"seed": 1}, {"up_ft_index": 0}, {"variants": ("rot0", "rot90")},
                   {"prompt_template": "an image of a {category}"}):
        other = get_backend("dift", model_path=tiny_sd_path, config=replace(CFG, **change), device="cpu")
        assert key_hash(other.cache_key(other.config.prompt("mug"))) != k, change
    same = get_backend("dift", model_path=tiny_sd_path, device="cpu",
                       config=replace(CFG, max_batch=4, cache=DiftCacheConfig(folder="/elsewhere", memory_items=0)))
    assert key_hash(same.cache_key(CFG.prompt("mug"))) == k and same.id == backend.id


def test_cache_stays_out_of_the_store_data_and_survives_an_unwritable_folder(backend, tmp_path):
    store, enc = _store(tmp_path / "store", n=4)

    def listing():
        return sorted((p.relative_to(store.root), p.stat().st_mtime_ns) for p in store.root.rglob("*")
                      if p.is_file() and p.relative_to(store.root).parts[0] != "cache")

    before = listing()
    warm_cache(store, backend)
    assert listing() == before and len(list((store.root / "cache" / "dift").rglob("*.npy"))) == 4
    with pytest.raises(UserError, match="outside memory/"):
        cache_folder(store.root, "memory/cache")
    with pytest.raises(UserError):
        cache_folder(store.root, "../up")
    assert cache_folder(store.root, str(tmp_path / "abs")) == tmp_path / "abs"
    # a file where the folder should be: queries still answer, the same, and count the failed writes
    blocked = tmp_path / "blocked"
    blocked.write_text("not a folder")
    img, box = _scene()
    q = AffordanceQuery(store, encoder=enc, backend=backend, config=QueryConfig(top_k=2),
                        feature_cache=SourceFeatureCache(blocked / "dift"))
    ans = q.query(img, box=box, category="mug")
    ref = AffordanceQuery(store, encoder=enc, backend=backend, config=QueryConfig(top_k=2),
                          feature_cache=None).query(img, box=box, category="mug")
    _same_answers(ans, ref)
    assert q.feature_cache.stats["write_errors"] == 2 and blocked.read_text() == "not a folder"


def test_cache_config_switches_and_backends_without_source_features(backend, tiny_sd_path, tmp_path):
    assert open_feature_cache(get_backend("default"), tmp_path) is None
    off = get_backend("dift", model_path=tiny_sd_path, device="cpu",
                      config=replace(CFG, cache=DiftCacheConfig(enabled=False)))
    assert open_feature_cache(off, tmp_path) is None
    c = open_feature_cache(backend, tmp_path)
    assert c.folder == tmp_path / "cache" / "dift" and c.memory_items == 256
    with pytest.raises(UserError, match="nothing to warm"):
        warm_cache(_store(tmp_path / "s", n=2)[0], off)
    with pytest.raises(ValueError, match="folder"):
        DiftCacheConfig(folder=" ")


def test_lru_keeps_at_most_memory_items(tmp_path):
    c = SourceFeatureCache(tmp_path, memory_items=2)
    v = np.zeros((8, 5, 4), np.float32)
    v[..., 0] = 1.0
    for i in range(3):
        c.put("k", f"r{i}", v)
    assert len(c._lru) == 2 and ("k", "r0") not in c._lru
    got = c.get("k", "r0", v.shape)  # from disk again
    assert np.array_equal(got, v) and not got.flags.writeable and c.stats["disk_hits"] == 1
    assert c.get("k", "r0", (8, 5, 5)) is None and c.stats["rejected"] == 1  # another channel count
    assert c.get("k", "nope", v.shape) is None and c.stats["misses"] == 1


def test_dift_cache_command_warms_and_lists(tiny_sd_path, tmp_path, capsys):
    from robo_abc.cli import main

    store, _ = _store(tmp_path / "store", n=5)
    args = ["dift-cache", "warm", "--store", str(store.root), "--dift-path", str(tiny_sd_path), "--device", "cpu",
            "--set", "dift.img_size=32", "--set", "dift.ensemble_size=2", "--category", "Teapot", "--json"]
    assert main(args) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["computed"] == 5 and out["unet_images"] == 5 * 16
    assert [p["prompt"] for p in out["prompts"]] == ["a photo of a teapot"]
    assert main(args) == 0
    again = json.loads(capsys.readouterr().out)
    assert again["computed"] == 0 and again["already_cached"] == 5
    assert main(["dift-cache", "info", "--store", str(store.root), "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert [(k["prompt"], k["records"]) for k in info["keys"]] == [("a photo of a teapot", 5)]
    assert main(["dift-cache", "warm", "--store", str(store.root), "--dift-path", str(tiny_sd_path),
                 "--dift-cache", "off"]) == 2
    assert "nothing to warm" in capsys.readouterr().err


def test_unet_passes_from_threads_do_not_mix(backend):
    """The feature hook belongs to the UNet module: two threads' passes at once would stop or read
    each other's (the query's worker threads mapped memories this way)."""
    import threading
    import time
    from concurrent.futures import ThreadPoolExecutor

    rng = np.random.default_rng(3)
    srcs = [_image(rng, 28, 28) for _ in range(4)]
    p = np.array([[5, 5], [10, 10], [20, 20], [15, 7], [7, 22]], np.float32)
    serial = [backend.map_points(s, p, srcs[0]) for s in srcs]
    live, peak, lock = [0], [0], threading.Lock()

    def enter(_m, _a):
        with lock:
            live[0] += 1
            peak[0] = max(peak[0], live[0])
        time.sleep(0.05)  # long enough for the other thread to start its pass, were it allowed

    def leave():
        with lock:
            live[0] -= 1

    pre = backend.model.unet.register_forward_pre_hook(enter)
    post = backend.model.unet.up_blocks[CFG.up_ft_index].register_forward_hook(lambda *a: leave())
    try:
        with ThreadPoolExecutor(2) as pool:
            par = list(pool.map(lambda s: backend.map_points(s, p, srcs[0]), srcs))
    finally:
        pre.remove()
        post.remove()
    assert peak[0] == 1
    assert all(np.array_equal(a.target_points, b.target_points) and a.similarity == b.similarity
               for a, b in zip(serial, par))
