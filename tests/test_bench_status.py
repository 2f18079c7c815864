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


def _write(root: Path, rel: str, text: str = "") -> None:
    path = root / rel
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text)


def test_reachable_follows_imports_strings_and_data_files(tmp_path):
    _write(tmp_path, "benchmarks/b.py", "import sys\n\ndef main():\n    from abc_memory.x import f\n"
                                        "    code = 'import runtime.q\\nrun()\\n'\n"
                                        "    cmd = [sys.executable, '-m', 'robo_abc']\n")
    _write(tmp_path, "abc_memory/__init__.py")
    _write(tmp_path, "abc_memory/x.py", "from .y import g\nSTAGE = 'flows.cfg:Config'\n")
    _write(tmp_path, "abc_memory/y.py")
    _write(tmp_path, "abc_memory/views.sql", "SELECT 1;")
    _write(tmp_path, "abc_memory/unused.py")
    _write(tmp_path, "abc_memory/sub/__init__.py")
    _write(tmp_path, "abc_memory/sub/data.json", "{}")
    _write(tmp_path, "runtime/__init__.py")
    _write(tmp_path, "runtime/q.py")
    _write(tmp_path, "flows/__init__.py")
    _write(tmp_path, "flows/cfg.py")
    _write(tmp_path, "robo_abc/__init__.py")
    _write(tmp_path, "robo_abc/__main__.py", "from robo_abc.cli import main\n")
    _write(tmp_path, "robo_abc/cli.py")
    got = bench_status.reachable("benchmarks/b.py", root=tmp_path)
    assert {"abc_memory/x.py", "abc_memory/y.py", "abc_memory/__init__.py", "abc_memory/views.sql",
            "runtime/q.py", "flows/cfg.py", "robo_abc/__main__.py", "robo_abc/cli.py"} <= got
    assert "abc_memory/unused.py" not in got
    assert "abc_memory/sub/data.json" not in got  # another package's data: only when that package is reached


def test_the_store_benchmark_does_not_run_the_contact_extraction():
    store = bench_status.reachable("benchmarks/store.py")
    assert "abc_memory/store/delta_store.py" in store
    assert "abc_memory/contact/postprocess.py" not in store
    assert "abc_memory/contact/postprocess.py" in bench_status.reachable("benchmarks/extraction.py")


def test_a_results_file_that_records_its_loaded_code_is_checked_against_that_only(tmp_path):
    _write(tmp_path, "benchmarks/b.py", "def main():\n    from abc_memory.x import f\n    from abc_memory.y import g\n")
    _write(tmp_path, "benchmarks/w.py", "import subprocess\nfrom abc_memory.x import f\n")
    for rel in ("abc_memory/__init__.py", "abc_memory/x.py", "abc_memory/y.py"):
        _write(tmp_path, rel)
    _write(tmp_path, "abc_memory/views.sql", "SELECT 1;")
    loaded = {"loaded_code": ["abc_memory/__init__.py", "abc_memory/x.py", "benchmarks/b.py"]}
    got = bench_status.code_of("benchmarks/b.py", loaded, root=tmp_path)
    assert got == {"abc_memory/__init__.py", "abc_memory/x.py", "abc_memory/views.sql", "benchmarks/b.py"}
    # no record: all it reaches; a script with subprocesses: its record misses their imports, so the same
    assert "abc_memory/y.py" in bench_status.code_of("benchmarks/b.py", {}, root=tmp_path)
    assert bench_status.code_of("benchmarks/w.py", loaded, root=tmp_path) == bench_status.reachable(
        "benchmarks/w.py", root=tmp_path) | {"benchmarks/w.py"}


def test_bench_run_records_the_loaded_code_in_the_files_its_script_writes(tmp_path):
    spec = importlib.util.spec_from_file_location("bench_run", ROOT / "tools" / "bench_run.py")
    bench_run = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bench_run)
    import abc_memory.boxes  # noqa: F401

    files = bench_run.loaded_code()
    assert "abc_memory/boxes.py" in files
    assert not any(f.startswith(("tests/", ".venv/", "tools/")) for f in files)
    path = tmp_path / "new.json"
    path.write_text(json.dumps({"commit": "b", "seed": 1}))
    assert bench_run.record([path], ["abc_memory/boxes.py"], ["benchmarks/b.py", "--seed", "1"]) == [path]
    assert json.loads(path.read_text()) == {"commit": "b", "seed": 1, "loaded_code": ["abc_memory/boxes.py"],
                                            "command": ["benchmarks/b.py", "--seed", "1"]}


def test_rerun_runs_each_recorded_command_once_and_lists_files_without_one(tmp_path, monkeypatch, capsys):
    cmd = ["benchmarks/extraction.py", "--seed", "1"]
    (tmp_path / "a.json").write_text(json.dumps({"command": cmd}))
    (tmp_path / "b.json").write_text(json.dumps({"command": cmd}))  # one run wrote both
    (tmp_path / "old.json").write_text(json.dumps({"commit": "x"}))
    ran = []

    class Done:
        returncode = 0

    monkeypatch.setattr(bench_status.subprocess, "run", lambda line, cwd: ran.append(line) or Done())
    rows = [{"file": "a.json"}, {"file": "b.json"}, {"file": "old.json"}]
    assert bench_status.rerun(rows, tmp_path, "py") == 0
    assert ran == [["py", str(bench_status.ROOT / "tools" / "bench_run.py"), *cmd]]
    assert "old.json: no recorded command" in capsys.readouterr().err


class _FakeRuns:
    """Popen stand-in: each process ends after a few polls; records what ran beside what."""

    def __init__(self, fail=()):
        self.live, self.started, self.beside, self.fail = [], [], [], set(fail)

    def __call__(self, line, cwd, stdout, stderr):
        fake = self

        class Proc:
            polls, returncode, name = 0, None, Path(line[2]).stem + " " + " ".join(line[3:])

            def poll(self):
                self.polls += 1
                if self.polls >= 3:
                    self.returncode = 1 if self.name in fake.fail else 0
                    if self in fake.live:
                        fake.live.remove(self)
                return self.returncode

        proc = Proc()
        self.beside.append((proc.name, sorted(p.name for p in self.live)))
        self.live.append(proc)
        self.started.append(proc.name)
        return proc


def _stale(tmp_path, commands):
    rows = []
    for i, cmd in enumerate(commands):
        (tmp_path / f"r{i}.json").write_text(json.dumps({"command": cmd}))
        rows.append({"file": f"r{i}.json"})
    return rows


def test_parallel_rerun_keeps_scratch_groups_apart_and_runs_timing_benchmarks_last_alone(tmp_path, monkeypatch):
    runs = _FakeRuns()
    monkeypatch.setattr(bench_status.subprocess, "Popen", runs)
    monkeypatch.setattr(bench_status.time, "sleep", lambda s: None)
    rows = _stale(tmp_path, [["benchmarks/api_load.py"], ["benchmarks/extraction.py", "--seed", "1"],
                             ["benchmarks/object_support.py"], ["benchmarks/grasp.py"],
                             ["benchmarks/flows.py"], ["benchmarks/affordance.py", "--seed", "0"]])
    assert bench_status.rerun(rows, tmp_path, "py", jobs=2, logs=tmp_path / "logs") == 0
    assert sorted(runs.started) == sorted(["api_load ", "extraction --seed 1", "object_support ", "grasp ",
                                           "flows ", "affordance --seed 0"])
    assert runs.started[-2:] == ["api_load ", "flows "]  # the timing benchmarks, after every other
    beside = dict(runs.beside)
    assert beside["api_load "] == [] and beside["flows "] == []  # ... and alone
    assert all(len(b) <= 1 for _, b in runs.beside)  # two at a time
    assert "extraction --seed 1" not in beside["object_support "]  # they share benchmarks/work/extraction
    assert beside["grasp "] == ["extraction --seed 1"]  # ... while unrelated ones run side by side
    assert (tmp_path / "logs").is_dir()


def test_parallel_rerun_starts_nothing_after_a_failure_and_returns_its_exit_code(tmp_path, monkeypatch):
    runs = _FakeRuns(fail={"extraction "})
    monkeypatch.setattr(bench_status.subprocess, "Popen", runs)
    monkeypatch.setattr(bench_status.time, "sleep", lambda s: None)
    rows = _stale(tmp_path, [["benchmarks/extraction.py"], ["benchmarks/object_support.py"],
                             ["benchmarks/flows.py"]])
    assert bench_status.rerun(rows, tmp_path, "py", jobs=2, logs=tmp_path / "logs") == 1
    assert runs.started == ["extraction "]
