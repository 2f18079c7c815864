"""The Prefect build flows on real synthetic clips: caching, resumption after SIGKILL, categories, runners.

One Prefect test harness (ephemeral API) for the whole session: its start-up is
the slow part. The reference store is built once with the thread runner and the
other tests compare against it.
"""

from __future__ import annotations

import hashlib
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
CATEGORIES = ("cup", "mug")  # the inbox
EXTRA = "knife"  # added later with add-category; its second clip is the "changed" and "dropped" video
DETECTOR = "jsonl"  # the clips' exact detections: fast and deterministic


@pytest.fixture(scope="session")
def clips(request):
    """Two short synthetic clips per category (rendered once, then cached by pytest)."""
    from tests.support.flowclips import synthetic_clips

    found = synthetic_clips(request.config.cache.mkdir("robo-abc-flow-clips"), (*CATEGORIES, EXTRA), 2)
    assert all(len(v) == 2 for v in found.values()), found
    return found


@pytest.fixture(scope="session")
def inbox(clips, tmp_path_factory):
    root = tmp_path_factory.mktemp("inbox")
    for c in CATEGORIES:
        for d in clips[c]:
            shutil.copytree(d, root / c / d.name)
    return root


@pytest.fixture(scope="session")
def reference(prefect_api, inbox, tmp_path_factory):
    """The inbox built once with the thread runner: (store root, flow result)."""
    from flows.build_flow import build_memory_flow

    store = tmp_path_factory.mktemp("ref") / "store"
    result = build_memory_flow(str(inbox), str(store), runner="threads", workers=2, detector=DETECTOR)
    return store, result


def _table(store_root: Path):
    """Every record column except created_at, sorted by id (values compared exactly)."""
    from abc_memory.store import MemoryStore

    store = MemoryStore.open(store_root)
    t = store.sql("SELECT * EXCLUDE (created_at) FROM memory ORDER BY id")
    return t.to_pylist()


def _file_digests(folder: Path) -> dict[str, str]:
    return {str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(folder.rglob("*")) if p.is_file()}


def _whole_videos_only(store_root: Path, in_flight: int = 0) -> tuple[int, int]:
    """Each committed source holds all of its records, and records of no committed source belong to at most
    ``in_flight`` videos (a writer killed between the memory commit and the sources row it writes last)."""
    from abc_memory.store import MemoryStore

    store = MemoryStore.open(store_root)
    src = store.sql("SELECT source_hash, category, sum(records) AS n FROM sources GROUP BY 1, 2").to_pylist()
    per = {(r["source_hash"], r["category"]): r["n"]
           for r in store.sql("SELECT source_hash, category, count(*) AS n FROM memory GROUP BY 1, 2").to_pylist()}
    for r in src:
        assert per.get((r["source_hash"], r["category"]), 0) == r["n"], r
    unfinished = {h for h, _ in set(per) - {(r["source_hash"], r["category"]) for r in src}}
    assert len(unfinished) <= in_flight, unfinished
    return len(src), store.count()


# ---------------------------------------------------------------- tests
def test_reference_build_stores_every_video(reference, inbox):
    store, result = reference
    n = sum(len(list((inbox / c).iterdir())) for c in CATEGORIES)
    assert result["counts"]["built"] == n and result["counts"]["failed"] == 0
    assert sum(v["records"] for v in result["videos"]) > 0, "synthetic clips should give memories"
    n_sources, n_records = _whole_videos_only(store)
    assert n_sources == n and n_records == sum(v["records"] for v in result["videos"])
    md = Path(result["report"]).read_text()
    assert Path(result["report"]).parent == store.resolve() / "reports"
    for c in CATEGORIES:
        assert f"| {c} | 2 | 2 | 0 |" in md


def test_second_run_does_no_work_and_a_changed_video_is_rebuilt(reference, inbox, clips, tmp_path, monkeypatch):
    import abc_memory.build
    from flows.build_flow import build_memory_flow

    ref_store, _ = reference
    store = tmp_path / "store"
    shutil.copytree(ref_store, store)  # the Prefect cache travels with the store (<store>/.prefect-results)
    box = tmp_path / "inbox"
    shutil.copytree(inbox, box)
    calls = []
    real = abc_memory.build.build_clip
    monkeypatch.setattr(abc_memory.build, "build_clip", lambda *a, **k: calls.append(a[0]) or real(*a, **k))

    again = build_memory_flow(str(box), str(store), detector=DETECTOR)
    assert again["counts"]["cached"] == len(again["videos"]) > 0
    assert calls == []  # no task body ran
    assert _table(store) == _table(ref_store)

    # change one video's content (a different clip under the same name): only it is built again
    victim = sorted((box / "cup").iterdir())[0]
    spare = clips[EXTRA][1]
    shutil.copy2(spare / "video.mp4", victim / "video.mp4")
    shutil.copy2(spare / "detections.jsonl", victim / "detections.jsonl")
    third = build_memory_flow(str(box), str(store), detector=DETECTOR)
    built = [v for v in third["videos"] if v["status"] == "built"]
    assert [Path(v["source_uri"]).parent.name for v in built] == [victim.name]
    assert third["counts"]["cached"] == len(third["videos"]) - 1
    assert len(calls) == 1
    from abc_memory.store import MemoryStore

    hashes = set(MemoryStore.open(store).sql("SELECT DISTINCT source_hash FROM sources").column(0).to_pylist())
    assert built[0]["source_hash"] in hashes

    # without Prefect's cache (deleted), the store's sources table still says every video is done
    shutil.rmtree(store / ".prefect-results")
    # every video is found there, one that gave no memories too: its sources row names the detector and
    # the config it was built with
    fourth = build_memory_flow(str(box), str(store), detector=DETECTOR)
    assert {v["source_hash"]: v["status"] for v in fourth["videos"]} == {
        v["source_hash"]: "in-store" for v in third["videos"]}
    assert len(calls) == 1
    n_calls = len(calls)
    # --rebuild builds everything again and adds nothing (records are content-addressed)
    n = MemoryStore.open(store).count()
    fifth = build_memory_flow(str(box), str(store), detector=DETECTOR, rebuild=True)
    assert fifth["counts"]["built"] == len(fifth["videos"]) and len(calls) == n_calls + len(fifth["videos"])
    assert sum(v["added"] for v in fifth["videos"]) == 0 and MemoryStore.open(store).count() == n


def _same_memory_as_reference(reference, inbox, store: Path, runner: str) -> None:
    from flows.build_flow import build_memory_flow

    ref_store, _ = reference
    result = build_memory_flow(str(inbox), str(store), runner=runner, workers=2, detector=DETECTOR)
    assert result["counts"]["built"] == len(result["videos"]), (runner, result["videos"])
    got, expected = _table(store), _table(ref_store)
    assert [r["id"] for r in got] == [r["id"] for r in expected], runner
    assert got == expected, runner


def test_same_memory_from_dask_local_cluster(reference, inbox, tmp_path):
    """Dask LocalCluster of 2 worker processes vs the thread runner: same ids, same values."""
    _same_memory_as_reference(reference, inbox, tmp_path / "dask", "dask")


@pytest.mark.slow
def test_same_memory_from_process_pool(reference, inbox, tmp_path):
    """Prefect's process pool (slow to start: every worker imports Prefect); also run by benchmarks/flows.py."""
    _same_memory_as_reference(reference, inbox, tmp_path / "processes", "processes")


def test_killed_run_keeps_whole_videos_and_next_run_completes(inbox, prefect_api, tmp_path):
    """SIGKILL a real `robo-abc flows run` after its first commit; the next run completes the store.

    The built-in detector makes each video take seconds, so the kill lands midway.
    """
    from flows.build_flow import build_memory_flow

    store = tmp_path / "store"
    env = {**os.environ, "PREFECT_API_URL": prefect_api, "PYTHONPATH": f"{ROOT}{os.pathsep}"
           + os.environ.get("PYTHONPATH", "")}
    cmd = [sys.executable, "-m", "robo_abc", "flows", "run", "--inbox", str(inbox), "--store", str(store),
           "--workers", "1", "--detector", "builtin"]
    proc = subprocess.Popen(cmd, cwd=ROOT, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    first_sources_commit = store / "tables" / "sources" / "_delta_log" / f"{1:020d}.json"
    try:
        deadline = time.time() + 120
        while time.time() < deadline and proc.poll() is None:
            if first_sources_commit.exists():
                break  # the first video is committed: kill the run midway
            time.sleep(0.01)
        assert proc.poll() is None, "the run ended before it could be killed midway"
        os.kill(proc.pid, signal.SIGKILL)
    finally:
        if proc.poll() is None:
            proc.kill()
        proc.wait(30)
    n_videos = sum(len(list((inbox / c).iterdir())) for c in CATEGORIES)
    done, _ = _whole_videos_only(store, in_flight=1)  # one worker: at most the video it was committing
    assert 1 <= done < n_videos
    from abc_memory.store import MemoryStore

    before = {r["source_hash"]: r["records"] for r in MemoryStore.open(store).sources().to_pylist()}

    resumed = build_memory_flow(str(inbox), str(store), detector="builtin")
    counts = resumed["counts"]
    assert counts["failed"] == 0
    status = {v["source_hash"]: v["status"] for v in resumed["videos"]}
    for h, records in before.items():  # finished videos with memories are not built again
        assert status[h] in ("cached", "in-store") or records == 0, (h, status[h])
    assert [h for h, st in status.items() if st == "built" and before.get(h)] == []
    assert counts["built"] >= n_videos - done
    _whole_videos_only(store)

    uninterrupted = tmp_path / "uninterrupted"
    build_memory_flow(str(inbox), str(uninterrupted), detector="builtin")
    assert _table(store) == _table(uninterrupted)


def test_add_category_leaves_other_categories_byte_identical(reference, clips, tmp_path, capsys):
    from abc_memory.store import MemoryStore
    from robo_abc.cli import main

    ref_store, _ = reference
    store = tmp_path / "store"
    shutil.copytree(ref_store, store)
    before = {c: _file_digests(store / "memory" / f"category={c}") for c in CATEGORIES}
    assert all(before.values())
    rc = main(["flows", "add-category", EXTRA.upper(), str(clips[EXTRA][0]), "--store", str(store),
               "--detector", DETECTOR])
    assert rc == 0
    out = capsys.readouterr().out
    assert EXTRA in out and "report:" in out
    after = {c: _file_digests(store / "memory" / f"category={c}") for c in CATEGORIES}
    assert after == before
    s = MemoryStore.open(store)
    assert s.has_category(EXTRA) and s.count(EXTRA) > 0
    assert s.count() == MemoryStore.open(ref_store).count() + s.count(EXTRA)


def test_io_errors_are_retried_bad_input_is_rejected_bugs_fail(prefect_api, clips, tmp_path, monkeypatch):
    import abc_memory.build
    from abc_memory.store import MemoryStore
    from flows.build_flow import build_memory_flow

    box = tmp_path / "inbox"
    shutil.copytree(clips["cup"][0], box / "cup" / "flaky")
    shutil.copytree(clips["mug"][0], box / "cup" / "buggy")
    (box / "mug").mkdir()
    (box / "mug" / "garbage.mp4").write_bytes(b"this is not a video" * 50)
    calls: dict[str, int] = {}
    real = abc_memory.build.build_clip

    def flaky_build(path, category, **kw):
        p = Path(getattr(path, "path", path))  # a path or a SourceSpec
        name = p.parent.name if p.name == "video.mp4" else p.name
        calls[name] = calls.get(name, 0) + 1
        if name == "flaky" and calls[name] == 1:
            raise OSError(5, "Input/output error", str(path))
        if name == "buggy":
            raise ValueError("a bug, not bad input")
        return real(path, category, **kw)

    monkeypatch.setattr(abc_memory.build, "build_clip", flaky_build)
    result = build_memory_flow(str(box), str(tmp_path / "store"), detector=DETECTOR, retries=2,
                               retry_backoff_s=0.05)
    status = {Path(v["source_uri"]).parent.name if Path(v["source_uri"]).name == "video.mp4"
              else Path(v["source_uri"]).name: v for v in result["videos"]}
    assert calls == {"flaky": 2, "buggy": 1, "garbage.mp4": 1}
    assert status["flaky"]["status"] == "built" and status["flaky"]["records"] > 0
    assert status["garbage.mp4"]["status"] == "built" and status["garbage.mp4"]["records"] == 0
    assert status["garbage.mp4"]["rejected"] == 1
    assert status["buggy"]["status"] == "failed" and "a bug" in status["buggy"]["error"]
    store = MemoryStore.open(tmp_path / "store")
    rejects = store.rejects().to_pylist()
    assert any(r["source_uri"].endswith("garbage.mp4") and r["stage"] == "decode" for r in rejects)
    assert "failed" in Path(result["report"]).read_text()
    # the bad file is cached with its reject; the buggy one is tried again next time
    again = build_memory_flow(str(box), str(tmp_path / "store"), detector=DETECTOR, retries=0)
    assert {v["status"] for v in again["videos"] if "garbage" in v["source_uri"]} == {"cached"}
    assert calls["buggy"] == 2


def test_run_report_is_a_prefect_artifact(reference):
    from prefect.client.orchestration import get_client
    from prefect.client.schemas.filters import ArtifactFilter, ArtifactFilterKey

    from flows.report import ARTIFACT_KEY, TABLE_ARTIFACT_KEY

    _, result = reference
    run_id = Path(result["report"]).stem.split("-")[-1]
    with get_client(sync_client=True) as client:
        arts = client.read_artifacts(artifact_filter=ArtifactFilter(
            key=ArtifactFilterKey(any_=[ARTIFACT_KEY, TABLE_ARTIFACT_KEY])))
    mine = [a for a in arts if str(a.flow_run_id).startswith(run_id)]
    assert {a.key for a in mine} == {ARTIFACT_KEY, TABLE_ARTIFACT_KEY}
    md = next(a for a in mine if a.key == ARTIFACT_KEY)
    assert "## Categories" in md.data


def test_one_config_file_gives_the_same_memory_from_build_and_flows_run(reference, inbox, tmp_path, capsys):
    """`--config` / `--set` reach the memory and the store keeps the config; one file serves every command."""
    import json

    from abc_memory.config import load_stage
    from abc_memory.contact.config import config_hash
    from abc_memory.store import MemoryStore
    from robo_abc.cli import main

    cfg = tmp_path / "abc.toml"
    cfg.write_text("[build]\nseed = 3\n[build.clear_frame]\nwindow_after = 8\n[flows]\nworkers = 1\n"
                   "[query]\ntop_k = 3\n")
    by_build, by_flow = tmp_path / "by_build", tmp_path / "by_flow"
    sources = [str(p) for c in CATEGORIES for p in sorted((inbox / c).iterdir())]
    assert main(["build", *sources, "--labels", "auto", "--detector", DETECTOR, "--store", str(by_build),
                 "--config", str(cfg), "--no-progress"]) == 0
    assert main(["flows", "run", "--inbox", str(inbox), "--store", str(by_flow), "--detector", DETECTOR,
                 "--config", str(cfg), "--json"]) == 0
    capsys.readouterr()
    assert _table(by_build) == _table(by_flow)

    expected = load_stage("build", config_file=cfg)
    assert expected.clear_frame.window_after == 8 and expected.seed == 3
    rows = _table(by_build)
    assert {r["config_hash"] for r in rows} == {config_hash(expected)}
    assert config_hash(expected) not in {r["config_hash"] for r in _table(reference[0])}  # the defaults' memory
    for root in (by_build, by_flow):
        saved = MemoryStore.open(root).stored_configs()
        assert list(saved) == [config_hash(expected)]
        assert saved[config_hash(expected)]["config"]["clear_frame"]["window_after"] == 8

    # the same file and a --set on top: the --set wins, and `config show` prints what was stored
    assert main(["build", sources[0], "--labels", "auto", "--detector", DETECTOR, "--store", str(by_build),
                 "--config", str(cfg), "--set", "clear_frame.window_after=4", "--no-progress"]) == 0
    capsys.readouterr()
    assert main(["config", "show", "--store", str(by_build)]) == 0
    listing = capsys.readouterr().out
    assert config_hash(expected) in listing and len(listing.strip().splitlines()) == 2
    other = next(h for h in MemoryStore.open(by_build).stored_configs() if h != config_hash(expected))
    assert main(["config", "show", "--store", str(by_build), "--hash", other[:6]]) == 0
    assert json.loads(capsys.readouterr().out)["config"]["clear_frame"]["window_after"] == 4

    # a --set reaches the records themselves (clear_frame.window_after=8 leaves these clips' F_c where it
    # was, the hand covers the object after F_j; the number of sampled points cannot stay)
    three = tmp_path / "three"
    assert main(["build", sources[0], "--labels", "auto", "--detector", DETECTOR, "--store", str(three),
                 "--set", "postprocess.n_points=3", "--no-progress"]) == 0
    capsys.readouterr()
    assert {len(r["contact_points"]) for r in _table(three)} == {3}

    # a wrong field is one line naming the valid ones, before anything is written
    before = _file_digests(by_build)
    assert main(["build", sources[0], "--labels", "auto", "--store", str(by_build),
                 "--set", "clear_frame.nope=1"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "unknown config field build.clear_frame.nope" in err
    assert "window_after" in err
    assert main(["flows", "run", "--inbox", str(inbox), "--store", str(by_flow), "--set", "query.top_k=2"]) == 2
    assert "does not use stage [query]" in capsys.readouterr().err
    assert _file_digests(by_build) == before


def test_dask_local_cluster_builds_straight_into_s3(reference, inbox, s3_root):
    """2 Dask worker processes writing the memory to object storage (a moto S3 server on loopback): the
    same memory as the thread runner's local store."""
    _same_memory_as_reference(reference, inbox, s3_root, "dask")
    from abc_memory.store import MemoryStore

    assert MemoryStore.open(s3_root).table_format == "delta"
