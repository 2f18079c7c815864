"""The layers point one way (abc_memory -> runtime -> flows -> robo_abc) and no modules import each other."""

import runpy
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
checker = runpy.run_path(str(ROOT / "tools" / "check_imports.py"))


def test_the_tree_has_no_upward_import_and_no_cycle():
    assert checker["problems"](ROOT) == []


def test_the_checker_finds_an_upward_import_and_a_lazy_cycle(tmp_path):
    files = {
        "abc_memory/__init__.py": "",
        "abc_memory/a.py": "def f():\n    from abc_memory.b import g\n",
        "abc_memory/b.py": "from . import a\n",
        "runtime/__init__.py": "",
        "runtime/q.py": "import abc_memory.a\n",
        "flows/__init__.py": "",
        "robo_abc/__init__.py": "",
        "abc_memory/c.py": "from runtime.q import x\n",
    }
    for name, text in files.items():
        (tmp_path / name).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / name).write_text(text)
    found = checker["problems"](tmp_path)
    assert any("abc_memory.c imports runtime.q, a layer above it" in p for p in found), found
    assert "import cycle: abc_memory.a <-> abc_memory.b" in found
    assert len(found) == 2
