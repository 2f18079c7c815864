"""Run reports and the pieces of the flows that need no Prefect API (fast)."""

from __future__ import annotations

import os
import time
from datetime import UTC, datetime

import pytest

from flows import report


def _summaries():
    return [
        {"source_uri": "/in/cup/a/video.mp4", "category": "cup", "status": "built", "events": 3, "records": 2,
         "added": 2, "rejected": 1, "reject_reasons": {"no_skin": 1}},
        {"source_uri": "/in/cup/b/video.mp4", "category": "cup", "status": "cached", "events": 2, "records": 2,
         "added": 2, "rejected": 0, "reject_reasons": {}},
        {"source_uri": "/in/mug/c/video.mp4", "category": "mug", "status": "built", "events": 1, "records": 0,
         "added": 0, "rejected": 2, "reject_reasons": {"no_skin": 1, "blurry": 1}},
        {"source_uri": "/in/mug/d|x.mp4", "category": "mug", "status": "failed", "events": 0, "records": 0,
         "added": 0, "rejected": 0, "reject_reasons": {}, "error": "OSError: disk gone"},
    ]


def test_category_totals_count_statuses_and_reasons():
    cats = {c["category"]: c for c in report.category_totals(_summaries())}
    assert set(cats) == {"cup", "mug"}
    cup, mug = cats["cup"], cats["mug"]
    assert (cup["videos"], cup["built"], cup["cached"], cup["failed"]) == (2, 1, 1, 0)
    assert (cup["events"], cup["accepted"], cup["rejected"]) == (5, 4, 1)
    assert cup["added"] == 2  # a cached video adds nothing in this run
    assert mug["failed"] == 1 and mug["reject_reasons"] == "blurry: 1, no_skin: 1"


def test_markdown_has_categories_videos_and_escapes_pipes():
    md = report.render_markdown(_summaries(), meta={"flow": "build-memory", "store": "/s", "runner": "threads"})
    assert md.startswith("# Robo-ABC memory build: build-memory")
    assert "## Categories" in md and "## Videos" in md
    assert "| cup | 2 | 1 | 1 | 0 | 0 | 5 | 4 | 2 | 1 | no_skin: 1 |" in md
    assert "d\\|x.mp4" in md  # a pipe in a path does not break the table
    assert "OSError: disk gone" in md
    assert "- **runner**: `threads`" in md
    assert "_No videos found._" in report.render_markdown([], meta={})


def test_write_report_never_overwrites(tmp_path):
    now = datetime(2026, 1, 2, 3, 4, 5, tzinfo=UTC)
    a = report.write_report(tmp_path, "a", run_id="abcdef0123", now=now)
    b = report.write_report(tmp_path, "b", run_id="abcdef0123", now=now)
    assert a.name == "run-20260102T030405Z-abcdef01.md" and a.parent == tmp_path / "reports"
    assert b != a and a.read_text() == "a" and b.read_text() == "b"
    assert not [p for p in (tmp_path / "reports").iterdir() if p.name.startswith(".tmp")]


def test_discover_inbox_layout_hidden_and_settle(tmp_path):
    from flows.build_flow import discover_inbox

    for cat, name in [("cup", "a.mp4"), ("cup", "b.mp4"), ("Mug", "c.mp4"), ("mug2", ".partial.mp4")]:
        (tmp_path / cat).mkdir(exist_ok=True)
        (tmp_path / cat / name).write_bytes(b"x")
    (tmp_path / "cup" / "notes.txt").write_text("not a video")
    (tmp_path / ".trash").mkdir()
    (tmp_path / ".trash" / "z.mp4").write_bytes(b"x")
    (tmp_path / "loose.mp4").write_bytes(b"x")  # not inside a category folder
    jobs = discover_inbox(tmp_path)
    assert [(j["category"], os.path.basename(j["path"])) for j in jobs] == [
        ("cup", "a.mp4"), ("cup", "b.mp4"), ("mug", "c.mp4")]
    old = time.time() - 100
    os.utime(tmp_path / "cup" / "a.mp4", (old, old))
    os.utime(tmp_path / "Mug" / "c.mp4", (old, old))
    settled = discover_inbox(tmp_path, settle_seconds=30)
    assert [os.path.basename(j["path"]) for j in settled] == ["a.mp4", "c.mp4"]


def test_discover_inbox_missing_folder_is_input_error(tmp_path):
    from abc_memory.errors import InputError
    from flows.build_flow import discover_inbox

    with pytest.raises(InputError, match="nope"):
        discover_inbox(tmp_path / "nope")


def test_retry_condition_only_for_oserror():
    from prefect.states import Failed

    from abc_memory.errors import InputError
    from flows.build_flow import retry_on_oserror

    assert retry_on_oserror(None, None, Failed(data=OSError(5, "I/O error")))
    assert retry_on_oserror(None, None, Failed(data=TimeoutError("nfs")))  # an OSError subclass
    assert not retry_on_oserror(None, None, Failed(data=InputError("bad.mp4: not a video")))
    assert not retry_on_oserror(None, None, Failed(data=ValueError("bug")))


def test_build_config_overrides_and_unknown_fields():
    from abc_memory.errors import UserError
    from flows.build_flow import build_config_from

    cfg = build_config_from({"seed": 7, "events": {"min_run_frames": 5}})
    assert cfg.seed == 7 and cfg.events.min_run_frames == 5
    assert build_config_from(None) == build_config_from({})
    with pytest.raises(UserError, match="events.nope"):
        build_config_from({"events": {"nope": 1}})


def test_schedule_arguments_are_validated(tmp_path):
    from abc_memory.errors import UserError
    from flows.schedule import deployment_parameters, schedule_kwargs

    assert schedule_kwargs("*/5 * * * *", None) == {"cron": "*/5 * * * *"}
    assert schedule_kwargs(None, 30) == {"interval": 30.0}
    with pytest.raises(UserError, match="exactly one"):
        schedule_kwargs(None, None)
    with pytest.raises(UserError, match="invalid cron"):
        schedule_kwargs("every minute please", None)
    with pytest.raises(UserError, match="positive"):
        schedule_kwargs(None, -1)
    with pytest.raises(UserError, match="not a folder"):
        deployment_parameters(tmp_path / "nope", tmp_path / "store")
    p = deployment_parameters(tmp_path, "store", runner="dask", dask_address=None)
    assert p["inbox"] == str(tmp_path.resolve()) and os.path.isabs(p["store"]) and "dask_address" not in p


def test_cli_bad_input_is_one_line(tmp_path, capsys):
    from robo_abc.cli import main

    assert main(["flows", "run", "--inbox", str(tmp_path / "missing"), "--store", str(tmp_path / "s")]) == 2
    err = capsys.readouterr().err
    assert "missing" in err and len(err.strip().splitlines()) == 1
    assert main(["flows", "add-category", "a=b", str(tmp_path), "--store", str(tmp_path / "s")]) == 2
    assert "invalid category name" in capsys.readouterr().err
    assert main(["flows", "run", "--inbox", str(tmp_path), "--store", str(tmp_path / "s"),
                 "--dask-address", "tcp://x:1"]) == 2
    assert "--runner dask" in capsys.readouterr().err
    assert main(["flows", "serve", "--inbox", str(tmp_path), "--store", str(tmp_path / "s"), "--cron", "nope"]) == 2
    assert "invalid cron" in capsys.readouterr().err
