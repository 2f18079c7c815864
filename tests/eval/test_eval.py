"""The evaluation on a tiny hand-made AGD20K-layout dataset the project did not generate."""

import json
import math

import cv2
import numpy as np
import pytest

from abc_memory.errors import InputError, UserError
from runtime.eval.agd20k import DatasetConfig, box_from_heat, open_dataset
from runtime.eval.evaluate import CENTRE, RANDOM, EvalConfig, evaluate, random_point_in_box
from runtime.eval.report import write_report
from runtime.query import AffordanceQuery
from tests.support.eval_data import fakes, make_foreign_dataset


def make_query(fs):
    return AffordanceQuery(fs.store, encoder=fs.encoder, backend=fs.backend)


def test_reader_on_foreign_layout(foreign_data):
    root, info = foreign_data
    ds = open_dataset(root)
    assert [s.key for s in ds.samples] == sorted(info)
    assert ds.categories() == ["mug", "teapot"]
    nested = next(s for s in ds.samples if s.key == "hold/mug/sub/mug_000002.jpg")
    assert nested.category == "mug" and nested.action == "hold"
    assert nested.gt_path.name == "mug_000002.png"
    assert all(s.box_source == "heatmap" for s in ds.samples)
    assert len(ds.warnings) == 1 and "mug_nogt.jpg" in ds.warnings[0] and "no ground truth" in ds.warnings[0]
    rgb, heat, box = nested.load()
    assert rgb.shape == (90, 130, 3) and heat.shape == (90, 130) and heat.max() == 255
    # support: cols hx1-3 .. x2-1, rows y1 .. y2-1, dilated by 25% of its size per side
    (x1, y1, x2, y2), (hx1, _, _, _) = info[nested.key]
    sx1, sx2 = hx1 - 3, x2
    bw, bh = sx2 - sx1, y2 - y1
    assert box == pytest.approx((sx1 - 0.25 * bw, max(0, y1 - 0.25 * bh), sx2 + 0.25 * bw, y2 + 0.25 * bh))


def test_box_from_heat_edge_cases():
    assert box_from_heat(np.zeros((5, 5))) is None
    h = np.zeros((10, 10))
    h[0:2, 8:10] = 50
    assert box_from_heat(h, DatasetConfig(box_dilation=0.5)) == (7.0, 0.0, 10.0, 3.0)


def test_boxes_file(foreign_data, tmp_path):
    root, info = foreign_data
    (root / "boxes.json").write_text(json.dumps({"egocentric/" + k: list(v[0]) for k, v in info.items()}))
    ds = open_dataset(root)
    assert all(s.box_source == "file" for s in ds.samples)
    assert {s.key: s.box for s in ds.samples} == {k: tuple(map(float, v[0])) for k, v in info.items()}
    with pytest.raises(InputError, match="no such box file"):
        open_dataset(root, boxes=tmp_path / "missing.json")
    bad = tmp_path / "bad.json"
    bad.write_text('{"hold/mug/mug_000001.jpg": [1, 2, 3]}')
    with pytest.raises(InputError, match="bad.json.*x1, y1, x2, y2"):
        open_dataset(root, boxes=bad)
    bad.write_text("[not json")
    with pytest.raises(InputError, match="bad.json"):
        open_dataset(root, boxes=bad)


def test_not_a_dataset(tmp_path):
    with pytest.raises(InputError, match="no such data folder"):
        open_dataset(tmp_path / "nope")
    (tmp_path / "egocentric").mkdir()
    with pytest.raises(InputError, match="no GT/"):
        open_dataset(tmp_path)
    (tmp_path / "GT").mkdir()
    with pytest.raises(InputError, match="no image"):
        open_dataset(tmp_path)


def test_random_floor_is_seeded_and_in_box():
    box = (10, 20, 50, 30)
    a = random_point_in_box(box, "hold/mug/a.jpg", 0)
    assert a == random_point_in_box(box, "hold/mug/a.jpg", 0)
    assert a != random_point_in_box(box, "hold/mug/a.jpg", 1)
    assert a != random_point_in_box(box, "hold/mug/b.jpg", 0)
    assert 10 <= a[0] <= 50 and 20 <= a[1] <= 30


def test_evaluate_with_boxes(tmp_path):
    root = tmp_path / "agd"
    info = make_foreign_dataset(root, with_boxes=True)
    fs = fakes.build_fake_store(tmp_path)
    ds = open_dataset(root)
    res = evaluate(ds, make_query(fs), EvalConfig(top_k=(1, 3), main_k=3), progress=False)
    assert res["n_images"] == 3 and res["n_skipped"] == 1
    by_key = {r["key"]: r for r in res["images"]}
    assert by_key["hold/mug/mug_000001.jpg"]["seen"] is True
    assert by_key["hold/teapot/teapot_1.jpg"]["seen"] is False
    s = res["summary"]
    # the fake backend maps handle points proportionally: on the handle, every time
    assert s["overall"]["robo-abc k=3"]["sr"] == 1.0 and s["overall"]["robo-abc k=3"]["dtm"] == 0.0
    assert s["seen"]["robo-abc k=3"]["n"] == 2 and s["unseen"]["robo-abc k=3"]["n"] == 1
    # the box centre is on the body, where there is no heat: SR 0, NSS 0, DTM by hand
    assert s["overall"][CENTRE]["sr"] == 0.0 and s["overall"][CENTRE]["nss"] == 0.0
    r = by_key["hold/mug/mug_000001.jpg"]
    (x1, y1, x2, y2), (hx1, _, _, _) = info[r["key"]]
    cx, cy = (x1 + x2) / 2, (y1 + y2) / 2  # (50, 40): nearest contour pixel of the mask is (hx1, 40)
    assert r["points"][CENTRE] == [cx, cy]
    assert r["scores"][CENTRE]["dtm"] == pytest.approx((hx1 - cx) / math.hypot(130, 90))
    assert RANDOM in r["scores"]
    assert set(res["per_category"]) == {"mug", "teapot"}
    assert res["per_category"]["teapot"]["seen"] is False
    curve = res["curves"]["overall"]["robo-abc k=3"]
    assert curve[0] == 1.0 and len(curve) == len(res["curves"]["thresholds"])
    assert res["curves"]["overall"]["robo-abc k=3"][-1] <= curve[0]
    assert res["encoder_id"] == "fake-encoder-v1" and res["backend_id"] == "fake-backend-v1"
    assert res["diagnostics"]["overall"]["sr_any_retrieved"] == 1.0
    # the same run twice gives the same figures
    res2 = evaluate(open_dataset(root), make_query(fs), EvalConfig(top_k=(1, 3), main_k=3), progress=False)
    assert res2["summary"] == res["summary"]


def test_report_files(tmp_path):
    root = tmp_path / "agd"
    make_foreign_dataset(root)  # no boxes file: boxes from the heat maps
    fs = fakes.build_fake_store(tmp_path)
    ds = open_dataset(root)
    res = evaluate(ds, make_query(fs), EvalConfig(), progress=False)
    paths = write_report(res, ds, tmp_path / "report")
    md = paths["report"].read_text()
    assert "Table 1" in md and "Table 4" in md and "| **robo-abc k=5** |" in md
    assert "box centre" in md and "random in box" in md and "mug_nogt.jpg" in md
    assert "fake-backend-v1" in md
    m = json.loads(paths["metrics"].read_text())
    assert m["summary"]["overall"]["robo-abc k=5"]["n"] == 3
    assert [row for row in md.splitlines() if row.startswith("| 5 |")]
    for name in ("per_category", "sr_threshold", "predictions"):
        img = cv2.imread(str(paths[name]))
        assert img is not None and img.shape[0] > 100


def test_heat_map_of_another_size_is_rescaled(tmp_path):
    root = tmp_path / "agd"
    info = make_foreign_dataset(root, with_boxes=True)
    key = "hold/mug/mug_000001.jpg"
    gt = (root / "GT" / key).with_suffix(".png")
    heat = cv2.imread(str(gt), cv2.IMREAD_GRAYSCALE)
    cv2.imwrite(str(gt), cv2.resize(heat, (260, 180), interpolation=cv2.INTER_NEAREST))
    fs = fakes.build_fake_store(tmp_path)
    res = evaluate(open_dataset(root), make_query(fs), EvalConfig(top_k=(1,), main_k=1), progress=False)
    assert any("rescaled" in w for w in res["warnings"])
    r = next(r for r in res["images"] if r["key"] == key)
    assert r["scores"]["robo-abc k=1"]["sr"] == 1.0
    assert r["points"][CENTRE] == [2 * (info[key][0][0] + info[key][0][2]) / 2, 2 * (info[key][0][1] + info[key][0][3]) / 2]


def test_unreadable_image_is_skipped(tmp_path):
    root = tmp_path / "agd"
    make_foreign_dataset(root)
    (root / "egocentric" / "hold" / "mug" / "mug_000001.jpg").write_bytes(b"not a jpeg")
    fs = fakes.build_fake_store(tmp_path)
    res = evaluate(open_dataset(root), make_query(fs), EvalConfig(top_k=(1,), main_k=1), progress=False)
    assert res["n_images"] == 2
    assert any("mug_000001.jpg" in w and "not a readable image" in w for w in res["warnings"])


def test_cli(tmp_path, monkeypatch, capsys):
    from robo_abc.cli import main

    root = tmp_path / "agd"
    make_foreign_dataset(root, with_boxes=True)
    fs = fakes.build_fake_store(tmp_path)
    import runtime.query_cli

    monkeypatch.setattr(runtime.query_cli, "open_query", lambda args, config=None: make_query(fs))
    rc = main(["eval", "affordance", "--data", str(root), "--store", str(fs.root), "--out",
               str(tmp_path / "rep"), "--top-k", "1,2", "--quiet"])
    out = capsys.readouterr().out
    assert rc == 0, out
    assert "seen" in out and "unseen" in out and "SR 1.000" in out
    assert (tmp_path / "rep" / "report.md").is_file()
    m = json.loads((tmp_path / "rep" / "metrics.json").read_text())
    assert m["config"]["top_k"] == [1, 2] and m["main_method"] == "robo-abc k=2"
    with pytest.raises(SystemExit):
        main(["eval", "affordance", "--data", str(root), "--store", "x", "--out", "y", "--top-k", "0"])
    assert main(["eval", "affordance", "--data", str(tmp_path / "none"), "--store", "x", "--out", "y"]) == 2
    assert "no such data folder" in capsys.readouterr().err


def test_cli_boxes_from_the_ground_truth_only_when_asked_and_then_named_first(tmp_path, monkeypatch, capsys):
    from robo_abc.cli import main

    root = tmp_path / "agd"
    make_foreign_dataset(root, with_boxes=False)
    fs = fakes.build_fake_store(tmp_path)
    import runtime.query_cli

    monkeypatch.setattr(runtime.query_cli, "open_query", lambda args, config=None: make_query(fs))
    args = ["eval", "affordance", "--data", str(root), "--store", str(fs.root), "--out", str(tmp_path / "rep"),
            "--quiet"]
    assert main(args) == 2
    err = capsys.readouterr().err
    assert "have no query box" in err and "--box-from-gt" in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "rep").exists()
    assert main([*args, "--box-from-gt"]) == 0
    first = (tmp_path / "rep" / "report.md").read_text().splitlines()[0]
    assert first.startswith("# ") and "ORACLE boxes" in first and "ground-truth heat maps" in first


def test_user_error_type():
    assert issubclass(InputError, UserError)


def test_report_with_no_seen_images(tmp_path):
    root = tmp_path / "agd"
    make_foreign_dataset(root, with_boxes=True)
    fs = fakes.build_fake_store(tmp_path)
    ds = open_dataset(root)
    ds.samples = [s for s in ds.samples if s.category == "teapot"]
    res = evaluate(ds, make_query(fs), EvalConfig(top_k=(1,), main_k=1), progress=False)
    assert res["summary"]["seen"]["robo-abc k=1"]["n"] == 0 and res["summary"]["seen"]["robo-abc k=1"]["sr"] is None
    paths = write_report(res, ds, tmp_path / "rep")
    md = paths["report"].read_text()
    assert "| seen SR ↑" not in md and "| unseen SR ↑ |" in md  # Table 1: only unseen and overall columns
    assert "| 1 |" in md and "–" in md


def test_action_filter(foreign_data):
    import shutil

    root, _ = foreign_data
    for sub in ("egocentric", "GT"):
        shutil.copytree(root / sub / "hold" / "mug", root / sub / "cut" / "knife")
    assert {s.action for s in open_dataset(root).samples} == {"hold", "cut"}
    ds = open_dataset(root, actions=["hold"])
    assert {s.action for s in ds.samples} == {"hold"} and len(ds.samples) == 3
    with pytest.raises(InputError, match="action"):
        open_dataset(root, actions=["push"])


def test_upper_case_suffixes(tmp_path):
    root = tmp_path / "agd"
    make_foreign_dataset(root)
    img = root / "egocentric" / "hold" / "mug" / "mug_000001.jpg"
    img.rename(img.with_suffix(".JPG"))
    gt = root / "GT" / "hold" / "mug" / "mug_000001.png"
    gt.rename(gt.with_suffix(".PNG"))
    ds = open_dataset(root)
    s = next(s for s in ds.samples if s.key == "hold/mug/mug_000001.JPG")
    assert s.gt_path.name == "mug_000001.PNG"
