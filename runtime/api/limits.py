"""ASGI middlewares: the request-size limit, enforced as the body arrives, and the arrival time
(the start of a request's deadline)."""

from __future__ import annotations

import json
import time


def arrival(request) -> float:
    """When the request arrived (``perf_counter``), as stamped by :class:`StampArrival`."""
    return request.scope.get("state", {}).get("t_arrival", time.perf_counter())


class StampArrival:
    """Stamp each request with its arrival time, before its body is read: deadlines start here."""

    def __init__(self, app):
        self.app = app

    async def __call__(self, scope, receive, send):
        if scope["type"] == "http":
            scope.setdefault("state", {})["t_arrival"] = time.perf_counter()
        return await self.app(scope, receive, send)


class _TooLarge(Exception):
    pass


class BodyLimit:
    """Reject bodies over ``max_bytes`` with 413, from Content-Length or while streaming."""

    def __init__(self, app, max_bytes: int):
        self.app, self.max_bytes = app, max_bytes

    async def __call__(self, scope, receive, send):
        if scope["type"] != "http":
            return await self.app(scope, receive, send)
        for k, v in scope.get("headers", []):
            if k == b"content-length":
                try:
                    n = int(v)
                except ValueError:
                    n = 0
                if n > self.max_bytes:
                    return await _send_json(send, 413, "request_too_large",
                                            f"request body of {n} bytes exceeds the limit of {self.max_bytes}")
        seen = 0
        started = False

        async def recv():
            nonlocal seen
            msg = await receive()
            if msg["type"] == "http.request":
                seen += len(msg.get("body", b""))
                if seen > self.max_bytes:
                    raise _TooLarge
            return msg

        async def snd(msg):
            nonlocal started
            if msg["type"] == "http.response.start":
                started = True
            await send(msg)

        try:
            await self.app(scope, recv, snd)
        except _TooLarge:
            if not started:
                await _send_json(send, 413, "request_too_large", f"request body exceeds the limit of {self.max_bytes} bytes")


async def _send_json(send, status, code, message, headers=()):
    body = json.dumps({"error": {"code": code, "message": message}}).encode()
    await send({"type": "http.response.start", "status": status,
                "headers": [(b"content-type", b"application/json"), (b"content-length", str(len(body)).encode()),
                            *headers]})
    await send({"type": "http.response.body", "body": body})


class EarlyBusy:
    """Refuse a query with 503 + Retry-After before its body is read when the worker pool is full:
    a busy server spends nothing on requests it will not run (the route's admission still decides)."""

    def __init__(self, app, pool, paths=("/v1/affordance", "/v1/grasp")):
        self.app, self.pool, self.paths = app, pool, set(paths)

    async def __call__(self, scope, receive, send):
        if scope["type"] == "http" and scope.get("method") == "POST" and scope.get("path") in self.paths \
                and self.pool.pending >= self.pool.capacity:
            self.pool.counts["busy"] += 1
            return await _send_json(send, 503, "busy", f"the server is busy ({self.pool.pending} requests in flight "
                                    f"for {self.pool.n} worker(s)); retry later",
                                    headers=[(b"retry-after", self.pool.retry_after().encode())])
        return await self.app(scope, receive, send)
