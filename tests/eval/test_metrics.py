"""The metrics against hand-computed values (runtime/eval/metrics.py)."""

import math

import numpy as np
import pytest

from abc_memory.errors import UserError
from runtime.eval.metrics import (
    DTM_EMPTY_MASK,
    contour_pixels,
    dtm,
    nss,
    pixel_of,
    score_point,
    sr_curve,
    success,
)

DIAG10 = math.hypot(10, 10)


def square_heat(value=200):
    h = np.zeros((10, 10), dtype=np.uint8)
    h[3:7, 3:7] = value  # rows 3..6, cols 3..6
    return h


def test_point_on_mask_boundary_is_inside():
    h = square_heat()
    assert success((3, 3), h) == 1.0
    assert dtm((3, 3), h) == 0.0
    assert nss((3, 3), h) == 1.0
    # (6, 4) is on the right edge of the square
    assert score_point((6, 4), h) == {"sr": 1.0, "nss": 1.0, "dtm": 0.0}


def test_point_just_outside_boundary():
    h = square_heat()
    assert success((7, 4), h) == 0.0
    assert dtm((7, 4), h) == pytest.approx(1 / DIAG10, abs=1e-12)
    assert nss((7, 4), h) == 0.0


def test_dtm_diagonal_distance_hand_computed():
    h = square_heat()
    # nearest contour pixel of (0, 0) is (3, 3): sqrt(18) / sqrt(200) = 0.3 exactly
    assert dtm((0, 0), h) == pytest.approx(0.3, abs=1e-12)
    assert dtm((3, 0), h) == pytest.approx(3 / DIAG10, abs=1e-12)
    assert dtm((9, 9), h) == pytest.approx(math.sqrt(18) / DIAG10, abs=1e-12)


def test_rounding_half_up_to_nearest_pixel():
    h = square_heat()
    assert pixel_of((2.4, 3.0), h.shape) == (2, 3)
    assert pixel_of((2.5, 3.0), h.shape) == (3, 3)
    assert pixel_of((-0.4, 0.49), h.shape) == (0, 0)
    assert success((2.49, 3), h) == 0.0
    assert success((2.5, 3), h) == 1.0
    assert dtm((2.4, 3.2), h) == pytest.approx(1 / DIAG10, abs=1e-12)


def test_threshold_is_strict():
    h = square_heat(value=122)
    assert success((4, 4), h) == 0.0  # 122 is not > 122
    assert success((4, 4), square_heat(value=123)) == 1.0
    assert success((4, 4), h, thr=121) == 1.0


def test_nss_is_value_over_max():
    h = square_heat()
    h[4, 4] = 50
    assert nss((4, 4), h) == pytest.approx(0.25, abs=1e-12)
    assert nss((0, 0), h) == 0.0


def test_empty_mask_at_threshold():
    h = np.full((10, 10), 100, dtype=np.uint8)
    assert success((5, 5), h) == 0.0
    assert nss((5, 5), h) == 1.0  # by the formula: 100 / 100
    assert dtm((5, 5), h) == DTM_EMPTY_MASK == 1.0
    zero = np.zeros((10, 10), dtype=np.uint8)
    assert nss((5, 5), zero) == 0.0
    assert dtm((5, 5), zero) == 1.0
    assert len(contour_pixels(zero > 122)) == 0


def test_several_contours_nearest_wins():
    h = np.zeros((20, 30), dtype=np.uint8)
    h[2:5, 2:5] = 255  # component A, cols/rows 2..4
    h[10:15, 20:25] = 255  # component B, cols 20..24, rows 10..14
    diag = math.hypot(30, 20)
    # (17, 12): to B's left edge (20, 12) = 3; to A much farther
    assert dtm((17, 12), h) == pytest.approx(3 / diag, abs=1e-12)
    # (7, 4): to A's right edge (4, 4) = 3
    assert dtm((7, 4), h) == pytest.approx(3 / diag, abs=1e-12)
    assert success((22, 12), h) == 1.0 and success((10, 10), h) == 0.0


def test_hole_contour_counts():
    h = np.zeros((21, 21), dtype=np.uint8)
    h[2:19, 2:19] = 200
    h[7:14, 7:14] = 0  # a hole: rows/cols 7..13; its boundary pixels in the mask are at 6 and 14
    # centre (10, 10) lies in the hole: nearest mask contour pixel is (6, 10) or (14, 10): distance 4
    assert success((10, 10), h) == 0.0
    assert dtm((10, 10), h) == pytest.approx(4 / math.hypot(21, 21), abs=1e-12)


def test_point_outside_image_is_a_clear_error():
    h = square_heat()
    with pytest.raises(UserError, match="outside the 10x10 heat map"):
        success((10.0, 2), h)
    with pytest.raises(UserError, match="outside"):
        dtm((-0.6, 2), h)
    with pytest.raises(UserError, match="outside"):
        nss((2, 9.5), h)
    with pytest.raises(UserError, match="not finite"):
        nss((float("nan"), 2), h)
    with pytest.raises(UserError, match="2-D"):
        nss((1, 1), np.zeros((0, 0)))


def test_non_square_image_uses_its_own_diagonal():
    h = np.zeros((30, 40), dtype=np.uint8)  # diagonal 50
    h[0:10, 0:10] = 255
    assert dtm((9, 14), h) == pytest.approx(5 / 50, abs=1e-12)


def test_sr_curve():
    h1 = np.full((5, 5), 100, np.uint8)
    h2 = np.full((5, 5), 200, np.uint8)
    curve = sr_curve([(1, 1), (1, 1)], [h1, h2], [0, 99, 100, 150, 199, 200])
    assert curve.tolist() == [1.0, 1.0, 0.5, 0.5, 0.5, 0.0]
