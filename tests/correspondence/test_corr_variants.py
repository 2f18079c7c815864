"""The 8 rotation/flip variants: images and points move together, and back."""

import numpy as np
import pytest

from abc_memory.errors import InputError
from runtime.correspondence import VARIANT_NAMES, make_variants, similarity_heatmap
from runtime.correspondence.variants import inverse_points, transform_points


def _image(h=7, w=11, seed=0):
    return np.random.default_rng(seed).integers(0, 256, size=(h, w, 3), dtype=np.uint8)


def test_eight_distinct_variants_with_points_following_pixels():
    img = _image()
    pts = np.array([[0, 0], [10, 6], [3, 2], [7.0, 5.0]], np.float32)
    vs = make_variants(img, pts)
    assert [v.name for v in vs] == list(VARIANT_NAMES)
    assert len({v.rgb.tobytes() for v in vs}) == 8
    for v in vs:
        assert v.rgb.shape in {(7, 11, 3), (11, 7, 3)}
        # Each point lands on the same pixel value it had in the original.
        for (x, y), (xv, yv) in zip(pts, v.points):
            assert np.array_equal(v.rgb[int(round(yv)), int(round(xv))], img[int(y), int(x)]), v.name


def test_inverse_fn_round_trips_subpixel_points():
    img = _image(5, 9)
    pts = np.array([[0.25, 3.5], [8.0, 0.0], [4.4, 2.2]], np.float32)
    for v in make_variants(img, pts):
        np.testing.assert_allclose(v.inverse_fn(v.points), pts, atol=1e-5)
        np.testing.assert_allclose(inverse_points(transform_points(pts, img.shape, v.name), img.shape, v.name),
                                   pts, atol=1e-5)


def test_named_variants_match_numpy():
    img = _image()
    vs = {v.name: v.rgb for v in make_variants(img, np.zeros((1, 2)))}
    assert np.array_equal(vs["rot90"], np.rot90(img))
    assert np.array_equal(vs["flip_rot0"], img[:, ::-1])
    assert np.array_equal(vs["flip_rot180"], img[::-1])  # a horizontal flip then a half turn = vertical flip


def test_unknown_variant_name_is_refused():
    with pytest.raises(ValueError, match="unknown variant"):
        transform_points(np.zeros((1, 2)), (4, 4), "rot45")


def test_heatmap_colours_and_overlay():
    m = np.zeros((2, 6, 8), np.float32)
    m[:, 1, 2] = 1.0
    out = similarity_heatmap(m)
    assert out.shape == (6, 8, 3) and out.dtype == np.uint8
    hot, cold = out[1, 2], out[5, 7]
    assert hot[0] > hot[2] and cold[2] > cold[0]  # red where similar, blue elsewhere
    over = similarity_heatmap(m, image=np.zeros((6, 8, 3), np.uint8), alpha=0.5, points=[[2, 1]])
    assert over.shape == (6, 8, 3)
    with pytest.raises(InputError, match="maps are"):
        similarity_heatmap(m, image=np.zeros((5, 8, 3), np.uint8))
