"""The selection study (benchmarks/selection.py) measures every rule against the paper's rule at k = 5."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import pytest

_PATH = Path(__file__).resolve().parents[1] / "benchmarks" / "selection.py"
_spec = importlib.util.spec_from_file_location("bench_selection", _PATH)
selection = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(selection)

PAPER = "similarity (paper) k=5"
OTHER = "consensus sigma=0.2 k=5"


def _seed(paper: float, other: float) -> dict:
    sr = {PAPER: paper, OTHER: other}
    return {"sr": {"seen": sr, "unseen": dict(sr), "overall": dict(sr)}}


def test_gain_is_the_mean_over_seeds_of_the_difference_to_the_paper_with_its_standard_error():
    out = selection.summarise([_seed(0.6, 0.7), _seed(0.5, 0.7), _seed(0.7, 0.6)])["seen"]
    assert out[PAPER]["gain_vs_paper"] == 0.0 and out[PAPER]["gain_se"] == 0.0
    assert out[OTHER]["per_seed"] == [0.7, 0.7, 0.6]
    assert out[OTHER]["gain_vs_paper"] == pytest.approx((0.1 + 0.2 - 0.1) / 3)
    # sample standard deviation of (0.1, 0.2, -0.1) over sqrt(3)
    assert out[OTHER]["gain_se"] == pytest.approx(0.152753 / 3 ** 0.5, abs=1e-5)


def test_one_seed_has_no_standard_error_and_the_table_shows_only_the_gain():
    r = selection.summarise([_seed(0.5, 0.75)])
    assert r["overall"][OTHER]["gain_se"] is None
    md = selection.markdown({"seeds": [0], "seed_role": "tuning", "commit": "abc", "summary": r,
                             "params": {"clips": 6, "scenes": 5, "ks": [5]}, "per_seed": [{"records": 40}]})
    assert f"| {OTHER} | 0.750 / 0.750 | 0.750 | 0.750 | +0.250 | +0.250 |" in md


def test_rules_start_with_the_papers_and_name_each_sigma_and_margin():
    table = selection.rules([0.1, 0.3], [0.0, 0.1], default_margin=0.1)
    assert list(table) == ["similarity (paper)", "consensus sigma=0.1", "consensus sigma=0.3",
                           "in box, inner margin 0", "in box, inner margin 0.1 (default)"]
    assert table["similarity (paper)"] == {"selection": "similarity", "in_box_margin": None}
    assert table["consensus sigma=0.3"] == {"selection": "consensus", "consensus_sigma": 0.3, "in_box_margin": None}
    assert table["in box, inner margin 0"] == {"selection": "similarity", "in_box_margin": 0.0}
