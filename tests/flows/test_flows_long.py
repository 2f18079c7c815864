"""A long recording through the Prefect flow: one task, commits in batches, per-event labels, and a run
killed between two batches (a real process, SIGKILL) that the next run carries on without redoing work."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def rec(request):
    from tests.support.longrec import recording

    return recording(request.config.cache.mkdir("robo-abc-long-recording"))


@pytest.fixture()
def inbox(rec, tmp_path):
    """EPIC's layout: the video's frame folder, its HOA pickle, the action CSV and the noun vocabulary."""
    box = tmp_path / "inbox"
    shutil.copytree(rec / "rgb_frames", box / "rgb_frames")
    return box


def _memory(store: Path) -> list[dict]:
    from abc_memory.store import MemoryStore

    t = MemoryStore.open(store).sql("SELECT * EXCLUDE (created_at) FROM memory ORDER BY id")
    return t.to_pylist()


def test_long_video_is_one_task_labelled_per_event_committed_in_batches(prefect_api, rec, inbox, tmp_path):
    from abc_memory.store import MemoryStore
    from flows.build_flow import build_memory_flow

    ann = {"path": str(rec / "EPIC_100_train.csv"), "nouns": "all"}
    result = build_memory_flow(str(inbox), str(tmp_path / "store"), detector="hoa", detections=str(rec / "hand-objects"),
                               annotations=ann, batch_events=1)
    assert len(result["videos"]) == 1
    v = result["videos"][0]
    events = [json.loads(line) for line in (rec / "events.jsonl").read_text().splitlines()]
    assert v["status"] == "built" and v["records"] == len(events) and v["batches"] == len(events)
    assert v["frames"] == 900 and v["frames_decoded"] < 900
    assert v["records_by_category"] == {"cup": 2, "knife": 1, "mug": 1}
    store = MemoryStore.open(tmp_path / "store")
    cats = store.sql("SELECT category, count(*) AS n FROM memory GROUP BY 1 ORDER BY 1").to_pylist()
    assert cats == [{"category": "cup", "n": 2}, {"category": "knife", "n": 1}, {"category": "mug", "n": 1}]
    assert store.sql("SELECT count(*) AS n FROM progress").column("n")[0].as_py() == len(events) - 1
    md = Path(result["report"]).read_text()
    assert "| frames | decoded |" in md and "cup: 2, knife: 1, mug: 1" in md
    # the task's progress in frames and events is a Prefect progress artifact of the run
    from prefect.client.orchestration import get_client
    from prefect.client.schemas.filters import ArtifactFilter, ArtifactFilterType

    run_id = Path(result["report"]).stem.split("-")[-1]
    with get_client(sync_client=True) as client:
        arts = client.read_artifacts(artifact_filter=ArtifactFilter(type=ArtifactFilterType(any_=["progress"])))
    mine = [a for a in arts if str(a.flow_run_id).startswith(run_id)]
    assert mine and mine[-1].data == 100.0 and f"events {len(events)}/{len(events)}" in mine[-1].description
    # the next run is a cache hit; other kept nouns are another build (labels are part of the key)
    again = build_memory_flow(str(inbox), str(tmp_path / "store"), detector="hoa",
                              detections=str(rec / "hand-objects"), annotations=ann, batch_events=1)
    assert again["videos"][0]["status"] == "cached"
    fewer = build_memory_flow(str(inbox), str(tmp_path / "store"), detector="hoa",
                              detections=str(rec / "hand-objects"), annotations={**ann, "nouns": "cup"})
    assert fewer["videos"][0]["status"] == "built" and fewer["videos"][0]["records"] == 2


def test_killed_between_batches_resumes_without_redoing_work(prefect_api, rec, inbox, tmp_path):
    store = tmp_path / "store"
    env = {**os.environ, "PREFECT_API_URL": prefect_api,
           "PYTHONPATH": f"{ROOT}{os.pathsep}" + os.environ.get("PYTHONPATH", "")}
    cmd = [sys.executable, "-m", "robo_abc", "flows", "run", "--inbox", str(inbox), "--store", str(store),
           "--workers", "1", "--detector", "jsonl", "--detections", str(rec / "detections"),
           "--annotations", str(rec / "annotations.csv"), "--nouns", "all", "--batch-events", "1", "--json"]
    killed = subprocess.run(cmd, cwd=ROOT, env={**env, "ROBO_ABC_STORE_CRASH_AT": "after_commit:2"},
                            capture_output=True, text=True, timeout=300)
    assert killed.returncode == -9, killed.stderr[-2000:]  # SIGKILL right after the second batch
    from abc_memory.store import MemoryStore

    s = MemoryStore.open(store)
    assert s.count() == 2 and s.sql("SELECT count(*) AS n FROM sources").column("n")[0].as_py() == 0
    done = s.sql("SELECT max(upto_frame) AS f FROM progress").column("f")[0].as_py()
    again = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True, timeout=300)
    assert again.returncode == 0, again.stderr[-2000:]
    v = json.loads(again.stdout)["videos"][0]
    assert v["status"] == "built" and v["resumed_from"] == done and v["skipped"] == 0
    assert v["records"] == 4 and v["added"] == 2  # the two committed before the kill are not built again
    # the same memory as a run that was never killed
    clean = tmp_path / "clean"
    ok = subprocess.run([*cmd[:cmd.index("--store") + 1], str(clean), *cmd[cmd.index("--store") + 2:]], cwd=ROOT,
                        env=env, capture_output=True, text=True, timeout=300)
    assert ok.returncode == 0, ok.stderr[-2000:]
    assert _memory(store) == _memory(clean)
