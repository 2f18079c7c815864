"""Every published benchmark figure can be traced: each results file names the commit it ran from and its seed."""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest

RESULTS = Path(__file__).resolve().parents[1] / "benchmarks" / "results"
FILES = sorted(RESULTS.glob("*.json"))


def test_there_are_results_files():
    assert FILES, f"no results files in {RESULTS}"


@pytest.mark.parametrize("path", FILES, ids=[p.name for p in FILES])
def test_results_file_names_its_commit_and_seed(path):
    data = json.loads(path.read_text())
    assert isinstance(data, dict), f"{path.name}: not a JSON object"
    assert re.fullmatch(r"[0-9a-f]{40}", str(data.get("commit", ""))), (
        f"{path.name}: commit {data.get('commit')!r} is not a clean 40-hex commit (a '-dirty' run is not reproducible)"
    )
    assert "seed" in data, f"{path.name}: no seed"
    if data["seed"] is None:  # a script that draws from several seeds says how
        assert str(data.get("seeds", "")).strip(), f"{path.name}: seed is null and 'seeds' does not say how it draws"


AFFORDANCE = sorted(RESULTS.glob("affordance*.json"))


@pytest.mark.parametrize("path", AFFORDANCE, ids=[p.name for p in AFFORDANCE])
def test_affordance_markdown_is_its_json_and_names_every_same_run_row(path, monkeypatch):
    """The published affordance summary is the one its JSON renders to (no hand edits, no figure from another
    run), and it shows each row the README quotes beside the headline: the paper's vote, the object vote,
    the paper's rules, the ORACLE memory and both floors."""
    import sys

    monkeypatch.syspath_prepend(str(RESULTS.parent))
    sys.modules.pop("affordance", None)
    import affordance

    data = json.loads(path.read_text())
    md = affordance.markdown(data)
    assert path.with_suffix(".md").read_text() == md
    if "object_vote" in data:
        for row in ("the paper's 5-point vote for every query", "the object vote for every query",
                    "the paper's rules throughout", "ORACLE memory", "| box centre |", "| random in box |"):
            assert row in md, f"{path.name}: no {row!r} row"
        assert data["default_seen_vote"] == "object" and data["other_vote"]["seen_vote"] is None
