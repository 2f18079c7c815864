"""Serving under load and behind a token: workers, the bounded queue, deadlines, access control, CORS."""

from __future__ import annotations

import base64
import pickle
import threading
import time
from pathlib import Path

import cv2
import httpx
import numpy as np
import pytest
from fastapi.testclient import TestClient

from abc_memory.store import MemoryStore
from runtime.api.app import ApiConfig, create_app
from runtime.api.auth import TOKEN_ENV, check_bind, load_token
from runtime.api.errors import ApiError
from tests.support.api_helpers import TEST_DEADLINE_S, b64_png, crop_record, handle_points
from tests.support.live_server import live_server

TOKEN = "a-test-token-of-enough-length-0123"


class _Answer:
    def __init__(self, point):
        self.point = point

    def to_json(self):
        return {"point": list(self.point), "timings_s": {}}


class GatedQuery:
    """A fake query that blocks until released, so a test decides when the worker is busy."""

    store = None

    def __init__(self):
        self.release = threading.Event()
        self.started = threading.Event()

    def query(self, rgb, **kw):
        self.started.set()
        assert self.release.wait(30), "the test never released the query"
        return _Answer((1.0, 2.0))


def _body(tool_scene, **extra):
    return {"image": b64_png(tool_scene.rgb), "box": tool_scene.box, **extra}


def _wait(cond, what, timeout=30.0):
    t_end = time.monotonic() + timeout
    while not cond():
        if time.monotonic() > t_end:
            raise AssertionError(f"timed out waiting for {what}")
        time.sleep(0.01)


def test_api_error_survives_a_process_boundary():
    e = pickle.loads(pickle.dumps(ApiError(503, "busy", "later", headers={"Retry-After": "3"})))
    assert (e.status, e.code, e.message, e.headers) == (503, "busy", "later", {"Retry-After": "3"})


def test_token_required_wrong_and_right(store_dir, tool_scene):
    store = MemoryStore.open(store_dir, readonly=True)
    cfg = ApiConfig(workers=1, executor="thread", deadline_s=TEST_DEADLINE_S)
    with TestClient(create_app(store, config=cfg, token=TOKEN.encode())) as c:
        body = _body(tool_scene, category="hammer", k=1)
        missing = c.post("/v1/affordance", json=body)
        wrong = c.post("/v1/affordance", json=body, headers={"Authorization": "Bearer not-the-token-at-all-xx"})
        basic = c.post("/v1/affordance", json=body, headers={"Authorization": f"Basic {TOKEN}"})
        for r in (missing, wrong, basic):
            assert r.status_code == 401 and r.json()["error"]["code"] == "unauthorized"
            assert r.headers["www-authenticate"].startswith("Bearer")
        assert missing.json() == wrong.json() == basic.json(), "a missing and a wrong token look the same"
        assert c.get("/v1/memory/stats").status_code == 401
        assert c.post("/v1/grasp", json={}).status_code in (401, 422)
        ok = c.post("/v1/affordance", json=body, headers={"Authorization": f"Bearer {TOKEN}"})
        assert ok.status_code == 200, ok.text
        assert c.get("/v1/memory/stats", headers={"Authorization": f"Bearer {TOKEN}"}).json()["records"] == 2
        h = c.get("/v1/health")  # liveness stays open for load balancers, without what the memory holds
        assert h.status_code == 200 and h.json()["status"] == "ok" and "memories" not in h.json()
        assert c.get("/v1/health", headers={"Authorization": f"Bearer {TOKEN}"}).json()["memories"] == 2
        assert c.get("/v1/ready").status_code in (200, 503)


def test_grasp_route_checks_the_token_before_the_body():
    with TestClient(create_app(query=GatedQuery(), config=ApiConfig(deadline_s=TEST_DEADLINE_S), token=TOKEN.encode())) as c:
        r = c.post("/v1/grasp", json={"depth": "x"})
        assert r.status_code == 401


def test_token_sources_and_rules(tmp_path):
    from abc_memory.errors import UserError

    assert load_token(None, env={}) is None
    assert load_token(None, env={TOKEN_ENV: f"  {TOKEN}\n"}) == TOKEN.encode()
    f = tmp_path / "token"
    f.write_text(TOKEN + "\n")
    assert load_token(f, env={TOKEN_ENV: "ignored-because-a-file-was-given"}) == TOKEN.encode()
    f.write_text("short")
    with pytest.raises(UserError, match="at least 16"):
        load_token(f, env={})
    with pytest.raises(UserError, match="cannot read"):
        load_token(tmp_path / "missing", env={})
    check_bind("127.0.0.1", None)
    check_bind("::1", None)
    with pytest.raises(UserError, match="needs a bearer token"):
        check_bind("0.0.0.0", None)
    check_bind("0.0.0.0", TOKEN.encode())


def test_serve_refuses_a_public_host_without_a_token(store_dir, capsys, monkeypatch):
    from robo_abc.cli import main

    monkeypatch.delenv(TOKEN_ENV, raising=False)
    assert main(["serve", "--store", str(store_dir), "--host", "0.0.0.0"]) == 2
    assert "needs a bearer token" in capsys.readouterr().err
    assert main(["serve", "--store", str(store_dir), "--executor", "thread", "--set", "deadline_s=0"]) == 2
    assert "deadline_s" in capsys.readouterr().err


def test_full_queue_answers_503_with_retry_after(tool_scene):
    q = GatedQuery()
    app = create_app(query=q, config=ApiConfig(max_queue=1, deadline_s=60))
    pool = app.state.service.pool
    results: dict[str, httpx.Response] = {}
    with live_server(app) as url:
        def send(name):
            results[name] = httpx.post(f"{url}/v1/affordance", json=_body(tool_scene), timeout=60)

        first = threading.Thread(target=send, args=("running",))
        first.start()
        _wait(q.started.is_set, "the first query to start")
        second = threading.Thread(target=send, args=("queued",))
        second.start()
        _wait(lambda: pool.pending == 2, "the second request to be queued")
        over = httpx.post(f"{url}/v1/affordance", json=_body(tool_scene), timeout=60)
        assert over.status_code == 503 and over.json()["error"]["code"] == "busy"
        assert int(over.headers["retry-after"]) >= 1
        health = httpx.get(f"{url}/v1/health", timeout=60)  # the worker is busy; liveness still answers
        assert health.status_code == 200 and health.json()["status"] == "ok"
        q.release.set()
        first.join(60)
        second.join(60)
    assert results["running"].status_code == 200 and results["queued"].status_code == 200
    assert results["running"].json()["point"] == [1.0, 2.0]
    assert pool.pending == 0 and pool.counts["busy"] == 1


def test_a_request_past_its_deadline_is_503_and_frees_its_slot_when_done(tool_scene):
    q = GatedQuery()
    app = create_app(query=q, config=ApiConfig(max_queue=0, deadline_s=0.5))
    pool = app.state.service.pool
    with live_server(app) as url:
        r = httpx.post(f"{url}/v1/affordance", json=_body(tool_scene), timeout=60)
        assert r.status_code == 503 and r.json()["error"]["code"] == "deadline_exceeded"
        assert int(r.headers["retry-after"]) >= 1
        assert pool.pending == 1, "the running query still holds its worker"
        busy = httpx.post(f"{url}/v1/affordance", json=_body(tool_scene), timeout=60)
        assert busy.status_code == 503 and busy.json()["error"]["code"] == "busy"
        q.release.set()
        _wait(lambda: pool.pending == 0, "the slot to be freed")
        again = httpx.post(f"{url}/v1/affordance", json=_body(tool_scene), timeout=60)
        assert again.status_code == 200


def test_process_workers_answer_as_threads_do_and_see_new_commits(tmp_path, tool_scene):
    from abc_memory.encoders import get_encoder

    enc = get_encoder("default")
    root = tmp_path / "s"
    w = MemoryStore.create(root, encoder_id=enc.id, embedding_dim=enc.dim)
    w.append([crop_record(enc, tool_scene.rgb, tool_scene.box, handle_points(tool_scene, seed=i), "hammer", f"h{i}")
              for i in range(2)])
    body = _body(tool_scene, category="hammer", k=2)
    answers = {}
    for executor in ("thread", "process"):
        app = create_app(MemoryStore.open(root, readonly=True), config=ApiConfig(workers=2, executor=executor,
                                                                                  deadline_s=TEST_DEADLINE_S))
        with TestClient(app) as c:
            _wait(lambda: c.get("/v1/ready").status_code == 200, f"the {executor} workers to be ready", 120)
            ready = c.get("/v1/ready").json()
            assert ready["workers"] == 2 and ready["executor"] == executor and ready["memories"] == 2
            seen = app.state.service.pool.workers_seen
            pids = {s["pid"] for s in seen}
            assert len(pids) == (2 if executor == "process" else 1)
            if executor == "process":  # each worker keeps to its share of the cores, below the server
                import os

                share = max(1, (os.cpu_count() or 1) // 2)
                assert all(s["cv2_threads"] == share and s["nice"] >= 5 for s in seen), seen
            r = c.post("/v1/affordance", json=body)
            assert r.status_code == 200, r.text
            answers[executor] = {k: r.json()[k] for k in ("point", "chosen_id", "similarity", "memories")}
            if executor == "process":  # a commit while serving reaches the worker processes
                w.append([crop_record(enc, tool_scene.rgb, tool_scene.box, handle_points(tool_scene, seed=7),
                                      "knife", "k1")])
                for _ in range(2):  # both workers, whichever takes the request
                    r = c.post("/v1/affordance", json=_body(tool_scene, category="knife", k=1))
                    assert r.status_code == 200 and r.json()["seen"] is True
                    assert r.json()["chosen_category"] == "knife"
    assert answers["thread"] == answers["process"]


def test_ready_waits_until_every_worker_has_warmed():
    """Spawned workers start at different speeds, so a first round of warm-ups can all land on the
    fastest one; the pool must keep warming until each worker has answered before it says ready."""
    from concurrent.futures import Future

    from runtime.api.workers import QueryPool

    answers = iter([{"pid": 1, "thread": 1}, {"pid": 1, "thread": 1}, {"pid": 1, "thread": 1}, {"pid": 2, "thread": 1}])

    class OneFastWorker:  # hands out the answers above, in order, whatever is asked
        def submit(self, fn, *args):
            f = Future()
            f.set_result(next(answers))
            return f

    pool = QueryPool(ApiConfig(workers=2, executor="process"), spec=object())
    pool._executor = ex = OneFastWorker()
    pool._await_warm(ex)
    assert pool.ready and pool.error is None
    assert sorted(s["pid"] for s in pool.workers_seen) == [1, 2]


def test_similarity_map_on_request(store_dir, tool_scene):
    store = MemoryStore.open(store_dir, readonly=True)
    with TestClient(create_app(store, config=ApiConfig(workers=1, executor="thread", deadline_s=TEST_DEADLINE_S))) as c:
        plain = c.post("/v1/affordance", json=_body(tool_scene, category="hammer", k=1)).json()
        assert "similarity_map_png" not in plain
        r = c.post("/v1/affordance", json=_body(tool_scene, category="hammer", k=1, return_map=True))
        assert r.status_code == 200, r.text
        out = r.json()
        img = cv2.imdecode(np.frombuffer(base64.b64decode(out["similarity_map_png"]), np.uint8), cv2.IMREAD_COLOR)
        x1, y1, x2, y2 = out["crop_box"]
        assert img.shape == (y2 - y1, x2 - x1, 3)
        assert img.std() > 5, "a heat map, not a flat picture"
        assert out["point"] == plain["point"]


def test_cors_is_off_unless_configured(store_dir):
    store = MemoryStore.open(store_dir, readonly=True)
    pre = {"Origin": "http://robot.lab", "Access-Control-Request-Method": "POST",
           "Access-Control-Request-Headers": "authorization"}
    with TestClient(create_app(store, config=ApiConfig(workers=1, executor="thread", deadline_s=TEST_DEADLINE_S))) as c:
        assert "access-control-allow-origin" not in c.options("/v1/affordance", headers=pre).headers
    cfg = ApiConfig(workers=1, executor="thread", cors_origins=("http://robot.lab",), deadline_s=TEST_DEADLINE_S)
    with TestClient(create_app(store, config=cfg)) as c:
        r = c.options("/v1/affordance", headers=pre)
        assert r.headers["access-control-allow-origin"] == "http://robot.lab"
        other = c.options("/v1/affordance", headers={**pre, "Origin": "http://elsewhere"})
        assert other.headers.get("access-control-allow-origin") != "http://elsewhere"


def _gone(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/status").read_text()
    except OSError:
        return True
    return "\nState:\tZ" in state  # a zombie has exited; only its parent's reaping is left


def test_no_worker_outlives_a_killed_server(store_dir):
    """SIGKILL the server: its worker processes notice and exit (they would block forever otherwise)."""
    import os
    import signal
    import subprocess
    import sys

    from tests.support.live_server import free_port

    port = free_port()
    proc = subprocess.Popen([sys.executable, "-m", "robo_abc", "serve", "--store", str(store_dir), "--port", str(port),
                             "--workers", "2", "--log-level", "warning"])
    try:
        _wait(lambda: _ready(port), "the server to be ready", 120)
        pids = httpx.get(f"http://127.0.0.1:{port}/v1/ready", timeout=10).json()["worker_pids"]
        assert len(pids) == 2 and proc.pid not in pids
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(30)
        _wait(lambda: all(_gone(p) for p in pids), "the workers to exit", 30)
    finally:
        if proc.poll() is None:
            proc.kill()


def _ready(port: int) -> bool:
    try:
        return httpx.get(f"http://127.0.0.1:{port}/v1/ready", timeout=5).status_code == 200
    except httpx.HTTPError:
        return False


def test_server_queries_map_on_query_threads_unless_query_workers_is_set(store_dir):
    """The server's default (``serve.query_threads``, 2) reaches each worker's query; ``--set query.workers``
    and ``--set serve.query_threads`` both override it."""
    from abc_memory.config import from_args
    from robo_abc.cli import build_parser
    from runtime.api.cli import serve_spec

    def workers(*extra):
        args = build_parser().parse_args(["serve", "--store", str(store_dir), *extra])
        return serve_spec(args, from_args(args, "serve")).query_config.workers

    assert ApiConfig().query_threads == 2
    assert workers() == 2
    assert workers("--set", "query.workers=1") == 1
    assert workers("--set", "serve.query_threads=3") == 3
    assert workers("--set", "serve.query_threads=3", "--set", "query.workers=1") == 1
