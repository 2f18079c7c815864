"""Load test of the grasp query API: uvicorn in a subprocess on 127.0.0.1 (a free port),
bounded concurrent clients for a bounded time, valid and malformed requests mixed.

Baseline in the same run: one client alone (``--baseline-s``), then ``--clients``
concurrent clients (``--duration-s``). Reports throughput, p50/p99 latency per request
kind and the count of 5xx responses (goal: zero) to ``benchmarks/results/api_load.json``
(+ ``.md``).

    python benchmarks/api_load.py                 # 8 clients, 20 s
    python benchmarks/api_load.py --quick         # 4 clients, 6 s
"""

from __future__ import annotations

import argparse
import asyncio
import base64
import io
import json
import socket
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def make_store(root: Path):
    """A small real store (default encoder) of tool crops, and the rendered scene to query."""
    import cv2
    import numpy as np

    from abc_memory.encoders import get_encoder
    from abc_memory.store import MemoryStore
    from abc_memory.store.schema import make_record
    from runtime.sim.primitives import ToolSpec, render_tool_scene

    scene = render_tool_scene(ToolSpec())
    if not (root / "meta" / "info.json").exists():
        enc = get_encoder("default")
        st = MemoryStore.create(root, encoder_id=enc.id, embedding_dim=enc.dim)
        recs = []
        for i, yaw in enumerate((0.0, 0.4, -0.4, 0.8)):
            sc = render_tool_scene(ToolSpec(yaw=yaw))
            x1, y1, x2, y2 = (int(v) for v in sc.box)
            crop = np.ascontiguousarray(sc.rgb[y1:y2, x1:x2])
            ys, xs = np.nonzero(sc.affordance_mask)
            pts = np.stack([xs, ys], 1)[:: max(len(xs) // 5, 1)][:5].astype(np.float32) - [x1, y1]
            recs.append(make_record(
                category="hammer", crop=cv2.imencode(".png", cv2.cvtColor(crop, cv2.COLOR_RGB2BGR))[1].tobytes(),
                crop_format="png", crop_size=(crop.shape[1], crop.shape[0]), crop_box=[x1, y1, x2, y2],
                contact_points=pts, source_uri=f"bench://tool/{i}", source_hash=f"{i:016x}", frame_contact=0,
                frame_clear=0, hand_side="right", contact_state="portable_object", blur_score=100.0,
                homography_inliers=40, reprojection_error=0.5, detector="bench", embedding=enc.encode([crop])[0],
                encoder_id=enc.id, config_hash="bench"))
        st.append(recs)
    return scene


def requests_for(scene) -> dict:
    """Request bodies by kind: (method, path, json or raw bytes, expected status class)."""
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
        "grasp_query": ("POST", "/v1/grasp", grasp, 200),
        "health": ("GET", "/v1/health", None, 200),
        "bad_base64": ("POST", "/v1/affordance", {"image": "%%%", "box": scene.box}, 422),
        "box_outside": ("POST", "/v1/affordance", {"image": img, "box": [900, 900, 1000, 1000]}, 422),
        "unknown_field": ("POST", "/v1/affordance", {"image": img, "box": scene.box, "foo": 1}, 422),
        "bad_candidates": ("POST", "/v1/grasp", {**grasp, "point": pt, "candidates": [[0.0] * 5]}, 422),
        "bad_json": ("POST", "/v1/affordance", b"{nope", 422),
        "too_large": ("POST", "/v1/affordance", b"x" * (21 * 1024 * 1024), 413),
    }


# kinds and their share of the mixed load (malformed ~ 40 %)
MIX = [("affordance", 4), ("grasp_point", 2), ("grasp_query", 1), ("health", 1), ("bad_base64", 1),
       ("box_outside", 1), ("unknown_field", 1), ("bad_candidates", 1), ("bad_json", 1), ("too_large", 1)]


async def client_loop(base, reqs, kinds, stop_at, out, seed):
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
                status = r.status_code
                ok_json = "error" in r.json() if status >= 400 else True
            except Exception as exc:  # connection errors count as failures, not 5xx
                status, ok_json = -1, False
                out.append({"kind": kind, "status": status, "s": time.perf_counter() - t0, "err": str(exc)})
                continue
            out.append({"kind": kind, "status": status, "s": time.perf_counter() - t0, "expected": want,
                        "json_error": ok_json})


def run_phase(base, reqs, clients, seconds):
    kinds = [k for k, w in MIX for _ in range(w)]
    out: list[dict] = []
    stop_at = time.perf_counter() + seconds

    async def go():
        await asyncio.gather(*(client_loop(base, reqs, kinds, stop_at, out, s) for s in range(clients)))

    t0 = time.perf_counter()
    asyncio.run(go())
    return out, time.perf_counter() - t0


def summarise(rows, wall):
    import numpy as np

    kinds = sorted({r["kind"] for r in rows})
    per = {}
    for k in kinds:
        v = np.array([r["s"] for r in rows if r["kind"] == k])
        st = [r["status"] for r in rows if r["kind"] == k]
        per[k] = {"n": len(v), "p50_s": round(float(np.percentile(v, 50)), 4), "p99_s": round(float(np.percentile(v, 99)), 4),
                  "statuses": {str(s): st.count(s) for s in sorted(set(st))}}
    lat = np.array([r["s"] for r in rows]) if rows else np.zeros(1)
    return {
        "requests": len(rows),
        "wall_s": round(wall, 2),
        "throughput_rps": round(len(rows) / wall, 2),
        "p50_s": round(float(np.percentile(lat, 50)), 4),
        "p99_s": round(float(np.percentile(lat, 99)), 4),
        "count_5xx": sum(1 for r in rows if r["status"] >= 500),
        "connection_errors": sum(1 for r in rows if r["status"] < 0),
        "unexpected_status": sum(1 for r in rows if r["status"] >= 0 and r["status"] != r.get("expected")),
        "error_bodies_not_json": sum(1 for r in rows if not r.get("json_error", True)),
        "per_kind": per,
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--clients", type=int, default=None)
    ap.add_argument("--duration-s", type=float, default=None)
    ap.add_argument("--baseline-s", type=float, default=None)
    ap.add_argument("--work", default=str(ROOT / "benchmarks" / "work" / "api_load"))
    ap.add_argument("--out", default=str(ROOT / "benchmarks" / "results"))
    ap.add_argument("--name", default="api_load")
    args = ap.parse_args(argv)
    clients = args.clients or (4 if args.quick else 8)
    duration = args.duration_s or (6.0 if args.quick else 20.0)
    baseline = args.baseline_s or (3.0 if args.quick else 8.0)

    work = Path(args.work)
    work.mkdir(parents=True, exist_ok=True)
    store = work / "store"
    scene = make_store(store)
    reqs = requests_for(scene)
    port = free_port()
    base = f"http://127.0.0.1:{port}"
    log = open(work / "server.log", "w")
    proc = subprocess.Popen(
        [sys.executable, "-c", "import sys; from robo_abc.cli import main; sys.exit(main(sys.argv[1:]))",
         "serve", "--store", str(store), "--host", "127.0.0.1", "--port", str(port), "--log-level", "warning"],
        cwd=str(ROOT), stdout=log, stderr=subprocess.STDOUT, env={**__import__("os").environ, "PYTHONPATH": str(ROOT)},
    )
    try:
        import httpx

        t0 = time.perf_counter()
        while True:
            try:
                if httpx.get(base + "/v1/health", timeout=2).status_code == 200:
                    break
            except httpx.HTTPError:
                pass
            if proc.poll() is not None or time.perf_counter() - t0 > 120:
                raise SystemExit(f"server did not start; see {work / 'server.log'}")
            time.sleep(0.3)
        startup = time.perf_counter() - t0
        # warm-up: load models and caches once
        for k in ("affordance", "grasp_query"):
            m, p, b, _ = reqs[k]
            httpx.post(base + p, json=b, timeout=120)
        single, w1 = run_phase(base, reqs, 1, baseline)
        multi, w2 = run_phase(base, reqs, clients, duration)
    finally:
        proc.terminate()
        try:
            proc.wait(timeout=20)
        except subprocess.TimeoutExpired:
            proc.kill()
        log.close()
    s1, s2 = summarise(single, w1), summarise(multi, w2)
    res = {
        "benchmark": "api_load",
        "server": "uvicorn (1 process), FastAPI, 127.0.0.1",
        "store_records": 4,
        "startup_s": round(startup, 2),
        "mix": dict(MIX),
        "baseline_single_client": s1,
        "concurrent": {"clients": clients, **s2},
        "throughput_ratio_vs_single": round(s2["throughput_rps"] / max(s1["throughput_rps"], 1e-9), 3),
        "goal": {"count_5xx": 0},
    }
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    from support.common import provenance

    res = {**provenance(None, 'request mix fixed per client (client index)'), **res}
    (out / f"{args.name}.json").write_text(json.dumps(res, indent=2))
    (out / f"{args.name}.md").write_text(markdown(res))
    print(markdown(res))
    return 0 if s2["count_5xx"] == 0 and s1["count_5xx"] == 0 else 1


def markdown(r):
    c, b = r["concurrent"], r["baseline_single_client"]
    lines = [
        "# API load test", "",
        f"{r['server']}; {c['clients']} concurrent clients for {c['wall_s']:.0f} s after a single-client baseline of "
        f"{b['wall_s']:.0f} s; valid and malformed requests mixed (weights {r['mix']}).", "",
        "| phase | requests | throughput (req/s) | p50 (s) | p99 (s) | 5xx | unexpected status |",
        "| --- | --- | --- | --- | --- | --- | --- |",
        f"| single client | {b['requests']} | {b['throughput_rps']:.1f} | {b['p50_s']:.3f} | {b['p99_s']:.3f} | "
        f"{b['count_5xx']} | {b['unexpected_status']} |",
        f"| {c['clients']} clients | {c['requests']} | {c['throughput_rps']:.1f} | {c['p50_s']:.3f} | {c['p99_s']:.3f} | "
        f"{c['count_5xx']} | {c['unexpected_status']} |",
        "", f"Throughput ratio concurrent / single: {r['throughput_ratio_vs_single']:.2f}.", "",
        "Per request kind (concurrent phase):", "", "| kind | n | p50 (s) | p99 (s) | statuses |", "| --- | --- | --- | --- | --- |",
    ]
    for k, v in c["per_kind"].items():
        lines.append(f"| {k} | {v['n']} | {v['p50_s']:.3f} | {v['p99_s']:.3f} | {v['statuses']} |")
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    sys.exit(main())
