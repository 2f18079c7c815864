"""The affordance query (runtime/query.py) with fake encoder/backend over a real store."""

import json

import numpy as np
import pytest

from abc_memory.errors import StoreError, UserError
from abc_memory.store import MemoryStore
from runtime.query import AffordanceQuery, QueryConfig, box_from_mask, check_box, choose_among_first
from tests.support.query_fakes import FakeBackend, FakeEncoder, object_image, scene_with


def make_query(fs, **cfg):
    return AffordanceQuery(fs.store, encoder=fs.encoder, backend=fs.backend, config=QueryConfig(**cfg))


def test_point_lands_on_the_handle_in_full_image_pixels(fake_store):
    q = make_query(fake_store)
    mug = object_image(body=(195, 40, 40), size=(70, 44))
    img, box = scene_with(mug, at=(40, 30))
    ans = q.query(img, box=box, category="mug", k=3)
    x, y = ans.point
    # the handle occupies the right fifth of the object: x in [40 + 56, 40 + 70), mid height
    assert 40 + 56 <= x < 40 + 70, ans.point
    assert 30 + 15 <= y <= 30 + 29
    assert ans.seen is True
    assert all(m.category == "mug" for m in ans.memories)
    assert len(ans.memories) == 3 and fake_store.backend.calls == 3
    # the paper's rule answers with the memory of the highest correspondence similarity
    paper = make_query(fake_store, selection="similarity").query(img, box=box, category="mug", k=3)
    sims = [m.correspondence_similarity for m in paper.memories]
    assert paper.chosen == int(np.argmax(sims))
    assert 40 + 56 <= paper.point[0] < 40 + 70, paper.point
    # retrieval order is kept
    rs = [m.retrieval_similarity for m in ans.memories]
    assert rs == sorted(rs, reverse=True)
    assert ans.encoder_id == "fake-encoder-v1" and ans.backend_id == "fake-backend-v1"
    assert set(ans.timings) == {"crop_embed", "retrieval", "correspondence", "total"}
    assert ans.timings["total"] >= ans.timings["correspondence"] >= 0


def test_mapped_point_is_the_mean_of_the_mapped_points(fake_store):
    q = make_query(fake_store)
    img, box = scene_with(object_image(size=(60, 40)), at=(10, 10))
    ans = q.query(img, box=box, category="mug")
    for m in ans.memories:
        assert m.mapped_points.shape == (5, 2)
        np.testing.assert_allclose(m.mapped_point, m.mapped_points.mean(axis=0), atol=1e-4)
    assert ans.point == ans.best.mapped_point


def test_unseen_category_searches_all(fake_store):
    q = make_query(fake_store)
    img, box = scene_with(object_image(body=(200, 40, 40), size=(60, 40)))
    ans = q.query(img, box=box, category="teapot", k=5)
    assert ans.seen is False
    assert {m.category for m in ans.memories} == {"mug", "bowl", "knife"}
    # the red object retrieves the red mugs first
    assert ans.memories[0].category == "mug"
    no_label = q.query(img, box=box, k=2)
    assert no_label.seen is False and no_label.category is None


def test_seen_category_is_restricted(fake_store):
    q = make_query(fake_store)
    img, box = scene_with(object_image(body=(200, 40, 40), size=(60, 40)))
    ans = q.query(img, box=box, category="Bowl", k=5)  # labels are case-insensitive
    assert ans.seen and [m.category for m in ans.memories] == ["bowl"]


def test_mask_gives_the_box(fake_store):
    q = make_query(fake_store)
    mug = object_image(size=(60, 40))
    img, box = scene_with(mug, at=(30, 20))
    mask = np.zeros(img.shape[:2], np.uint8)
    mask[20:60, 30:90] = 1
    a = q.query(img, mask=mask, category="mug")
    b = q.query(img, box=box, category="mug")
    assert a.box == b.box == (30.0, 20.0, 90.0, 60.0)
    assert a.point == b.point


def test_deterministic(fake_store):
    img, box = scene_with(object_image(size=(64, 40)))
    a = make_query(fake_store).query(img, box=box, category="mug").to_json()
    b = make_query(fake_store).query(img, box=box, category="mug").to_json()
    a.pop("timings_s"), b.pop("timings_s")
    assert a == b


def test_margin_changes_the_crop(fake_store):
    img, box = scene_with(object_image(size=(60, 40)), at=(30, 20))
    ans = make_query(fake_store, crop_margin=0.1).query(img, box=box, category="mug")
    assert ans.crop_box == (24, 16, 96, 64)


def test_to_json_and_maps(fake_store):
    q = make_query(fake_store)
    img, box = scene_with(object_image(size=(60, 40)))
    ans = q.query(img, box=box, category="mug", return_maps=True)
    d = json.loads(json.dumps(ans.to_json()))
    assert d["point"] == [round(v, 3) for v in ans.point]
    assert d["chosen_id"] == ans.best.id and len(d["memories"]) == 3
    assert d["memories"][0]["retrieval_similarity"] >= d["memories"][-1]["retrieval_similarity"]
    full = ans.similarity_map()
    assert full.shape == img.shape[:2]
    x1, y1, x2, y2 = ans.crop_box
    assert full[:y1].max() == 0 and full[y1:y2, x1:x2].max() > 0.5
    assert q.query(img, box=box, category="mug").similarity_map() is None


def test_choose_among_first(fake_store):
    q = make_query(fake_store)
    img, box = scene_with(object_image(body=(150, 60, 60), size=(60, 40)))
    ans = q.query(img, box=box, k=5)
    for k in (1, 3, 5):
        i, pt = choose_among_first(ans, k)
        sub = q.query(img, box=box, k=k)
        assert pt == sub.point and i == sub.chosen


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(rgb=np.zeros((0, 0, 3), np.uint8), box=(0, 0, 5, 5)), "empty"),
        (dict(box=(200, 200, 260, 240)), "outside"),
        (dict(box=(-50, -50, -10, -10)), "outside"),
        (dict(box=(10, 10, 10, 40)), "degenerate"),
        (dict(box=(10, 10, 40)), "4 numbers"),
        (dict(mask=np.ones((10, 10), np.uint8)), "mask shape"),
        (dict(mask=np.zeros((120, 160), np.uint8)), "mask is empty"),
        (dict(box=(0, 0, 50, 50), k=0), "k must be"),
    ],
)
def test_bad_input(fake_store, kwargs, match):
    q = make_query(fake_store)
    img, _ = scene_with(object_image())
    rgb = kwargs.pop("rgb", img)
    with pytest.raises(UserError, match=match):
        q.query(rgb, **kwargs)


def test_empty_store_is_a_clear_error(tmp_path):
    enc = FakeEncoder()
    store = MemoryStore.create(tmp_path / "empty", encoder_id=enc.id, embedding_dim=enc.dim)
    q = AffordanceQuery(store, encoder=enc, backend=FakeBackend())
    img, box = scene_with(object_image())
    with pytest.raises(StoreError, match="holds no memories"):
        q.query(img, box=box)


def test_encoder_mismatch_is_refused(fake_store):
    class Other(FakeEncoder):
        id = "other-encoder"

    with pytest.raises(StoreError, match="does not match"):
        AffordanceQuery(fake_store.store, encoder=Other(), backend=fake_store.backend)


def test_unknown_encoder_id_without_path(tmp_path):
    store = MemoryStore.create(tmp_path / "s", encoder_id="clip-vit-b32-xyz", embedding_dim=8)
    with pytest.raises(UserError, match="--encoder-path"):
        AffordanceQuery(store, backend=FakeBackend())
    store2 = MemoryStore.create(tmp_path / "s2", encoder_id="mystery", embedding_dim=8)
    with pytest.raises(UserError, match="no known encoder"):
        AffordanceQuery(store2, backend=FakeBackend())


def test_helpers():
    assert check_box((-5, -5, 20, 30), 10, 10) == (0.0, 0.0, 10.0, 10.0)
    assert box_from_mask(np.pad(np.ones((2, 3)), ((1, 0), (4, 0))), (3, 7)) == (4.0, 1.0, 7.0, 3.0)


def test_workers_do_not_change_the_answer(fake_store):
    img, box = scene_with(object_image(body=(150, 60, 60), size=(60, 40)))
    a = make_query(fake_store, workers=1).query(img, box=box, k=5).to_json()
    b = make_query(fake_store, workers=3).query(img, box=box, k=5).to_json()
    a.pop("timings_s"), b.pop("timings_s")
    assert a == b


def test_consensus_selection():
    from abc_memory.config import paper_config
    from runtime.query import RetrievedMemory, select

    def mem(pt, sim):
        return RetrievedMemory("i", "c", 0.5, sim, pt, np.zeros((5, 2)), np.zeros((5, 2)))

    mems = [mem((10, 10), 0.9), mem((50, 50), 0.8), mem((52, 50), 0.8), mem((49, 51), 0.7)]
    assert select(mems, QueryConfig(), 100.0) == 0  # the default, the paper's: highest similarity
    assert select(mems, paper_config(QueryConfig()), 100.0) == 0
    assert select(mems, QueryConfig(selection="consensus"), 100.0) in (1, 2, 3)  # three agree near (50, 50)
    assert select(mems[:1], QueryConfig(selection="consensus"), 100.0) == 0
    with pytest.raises(ValueError, match="selection"):
        QueryConfig(selection="vote")


def test_in_box_selection_takes_the_best_similarity_among_points_inside_the_shrunk_box_else_among_all():
    from abc_memory.config import paper_config
    from runtime.query import RetrievedMemory, select

    def mem(pt, sim):
        return RetrievedMemory("i", "c", 0.5, sim, pt, np.zeros((5, 2)), np.zeros((5, 2)))

    box = (0.0, 0.0, 100.0, 100.0)
    # the most similar memory maps onto the box's rim: the default takes the best one inside
    mems = [mem((2.0, 50.0), 0.9), mem((50.0, 50.0), 0.6), mem((60.0, 40.0), 0.7)]
    assert QueryConfig().in_box_margin == 0.1 and paper_config(QueryConfig()).in_box_margin is None
    assert select(mems, QueryConfig(), 100.0, box) == 2  # not inside the box less 10 % per side
    assert select(mems, QueryConfig(in_box_margin=0.0), 100.0, box) == 0  # on the rim is inside the box itself
    assert select(mems, paper_config(QueryConfig()), 100.0, box) == 0  # the paper's: all k, wherever they land
    assert select(mems[:2], QueryConfig(), 100.0, box) == 1
    # consensus applies among the inside points only
    assert select(mems, QueryConfig(selection="consensus"), 100.0, box) in (1, 2)
    # none inside: the rule over all k
    assert select([mem((2.0, 50.0), 0.5), mem((99.0, 99.0), 0.8)], QueryConfig(), 100.0, box) == 1
    with pytest.raises(ValueError, match="in_box_margin"):
        QueryConfig(in_box_margin=0.5)


def test_the_default_query_answers_inside_the_box_where_the_papers_rule_lands_on_its_rim(fake_store):
    from abc_memory.config import paper_config

    img, box = scene_with(object_image(body=(150, 60, 60), size=(60, 40)))
    ans = make_query(fake_store).query(img, box=box, k=5)
    paper_i, _ = choose_among_first(ans, 5, paper_config(QueryConfig()))
    i, pt = choose_among_first(ans, 5, QueryConfig())
    assert (i, pt) == (ans.chosen, ans.point)
    x1, y1, x2, y2 = ans.box
    dx, dy = 0.1 * (x2 - x1), 0.1 * (y2 - y1)
    inside = [x1 + dx <= m.mapped_point[0] <= x2 - dx and y1 + dy <= m.mapped_point[1] <= y2 - dy
              for m in ans.memories]
    if any(inside):
        assert inside[i]
    sims = [m.correspondence_similarity for m in ans.memories]
    assert sims[paper_i] == max(sims)


def test_a_seen_query_maps_with_the_object_vote_and_an_unseen_one_with_the_backends_own(fake_store):
    """``QueryConfig.seen_vote``: the memories of the target's own category are mapped by the backend with
    ``variant_vote`` / ``similarity_of`` set to it; an unseen query, and every query under the paper's
    config, by the backend as configured. The spy's answer says which config mapped it."""
    import dataclasses

    from abc_memory.config import paper_config
    from runtime.query import seen_backend
    from tests.support.query_fakes import FakeResult

    @dataclasses.dataclass(frozen=True)
    class VoteConfig:
        variant_vote: str = "points"
        similarity_of: str = "points"

    class VoteSpy(FakeBackend):
        def __init__(self, config=VoteConfig()):
            super().__init__()
            self.config = config
            self.id = f"spy-{config.variant_vote}-{config.similarity_of}"

        def map_points(self, source_rgb, source_points, target_rgb, category=None, return_maps=False):
            pts, sim, maps = super().map_points(source_rgb, source_points, target_rgb, category, return_maps)
            shift = 5.0 if self.config.variant_vote == "object" else 0.0
            return FakeResult((pts + shift, sim, maps))

    spy = VoteSpy()
    img, box = scene_with(object_image(body=(195, 40, 40), size=(70, 44)), at=(40, 30))

    def ask(config, category):
        q = AffordanceQuery(fake_store.store, encoder=fake_store.encoder, backend=spy, config=config)
        return q.query(img, box=box, category=category, k=3)

    seen, unseen = ask(QueryConfig(), "mug"), ask(QueryConfig(), "teapot")
    paper_seen = ask(paper_config(QueryConfig()), "mug")
    assert QueryConfig().seen_vote == "object" and paper_config(QueryConfig()).seen_vote is None
    assert seen.seen and seen.backend_id == "spy-object-object"
    assert not unseen.seen and unseen.backend_id == "spy-points-points"
    assert paper_seen.backend_id == "spy-points-points"
    # the same memories, each mapped 5 px further by the object-vote spy
    assert [m.id for m in seen.memories] == [m.id for m in paper_seen.memories]
    for a, b in zip(seen.memories, paper_seen.memories):
        np.testing.assert_allclose(a.mapped_points, b.mapped_points + 5.0, atol=1e-4)
    # a backend without the two fields (DIFT, the plain fake) maps every query itself
    plain = FakeBackend()
    assert seen_backend(plain, "object") is plain and seen_backend(spy, None) is spy
    with pytest.raises(ValueError, match="seen_vote"):
        QueryConfig(seen_vote="all")


def test_the_default_backend_for_a_seen_query_votes_on_the_whole_object():
    from runtime.correspondence.default import DefaultBackend, DefaultConfig
    from runtime.query import seen_backend

    b = seen_backend(DefaultBackend(), QueryConfig().seen_vote)
    assert (b.config.variant_vote, b.config.similarity_of) == ("object", "object")
    assert b.config == DefaultConfig(variant_vote="object", similarity_of="object") and b.id != DefaultBackend().id
    same = DefaultBackend(DefaultConfig(variant_vote="object", similarity_of="object"))
    assert seen_backend(same, "object") is same


def test_repeated_queries_map_from_the_shared_source_cache_with_the_same_answers(fake_store):
    from runtime.correspondence.default import DefaultBackend, DefaultConfig

    img, box = scene_with(object_image(body=(195, 40, 40), size=(70, 44)), at=(40, 30))
    cached = AffordanceQuery(fake_store.store, encoder=fake_store.encoder, backend=DefaultBackend())
    plain = AffordanceQuery(fake_store.store, encoder=fake_store.encoder,
                            backend=DefaultBackend(DefaultConfig(source_cache_mb=0)))
    cache = cached.backend.source_cache
    assert cached.seen_backend.source_cache is cache
    for category in ("mug", "teapot", "mug", "teapot"):  # seen (object vote), unseen (5-point vote), again
        a = cached.query(img, box=box, category=category, k=3)
        b = plain.query(img, box=box, category=category, k=3)
        assert a.point == b.point and a.backend_id == b.backend_id
        assert [m.correspondence_similarity for m in a.memories] == [m.correspondence_similarity for m in b.memories]
    # one entry per memory and vote, each computed once: the repeats were hits
    assert cache.misses == len(cache) and cache.hits == cache.misses
    assert len(plain.backend.source_cache) == 0
