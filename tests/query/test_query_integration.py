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


@pytest.fixture(scope="module")
def held_out(tmp_path_factory):
    """Memory from 4 mug clips (seed 0); 12 robot-view mug scenes of other instances, lights and poses (seed 1)."""
    from abc_memory.build import build
    from abc_memory.synth.clips import generate_clips
    from abc_memory.synth.scenes import generate_scenes

    root = tmp_path_factory.mktemp("held-out")
    generate_clips(root / "clips", ["mug"], 4, 0)
    build([root / "clips"], root / "store", labels="auto", detector="jsonl", encoder="default", progress=False)
    generate_scenes(root / "scenes", ["mug"], 12, 1)
    return root


def test_query_lands_on_the_handle_of_held_out_mugs(held_out):
    """The answer lies in the affordance mask (heat > 122, the handle) of scenes the memory never saw, far
    more often than the box centre does. Measured once on these fixed seeds, with the generator's own skin
    and scene model: 6 of 12 (box centre: 2 of 12)."""
    from pathlib import Path

    from abc_memory.store import MemoryStore
    from runtime.query import AffordanceQuery

    data = held_out / "scenes" / "agd20k"
    boxes = json.loads((data / "boxes.json").read_text())
    q = AffordanceQuery(MemoryStore.open(held_out / "store"))
    hits = centre = 0
    for key, box in sorted(boxes.items()):
        img = cv2.cvtColor(cv2.imread(str(data / "egocentric" / key)), cv2.COLOR_BGR2RGB)
        gt = cv2.imread(str(data / "GT" / Path(key).with_suffix(".png")), cv2.IMREAD_GRAYSCALE) > 122
        x, y = (int(round(v)) for v in q.query(img, box=box, category="mug", k=3).point)
        hits += bool(gt[min(y, gt.shape[0] - 1), min(x, gt.shape[1] - 1)])
        centre += bool(gt[int((box[1] + box[3]) / 2), int((box[0] + box[2]) / 2)])
    assert len(boxes) == 12
    assert hits >= 4 and hits >= centre + 2, (hits, centre)
