"""What the routes share: the store, one affordance query and one grasp planner."""

from __future__ import annotations

import threading

from runtime.api.config import ApiConfig
from runtime.api.errors import ApiError


class GraspService:
    """The store, one affordance query and one grasp planner, shared by all requests."""

    def __init__(self, store=None, query=None, planner=None, config: ApiConfig = ApiConfig()):
        self.store = store if store is not None else getattr(query, "store", None)
        self.config = config
        self._query = query
        self._planner = planner
        self._qlock = threading.Lock()
        self._plock = threading.Lock()

    @property
    def query(self):
        with self._qlock:
            if self._query is None:
                if self.store is None:
                    raise ApiError(503, "no_store", "the server has no memory store")
                from runtime.query import AffordanceQuery

                self._query = AffordanceQuery(self.store)
            return self._query

    @property
    def planner(self):
        with self._plock:
            if self._planner is None:
                from runtime.grasp.planner import GraspPlanner

                self._planner = GraspPlanner(check_ik=self.config.check_ik)
            return self._planner

    def stats(self) -> dict:
        """The store's figures, fresh (new shards included)."""
        if self.store is None:
            raise ApiError(503, "no_store", "the server has no memory store")
        self.store.refresh()
        with self._qlock:  # the store's DuckDB connection is shared with the query
            return self.store.stats()

    def affordance(self, rgb, box, mask, category, k):
        if k is not None and k > self.config.max_k:
            raise ApiError(422, "bad_k", f"k = {k} exceeds the limit {self.config.max_k}")
        q = self.query
        with self._qlock:  # the query's caches and the store's DuckDB connection are not thread-safe
            return q.query(rgb, box=box, mask=mask, category=category, k=k)
