"""Limits of the HTTP API and how it runs its queries (the ``[serve]`` config table)."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class ApiConfig:
    """Request limits, the query workers, backpressure and CORS. Nothing here is the paper's."""

    max_request_bytes: int = 20 * 1024 * 1024
    max_image_side: int = 4096
    max_candidates: int = 20000
    max_k: int = 50
    check_ik: bool = True
    # Queries in parallel; 0: one per CPU core. Each worker holds its own copy of the embeddings.
    workers: int = 0
    executor: str = "process"  # "process" or "thread" (see runtime/api/workers.py for why processes)
    # Threads of OpenCV / BLAS / torch inside each worker process; 0: cores / workers (at least 1), so that
    # N workers do not each spread over every core and fight (one query is a little slower, N run side by side)
    worker_threads: int = 0
    # query.workers inside a server worker: threads one query maps its k memories with (backends without
    # map_many). 2: a lone query uses both cores of a 2-core box, and queries still run side by side in the
    # pool: at 2af0951, 2 processes, 1 client 7.55 req/s against 4.01 with 1 thread, 2 clients 8.94 against
    # 7.99, 8 clients 10.36 against 9.35 (benchmarks/api_load.py, the `query.workers=1` row). A robot asks
    # one question at a time, so its latency halves; 1 gives the pool's scaling alone (2 clients 1.99x one)
    query_threads: int = 2
    # Worker processes run this much nicer than the server process, whose event loop answers health
    # checks and 503s and keeps the deadlines while the workers compute
    worker_nice: int = 5
    max_queue: int = 8  # requests waiting beyond the running ones; past that: 503 + Retry-After
    deadline_s: float = 10.0  # a request not answered this long after it arrived gets 503 + Retry-After
    deadline_margin_s: float = 0.15  # a 503 leaves this long before the deadline, to reach the client in time
    cors_origins: tuple[str, ...] = ()  # origins allowed by CORS; empty: CORS off

    def __post_init__(self):
        if self.executor not in ("process", "thread"):
            raise ValueError(f"serve.executor must be 'process' or 'thread', got {self.executor!r}")
        if self.workers < 0 or self.max_queue < 0 or self.worker_threads < 0 or self.query_threads < 1 \
                or not 0 <= self.worker_nice <= 19:
            raise ValueError("serve.workers, max_queue and worker_threads must be >= 0, worker_nice 0-19")
        if not self.deadline_s > 0:
            raise ValueError(f"serve.deadline_s must be > 0, got {self.deadline_s}")

    def n_workers(self) -> int:
        import os

        return self.workers or max(1, os.cpu_count() or 1)

    def n_worker_threads(self) -> int:
        import os

        return self.worker_threads or max(1, (os.cpu_count() or 1) // self.n_workers())
