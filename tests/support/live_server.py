"""A real uvicorn server on a free loopback port, in a background thread, for tests that need
concurrent clients (FastAPI's TestClient sends one request at a time)."""

from __future__ import annotations

import socket
import threading
import time
from contextlib import contextmanager


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@contextmanager
def live_server(app, startup_s: float = 60.0):
    """Serve ``app`` (lifespan included) and yield its base URL; stop it afterwards."""
    import uvicorn

    port = free_port()
    server = uvicorn.Server(uvicorn.Config(app, host="127.0.0.1", port=port, log_level="warning"))
    thread = threading.Thread(target=server.run, daemon=True, name="uvicorn")
    thread.start()
    t_end = time.monotonic() + startup_s
    while not server.started:
        if not thread.is_alive() or time.monotonic() > t_end:
            raise RuntimeError("the test server did not start")
        time.sleep(0.02)
    try:
        yield f"http://127.0.0.1:{port}"
    finally:
        server.should_exit = True
        thread.join(30)
