"""``robo-abc query`` end to end with the fakes (the real backends are exercised in the integration test)."""

import json

import cv2
import numpy as np
import pytest

import runtime.query_cli
from robo_abc.cli import main
from runtime.query import AffordanceQuery
from tests.support.query_fakes import build_fake_store, object_image, scene_with


@pytest.fixture
def setup(tmp_path, monkeypatch):
    fs = build_fake_store(tmp_path)
    monkeypatch.setattr(
        runtime.query_cli, "open_query",
        lambda args, config=None: AffordanceQuery(fs.store, encoder=fs.encoder, backend=fs.backend, config=config),
    )
    img, box = scene_with(object_image(size=(60, 40)), at=(30, 20))
    path = tmp_path / "scene.png"
    cv2.imwrite(str(path), cv2.cvtColor(img, cv2.COLOR_RGB2BGR))
    return fs, path, box


def test_query_picture_and_summary(setup, tmp_path, capsys):
    fs, path, box = setup
    out = tmp_path / "pics" / "answer.png"
    rc = main(["query", str(path), "--store", str(fs.root), "--box", ",".join(map(str, box)),
               "--category", "mug", "--k", "3", "--out", str(out)])
    text = capsys.readouterr().out
    assert rc == 0
    assert "contact point" in text and "seen" in text and "fake-backend-v1" in text
    pic = cv2.imread(str(out))
    assert pic is not None and pic.shape[1] > 400
    assert text.count(" ret ") == 3


def test_query_json_and_mask(setup, tmp_path, capsys):
    fs, path, box = setup
    mask = np.zeros((120, 160), np.uint8)
    mask[box[1]:box[3], box[0]:box[2]] = 255
    mpath = tmp_path / "mask.png"
    cv2.imwrite(str(mpath), mask)
    assert main(["query", str(path), "--store", str(fs.root), "--mask", str(mpath), "--json"]) == 0
    d = json.loads(capsys.readouterr().out)
    assert d["box"] == [float(v) for v in box] and d["seen"] is False and len(d["memories"]) == 5
    assert d["memory_version"] == fs.store.version and isinstance(d["memory_version"], int)


def test_query_bad_input(setup, tmp_path, capsys):
    fs, path, _ = setup
    assert main(["query", str(path), "--store", str(fs.root), "--box", "500,500,600,600"]) == 2
    assert "outside" in capsys.readouterr().err
    assert main(["query", str(tmp_path / "nope.png"), "--store", str(fs.root)]) == 2
    assert "nope.png" in capsys.readouterr().err
    (tmp_path / "bad.png").write_bytes(b"xx")
    assert main(["query", str(path), "--store", str(fs.root), "--mask", str(tmp_path / "bad.png")]) == 2
    assert "not a readable mask" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["query", str(path), "--store", str(fs.root), "--box", "1,2,3"])
