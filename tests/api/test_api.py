"""The grasp query HTTP API through FastAPI's TestClient (no network)."""

from __future__ import annotations

import base64

import numpy as np
import pytest
from fastapi.testclient import TestClient

from abc_memory.store import MemoryStore
from runtime.api.app import ApiConfig, create_app
from runtime.grasp.candidates import Grasp, to_graspnet
from tests.support.api_helpers import TEST_DEADLINE_S, b64_npy, b64_png, crop_record, handle_points


@pytest.fixture(scope="module")
def client(store_dir):
    store = MemoryStore.open(store_dir, readonly=True)
    with TestClient(create_app(store, config=ApiConfig(max_request_bytes=6 * 1024 * 1024, max_image_side=1024,
                                                           deadline_s=TEST_DEADLINE_S))) as c:
        yield c


def grasp_body(scene, **extra):
    cam = scene.camera
    body = {
        "rgb": b64_png(scene.rgb),
        "depth": b64_npy(scene.depth),
        "intrinsics": {"fx": cam["fx"], "fy": cam["fy"], "cx": cam["cx"], "cy": cam["cy"]},
        "cam_to_world": cam["cam_to_world"],
        "box": scene.box,
        "category": "hammer",
        "k": 1,
    }
    body.update(extra)
    return body


def err(r, status, code):
    assert r.status_code == status, r.text
    e = r.json()["error"]
    assert e["code"] == code, e
    assert "Traceback" not in e["message"]
    return e["message"]


def test_health_stats_docs(client):
    h = client.get("/v1/health").json()
    assert h["status"] == "ok" and h["memories"] == 2
    s = client.get("/v1/memory/stats").json()
    assert s["records"] == 2 and s["categories"][0]["name"] == "hammer"
    assert client.get("/docs").status_code == 200
    assert "/v1/grasp" in client.get("/openapi.json").json()["paths"]
    err(client.get("/v1/nope"), 404, "not_found")


def test_affordance_json_and_multipart(client, tool_scene):
    r = client.post("/v1/affordance", json={"image": b64_png(tool_scene.rgb), "box": tool_scene.box,
                                            "category": "hammer", "k": 2})
    assert r.status_code == 200, r.text
    a = r.json()
    x, y = a["point"]
    assert tool_scene.object_mask[int(round(y)), int(round(x))]
    assert a["seen"] is True and a["k"] == 2 and len(a["memories"]) == 2
    assert a["encoder_id"] and "correspondence" in a["timings_s"]
    png = base64.b64decode(b64_png(tool_scene.rgb))
    r2 = client.post("/v1/affordance", files={"image": ("x.png", png, "image/png")},
                     data={"box": str(tool_scene.box), "category": "hammer", "k": "2"})
    assert r2.status_code == 200, r2.text
    assert r2.json()["point"] == a["point"]
    # a mask instead of a box
    mask = (tool_scene.object_mask * 255).astype(np.uint8)
    r3 = client.post("/v1/affordance", json={"image": b64_png(tool_scene.rgb), "mask": b64_png(mask), "k": 1})
    assert r3.status_code == 200 and r3.json()["seen"] is False


def test_grasp_with_query_and_with_point(client, tool_scene):
    r = client.post("/v1/grasp", json=grasp_body(tool_scene))
    assert r.status_code == 200, r.text
    g = r.json()
    rot = np.array(g["rotation"])
    np.testing.assert_allclose(rot @ rot.T, np.eye(3), atol=1e-5)
    assert 0 < g["width"] <= 0.08 and g["frame"] == "world"
    assert np.linalg.norm(np.array(g["translation"][:2]) - np.array(tool_scene.handle_centre[:2])) < 0.05
    assert g["affordance"]["point"] == g["contact_point_2d"]
    assert {"query_total", "candidates", "select", "total"} <= set(g["timings_s"])
    # a given point skips the query; depth as a 16-bit PNG in millimetres
    mm = np.nan_to_num(tool_scene.depth * 1000).astype(np.uint16)
    body = grasp_body(tool_scene, depth=b64_png(mm), point=g["contact_point_2d"])
    del body["rgb"]
    r2 = client.post("/v1/grasp", json=body)
    assert r2.status_code == 200, r2.text
    assert r2.json()["affordance"] is None
    assert np.linalg.norm(np.array(r2.json()["translation"]) - np.array(g["translation"])) < 0.02


def test_grasp_with_given_candidates(client, tool_scene):
    x = np.array([0.0, 0.0, -1.0])
    y = np.array([0.0, 1.0, 0.0])
    rot = np.stack([x, y, np.cross(x, y)], 1)
    hc = np.array(tool_scene.handle_centre)
    cands = [Grasp(rot, hc + [0.03, 0, 0.005], 0.03, 0.5), Grasp(rot, hc + [0.0, 0, 0.005], 0.03, 0.5)]
    arr = to_graspnet(cands, depth=0.015)
    pt = [float(v) for v in np.argwhere(tool_scene.affordance_mask).mean(0)[::-1]]
    r = client.post("/v1/grasp", json=grasp_body(tool_scene, point=pt, candidates=arr.tolist()))
    assert r.status_code == 200, r.text
    assert r.json()["candidate_source"] == "graspnet" and r.json()["candidates"]["candidates"] == 2
    np.testing.assert_allclose(r.json()["translation"], cands[1].translation, atol=1e-5)
    r2 = client.post("/v1/grasp", json=grasp_body(tool_scene, point=pt, candidates=b64_npy(arr)))
    assert r2.status_code == 200 and r2.json()["translation"] == r.json()["translation"]


def test_malformed_requests_are_4xx_json(client, tool_scene):
    img = b64_png(tool_scene.rgb)
    post = client.post
    err(post("/v1/affordance", json={"image": "%%%not base64", "box": tool_scene.box}), 422, "bad_base64")
    err(post("/v1/affordance", json={"image": base64.b64encode(b"hello").decode(), "box": [0, 0, 5, 5]}),
        422, "not_an_image")
    m = err(post("/v1/affordance", json={"image": img, "box": [600, 400, 900, 700]}), 422, "box_outside_image")
    assert "outside" in m
    err(post("/v1/affordance", json={"image": img, "box": [10, 10, 5, 20]}), 422, "bad_box")
    m = err(post("/v1/affordance", json={"image": img, "box": tool_scene.box, "colour": "red"}), 422, "unknown_field")
    assert "colour" in m
    err(post("/v1/affordance", json={"image": img}), 422, "missing_box")
    err(post("/v1/affordance", content=b"{not json", headers={"content-type": "application/json"}), 422, "bad_json")
    err(post("/v1/affordance", files={"picture": ("x.png", b"123", "image/png")}), 422, "unknown_field")
    err(post("/v1/affordance", json={"image": img, "box": tool_scene.box, "k": 0}), 422, "invalid_request")
    err(post("/v1/affordance", json={"image": img, "box": tool_scene.box, "k": 500}), 422, "bad_k")
    big = np.zeros((1100, 20, 3), np.uint8)
    err(post("/v1/affordance", json={"image": b64_png(big), "box": [0, 0, 5, 5]}), 413, "image_too_large")
    err(post("/v1/affordance", content=b"x" * (7 * 1024 * 1024), headers={"content-type": "application/json"}),
        413, "request_too_large")
    # grasp-specific
    m = err(post("/v1/grasp", json=grasp_body(tool_scene, candidates=[[0.0] * 16])), 422, "bad_candidates")
    assert "N x 17" in m
    err(post("/v1/grasp", json=grasp_body(tool_scene, candidates=[[0.0] * 17, [1.0] * 3])), 422, "bad_candidates")
    err(post("/v1/grasp", json=grasp_body(tool_scene, point=[10, 10], candidates=[[0.0] * 17])), 422, "bad_input")
    err(post("/v1/grasp", json=grasp_body(tool_scene, depth=b64_npy(np.zeros((4, 4), np.int32)))), 422, "bad_depth")
    err(post("/v1/grasp", json=grasp_body(tool_scene, depth=b64_npy(np.zeros((40, 40), np.float32)))),
        422, "size_mismatch")
    err(post("/v1/grasp", json=grasp_body(tool_scene, cam_to_world=[[1, 0, 0]])), 422, "bad_cam_to_world")
    err(post("/v1/grasp", json=grasp_body(tool_scene, point=[5000, 3])), 422, "bad_input")
    b = grasp_body(tool_scene)
    b["intrinsics"]["fx"] = -1
    err(post("/v1/grasp", json=b), 422, "invalid_request")
    b = grasp_body(tool_scene)
    del b["rgb"]
    err(post("/v1/grasp", json=b), 422, "missing_rgb")


def test_store_growth_is_seen_while_serving(tmp_path, tool_scene):
    from abc_memory.encoders import get_encoder

    enc = get_encoder("default")
    root = tmp_path / "s"
    w = MemoryStore.create(root, encoder_id=enc.id, embedding_dim=enc.dim)
    w.append([crop_record(enc, tool_scene.rgb, tool_scene.box, handle_points(tool_scene), "hammer", "a")])
    with TestClient(create_app(MemoryStore.open(root, readonly=True), config=ApiConfig(deadline_s=TEST_DEADLINE_S))) as c:
        assert c.get("/v1/memory/stats").json()["records"] == 1
        w.append([crop_record(enc, tool_scene.rgb, tool_scene.box, handle_points(tool_scene, seed=3), "knife", "b")])
        st = c.get("/v1/memory/stats").json()
        assert st["records"] == 2 and {x["name"] for x in st["categories"]} == {"hammer", "knife"}
        r = c.post("/v1/affordance", json={"image": b64_png(tool_scene.rgb), "box": tool_scene.box,
                                           "category": "knife", "k": 1})
        assert r.status_code == 200 and r.json()["seen"] is True and r.json()["chosen_category"] == "knife"


def test_unexpected_errors_are_500_json_without_traceback(tool_scene):
    class Broken:
        store = None

        def query(self, *a, **kw):
            raise RuntimeError("boom in the backend")

    with TestClient(create_app(query=Broken(), config=ApiConfig(deadline_s=TEST_DEADLINE_S)), raise_server_exceptions=False) as c:
        r = c.post("/v1/affordance", json={"image": b64_png(tool_scene.rgb), "box": tool_scene.box})
        err(r, 500, "internal_error")
        assert "boom" not in r.text
        err(c.get("/v1/memory/stats"), 503, "no_store")


def test_serve_cli_refuses_bad_arguments(tmp_path, capsys):
    from robo_abc.cli import main

    assert main(["serve", "--store", str(tmp_path / "missing")]) == 2
    assert "no such store" in capsys.readouterr().err
    assert main(["serve", "--store", str(tmp_path), "--port", "70000"]) == 2
    assert "--port" in capsys.readouterr().err
