"""The query and the evaluation with the real weight-free encoder and correspondence backend.

Memory from one synthetic clip, scenes written by the project's generator, and
``robo-abc query`` / ``robo-abc eval affordance`` run the way a user runs them.
"""

import json

import cv2
import pytest


@pytest.fixture(scope="module")
def world(tmp_path_factory):
    from abc_memory.build import build
    from abc_memory.synth.clips import generate_clips
    from abc_memory.synth.scenes import generate_scenes

    root = tmp_path_factory.mktemp("world")
    generate_clips(root / "clips", ["mug"], 1, 0)
    build([root / "clips"], root / "store", labels="auto", detector="jsonl", encoder="default", progress=False)
    generate_scenes(root / "scenes", ["mug", "hammer"], 1, 1)
    return root


def test_query_real_backends(world):
    from abc_memory.store import MemoryStore
    from runtime.query import AffordanceQuery

    store = MemoryStore.open(world / "store")
    assert store.count() > 0
    boxes = json.loads((world / "scenes" / "agd20k" / "boxes.json").read_text())
    key = next(k for k in boxes if "/mug/" in k)
    img = cv2.cvtColor(cv2.imread(str(world / "scenes" / "agd20k" / "egocentric" / key)), cv2.COLOR_BGR2RGB)
    q = AffordanceQuery(store)
    a = q.query(img, box=boxes[key], category="mug", k=2, return_maps=True)
    assert a.seen and a.encoder_id == store.info.encoder_id and a.backend_id.startswith("default")
    x1, y1, x2, y2 = boxes[key]
    mx, my = (x2 - x1) * 0.1, (y2 - y1) * 0.1
    assert x1 - mx - 1 <= a.point[0] <= x2 + mx + 1 and y1 - my - 1 <= a.point[1] <= y2 + my + 1
    assert a.similarity_map().shape == img.shape[:2]
    b = q.query(img, box=boxes[key], category="mug", k=2)
    assert a.point == b.point  # deterministic


def test_cli_query_and_eval(world, tmp_path, capsys):
    from robo_abc.cli import main

    data = world / "scenes" / "agd20k"
    boxes = json.loads((data / "boxes.json").read_text())
    key = next(k for k in boxes if "/hammer/" in k)
    out = tmp_path / "q.png"
    rc = main(["query", str(data / "egocentric" / key), "--store", str(world / "store"),
               "--box", ",".join(str(v) for v in boxes[key]), "--category", "hammer", "--k", "2", "--out", str(out)])
    text = capsys.readouterr().out
    assert rc == 0 and "unseen" in text and out.is_file()
    rep = tmp_path / "rep"
    rc = main(["eval", "affordance", "--data", str(data), "--store", str(world / "store"), "--out", str(rep),
               "--top-k", "1,2", "--quiet"])
    assert rc == 0, capsys.readouterr()
    m = json.loads((rep / "metrics.json").read_text())
    assert m["summary"]["seen"]["robo-abc k=2"]["n"] >= 1 and m["summary"]["unseen"]["robo-abc k=2"]["n"] >= 1
    assert (rep / "predictions.png").is_file()
