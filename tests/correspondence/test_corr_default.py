"""The weight-free default backend: geometry, exactness of the variant shortcut, errors."""

from dataclasses import replace

import numpy as np
import pytest

from abc_memory.errors import InputError, UserError
from runtime.correspondence import CorrespondenceResult, get_backend
from runtime.correspondence.daisy import daisy_layers as _daisy_layers
from runtime.correspondence.daisy import daisy_sparse as _daisy_sparse
from runtime.correspondence.daisy import variant_layers as _variant_layers
from runtime.correspondence.default import DaisyConfig, DefaultConfig, estimate_foreground
from runtime.correspondence.synthetic import apply_affine, points_near, render_object, warp_pair
from runtime.correspondence.variants import VARIANT_NAMES, transform_image, transform_points


@pytest.fixture(scope="module")
def backend():
    return get_backend("default")


@pytest.fixture(scope="module")
def mug():
    return render_object("mug", seed=3, angle_deg=20, scale=1.0, flip=False)


def _pts(obj, seed=0):
    return points_near(obj.contact, 5, 4.0, seed=seed, shape=obj.rgb.shape)


def test_result_unpacks_as_three_and_names_its_variant(backend, mug):
    pts = _pts(mug)
    res = backend.map_points(mug.rgb, pts, mug.rgb, return_maps=True)
    assert isinstance(res, CorrespondenceResult)
    tp, sim, maps = res
    assert tp.dtype == np.float32 and tp.shape == (5, 2)
    assert maps.dtype == np.float32 and maps.shape == (5, *mug.rgb.shape[:2])
    assert res.variant in VARIANT_NAMES and set(res.variant_scores) == set(VARIANT_NAMES)
    assert sim == pytest.approx(max(res.variant_scores.values()))
    assert backend.id == "default-daisy-v3" == res.backend_id


def test_self_map_returns_the_same_points(backend, mug):
    pts = _pts(mug)
    res = backend.map_points(mug.rgb, pts, mug.rgb, return_maps=True)
    assert res.variant == "rot0"
    assert np.abs(res.target_points - pts).max() <= 2.0
    assert res.similarity > 0.95
    # The maps peak where the points went.
    for j in range(5):
        y, x = np.unravel_index(np.argmax(res.maps[j]), res.maps[j].shape)
        assert np.hypot(x - res.target_points[j, 0], y - res.target_points[j, 1]) <= 2.5


@pytest.mark.parametrize("name", ["rot90", "flip_rot0", "flip_rot270"])
def test_exact_rotation_or_flip_of_the_target_is_undone(backend, mug, name):
    pts = _pts(mug, seed=1)
    target = transform_image(mug.rgb, name)
    truth = transform_points(pts, mug.rgb.shape, name)
    res = backend.map_points(mug.rgb, pts, target)
    assert res.variant == name
    assert np.abs(res.target_points - truth).max() <= 2.0


@pytest.mark.parametrize("cat,seed", [("pan", 1), ("knife", 2), ("hammer", 3), ("mug", 4)])
def test_warped_pairs_map_close_to_the_truth(backend, cat, seed):
    obj = render_object(cat, seed=seed)
    pts = _pts(obj, seed)
    target, M = warp_pair(obj, seed=seed + 10)
    truth = apply_affine(M, pts)
    err = np.linalg.norm(backend.map_points(obj.rgb, pts, target).target_points - truth, axis=1).mean()
    assert err <= 0.06 * max(target.shape[:2]), err


def test_same_inputs_same_outputs(backend):
    obj = render_object("pan", seed=7)
    other = render_object("hammer", seed=8)
    a = backend.map_points(obj.rgb, _pts(obj), other.rgb, return_maps=True)
    b = backend.map_points(obj.rgb.copy(), _pts(obj), other.rgb.copy(), return_maps=True)
    assert np.array_equal(a.target_points, b.target_points) and a.similarity == b.similarity
    assert np.array_equal(a.maps, b.maps) and a.variant == b.variant


def test_one_filter_pass_serves_all_variants_exactly():
    """The shortcut (variants read off the source's filtered maps with permuted
    orientation channels) equals filtering each variant image."""
    rng = np.random.default_rng(0)
    import cv2

    grey = cv2.GaussianBlur(rng.random((48, 48)).astype(np.float32), (0, 0), 1.5)
    dc = DaisyConfig(radius=9.0)
    layers = _daisy_layers(grey[None], dc, 1.0)
    pts = np.array([[10.0, 12.0], [30.5, 7.25], [24.0, 40.0]], np.float32)
    for name in VARIANT_NAMES:
        direct = _daisy_layers(transform_image(grey, name)[None], dc, 1.0)
        for a, b in zip(direct, _variant_layers(layers, name, dc.orientations)):
            np.testing.assert_allclose(a, b, atol=1e-5)
        vp = transform_points(pts, (48, 48), name)
        np.testing.assert_allclose(_daisy_sparse(layers, 0, dc, vp, name), _daisy_sparse(direct, 0, dc, vp), atol=1e-4)


def test_foreground_mask_finds_the_object():
    obj = render_object("pan", seed=5)
    body = obj.object_mask
    fg = estimate_foreground(obj.rgb) > 0.5
    iou = (fg & body).sum() / (fg | body).sum()
    assert iou > 0.8, iou
    assert not fg[0, 0] and fg[obj.handle_mask].mean() > 0.8


def test_no_variants_config_only_tries_rot0(mug):
    b = get_backend("default", config=DefaultConfig(variants=("rot0",)))
    assert b.id.startswith("default-daisy-v3+") and b.id != get_backend("default").id
    res = b.map_points(mug.rgb, _pts(mug), transform_image(mug.rgb, "rot180"))
    assert list(res.variant_scores) == ["rot0"] and res.variant == "rot0"


def test_bad_inputs_say_what_is_wrong(backend, mug):
    with pytest.raises(InputError, match="source image.*uint8"):
        backend.map_points(mug.rgb.astype(np.float32), [[1, 1]], mug.rgb)
    with pytest.raises(InputError, match="target image.*shape"):
        backend.map_points(mug.rgb, [[1, 1]], mug.rgb[..., 0])
    with pytest.raises(InputError, match="outside"):
        backend.map_points(mug.rgb, [[1, 1], [1e4, 2]], mug.rgb)
    with pytest.raises(InputError, match=r"shape \[N, 2\]"):
        backend.map_points(mug.rgb, np.zeros((0, 2)), mug.rgb)
    with pytest.raises(InputError, match="NaN"):
        backend.map_points(mug.rgb, [[np.nan, 1]], mug.rgb)
    with pytest.raises(InputError, match="too small"):
        backend.map_points(mug.rgb, [[1, 1]], np.zeros((2, 9, 3), np.uint8))


def test_configs_are_checked():
    with pytest.raises(ValueError, match="multiple of 4"):
        DaisyConfig(radius=5.0, orientations=6)
    with pytest.raises(ValueError, match="work_size"):
        DefaultConfig(work_size=8)


def test_get_backend_refuses_unknown_names_and_options():
    with pytest.raises(UserError, match="unknown correspondence backend 'sift'"):
        get_backend("sift")
    with pytest.raises(UserError, match="weight-free"):
        get_backend("default", model_path="/somewhere")
    with pytest.raises(UserError, match="no option"):
        get_backend("default", colour=True)


def test_target_cache_never_mixes_targets(mug):
    a, b = render_object("pan", seed=11).rgb, render_object("knife", seed=12).rgb
    pts = _pts(mug)
    shared = get_backend("default")
    got = [shared.map_points(mug.rgb, pts, t).target_points for t in (a, b, a)]
    fresh = [get_backend("default").map_points(mug.rgb, pts, t).target_points for t in (a, b)]
    assert np.array_equal(got[0], fresh[0]) and np.array_equal(got[1], fresh[1]) and np.array_equal(got[2], fresh[0])


def test_featureless_and_tiny_crops_still_give_an_answer(backend):
    flat = np.full((30, 50, 3), 128, np.uint8)
    res = backend.map_points(flat, [[10, 10], [49, 29]], flat)
    assert res.target_points.shape == (2, 2) and np.all(np.isfinite(res.target_points))
    assert np.all(res.target_points >= 0) and np.all(res.target_points <= [49, 29])
    tiny = np.random.default_rng(0).integers(0, 256, (4, 5, 3), dtype=np.uint8)
    res = backend.map_points(tiny, [[0, 0]], np.ascontiguousarray(np.rot90(tiny)), return_maps=True)
    assert res.maps.shape == (1, 5, 4)
    assert (estimate_foreground(flat) > 0.5).mean() > 0.3  # no contrast: a centred ellipse stands in


def _tool(w=160, h=64, handle_left=True, seed=0):
    """A knife-like tool on a plain table: a thick dark handle at one end, a long thin light blade."""
    rng = np.random.default_rng(seed)
    img = np.full((h, w, 3), (150, 190, 150), np.uint8)
    img = np.clip(img + rng.normal(0, 3, img.shape), 0, 255).astype(np.uint8)
    hx = (12, 62) if handle_left else (w - 62, w - 12)
    bx = (62, w - 10) if handle_left else (10, w - 62)
    img[24:42, hx[0]:hx[1]] = (40, 40, 90)  # handle: 18 px thick
    img[29:36, bx[0]:bx[1]] = (225, 225, 230)  # blade: 7 px thick
    return img, np.array([(hx[0] + hx[1]) / 2, 33.0])


@pytest.mark.parametrize("vote", ["points", "object"])
def test_variant_vote_maps_a_handle_point_onto_the_mirrored_handle(vote):
    src, handle = _tool(handle_left=True, seed=1)
    tgt, tgt_handle = _tool(handle_left=False, seed=2)
    b = get_backend("default", config=DefaultConfig(variant_vote=vote, similarity_of=vote))
    pts = points_near(handle, 5, 4.0, seed=0, shape=src.shape)
    res = b.map_points(src, pts, tgt)
    mean = res.target_points.mean(axis=0)
    assert abs(mean[0] - tgt_handle[0]) < 20 and abs(mean[1] - tgt_handle[1]) < 8
    if vote == "points":  # the paper's rule: the similarity is the 5 points' mean best match
        assert res.similarity == pytest.approx(float(np.mean(res.point_similarities)), abs=1e-5)


def test_object_similarity_ranks_the_matching_object_first():
    src, handle = _tool(handle_left=True, seed=1)
    same, _ = _tool(handle_left=False, seed=3)
    other = np.full_like(src, (150, 190, 150))
    other[12:52, 50:110] = (40, 40, 90)  # a squat block: only the handle's colour and thickness
    b = get_backend("default")
    pts = points_near(handle, 5, 4.0, seed=0, shape=src.shape)
    assert b.map_points(src, pts, same).similarity > b.map_points(src, pts, other).similarity


def test_vote_settings_are_checked():
    with pytest.raises(ValueError, match="variant_vote"):
        DefaultConfig(variant_vote="all")
    with pytest.raises(ValueError, match="similarity_of"):
        DefaultConfig(similarity_of="max")


def _same(a, b):
    assert np.array_equal(a.target_points, b.target_points) and a.similarity == b.similarity
    assert a.variant == b.variant and a.variant_scores == b.variant_scores


@pytest.mark.parametrize("vote", ["points", "object"])
def test_source_cache_changes_no_answer_and_is_hit_on_the_second_map(mug, vote):
    other = render_object("mug", seed=7, angle_deg=-35, scale=0.9, flip=True)
    cfg = DefaultConfig(variant_vote=vote, similarity_of=vote)
    cached = get_backend("default", config=cfg)
    uncached = get_backend("default", config=replace(cfg, source_cache_mb=0))
    pts = _pts(mug)
    first = cached.map_points(mug.rgb, pts, other.rgb)
    assert (cached.source_cache.hits, cached.source_cache.misses, len(cached.source_cache)) == (0, 1, 1)
    again = cached.map_points(mug.rgb, pts, other.rgb)
    onto_self = cached.map_points(mug.rgb, pts, mug.rgb)  # another target, the same source: a hit
    assert cached.source_cache.hits == 2 and len(cached.source_cache) == 1
    _same(first, again)
    _same(first, uncached.map_points(mug.rgb, pts, other.rgb))
    _same(onto_self, uncached.map_points(mug.rgb, pts, mug.rgb))
    assert len(uncached.source_cache) == 0
    # Other points of the same crop are another entry, and are not answered from the first.
    moved = pts + np.float32(6.0)
    _same(cached.map_points(mug.rgb, moved, other.rgb), uncached.map_points(mug.rgb, moved, other.rgb))
    assert len(cached.source_cache) == 2


def test_source_cache_stays_within_its_budget_and_drops_the_least_recent(mug):
    b = get_backend("default")
    objs = [render_object("mug", seed=s, angle_deg=10 * s, scale=1.0, flip=False) for s in range(4)]
    entry = b._source_descriptors(objs[0].rgb, _pts(objs[0])).nbytes
    small = get_backend("default", config=DefaultConfig(source_cache_mb=2.5 * entry / 2**20))
    for o in objs[:3]:
        small.map_points(o.rgb, _pts(o), mug.rgb)
    c = small.source_cache
    assert len(c) == 2 and c.nbytes <= c.max_bytes
    small.map_points(objs[1].rgb, _pts(objs[1]), mug.rgb)  # still held: a hit, and now the most recent
    small.map_points(objs[3].rgb, _pts(objs[3]), mug.rgb)  # drops objs[2], the least recent
    hits = c.hits
    small.map_points(objs[1].rgb, _pts(objs[1]), mug.rgb)
    small.map_points(objs[2].rgb, _pts(objs[2]), mug.rgb)
    assert c.hits == hits + 1 and len(c) == 2


def test_source_cache_size_is_not_part_of_the_backend_id_and_siblings_share_it():
    from runtime.query import seen_backend

    assert DefaultConfig(source_cache_mb=0).tag == DefaultConfig().tag == "default-daisy-v3"
    with pytest.raises(ValueError, match="source_cache_mb"):
        DefaultConfig(source_cache_mb=-1)
    b = get_backend("default")
    sibling = seen_backend(b, "object")
    assert sibling.source_cache is b.source_cache and sibling.id != b.id
    src = np.zeros((8, 8, 3), np.uint8)
    pts = np.zeros((5, 2), np.float32)
    assert b.source_cache.key(src, pts, b.config) != b.source_cache.key(src, pts, sibling.config)
