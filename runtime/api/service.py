"""What the routes share: the front process's store (stats, the browser) and the query workers."""

from __future__ import annotations

import threading

from runtime.api.config import ApiConfig
from runtime.api.errors import ApiError
from runtime.api.workers import QueryPool, QuerySpec, Worker


class GraspService:
    """The store opened in the server process, and the pool of query workers.

    With a :class:`QuerySpec` each worker opens its own query (``config.workers`` of them,
    processes or threads); with a ready ``query``/``planner`` (tests, fakes) one worker
    thread runs that object. The store here serves only light reads (stats, health, the
    memory browser), under :attr:`lock`: its DuckDB connection is not thread-safe.
    """

    def __init__(self, store=None, query=None, planner=None, config: ApiConfig = ApiConfig(),
                 spec: QuerySpec | None = None):
        self.store = store if store is not None else getattr(query, "store", None)
        self.config = config
        self.lock = threading.Lock()
        if spec is not None:
            self.pool = QueryPool(config, spec=spec)
        else:
            if query is None and self.store is not None:
                from runtime.query import AffordanceQuery

                query = AffordanceQuery(self.store)
            shared = query is not None and getattr(query, "store", None) is self.store and self.store is not None
            self.pool = QueryPool(config, worker=Worker(query, planner, check_ik=config.check_ik,
                                                        lock=self.lock if shared else None))

    def need_store(self):
        if self.store is None:
            raise ApiError(503, "no_store", "the server has no memory store")
        return self.store

    def stats(self) -> dict:
        """The store's figures, fresh (new shards included)."""
        store = self.need_store()
        with self.lock:
            store.refresh()
            return store.stats()

    def count(self) -> int:
        store = self.need_store()
        with self.lock:
            return store.count()

    def check_k(self, k) -> None:
        if k is not None and k > self.config.max_k:
            raise ApiError(422, "bad_k", f"k = {k} exceeds the limit {self.config.max_k}")
