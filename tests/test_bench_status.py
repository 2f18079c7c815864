"""tools/bench_status.py: which results files still describe the code (comment-only edits do not count)."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
_spec = importlib.util.spec_from_file_location("bench_status", ROOT / "tools" / "bench_status.py")
bench_status = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(bench_status)


def test_comments_and_docstrings_do_not_change_the_tree():
    a = 'def f(x):\n    """Old words."""\n    return x + 1  # a note\n'
    b = 'def f(x):\n    """New words, longer."""\n    # a new comment\n    return x + 1\n'
    assert bench_status._tree(a) == bench_status._tree(b)


def test_a_changed_default_changes_the_tree():
    a = "class C:\n    rest_change: float = 0.07\n"
    b = "class C:\n    rest_change: float = 0.08\n"
    assert bench_status._tree(a) != bench_status._tree(b)


def test_a_docstring_only_body_still_parses_as_code():
    assert bench_status._tree('def f():\n    """Only words."""\n') == bench_status._tree("def f():\n    pass\n")


def test_script_of_results_files():
    assert bench_status.script_of(Path("extraction_seed1_builtin.json"), {}) == "benchmarks/extraction.py"
    assert bench_status.script_of(Path("detector_seed0.json"), {}) == "benchmarks/detector.py"
    assert bench_status.script_of(Path("x.json"), {"benchmark": "grasp"}) == "benchmarks/grasp.py"


def test_every_results_file_names_an_existing_script():
    for path in sorted((ROOT / "benchmarks" / "results").glob("*.json")):
        script = bench_status.script_of(path, json.loads(path.read_text()))
        assert (ROOT / script).is_file(), f"{path.name}: no script {script}"


def test_sql_comments_do_not_count_but_a_changed_view_does():
    a = "-- old words\nCREATE VIEW v AS SELECT 1;  -- a note\n"
    b = "-- new words\n-- and more\n\nCREATE VIEW v AS SELECT 1;\n"
    assert bench_status._same_code("views.sql", a, b)
    assert not bench_status._same_code("views.sql", a, "CREATE VIEW v AS SELECT 2;\n")
    assert not bench_status._same_code("data.json", "{}", "{}\n")  # other files: any edit counts
