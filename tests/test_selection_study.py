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


def test_rules_start_with_the_papers_and_name_each_sigma():
    assert list(selection.rules([0.1, 0.3])) == ["similarity (paper)", "consensus sigma=0.1", "consensus sigma=0.3"]
    assert selection.rules([0.3])["consensus sigma=0.3"] == {"selection": "consensus", "consensus_sigma": 0.3}


def test_in_box_rule_takes_the_best_similarity_among_points_inside_the_shrunk_box_else_among_all():
    from types import SimpleNamespace as NS

    def answer(*mems):
        return NS(box=(0.0, 0.0, 100.0, 100.0),
                  memories=[NS(mapped_point=p, correspondence_similarity=s) for p, s in mems])

    # the most similar memory maps onto the box's rim: the rule takes the best one inside
    a = answer(((2.0, 50.0), 0.9), ((50.0, 50.0), 0.6), ((60.0, 40.0), 0.7))
    assert selection.in_box_choice(a, 3, 0.0) == 0  # on the rim is inside the box itself
    assert selection.in_box_choice(a, 3, 0.1) == 2  # ... but not inside the box less 10 % per side
    assert selection.in_box_choice(a, 2, 0.1) == 1  # only the first k count
    # none inside: the paper's rule over all k
    b = answer(((2.0, 50.0), 0.5), ((99.0, 99.0), 0.8))
    assert selection.in_box_choice(b, 2, 0.1) == 1
