"""Load test of the grasp query API: ``robo-abc serve`` in a subprocess on 127.0.0.1, closed-loop
clients sending affordance queries (the robot's question), for 1, 2, 4 and 8 clients.

Every server configuration runs in the same run, on the same store and requests:

- ``process x2``: the default (one worker process per core on this 2-core machine);
- ``thread x2``: the same pool with threads, for the choice between the two;
- ``thread x1``: one query at a time, which is how the server ran before the pool (a lock);
- ``process x2, query.workers=1``: each query maps its k memories on 1 thread instead of the
  server's 2 (``serve.query_threads``; the server's default before 2026-12-25): the pool alone
  runs queries side by side, so this row is the one that shows the pool's scaling;
- ``process x2, correspondence.source_cache_mb=0``: the default backend computes each memory's
  descriptors on every query instead of keeping them (the baseline of that cache);
- ``process x2, query.seen_vote=none``: the paper's 5-point vote for this seen category too (the
  default's object vote maps 48 more points per memory).

Then, on the default configuration:

- ``overload``: 16 clients against a small queue (``max_queue=2``) and a short deadline (2 s):
  every request is answered in time or refused with ``503`` + ``Retry-After`` (clients wait
  as long as it says, as a well-behaved robot would);
- ``commits``: 8 clients while another process appends memories to the store every
  ``--commit-every-s``: no 5xx and no request over the deadline;
- ``mixed``: 4 clients with ~40 % malformed requests: each is a 4xx with a JSON error body;
- ``/v1/health`` probed every 0.2 s during each 8-client row: its latency under load.

Rows: ``{clients, req_per_s, p50_s, p95_s, max_s, n_503, n_5xx_other, ...}``. Goals (issue 16,
2 cores): 2 clients >= 1.7x the 1-client throughput, measured on the pool alone (the
``query.workers=1`` row: with the default's 2 threads a lone query already uses both cores, so
its 1-client row is no baseline of the pool), and the default no slower than that row at any
client count (within 10 %: rows of 15 s on a shared machine); at 8 clients ``max_s`` <= the
deadline and every request not answered is a 503 with ``Retry-After``; ``n_5xx_other`` = 0.

    python benchmarks/api_load.py                 # 15 s per row
    python benchmarks/api_load.py --quick         # 4 s per row
"""

from __future__ import annotations

import argparse
import asyncio
import base64
import io
import os
import subprocess
import sys
import threading
import time
from pathlib import Path

from support.common import WORK, machine, provenance, write_results

ROOT = Path(__file__).resolve().parents[1]


def free_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def tool_record(enc, yaw: float, tag: str, category: str = "hammer"):
    """A real memory record (default encoder) of a rendered tool at ``yaw``, its points on the handle."""
    import cv2
    import numpy as np

    from abc_memory.store.schema import make_record
    from runtime.sim.primitives import ToolSpec, render_tool_scene

    sc = render_tool_scene(ToolSpec(yaw=yaw))
    x1, y1, x2, y2 = (int(v) for v in sc.box)
    crop = np.ascontiguousarray(sc.rgb[y1:y2, x1:x2])
    ys, xs = np.nonzero(sc.affordance_mask)
    pts = np.stack([xs, ys], 1)[:: max(len(xs) // 5, 1)][:5].astype(np.float32) - [x1, y1]
    return make_record(
        category=category, crop=cv2.imencode(".png", cv2.cvtColor(crop, cv2.COLOR_RGB2BGR))[1].tobytes(),
        crop_format="png", crop_size=(crop.shape[1], crop.shape[0]), crop_box=[x1, y1, x2, y2],
        contact_points=pts, source_uri=f"bench://tool/{tag}", source_hash=f"{abs(hash(tag)) % 16**16:016x}",
        frame_contact=0, frame_clear=0, hand_side="right", contact_state="portable_object", blur_score=100.0,
        homography_inliers=40, reprojection_error=0.5, detector="bench", embedding=enc.encode([crop])[0],
        encoder_id=enc.id, config_hash="bench")


YAWS = (0.0, 0.4, -0.4, 0.8, -0.8, 1.2, -1.2, 0.2, -0.2, 0.6, -0.6, 1.0)


def make_store(root: Path):
    """A fresh store of 12 tool crops at different yaws, and the scene to query."""
    import shutil

    from abc_memory.encoders import get_encoder
    from abc_memory.store import MemoryStore
    from runtime.sim.primitives import ToolSpec, render_tool_scene

    if root.exists():
        shutil.rmtree(root)
    enc = get_encoder("default")
    st = MemoryStore.create(root, encoder_id=enc.id, embedding_dim=enc.dim)
    st.append([tool_record(enc, yaw, f"{i}") for i, yaw in enumerate(YAWS)])
    return render_tool_scene(ToolSpec(yaw=0.3))


def requests_for(scene) -> dict:
    """Request bodies by kind: (method, path, json or raw bytes, expected status)."""
    import cv2
    import numpy as np

    def png(img):
        return base64.b64encode(cv2.imencode(".png", cv2.cvtColor(img, cv2.COLOR_RGB2BGR))[1].tobytes()).decode()

    def npy(a):
        b = io.BytesIO()
        np.save(b, a)
        return base64.b64encode(b.getvalue()).decode()

    img = png(scene.rgb)
    cam = scene.camera
    grasp = {"rgb": img, "depth": npy(scene.depth), "box": scene.box, "category": "hammer",
             "intrinsics": {k: cam[k] for k in ("fx", "fy", "cx", "cy")}, "cam_to_world": cam["cam_to_world"]}
    pt = [float(v) for v in np.argwhere(scene.affordance_mask).mean(0)[::-1]]
    return {
        "affordance": ("POST", "/v1/affordance", {"image": img, "box": scene.box, "category": "hammer"}, 200),
        "grasp_point": ("POST", "/v1/grasp", {**grasp, "point": pt}, 200),
        "bad_base64": ("POST", "/v1/affordance", {"image": "%%%", "box": scene.box}, 422),
        "box_outside": ("POST", "/v1/affordance", {"image": img, "box": [900, 900, 1000, 1000]}, 422),
        "unknown_field": ("POST", "/v1/affordance", {"image": img, "box": scene.box, "foo": 1}, 422),
        "bad_candidates": ("POST", "/v1/grasp", {**grasp, "point": pt, "candidates": [[0.0] * 5]}, 422),
        "bad_json": ("POST", "/v1/affordance", b"{nope", 422),
        "too_large": ("POST", "/v1/affordance", b"x" * (21 * 1024 * 1024), 413),
    }


MIXED = [("affordance", 4), ("grasp_point", 2), ("bad_base64", 1), ("box_outside", 1), ("unknown_field", 1),
         ("bad_candidates", 1), ("bad_json", 1), ("too_large", 1)]


class Server:
    """``robo-abc serve`` in a subprocess, waited for until /v1/ready says the workers are loaded."""

    def __init__(self, store: Path, work: Path, name: str, *flags: str):
        import httpx

        self.port = free_port()
        self.base = f"http://127.0.0.1:{self.port}"
        self.log = open(work / f"server-{name}.log", "w")
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "robo_abc", "serve", "--store", str(store), "--port", str(self.port),
             "--log-level", "warning", *flags],
            cwd=str(ROOT), stdout=self.log, stderr=subprocess.STDOUT, env={**os.environ, "PYTHONPATH": str(ROOT)})
        t0 = time.perf_counter()
        while True:
            try:
                if httpx.get(self.base + "/v1/ready", timeout=2).status_code == 200:
                    break
            except httpx.HTTPError:
                pass
            if self.proc.poll() is not None or time.perf_counter() - t0 > 180:
                self.close()
                raise SystemExit(f"server {name} did not become ready; see {self.log.name}")
            time.sleep(0.2)
        self.startup_s = time.perf_counter() - t0

    def close(self):
        self.proc.terminate()
        try:
            self.proc.wait(timeout=20)
        except subprocess.TimeoutExpired:
            self.proc.kill()
        self.log.close()


async def client_loop(base, reqs, kinds, stop_at, out, seed, honour_retry_after):
    import httpx

    i = seed
    async with httpx.AsyncClient(base_url=base, timeout=120.0) as c:
        while time.perf_counter() < stop_at:
            kind = kinds[i % len(kinds)]
            i += 5
            method, path, body, want = reqs[kind]
            t0 = time.perf_counter()
            try:
                if method == "GET":
                    r = await c.get(path)
                elif isinstance(body, bytes):
                    r = await c.post(path, content=body, headers={"content-type": "application/json"})
                else:
                    r = await c.post(path, json=body)
            except Exception as exc:  # noqa: BLE001 - a connection error is a failure, counted apart
                out.append({"kind": kind, "status": -1, "s": time.perf_counter() - t0, "err": str(exc)})
                continue
            dt = time.perf_counter() - t0
            try:
                json_error = "error" in r.json() if r.status_code >= 400 else True
            except ValueError:
                json_error = False
            retry = r.headers.get("retry-after")
            out.append({"kind": kind, "status": r.status_code, "s": dt, "expected": want, "json_error": json_error,
                        "retry_after": retry, "t": t0})
            if r.status_code == 503 and honour_retry_after and retry:
                await asyncio.sleep(min(float(retry), max(0.0, stop_at - time.perf_counter())))


def health_probe(base, stop, out):
    import httpx

    with httpx.Client(base_url=base, timeout=30) as c:
        while not stop.is_set():
            t0 = time.perf_counter()
            try:
                ok = c.get("/v1/health").status_code == 200
            except httpx.HTTPError:
                ok = False
            out.append((time.perf_counter() - t0, ok))
            stop.wait(0.2)


def run_phase(base, reqs, clients, seconds, kinds=("affordance",), probe=False, honour_retry_after=True):
    out: list[dict] = []
    health: list = []
    stop = threading.Event()
    prober = threading.Thread(target=health_probe, args=(base, stop, health), daemon=True) if probe else None
    if prober:
        prober.start()
    stop_at = time.perf_counter() + seconds

    async def go():
        await asyncio.gather(*(client_loop(base, reqs, list(kinds), stop_at, out, s, honour_retry_after)
                               for s in range(clients)))

    t0 = time.perf_counter()
    asyncio.run(go())
    wall = time.perf_counter() - t0
    stop.set()
    if prober:
        prober.join(10)
    return out, wall, health


def row(rows, wall, clients, health=None) -> dict:
    import numpy as np

    answered = [r for r in rows if r["status"] == 200]
    lat = np.array([r["s"] for r in rows]) if rows else np.zeros(1)
    lat_ok = np.array([r["s"] for r in answered]) if answered else np.zeros(1)
    n503 = [r for r in rows if r["status"] == 503]
    out = {
        "clients": clients,
        "requests": len(rows),
        "answered": len(answered),
        "req_per_s": round(len(answered) / wall, 3),
        "p50_s": round(float(np.percentile(lat_ok, 50)), 4),
        "p95_s": round(float(np.percentile(lat_ok, 95)), 4),
        "max_s": round(float(lat.max()), 4),
        "n_503": len(n503),
        "n_503_without_retry_after": sum(1 for r in n503 if not r.get("retry_after")),
        "n_5xx_other": sum(1 for r in rows if r["status"] >= 500 and r["status"] != 503),
        "connection_errors": sum(1 for r in rows if r["status"] < 0),
        "unexpected_status": sum(1 for r in rows if r["status"] not in (r.get("expected"), 503)),
        "error_bodies_not_json": sum(1 for r in rows if not r.get("json_error", True)),
        "wall_s": round(wall, 2),
    }
    if health:
        h = np.array([s for s, _ in health])
        out["health"] = {"n": len(h), "p50_s": round(float(np.percentile(h, 50)), 4),
                         "max_s": round(float(h.max()), 4), "failed": sum(1 for _, ok in health if not ok)}
    return out


def committer(store: Path, every_s: float, stop: threading.Event, log: list):
    """Append one memory to the store every ``every_s`` (another process writing while it is served)."""
    code = (
        "import sys, time; sys.path.insert(0, 'benchmarks')\n"
        "from api_load import tool_record\n"
        "from abc_memory.encoders import get_encoder\n"
        "from abc_memory.store import MemoryStore\n"
        "enc = get_encoder('default'); st = MemoryStore.open(sys.argv[1], readonly=False)\n"
        "i = 0\n"
        "for line in sys.stdin:\n"
        "    st.append([tool_record(enc, 0.05 * i, f'commit-{time.time_ns()}', 'mallet' if i % 2 else 'hammer')])\n"
        "    i += 1; print(i, flush=True)\n"
    )
    proc = subprocess.Popen([sys.executable, "-c", code, str(store)], cwd=str(ROOT), stdin=subprocess.PIPE,
                            stdout=subprocess.PIPE, text=True, env={**os.environ, "PYTHONPATH": str(ROOT)})
    try:
        while not stop.wait(every_s):
            proc.stdin.write("go\n")
            proc.stdin.flush()
            got = proc.stdout.readline()
            if not got:
                raise SystemExit("the committing process stopped; see its traceback above")
            log.append(int(got))
    finally:
        proc.stdin.close()
        proc.wait(timeout=60)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="4 s per row instead of 15")
    ap.add_argument("--seconds", type=float, default=None, help="duration of each row")
    ap.add_argument("--clients", default="1,2,4,8")
    ap.add_argument("--configs", default="process:2,process:2:query.workers=1,process:2:correspondence.source_cache_mb=0,"
                    "process:2:query.seen_vote=none,thread:2,thread:1",
                    help="server configurations EXECUTOR:WORKERS[:STAGE.FIELD=VALUE...], the first is the headline")
    ap.add_argument("--commit-every-s", type=float, default=1.0)
    ap.add_argument("--name", default="api_load")
    args = ap.parse_args(argv)
    seconds = args.seconds or (4.0 if args.quick else 15.0)
    clients = [int(c) for c in args.clients.split(",")]
    work = WORK / "api_load"
    work.mkdir(parents=True, exist_ok=True)
    store = work / "store"
    scene = make_store(store)
    reqs = requests_for(scene)
    deadline = 10.0
    configs = []
    for spec in args.configs.split(","):
        executor, n, *sets = spec.split(":")
        flags = [f for kv in sets for f in ("--set", kv)]
        srv = Server(store, work, f"{executor}{n}{'-' + '-'.join(sets) if sets else ''}", "--executor", executor,
                     "--workers", n, "--deadline-s", str(deadline), *flags)
        try:
            run_phase(srv.base, reqs, int(n), 2.0)  # warm-up: every worker answers once
            rows = []
            for c in clients:
                got, wall, health = run_phase(srv.base, reqs, c, seconds, probe=c == max(clients))
                rows.append(row(got, wall, c, health))
                print(f"{executor} x{n}: {rows[-1]}", flush=True)
        finally:
            srv.close()
        base = rows[0]["req_per_s"] or 1e-9
        configs.append({"executor": executor, "workers": int(n), "set": sets, "startup_s": round(srv.startup_s, 2),
                        "deadline_s": deadline, "max_queue": 8, "rows": rows,
                        "scaling_vs_1_client": {r["clients"]: round(r["req_per_s"] / base, 3) for r in rows}})

    head = configs[0]
    extra = {}
    # overload: a small queue and a short deadline, twice as many clients as the largest row
    over_deadline = 2.0
    srv = Server(store, work, "overload", "--executor", head["executor"], "--workers", str(head["workers"]),
                 "--max-queue", "2", "--deadline-s", str(over_deadline))
    try:
        run_phase(srv.base, reqs, head["workers"], 2.0)
        got, wall, health = run_phase(srv.base, reqs, 2 * max(clients), seconds, probe=True)
        extra["overload"] = {"max_queue": 2, "deadline_s": over_deadline, **row(got, wall, 2 * max(clients), health)}
        print(f"overload: {extra['overload']}", flush=True)
        got, wall, _ = run_phase(srv.base, reqs, 4, seconds, kinds=[k for k, w in MIXED for _ in range(w)])
        extra["mixed"] = {"share_malformed": round(sum(w for k, w in MIXED if k not in ("affordance", "grasp_point"))
                                                   / sum(w for _, w in MIXED), 2), **row(got, wall, 4)}
        print(f"mixed: {extra['mixed']}", flush=True)
    finally:
        srv.close()
    # commits while serving, default queue and deadline
    srv = Server(store, work, "commits", "--executor", head["executor"], "--workers", str(head["workers"]),
                 "--deadline-s", str(deadline))
    stop, commits = threading.Event(), []
    try:
        run_phase(srv.base, reqs, head["workers"], 2.0)
        writer = threading.Thread(target=committer, args=(store, args.commit_every_s, stop, commits), daemon=True)
        writer.start()
        got, wall, health = run_phase(srv.base, reqs, max(clients), seconds, probe=True)
        stop.set()
        writer.join(60)
        extra["commits"] = {"commits": len(commits), "every_s": args.commit_every_s, "deadline_s": deadline,
                            "over_deadline": sum(1 for r in got if r["s"] > deadline),
                            **row(got, wall, max(clients), health)}
        print(f"commits: {extra['commits']}", flush=True)
    finally:
        stop.set()
        srv.close()

    by = {f"{c['executor']}:{c['workers']}": c for c in configs if not c["set"]}
    r1 = {r["clients"]: r for r in head["rows"]}
    top = r1[max(clients)]
    # the pool's scaling, on the pool alone: the row whose queries use one thread each (the default's
    # lone query already uses both cores); the headline when no such row ran
    pool = next((c for c in configs if c["set"] == ["query.workers=1"]), head)
    vs_pool = _vs(head, pool) if pool is not head else {}
    goals = {
        "two_clients_vs_one": {"goal": ">= 1.7", "value": pool["scaling_vs_1_client"].get(2),
                               "config": _name(pool), "met": (pool["scaling_vs_1_client"].get(2) or 0) >= 1.7},
        "default_vs_pool_every_clients": {"goal": ">= 0.9", "value": min(vs_pool.values()) if vs_pool else None,
                                          "met": all(v >= 0.9 for v in vs_pool.values())},
        "max_s_at_8_within_deadline": {"goal": f"<= {deadline}", "value": top["max_s"], "met": top["max_s"] <= deadline},
        "overload_max_s_within_deadline": {"goal": f"<= {over_deadline}", "value": extra["overload"]["max_s"],
                                           "met": extra["overload"]["max_s"] <= over_deadline},
        "every_503_has_retry_after": {"met": all(x["n_503_without_retry_after"] == 0
                                                 for x in [*head["rows"], extra["overload"], extra["commits"]])},
        "n_5xx_other": {"goal": 0, "value": sum(x["n_5xx_other"] for c in configs for x in c["rows"])
                        + sum(extra[k]["n_5xx_other"] for k in extra),
                        "met": all(x["n_5xx_other"] == 0 for c in configs for x in c["rows"])
                        and all(extra[k]["n_5xx_other"] == 0 for k in extra)},
        "commits_no_5xx_no_request_over_deadline": {"met": extra["commits"]["n_5xx_other"] == 0
                                                    and extra["commits"]["over_deadline"] == 0},
    }
    res = {
        **provenance(None, "no randomness: fixed requests, closed-loop clients"),
        "benchmark": "api_load", "machine": machine(), "store_records": len(YAWS), "seconds_per_row": seconds,
        "request": "POST /v1/affordance, category hammer, k = 5 (default), weight-free backends",
        "configs": configs, **extra, "goals": goals,
        "process_vs_thread_at_2_clients": _ratio(by, 2),
        # the default's throughput over a baseline's, same run, by client count
        "default_vs": {kv: _vs(configs[0], c) for c in configs[1:] for kv in c["set"]},
    }
    write_results(args.name, res, markdown(res))
    print(markdown(res))
    return 0 if goals["n_5xx_other"]["met"] else 1


def _name(c: dict) -> str:
    return f"{c['executor']} x{c['workers']}" + "".join(f", {kv}" for kv in c["set"])


def _ratio(by: dict, clients: int):
    """Process pool throughput over thread pool throughput, both with 2 workers, at ``clients``."""
    try:
        p = {x["clients"]: x for x in by["process:2"]["rows"]}[clients]["req_per_s"]
        t = {x["clients"]: x for x in by["thread:2"]["rows"]}[clients]["req_per_s"]
    except KeyError:
        return None
    return round(p / max(t, 1e-9), 3)


def _vs(head: dict, other: dict) -> dict:
    """``{clients: head req/s / other req/s}`` over the client counts both ran."""
    o = {x["clients"]: x["req_per_s"] for x in other["rows"]}
    return {x["clients"]: round(x["req_per_s"] / max(o[x["clients"]], 1e-9), 3)
            for x in head["rows"] if x["clients"] in o}


def markdown(r) -> str:
    lines = ["# API load test", "",
             f"`robo-abc serve` in a subprocess on 127.0.0.1, {r['machine']['cpus']} cores; closed-loop clients "
             f"sending {r['request']}; {r['seconds_per_row']:.0f} s per row; store of {r['store_records']} "
             f"memories. Commit `{r['commit']}`.", "",
             "| server | clients | req/s | x 1 client | p50 (s) | p95 (s) | max (s) | 503 | other 5xx | "
             "health p50 / max (s) |", "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |"]

    def line(name, x, scale=""):
        h = x.get("health")
        hs = f"{h['p50_s']:.3f} / {h['max_s']:.3f}" if h else ""
        return (f"| {name} | {x['clients']} | {x['req_per_s']:.2f} | {scale} | {x['p50_s']:.3f} | {x['p95_s']:.3f} | "
                f"{x['max_s']:.3f} | {x['n_503']} | {x['n_5xx_other']} | {hs} |")

    for c in r["configs"]:
        for x in c["rows"]:
            lines.append(line(_name(c), x, f"{c['scaling_vs_1_client'][x['clients']]:.2f}"))
    o, m, k = r["overload"], r["mixed"], r["commits"]
    lines.append(line(f"overload (queue {o['max_queue']}, deadline {o['deadline_s']:g} s)", o))
    lines.append(line(f"commits ({k['commits']} while serving)", k))
    lines.append(line(f"mixed ({int(100 * m['share_malformed'])} % malformed)", m))
    if r.get("process_vs_thread_at_2_clients"):
        lines += ["", f"Processes / threads (2 workers, 2 clients): {r['process_vs_thread_at_2_clients']:.2f}x."]
    for kv, ratio in r.get("default_vs", {}).items():
        lines += ["", f"The default (process x2) over `{kv}`, by clients: "
                  + ", ".join(f"{c}: {v:.2f}x" for c, v in ratio.items()) + "."]
    lines += ["", f"Malformed requests: {m['unexpected_status']} unexpected statuses, {m['error_bodies_not_json']} "
              "error bodies not JSON. Commits: "
              f"{k['over_deadline']} requests over the deadline.", "", "Goals:", ""]
    for name, g in r["goals"].items():
        lines.append(f"- {name}: {'met' if g['met'] else 'NOT met'}"
                     + (f" ({g.get('value')}, goal {g.get('goal')}" + (f", {g['config']}" if g.get("config") else "")
                        + ")" if "value" in g else ""))
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    sys.exit(main())
