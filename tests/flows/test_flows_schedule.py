"""The scheduled inbox build against a real `prefect server start`: a video dropped in while it runs is built.

Starts its own server (SQLite in a temporary PREFECT_HOME, loopback, a free
port), then `robo-abc flows serve --interval`, and stops both at the end.
"""

from __future__ import annotations

import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _stop(proc: subprocess.Popen, name: str) -> None:
    """SIGINT first (serve pauses its schedule, the server shuts down cleanly), then SIGKILL the group."""
    if proc.poll() is not None:
        return
    try:
        os.killpg(proc.pid, signal.SIGINT)
        proc.wait(20)
    except (subprocess.TimeoutExpired, ProcessLookupError):
        try:
            os.killpg(proc.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
        proc.wait(10)


def _wait_healthy(url: str, proc: subprocess.Popen, timeout: float) -> None:
    import httpx

    deadline = time.time() + timeout
    while time.time() < deadline:
        if proc.poll() is not None:
            raise AssertionError(f"prefect server exited with {proc.returncode}")
        try:
            if httpx.get(f"{url}/health", timeout=2).status_code == 200:
                return
        except httpx.HTTPError:
            pass
        time.sleep(0.5)
    raise AssertionError(f"prefect server at {url} not healthy after {timeout} s")


def _stored_sources(store: Path) -> set[str]:
    from abc_memory.store import MemoryStore

    if not (store / "meta" / "info.json").exists():
        return set()
    try:
        t = MemoryStore.open(store).sql("SELECT DISTINCT source_uri FROM sources")
    except Exception:  # noqa: BLE001 - no sources table yet
        return set()
    return set(t.column(0).to_pylist())


def _wait_for(pred, timeout: float, what: str, procs) -> None:
    deadline = time.time() + timeout
    while time.time() < deadline:
        if pred():
            return
        for name, p in procs:
            if p.poll() is not None:
                raise AssertionError(f"{name} exited with {p.returncode} while waiting for {what}")
        time.sleep(0.5)
    raise AssertionError(f"timed out after {timeout} s waiting for {what}")


@pytest.mark.server
def test_serve_builds_a_video_dropped_into_the_inbox(request, tmp_path):
    from tests.support.flowclips import synthetic_clips

    clips = synthetic_clips(request.config.cache.mkdir("robo-abc-flow-clips"), ("cup", "mug", "knife"), 2)
    inbox, store = tmp_path / "inbox", tmp_path / "store"
    shutil.copytree(clips["cup"][0], inbox / "cup" / clips["cup"][0].name)
    (inbox / "knife").mkdir(parents=True)

    port = _free_port()
    api = f"http://127.0.0.1:{port}/api"
    home = Path(tempfile.mkdtemp(prefix="robo-abc-prefect-server-"))
    env = {
        **os.environ,
        "PREFECT_HOME": str(home),
        "DO_NOT_TRACK": "1",
        "PREFECT_SERVER_ANALYTICS_ENABLED": "false",
        "PREFECT_SERVER_SERVICES_SCHEDULER_LOOP_SECONDS": "2",
        "PREFECT_RUNNER_POLL_FREQUENCY": "2",
        "PREFECT_UI_ENABLED": "false",
        "PYTHONPATH": f"{ROOT}{os.pathsep}" + os.environ.get("PYTHONPATH", ""),
    }
    env.pop("PREFECT_API_URL", None)
    logs = tmp_path / "logs"
    logs.mkdir()
    prefect = str(Path(sys.executable).with_name("prefect"))
    server = subprocess.Popen([prefect, "server", "start", "--host", "127.0.0.1", "--port", str(port)], env=env,
                              cwd=tmp_path, stdout=open(logs / "server.log", "w"), stderr=subprocess.STDOUT,
                              start_new_session=True)
    serve = None
    try:
        t0 = time.time()
        _wait_healthy(api, server, 120)
        print(f"server healthy after {time.time() - t0:.1f} s")
        serve_env = {**env, "PREFECT_API_URL": api}
        serve = subprocess.Popen(
            [sys.executable, "-m", "robo_abc", "flows", "serve", "--inbox", str(inbox), "--store", str(store),
             "--interval", "3", "--settle", "1", "--detector", "jsonl", "--name", "test-inbox"],
            env=serve_env, cwd=ROOT, stdout=open(logs / "serve.log", "w"), stderr=subprocess.STDOUT,
            start_new_session=True,
        )
        procs = [("prefect server", server), ("flows serve", serve)]
        first = str((inbox / "cup" / clips["cup"][0].name / "video.mp4").resolve())
        _wait_for(lambda: first in _stored_sources(store), 150, "the first video to be built", procs)
        print(f"first video built after {time.time() - t0:.1f} s")

        # drop a new video while it runs: copied under a hidden name, then renamed into place
        src = clips["knife"][0]  # knife_001 gives no memory (too few homography inliers): a reject, no category
        hidden = inbox / "knife" / f".incoming-{src.name}"
        shutil.copytree(src, hidden)
        hidden.rename(inbox / "knife" / src.name)
        dropped = str((inbox / "knife" / src.name / "video.mp4").resolve())
        _wait_for(lambda: dropped in _stored_sources(store), 150, "the dropped video to be built", procs)
        print(f"dropped video built after {time.time() - t0:.1f} s")

        from abc_memory.store import MemoryStore

        s = MemoryStore.open(store)
        assert s.has_category("knife")
        per_source = s.sql("SELECT source_uri, count(*) AS n FROM sources GROUP BY 1").to_pylist()
        assert {r["source_uri"]: r["n"] for r in per_source}[first] == 1, "an unchanged video was built twice"
        assert list((store / "reports").glob("run-*.md")), "each run writes a report"
    except AssertionError:
        for f in sorted(logs.iterdir()):
            print(f"----- {f.name}\n{f.read_text()[-4000:]}")
        raise
    finally:
        if serve is not None:
            _stop(serve, "serve")
        _stop(server, "server")
        shutil.rmtree(home, ignore_errors=True)
