"""The intervals printed beside headline rates (benchmarks/support/common.py) are Wilson score intervals."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import pytest

_PATH = Path(__file__).resolve().parents[1] / "benchmarks" / "support" / "common.py"
_spec = importlib.util.spec_from_file_location("bench_support_common", _PATH)
common = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(common)


@pytest.mark.parametrize(("k", "n", "lo", "hi"), [
    (0, 10, 0.0, 0.2775),  # textbook values (Wilson 1927 / Newcombe 1998, 95 %)
    (5, 10, 0.2366, 0.7634),
    (10, 10, 0.7225, 1.0),
    (12, 19, 0.4104, 0.8085),
])
def test_wilson_matches_known_values(k, n, lo, hi):
    got = common.wilson(k, n)
    assert got == pytest.approx((lo, hi), abs=1e-4)


def test_wilson_narrows_with_more_trials_and_contains_the_rate():
    small, large = common.wilson(6, 10), common.wilson(60, 100)
    assert small[0] < 0.6 < small[1] and large[0] < 0.6 < large[1]
    assert large[1] - large[0] < small[1] - small[0]


def test_wilson_refuses_impossible_counts_and_has_no_interval_without_trials():
    assert common.wilson(0, 0) is None
    with pytest.raises(ValueError, match="k <= n"):
        common.wilson(11, 10)


def test_ci_text_rounds_the_count_from_the_rate():
    assert common.ci_text(0.632, 19) == "[0.41, 0.81]"
    assert common.ci_text(None, 19) == "-" and common.ci_text(0.5, 0) == "-"
