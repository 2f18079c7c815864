"""The memory browser: its read-only JSON endpoints (TestClient, always run) and the page itself
in a real headless Chromium driven by selenium over a real uvicorn server (skipped only when
Debian's chromium / chromium-driver are not installed: ``make browser-deps``)."""

from __future__ import annotations

import base64
import os
import shutil
import tempfile
from pathlib import Path

import cv2
import httpx
import numpy as np
import pytest
from fastapi.testclient import TestClient

from abc_memory.store import MemoryStore
from runtime.api.app import ApiConfig, create_app
from tests.support.api_helpers import TEST_DEADLINE_S, b64_png, crop_record, handle_points
from tests.support.live_server import live_server

TOKEN = "browser-test-token-0123456789"
CHROMIUM = os.environ.get("ROBO_ABC_CHROMIUM", "/usr/bin/chromium")  # Debian's chromium
CHROMEDRIVER = os.environ.get("ROBO_ABC_CHROMEDRIVER", "/usr/bin/chromedriver")  # and chromium-driver
SHOTS = Path(os.environ.get("ROBO_ABC_BROWSER_SHOTS", "/tmp/browser_shots"))
CONFIG = ApiConfig(workers=1, executor="thread", max_image_side=1024, deadline_s=TEST_DEADLINE_S)
REJECTS = [
    {"source_uri": "test://broken.mp4", "source_hash": None, "category": "hammer", "stage": "decode",
     "reason": "unreadable_video", "frame": None, "detail": "moov atom not found"},
    {"source_uri": "test://0", "source_hash": "0" * 16, "category": "hammer", "stage": "contact",
     "reason": "no_skin_pixels", "frame": 17, "detail": "hand box and object box do not overlap"},
    {"source_uri": "test://1", "source_hash": "1" * 16, "category": "mug", "stage": "contact",
     "reason": "no_skin_pixels", "frame": 42, "detail": None},
]


# ---------------------------------------------------------------- a small real store
@pytest.fixture(scope="module")
def browser_store(tmp_path_factory, tool_scene):
    """Two hammer memories, one mug memory (the same tool crop under another label), three rejects."""
    from abc_memory.encoders import get_encoder

    enc = get_encoder("default")
    root = tmp_path_factory.mktemp("browser_store") / "store"
    store = MemoryStore.create(root, encoder_id=enc.id, embedding_dim=enc.dim)
    recs = [crop_record(enc, tool_scene.rgb, tool_scene.box, handle_points(tool_scene, seed=i), "hammer", f"{i}")
            for i in range(2)]
    recs.append(crop_record(enc, tool_scene.rgb, tool_scene.box, handle_points(tool_scene, seed=7), "mug", "m0"))
    res = store.append(recs, rejects=REJECTS)
    assert res.added == 3 and res.rejects == 3
    return root


def make_app(root, token: str | None = None):
    return create_app(MemoryStore.open(root, readonly=True), config=CONFIG,
                      token=token.encode() if token else None)


@pytest.fixture(scope="module")
def client(browser_store):
    with TestClient(make_app(browser_store)) as c:
        yield c


def err(r, status, code):
    assert r.status_code == status, r.text
    e = r.json()["error"]
    assert e["code"] == code, e
    assert "Traceback" not in e["message"]
    return e["message"]


# ---------------------------------------------------------------- JSON endpoints (no browser)
def test_page_and_static_files(client):
    r = client.get("/")
    assert r.status_code == 200 and r.headers["content-type"].startswith("text/html")
    assert '<script src="/static/app.js"' in r.text and "/static/style.css" in r.text
    csp = r.headers["content-security-policy"]
    assert "default-src 'self'" in csp and "connect-src 'self'" in csp
    for name, kind in (("app.js", "text/javascript"), ("style.css", "text/css"), ("index.html", "text/html")):
        r = client.get(f"/static/{name}")
        assert r.status_code == 200 and r.headers["content-type"].startswith(kind), name
    # nothing on the page comes from elsewhere
    for name in ("index.html", "app.js", "style.css"):
        text = client.get(f"/static/{name}").text
        assert "http://" not in text and "https://" not in text and "//cdn" not in text, name
    err(client.get("/static/nope.js"), 404, "not_found")
    err(client.get("/static/..%2F..%2Fpyproject.toml"), 404, "not_found")
    assert client.get("/static/../app.py").status_code == 404


def test_categories(client):
    d = client.get("/v1/memory/categories").json()
    assert d["total"] == 3
    assert [(c["name"], c["count"], c["sources"]) for c in d["categories"]] == [("hammer", 2, 2), ("mug", 1, 1)]
    assert set(d["categories"][0]) == {"name", "count", "sources", "mean_blur", "first_added", "last_added"}


def test_records_page_and_fields(client, browser_store):
    d = client.get("/v1/memory/records", params={"category": "hammer"}).json()
    assert (d["category"], d["total"], d["limit"], d["offset"]) == ("hammer", 2, 50, 0)
    assert len(d["records"]) == 2
    r = d["records"][0]
    assert "crop" not in r and "embedding" not in r
    for key in ("id", "category", "contact_points", "contact_mean", "crop_size", "crop_box", "crop_format",
                "source_uri", "source_hash", "frame_contact", "frame_clear", "hand_side", "contact_state",
                "detector", "blur_score", "homography_inliers", "reprojection_error", "created_at", "encoder_id",
                "pipeline_version", "config_hash"):
        assert key in r, key
    assert len(r["contact_points"]) == 5 and len(r["crop_box"]) == 4 and len(r["crop_size"]) == 2
    assert {x["source_uri"] for x in d["records"]} == {"test://0", "test://1"}
    assert r["frame_contact"] == 0 and r["frame_clear"] == 1 and r["hand_side"] == "right"
    assert r["detector"] == "test" and r["homography_inliers"] == 50 and r["blur_score"] == 100.0
    store = MemoryStore.open(browser_store)
    assert r["encoder_id"] == store.info.encoder_id
    # pages: stable order, no overlap
    p0 = client.get("/v1/memory/records", params={"category": "hammer", "limit": 1}).json()["records"]
    p1 = client.get("/v1/memory/records", params={"category": "hammer", "limit": 1, "offset": 1}).json()["records"]
    assert [p0[0]["id"], p1[0]["id"]] == [x["id"] for x in d["records"]]
    assert client.get("/v1/memory/records", params={"category": "hammer", "offset": 5}).json()["records"] == []
    # every category when none is named; names are matched case-insensitively
    assert client.get("/v1/memory/records").json()["total"] == 3
    assert client.get("/v1/memory/records", params={"category": " Mug "}).json()["total"] == 1
    # one record by id
    one = client.get(f"/v1/memory/records/{r['id']}").json()
    assert one == r


def test_records_bad_parameters(client):
    msg = err(client.get("/v1/memory/records", params={"category": "spatula"}), 404, "unknown_category")
    assert "spatula" in msg and "hammer" in msg
    err(client.get("/v1/memory/records", params={"category": "hammer' OR '1'='1"}), 404, "unknown_category")
    for bad in ({"limit": 0}, {"limit": 501}, {"limit": "ten"}, {"offset": -1}, {"offset": "x"}):
        m = err(client.get("/v1/memory/records", params={"category": "hammer", **bad}), 422, "invalid_request")
        assert next(iter(bad)) in m, m
    err(client.get("/v1/memory/rejects", params={"limit": 0}), 422, "invalid_request")
    err(client.get("/v1/memory/rejects", params={"limit": 100000}), 422, "invalid_request")


def test_record_ids_are_checked_before_sql(client):
    for bad in ("x" * 32, "A" * 32, "0" * 31, "0" * 33, "' OR 1=1 --", "0" * 16 + "';--" + "0" * 12):
        err(client.get(f"/v1/memory/records/{bad}"), 422, "bad_id")
        err(client.get(f"/v1/memory/records/{bad}/crop.png"), 422, "bad_id")
    err(client.get("/v1/memory/records/" + "0" * 32), 404, "unknown_record")
    err(client.get("/v1/memory/records/" + "0" * 32 + "/crop.png"), 404, "unknown_record")


def _png(r) -> np.ndarray:
    assert r.status_code == 200, r.text
    assert r.headers["content-type"] == "image/png"
    img = cv2.imdecode(np.frombuffer(r.content, np.uint8), cv2.IMREAD_COLOR)
    assert img is not None
    return img[..., ::-1]


def test_crop_png_with_and_without_points(client, browser_store):
    rec = client.get("/v1/memory/records", params={"category": "hammer", "limit": 1}).json()["records"][0]
    w, h = rec["crop_size"]
    raw = _png(client.get(f"/v1/memory/records/{rec['id']}/crop.png", params={"raw": 1}))
    assert raw.shape[:2] == (h, w)
    stored = MemoryStore.open(browser_store).get([rec["id"]])[0]["crop"]
    assert client.get(f"/v1/memory/records/{rec['id']}/crop.png", params={"raw": 1}).content == stored
    drawn = _png(client.get(f"/v1/memory/records/{rec['id']}/crop.png"))
    assert max(drawn.shape[:2]) == 256
    big = _png(client.get(f"/v1/memory/records/{rec['id']}/crop.png", params={"size": 512}))
    assert max(big.shape[:2]) == 512
    # the contact points are drawn: red dots (abc_memory.viz.POINT_RGB) where the raw crop has none
    red = lambda im: np.count_nonzero((im[..., 0] > 200) & (im[..., 1] < 90) & (im[..., 2] < 90))  # noqa: E731
    assert red(drawn) > 10 and red(cv2.resize(raw, drawn.shape[1::-1])) < red(drawn) // 4
    s = drawn.shape[1] / w
    mx, my = (round(v * s) for v in rec["contact_points"][0])
    assert tuple(drawn[my, mx]) != tuple(cv2.resize(raw, drawn.shape[1::-1])[my, mx])
    err(client.get(f"/v1/memory/records/{rec['id']}/crop.png", params={"size": 8}), 422, "invalid_request")


def test_rejects_by_stage_and_reason(client):
    d = client.get("/v1/memory/rejects").json()
    assert d["total"] == 3
    assert d["by_stage"] == [{"stage": "contact", "count": 2}, {"stage": "decode", "count": 1}]
    assert d["by_reason"] == [{"stage": "contact", "reason": "no_skin_pixels", "count": 2},
                              {"stage": "decode", "reason": "unreadable_video", "count": 1}]
    assert len(d["latest"]) == 3
    row = next(r for r in d["latest"] if r["reason"] == "unreadable_video")
    assert set(row) == {"source_uri", "source_hash", "category", "stage", "reason", "frame", "detail", "created_at"}
    assert row["source_uri"] == "test://broken.mp4" and row["frame"] is None and row["detail"] == "moov atom not found"
    assert len(client.get("/v1/memory/rejects", params={"limit": 1}).json()["latest"]) == 1
    only = client.get("/v1/memory/rejects", params={"stage": "contact"}).json()
    assert only["total"] == 3 and {r["stage"] for r in only["latest"]} == {"contact"} and len(only["latest"]) == 2
    assert client.get("/v1/memory/rejects", params={"stage": "x'; DROP TABLE rejects; --"}).json()["latest"] == []
    assert client.get("/v1/memory/rejects").json()["total"] == 3


def test_browser_endpoints_in_openapi(client):
    paths = client.get("/openapi.json").json()["paths"]
    for p in ("/v1/memory/categories", "/v1/memory/records", "/v1/memory/records/{rid}",
              "/v1/memory/records/{rid}/crop.png", "/v1/memory/rejects"):
        assert p in paths, p
    assert "/" not in paths and "/static/{name}" not in paths


def test_token_guards_the_json_not_the_page(browser_store):
    with TestClient(make_app(browser_store, TOKEN)) as c:
        ok = {"Authorization": f"Bearer {TOKEN}"}
        rec_id = c.get("/v1/memory/records", headers=ok).json()["records"][0]["id"]
        for path in ("/v1/memory/categories", "/v1/memory/records?category=hammer", f"/v1/memory/records/{rec_id}",
                     f"/v1/memory/records/{rec_id}/crop.png", "/v1/memory/rejects", "/v1/memory/stats"):
            for headers in ({}, {"Authorization": "Bearer wrong-token-wrong-token"}, {"Authorization": TOKEN}):
                r = c.get(path, headers=headers)
                err(r, 401, "unauthorized")
                assert r.headers["www-authenticate"].startswith("Bearer")
            assert c.get(path, headers=ok).status_code == 200, path
        # a bad id is not even looked at without the token
        err(c.get("/v1/memory/records/" + "x" * 32), 401, "unauthorized")
        for path in ("/", "/static/app.js", "/static/style.css", "/v1/health"):
            assert c.get(path).status_code == 200, path


# ---------------------------------------------------------------- the page in headless Chromium
@pytest.fixture(scope="module")
def chrome():
    if not (Path(CHROMIUM).exists() and Path(CHROMEDRIVER).exists()):
        pytest.skip(f"needs Debian's chromium and chromium-driver ({CHROMIUM}, {CHROMEDRIVER}): run `make browser-deps`")
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service

    profile = tempfile.mkdtemp(prefix="robo-abc-chrome-")
    opts = webdriver.ChromeOptions()
    opts.binary_location = CHROMIUM
    for a in ("--headless=new", "--no-sandbox", "--disable-gpu", "--disable-dev-shm-usage", "--disable-quic",
              "--no-first-run", "--disable-background-networking", "--disable-component-update", "--disable-sync",
              "--disable-default-apps", "--disable-extensions", "--window-size=1440,1000",
              f"--user-data-dir={profile}"):
        opts.add_argument(a)
    opts.set_capability("goog:loggingPrefs", {"browser": "ALL"})
    driver = webdriver.Chrome(service=Service(CHROMEDRIVER), options=opts)  # a driver path: no selenium-manager
    driver.set_page_load_timeout(60)
    try:
        yield driver
    finally:
        driver.quit()
        shutil.rmtree(profile, ignore_errors=True)


def _wait(driver, cond, timeout=60, what="the page"):
    from selenium.webdriver.support.ui import WebDriverWait

    try:
        return WebDriverWait(driver, timeout, poll_frequency=0.1).until(lambda d: cond(d))
    except Exception:
        logs = ""
        try:
            logs = "\n".join(str(x) for x in driver.get_log("browser"))
        except Exception:  # noqa: BLE001 - the log is a diagnostic only
            pass
        raise AssertionError(f"timed out waiting for {what}; browser log:\n{logs}") from None


def _css(driver, sel):
    from selenium.webdriver.common.by import By

    return driver.find_elements(By.CSS_SELECTOR, sel)


def _imgs_loaded(driver, sel) -> bool:
    return driver.execute_script(
        "const imgs = [...document.querySelectorAll(arguments[0])];"
        "return imgs.length > 0 && imgs.every(i => i.complete && i.naturalWidth > 0);", sel)


def _fresh(driver, url):
    """Load the page in a clean tab state (no token from an earlier test)."""
    driver.get(url + "/static/index.html")
    driver.execute_script("sessionStorage.clear();")
    driver.get(url + "/")


def _rejects_ready(driver) -> bool:
    return driver.find_element("id", "tab-rejects").get_attribute("data-state") == "ready"


def _shot(driver, name) -> Path:
    """The viewport as PNG under SHOTS, and the whole page beside it (``*_full.png``)."""
    SHOTS.mkdir(parents=True, exist_ok=True)
    p = SHOTS / name
    assert driver.save_screenshot(str(p)), p
    full = driver.execute_cdp_cmd("Page.captureScreenshot", {"captureBeyondViewport": True, "format": "png"})
    p.with_name(p.stem + "_full.png").write_bytes(base64.b64decode(full["data"]))
    return p


def _wait_ready(url, timeout=60.0):
    import time

    t_end = time.monotonic() + timeout
    while time.monotonic() < t_end:
        if httpx.get(url + "/v1/health", timeout=5).json().get("ready"):
            return
        time.sleep(0.1)
    raise AssertionError("the query workers did not get ready")


def _drag(driver, start, end, steps=5):
    """A mouse drag at viewport pixels (W3C actions: real mousedown / mousemove / mouseup)."""
    from selenium.webdriver.common.actions.action_builder import ActionBuilder

    ab = ActionBuilder(driver)
    ab.pointer_action.move_to_location(*start).pointer_down()
    for i in range(1, steps + 1):
        ab.pointer_action.move_to_location(round(start[0] + (end[0] - start[0]) * i / steps),
                                           round(start[1] + (end[1] - start[1]) * i / steps))
    ab.pointer_action.pointer_up()
    ab.perform()


def test_browser_categories_rejects_and_playground(chrome, browser_store, tool_scene, tmp_path):
    driver = chrome
    scene_png = tmp_path / "scene.png"
    cv2.imwrite(str(scene_png), cv2.cvtColor(tool_scene.rgb, cv2.COLOR_RGB2BGR))
    box = [int(round(v)) for v in tool_scene.box]
    with live_server(make_app(browser_store)) as url:
        _fresh(driver, url)
        # the header's summary and the category list
        _wait(driver, lambda d: len(_css(d, "#cat-list li[data-name]")) == 2, what="the categories")
        names = [(li.get_attribute("data-name"), li.find_element("css selector", ".count").text)
                 for li in _css(driver, "#cat-list li[data-name]")]
        assert names == [("hammer", "2"), ("mug", "1")]
        _wait(driver, lambda d: "memories" in d.find_element("id", "summary").text, what="the summary")
        summary = driver.find_element("id", "summary").text
        enc = MemoryStore.open(browser_store).info.encoder_id
        assert "3\nmemories" in summary or "3 memories" in summary.replace("\n", " "), summary
        assert enc in summary and "2" in summary
        # a category: its crops load, with a detail panel of the first
        _css(driver, "#cat-list li[data-name='mug']")[0].click()
        _wait(driver, lambda d: len(_css(d, "#grid .card")) == 1 and _imgs_loaded(d, "#grid img.crop"), what="mug")
        _css(driver, "#cat-list li[data-name='hammer']")[0].click()
        _wait(driver, lambda d: len(_css(d, "#grid .card")) == 2 and _imgs_loaded(d, "#grid img.crop"),
              what="the hammer crops")
        assert "2 of 2 memories" in driver.find_element("id", "grid-count").text
        _css(driver, "#grid .card")[1].click()
        _wait(driver, lambda d: _imgs_loaded(d, "#detail img.crop"), what="the detail crop")
        detail = driver.find_element("id", "detail").text
        for s in ("test://", "contact frame F_j", "clear frame F_c", "right", "blur score", "100.00",
                  "homography inliers", "50", "reprojection error", "created at", enc, "test"):
            assert s in detail, s
        shot_cat = _shot(driver, "category_view.png")

        # the rejects tab
        driver.find_element("css selector", ".tabs button[data-tab='rejects']").click()
        _wait(driver, lambda d: _rejects_ready(d) and len(_css(d, "#rej-latest tr")) == 4, what="the rejects")
        assert "3" in driver.find_element("id", "rejects-badge").text
        stage_rows = [r.text for r in _css(driver, "#rej-stage tr")[1:]]
        assert stage_rows[0].startswith("contact") and stage_rows[0].endswith("2"), stage_rows
        reason_text = driver.find_element("id", "rej-reason").text
        assert "no_skin_pixels" in reason_text and "unreadable_video" in reason_text
        assert "moov atom not found" in driver.find_element("id", "rej-latest").text
        _css(driver, "#rej-stage tr.click")[1].click()  # decode only
        _wait(driver, lambda d: _rejects_ready(d) and len(_css(d, "#rej-latest tr")) == 2,
              what="the filtered rejects")
        _shot(driver, "rejects.png")

        # the playground: upload, draw a box with the mouse, run
        driver.find_element("css selector", ".tabs button[data-tab='playground']").click()
        driver.find_element("id", "pg-file").send_keys(str(scene_png))
        _wait(driver, lambda d: d.find_element("id", "pg-canvas").get_attribute("data-scale") not in (None, ""),
              what="the image on the canvas")
        canvas = driver.find_element("id", "pg-canvas")
        s = float(canvas.get_attribute("data-scale"))
        cw, ch = canvas.size["width"], canvas.size["height"]
        assert abs(cw - tool_scene.rgb.shape[1] * s) <= 1.5 and abs(ch - tool_scene.rgb.shape[0] * s) <= 1.5
        driver.execute_script("arguments[0].scrollIntoView({block: 'center'});", canvas)
        rect = driver.execute_script("const r = arguments[0].getBoundingClientRect(); return [r.left, r.top];", canvas)
        at = lambda x, y: (int(round(rect[0] + x * s)), int(round(rect[1] + y * s)))  # noqa: E731 - viewport px
        _drag(driver, at(box[0], box[1]), at(box[2], box[3]))
        drawn = [int(driver.find_element("id", f"pg-{k}").get_attribute("value") or -1) for k in ("x1", "y1", "x2", "y2")]
        tol = 2 / s + 1
        assert all(abs(a - b) <= tol for a, b in zip(drawn, box)), (drawn, box)
        for k, v in zip(("x1", "y1", "x2", "y2"), box):  # the exact box, as a user may type it
            f = driver.find_element("id", f"pg-{k}")
            f.clear()
            f.send_keys(str(v))
        driver.find_element("id", "pg-category").send_keys("hammer")
        driver.find_element("id", "pg-k").send_keys("2")
        _wait_ready(url)
        driver.find_element("id", "pg-run").click()
        _wait(driver, lambda d: _css(d, "#pg-point") and d.find_element("id", "pg-canvas").get_attribute("data-point"),
              timeout=120, what="the answer")
        _wait(driver, lambda d: len(_css(d, "#pg-memories .card")) == 2 and _imgs_loaded(d, "#pg-memories img.crop"),
              what="the retrieved memories")
        # the same query straight to the API: the page shows its point and memories
        want = httpx.post(url + "/v1/affordance", timeout=120, json={
            "image": b64_png(tool_scene.rgb), "box": box, "category": "hammer", "k": 2, "return_map": True}).json()
        shown = [float(v) for v in canvas.get_attribute("data-point").split(",")]
        assert np.allclose(shown, want["point"], atol=0.01), (shown, want["point"])
        assert driver.find_element("id", "pg-point").text == "({:.1f}, {:.1f})".format(*want["point"])
        cards = _css(driver, "#pg-memories .card")
        assert [c.get_attribute("data-id") for c in cards] == [m["id"] for m in want["memories"]]
        assert [c.get_attribute("data-chosen") for c in cards] == ["1" if i == want["chosen"] else "0"
                                                                   for i in range(2)]
        assert "chosen" in cards[want["chosen"]].text and "retrieval" in cards[0].text
        # the point is drawn: the marker's colour at its centre on the canvas
        px = driver.execute_script(
            "const c = document.getElementById('pg-canvas'); const dpr = c.width / c.clientWidth;"
            "const s = Number(c.dataset.scale); const [x, y] = c.dataset.point.split(',').map(Number);"
            "return Array.from(c.getContext('2d').getImageData(Math.round(x*s*dpr), Math.round(y*s*dpr), 1, 1).data);")
        assert px[0] > 200 and px[1] < 90 and px[2] > 150, px  # #ff2bd6
        heat = canvas.get_attribute("data-heatmap")
        if "similarity_map_png" in want:
            assert heat == "shown"
            hm = cv2.imdecode(np.frombuffer(base64.b64decode(want["similarity_map_png"]), np.uint8), cv2.IMREAD_COLOR)
            x1, y1, x2, y2 = want["crop_box"]
            assert hm.shape[:2] == (y2 - y1, x2 - x1)
        else:
            assert heat == "absent"
        driver.execute_script("window.scrollTo(0, 0);")
        shot_pg = _shot(driver, "playground.png")
        # a memory of the answer opens in the browser tab
        cards[want["chosen"]].click()
        _wait(driver, lambda d: want["chosen_id"][:10] in d.find_element("id", "detail").text, what="the memory")
        # everything the page loaded came from this server (or was made in the page: blob:, data:)
        elsewhere = driver.execute_script(
            "return performance.getEntriesByType('resource').map(e => e.name)"
            ".filter(n => !n.startsWith(location.origin + '/') && !/^(blob|data):/.test(n));")
        assert elsewhere == [], elsewhere
        errors = [e for e in driver.get_log("browser") if e["level"] == "SEVERE"]
        assert errors == [], errors
    assert shot_cat.stat().st_size > 10000 and shot_pg.stat().st_size > 10000


def test_browser_with_token(chrome, browser_store):
    driver = chrome
    with live_server(make_app(browser_store, TOKEN)) as url:
        assert httpx.get(url + "/v1/memory/categories").status_code == 401
        assert httpx.get(url + "/v1/memory/rejects").status_code == 401
        assert httpx.get(url + "/").status_code == 200
        _fresh(driver, url)
        _wait(driver, lambda d: "access token" in d.find_element("id", "banner").text, what="the 401 message")
        assert driver.find_element("id", "banner").is_displayed()
        assert "attention" in driver.find_element("id", "token-form").get_attribute("class")
        assert not _css(driver, "#cat-list li[data-name]")
        _shot(driver, "token_needed.png")
        driver.find_element("id", "token").send_keys("a-wrong-token-of-enough-length")
        driver.find_element("id", "token-use").click()
        _wait(driver, lambda d: "refused" in d.find_element("id", "banner").text, what="the refused-token message")
        f = driver.find_element("id", "token")
        f.clear()
        f.send_keys(TOKEN)
        driver.find_element("id", "token-use").click()
        _wait(driver, lambda d: len(_css(d, "#cat-list li[data-name]")) == 2, what="the categories with the token")
        _wait(driver, lambda d: len(_css(d, "#grid .card")) == 2 and _imgs_loaded(d, "#grid img.crop"),
              what="the crops with the token")
        assert not driver.find_element("id", "banner").is_displayed()
        assert driver.execute_script("return sessionStorage.getItem('robo-abc-api-token')") == TOKEN
        # a reload keeps the token for this tab
        driver.refresh()
        _wait(driver, lambda d: len(_css(d, "#grid .card")) == 2 and _imgs_loaded(d, "#grid img.crop"),
              what="the crops after a reload")
        driver.execute_script("sessionStorage.clear();")
