"""Where the API's queries run: a pool of workers, a bounded queue in front of it, and deadlines.

Each worker holds its own store connection, retrieval index, encoder, correspondence
backend and grasp planner (none of them is thread-safe, and each keeps caches), so
queries run side by side with no lock between them. Workers are processes by
default: the weight-free descriptors and the grasp planner are Python and NumPy
code that holds the GIL much of the time, and ``benchmarks/api_load.py`` measures
threads against processes in the same run (see the README for the figures).
Threads stay available (``serve.executor = "thread"``) for a GPU backend, where one
process should own the device.

Admission is decided before any work: at most ``workers + max_queue`` requests are
in flight; past that the answer is ``503`` with ``Retry-After`` (an estimate from
the recent service time). A request that has not been answered ``deadline_s``
after it arrived is answered ``503`` too; if it had not started it is cancelled,
and if it had, its slot stays taken until the worker finishes, so admission
never counts a busy worker as free.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
import os
import threading
import time
from concurrent.futures import BrokenExecutor, Executor, ProcessPoolExecutor, ThreadPoolExecutor
from dataclasses import dataclass
from typing import Any

import numpy as np

from runtime.api.config import ApiConfig
from runtime.api.errors import ApiError, user_errors

log = logging.getLogger("robo_abc.api")

_LOCAL = threading.local()  # the worker of this process (process pool) or of this thread (thread pool)


@dataclass(frozen=True)
class QuerySpec:
    """What a worker needs to open its own query and planner; picklable, so a worker process rebuilds it."""

    store_root: str
    backend: str = "default"
    as_of: str | None = None  # serve the memory as of this version/timestamp (pinned; no new commits)
    dift_path: str | None = None
    encoder_path: str | None = None
    query_config: Any = None  # runtime.query.QueryConfig; None: defaults
    backend_config: Any = None  # DefaultConfig or DiftConfig; None: defaults
    check_ik: bool = True

    def open_worker(self) -> Worker:
        from abc_memory.store import MemoryStore
        from runtime.correspondence import get_backend
        from runtime.query import AffordanceQuery, QueryConfig

        store = MemoryStore.open(self.store_root, readonly=True, as_of=self.as_of)
        opts: dict[str, Any] = {}
        if self.backend_config is not None:
            opts["config"] = self.backend_config
        if self.dift_path:
            opts["model_path"] = self.dift_path
        query = AffordanceQuery(store, backend=get_backend(self.backend, **opts),
                                config=self.query_config or QueryConfig(), encoder_path=self.encoder_path)
        return Worker(query, check_ik=self.check_ik)


@dataclass
class GraspJob:
    """A decoded ``/v1/grasp`` request: everything the worker needs, nothing it must parse."""

    depth: np.ndarray
    camera: Any
    rgb: np.ndarray | None
    box: Any
    mask: np.ndarray | None
    category: str | None
    k: int | None
    point: tuple[float, float] | None
    candidates: Any


class Worker:
    """One query and one planner, used by one thread at a time."""

    def __init__(self, query=None, planner=None, check_ik: bool = True, lock=None):
        self.query = query
        self._planner = planner
        self.check_ik = check_ik
        # held around every query when the store is shared with the server's own reads (a ready query object)
        self._lock = lock if lock is not None else contextlib.nullcontext()

    @property
    def planner(self):
        if self._planner is None:
            from runtime.grasp.planner import GraspPlanner

            self._planner = GraspPlanner(check_ik=self.check_ik)
        return self._planner

    def _need_query(self):
        if self.query is None:
            raise ApiError(503, "no_store", "the server has no memory store")
        return self.query

    def warm(self) -> dict:
        """Load what the first query would (the embedding matrix, the encoder); say who and how much."""
        q = self._need_query()
        store = q.store
        with self._lock:
            n = store.count()
            if n:
                q.encoder.encode([np.zeros((32, 32, 3), np.uint8)])
                store.retrieve(np.ones(store.info.embedding_dim, np.float32), k=1, encoder_id=q.encoder.id)
        time.sleep(0.2)  # hold this worker a moment, so each warm-up lands on another one
        import cv2

        return {"pid": os.getpid(), "thread": threading.get_ident(), "memories": n,
                "cv2_threads": cv2.getNumThreads(), "nice": os.nice(0)}

    def affordance(self, rgb, box, mask, category, k, return_map: bool = False) -> dict:
        q = self._need_query()
        with self._lock:
            ans = user_errors(q.query, rgb, box=box, mask=mask, category=category, k=k, return_maps=return_map)
        out = ans.to_json()
        if return_map:
            out["similarity_map_png"] = _map_png(ans)
        return out

    def grasp(self, job: GraspJob) -> dict:
        timings: dict[str, float] = {}
        answer = None
        point = job.point
        if point is None:
            q = self._need_query()
            with self._lock:
                ans = user_errors(q.query, job.rgb, box=job.box, mask=job.mask, category=job.category, k=job.k)
            point, answer = ans.point, ans.to_json()
            for key, v in ans.timings.items():
                timings[f"query_{key}"] = float(v)
        plan = user_errors(self.planner.plan, job.depth, job.camera, point, box=job.box, mask=job.mask,
                           candidates=job.candidates, rgb=job.rgb)
        timings.update(plan.timings)
        d = plan.to_json()
        if plan.grasp is None:
            raise ApiError(422, "no_feasible_grasp", f"no feasible grasp: {plan.reason} (candidates {plan.counts})")
        g = d["grasp"]
        return {
            "rotation": g["rotation"], "translation": g["translation"], "width": g["width"], "score": g["score"],
            "convention": g["convention"], "frame": d["frame"],
            "contact_point_2d": d["contact_point_2d"], "contact_point_3d": d["contact_point_3d"],
            "candidates": d["candidates"], "candidate_source": d["candidate_source"],
            "timings_s": {key: round(float(v), 6) for key, v in timings.items()},
            "affordance": answer,
        }


def _map_png(answer) -> str | None:
    """The chosen memory's similarity over the target crop as a base64 PNG heat map (crop_box size)."""
    import base64

    import cv2

    from runtime.correspondence.base import similarity_heatmap

    m = answer.best.map
    if m is None:
        return None
    x1, y1, x2, y2 = answer.crop_box
    m = np.asarray(m, np.float32)
    if m.shape != (y2 - y1, x2 - x1):
        m = cv2.resize(m, (x2 - x1, y2 - y1), interpolation=cv2.INTER_LINEAR)
    ok, buf = cv2.imencode(".png", cv2.cvtColor(similarity_heatmap(m), cv2.COLOR_RGB2BGR))
    return base64.b64encode(buf.tobytes()).decode() if ok else None


def _init_spec(spec: QuerySpec) -> None:
    _LOCAL.worker = spec.open_worker()


THREAD_ENV = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")


def _init_process(spec: QuerySpec, threads: int = 0, nice: int = 0) -> None:
    """A worker process: ``threads`` for OpenCV and torch (BLAS reads them from the environment the
    server set before spawning), ``nice`` below the server, open the query, and exit when the server
    process is gone (even SIGKILLed), so no worker outlives its server."""
    if threads:
        import cv2

        cv2.setNumThreads(threads)
        try:
            import torch

            torch.set_num_threads(threads)
        except ImportError:
            pass
    if nice:
        os.nice(nice)
    parent = os.getppid()

    def watch():
        while os.getppid() == parent:
            time.sleep(1.0)
        os._exit(0)

    threading.Thread(target=watch, daemon=True, name="parent-watch").start()
    _init_spec(spec)


def _init_fixed(worker: Worker) -> None:
    _LOCAL.worker = worker


def _run(method: str, args: tuple):
    worker = getattr(_LOCAL, "worker", None)
    if worker is None:
        raise ApiError(503, "not_ready", "this worker has no query (it failed to start; see the server log)")
    return getattr(worker, method)(*args)


class QueryPool:
    """Runs worker methods with bounded admission and a deadline per request.

    ``spec``: workers open their own query (processes or threads, ``config.workers`` of
    them). ``worker``: one ready worker object (tests, fakes), run on one thread.
    """

    def __init__(self, config: ApiConfig, spec: QuerySpec | None = None, worker: Worker | None = None):
        self.config = config
        self.spec, self._fixed = spec, worker
        self.n = config.n_workers() if spec is not None else 1
        self.kind = config.executor if spec is not None else "thread"
        self.capacity = self.n + config.max_queue
        self.pending = 0  # admitted and not finished (waiting or running); touched on the event loop only
        self.counts = {"admitted": 0, "busy": 0, "deadline": 0, "worker_lost": 0}
        self._service_s = 0.5  # running mean of a request's time in a worker, for Retry-After
        self._executor: Executor | None = None
        self.ready = False
        self.error: str | None = None
        self.workers_seen: list[dict] = []

    # -- life cycle
    def _make_executor(self) -> Executor:
        if self.spec is None:
            return ThreadPoolExecutor(1, thread_name_prefix="query", initializer=_init_fixed, initargs=(self._fixed,))
        if self.kind == "process":
            import multiprocessing as mp

            threads = self.config.n_worker_threads()
            for var in THREAD_ENV:  # read by BLAS when a spawned worker imports numpy
                os.environ[var] = str(threads)
            # spawn: the server process has threads (uvicorn, DuckDB); forking them is unsafe
            return ProcessPoolExecutor(self.n, mp_context=mp.get_context("spawn"), initializer=_init_process,
                                       initargs=(self.spec, threads, self.config.worker_nice))
        return ThreadPoolExecutor(self.n, thread_name_prefix="query", initializer=_init_spec, initargs=(self.spec,))

    def start(self) -> None:
        """Start the workers and warm each (memory loaded, encoder ready); :attr:`ready` turns true after."""
        self._executor = self._make_executor()
        self.ready, self.error, self.workers_seen = False, None, []
        threading.Thread(target=self._await_warm, args=(self._executor,), daemon=True, name="warm-up").start()

    def _await_warm(self, executor: Executor, limit_s: float = 300.0) -> None:
        """Warm until every worker has answered once. A pool hands a task to whichever worker is free,
        and spawned processes start at different speeds, so one round of ``n`` warm-ups can all land on
        the fastest worker: send rounds until ``n`` distinct workers have warmed (or ``limit_s``)."""
        seen: dict[tuple, dict] = {}
        t_end = time.monotonic() + limit_s
        while len(seen) < self.n:
            if self._executor is not executor:  # closed or restarted meanwhile
                return
            try:
                futs = [executor.submit(_run, "warm", ()) for _ in range(self.n - len(seen))]
                for f in futs:
                    info = f.result()
                    seen.setdefault((info["pid"], info["thread"]), info)
            except Exception as exc:  # noqa: BLE001 - reported by /v1/ready and the log
                if self._executor is not executor:
                    return
                self.error = f"{type(exc).__name__}: {exc}"
                log.error("a query worker failed to start: %s", self.error)
                return
            if time.monotonic() > t_end:
                log.warning("only %d of %d query workers took a warm-up in %.0f s; serving anyway",
                            len(seen), self.n, limit_s)
                break
        self.workers_seen = list(seen.values())
        self.ready = True

    def close(self, grace_s: float = 5.0) -> None:
        """Stop the workers: queued work is dropped, running work gets ``grace_s`` to end, then
        worker processes are terminated (none is left behind when the server stops)."""
        ex, self._executor = self._executor, None
        if ex is None:
            return
        procs = list((getattr(ex, "_processes", None) or {}).values())  # a process pool's workers
        ex.shutdown(wait=False, cancel_futures=True)
        t_end = time.monotonic() + grace_s
        for proc in procs:
            proc.join(max(0.0, t_end - time.monotonic()))
        for proc in procs:
            if proc.is_alive():
                log.warning("query worker %s did not stop in %.0f s; terminating it", proc.pid, grace_s)
                proc.terminate()
                proc.join(2.0)

    def _restart(self) -> None:
        log.error("a query worker died; restarting the pool")
        self.close()
        self.start()

    # -- requests
    def retry_after(self) -> str:
        """Seconds until a slot is likely free: the queue ahead, at the recent service time."""
        est = self._service_s * max(1, self.pending - self.n + 1) / self.n
        return str(int(min(60, max(1, math.ceil(est)))))

    def status(self) -> dict:
        return {"workers": self.n, "executor": self.kind, "capacity": self.capacity, "in_flight": self.pending,
                "deadline_s": self.config.deadline_s, **self.counts}

    def admit(self) -> None:
        """Take a slot or raise 503 ``busy``; pair with :meth:`run` (which frees it) or :meth:`release`."""
        if self.pending >= self.capacity:
            self.counts["busy"] += 1
            raise ApiError(503, "busy", f"the server is busy ({self.pending} requests in flight for {self.n} "
                           f"worker(s) and a queue of {self.config.max_queue}); retry later",
                           headers={"Retry-After": self.retry_after()})
        self.pending += 1
        self.counts["admitted"] += 1

    def release(self) -> None:
        self.pending -= 1

    async def run(self, t0: float, method: str, *args):
        """``worker.method(*args)`` on a worker; the slot taken by :meth:`admit` is freed when it finishes."""
        if self._executor is None:
            self.release()
            raise ApiError(503, "not_ready", "the query workers are not running", headers={"Retry-After": "1"})
        loop = asyncio.get_running_loop()
        started = time.perf_counter()

        def done(_f):
            loop.call_soon_threadsafe(self._finished, started)

        try:
            fut = self._executor.submit(_run, method, args)
        except (BrokenExecutor, RuntimeError):
            self.release()
            self.counts["worker_lost"] += 1
            self._restart()
            raise ApiError(503, "worker_lost", "a query worker stopped; the pool is restarting",
                           headers={"Retry-After": "2"}) from None
        fut.add_done_callback(done)
        remaining = self.config.deadline_s - (time.perf_counter() - t0) - self.config.deadline_margin_s
        try:
            return await asyncio.wait_for(asyncio.wrap_future(fut), timeout=max(0.0, remaining))
        except TimeoutError:
            fut.cancel()  # not started yet: it never runs; started: its slot is freed when it ends
            self.counts["deadline"] += 1
            raise ApiError(503, "deadline_exceeded", f"no answer within the deadline of {self.config.deadline_s:g} s "
                           "(the server is loaded); retry later", headers={"Retry-After": self.retry_after()}) from None
        except BrokenExecutor:
            self.counts["worker_lost"] += 1
            self._restart()
            raise ApiError(503, "worker_lost", "a query worker stopped; the pool is restarting",
                           headers={"Retry-After": "2"}) from None

    def _finished(self, started: float) -> None:
        self.pending -= 1
        dt = time.perf_counter() - started
        self._service_s = 0.8 * self._service_s + 0.2 * dt
