"""The store's versions from the command line: history, --as-of, migrate, vacuum, and their errors."""

from __future__ import annotations

import json

from abc_memory.store import MemoryStore, StoreConfig
from abc_memory.store.testing import random_records
from robo_abc.cli import main


def _store(root, fmt="delta"):
    s = MemoryStore.create(root, encoder_id="test-encoder", embedding_dim=16, config=StoreConfig(table_format=fmt))
    s.append(random_records(5, dim=16, categories=["cup"], seed=1))
    s.append(random_records(4, dim=16, categories=["mug"], seed=2))
    return s


def test_history_and_as_of_on_the_command_line(tmp_path, capsys):
    _store(tmp_path / "s")
    assert main(["history", "--store", str(tmp_path / "s"), "--json"]) == 0
    rows = [json.loads(line) for line in capsys.readouterr().out.splitlines()]
    assert [r["version"] for r in rows] == [2, 1, 0] and rows[0]["categories"] == ["mug"] and rows[0]["records"] == 4
    assert main(["stats", "--store", str(tmp_path / "s"), "--as-of", "1", "--json"]) == 0
    st = json.loads(capsys.readouterr().out)
    assert st["version"] == 1 and st["records"] == 5 and st["table_format"] == "delta"
    assert main(["sql", "SELECT count(*) AS n FROM memory", "--store", str(tmp_path / "s"), "--as-of", "1",
                 "--format", "csv"]) == 0
    assert capsys.readouterr().out.splitlines() == ["n", "5"]
    assert main(["sql", "SELECT 1", "--store", str(tmp_path / "s"), "--as-of", "7"]) == 2
    assert "no version 7" in capsys.readouterr().err
    assert main(["stats", "--store", str(tmp_path / "s"), "--as-of", "yesterday"]) == 2
    assert "neither a version number nor an ISO timestamp" in capsys.readouterr().err


def test_migrate_vacuum_and_history_of_a_journal_store(tmp_path, capsys):
    _store(tmp_path / "j", fmt="journal")
    assert main(["history", "--store", str(tmp_path / "j")]) == 2
    assert "robo-abc migrate" in capsys.readouterr().err
    assert main(["vacuum", "--store", str(tmp_path / "j")]) == 2
    assert main(["migrate", "--store", str(tmp_path / "j")]) == 0
    out = capsys.readouterr().out
    assert "1.1 -> 2.0" in out and "9 records" in out
    assert main(["migrate", "--store", str(tmp_path / "j")]) == 0
    assert "already format 2.0" in capsys.readouterr().out
    assert main(["vacuum", "--store", str(tmp_path / "j"), "--dry-run"]) == 0
    assert "memory: would delete 0 files" in capsys.readouterr().out
    assert main(["check", "--store", str(tmp_path / "j")]) == 0
