"""Robot-view scenes: files, masks, metric depth, AGD20K export, determinism, separate seed stream."""

import json

import cv2
import numpy as np
import pytest

from abc_memory.synth import objects as O
from abc_memory.synth.clips import clip_seed, mask_box, plan_clip
from abc_memory.synth.scenes import SceneConfig, generate_scenes, load_scene, scene_seed

CATS = ("mug", "drawer", "knife")


@pytest.fixture(scope="module")
def scenes(tmp_path_factory):
    a = tmp_path_factory.mktemp("scenes_a")
    b = tmp_path_factory.mktemp("scenes_b")
    return a, b, generate_scenes(a, CATS, 1, seed=5), generate_scenes(b, CATS, 1, seed=5)


def test_files_and_determinism(scenes):
    a, b, pa, pb = scenes
    names = ("rgb.png", "depth.npy", "camera.json", "object.json", "object_mask.png", "affordance_mask.png",
             "box.json", "scene.json")
    for da, db in zip(pa, pb):
        for n in names:
            assert (da / n).read_bytes() == (db / n).read_bytes(), n
    idx = json.loads((a / "index.json").read_text())
    assert [e["scene_id"] for e in idx["scenes"]] == ["mug_s000", "drawer_s000", "knife_s000"]
    assert (a / "agd20k" / "boxes.json").read_bytes() == (b / "agd20k" / "boxes.json").read_bytes()


def test_scene_contents(scenes):
    _, _, pa, _ = scenes
    for d in pa:
        s = load_scene(d)
        assert s.rgb.shape == (480, 640, 3) and s.rgb.dtype == np.uint8
        assert s.depth.shape == (480, 640) and s.depth.dtype == np.float32
        assert not (s.affordance_mask & ~s.object_mask).any()
        assert s.affordance_mask.sum() > 20
        assert s.box == mask_box(s.object_mask)
        x, y, z = s.object["position"]
        assert 0.4 <= x <= 0.7 and -0.2 <= y <= 0.2 and abs(z) < 0.02
        assert s.object["fixed"] == (s.object["category"] in O.STATIONARY_CATEGORIES)
        spec = s.spec
        assert spec.category == s.object["category"] and spec.affordance_part == s.object["affordance_part"]
        cam = s.camera
        assert cam["width"] == 640 and len(cam["view_matrix"]) == 16 and len(cam["projection_matrix"]) == 16
        # metric depth: table pixels back-project onto the plane z = 0
        T = np.array(cam["cam_to_world"])
        table = ~s.object_mask
        vs, us = np.nonzero(table[::23, ::29])
        vs, us = vs * 23 + 0.5, us * 29 + 0.5
        zc = s.depth[vs.astype(int), us.astype(int)]
        pts = np.stack([(us - cam["cx"]) / cam["fx"] * zc, (vs - cam["cy"]) / cam["fy"] * zc, zc], axis=1)
        world = pts @ T[:3, :3].T + T[:3, 3]
        assert np.median(np.abs(world[:, 2])) < 0.005
        # the object's own pixels stand above the table
        vo, uo = np.nonzero(s.object_mask)
        zo = s.depth[vo, uo]
        po = np.stack([(uo + 0.5 - cam["cx"]) / cam["fx"] * zo, (vo + 0.5 - cam["cy"]) / cam["fy"] * zo, zo], 1)
        assert (po @ T[:3, :3].T + T[:3, 3])[:, 2].max() > 0.005


def test_agd20k_export(scenes):
    a, _, pa, _ = scenes
    boxes = json.loads((a / "agd20k" / "boxes.json").read_text())
    for d in pa:
        s = load_scene(d)
        cat = s.object["category"]
        img = cv2.imread(str(a / "agd20k" / "egocentric" / "hold" / cat / f"{s.scene_id}.jpg"))
        heat = cv2.imread(str(a / "agd20k" / "GT" / "hold" / cat / f"{s.scene_id}.png"), cv2.IMREAD_GRAYSCALE)
        assert img.shape == (480, 640, 3) and heat.shape == (480, 640)
        assert heat.max() == 255 and heat[~s.affordance_mask].mean() < heat[s.affordance_mask].mean()
        assert boxes[f"hold/{cat}/{s.scene_id}.jpg"] == s.box


def test_scene_instances_never_repeat_clip_instances():
    for cat in ("mug", "knife", "drawer"):
        sc = {O.sample_object(cat, np.random.default_rng(scene_seed(0, cat, i))).instance_seed for i in range(20)}
        cl = {plan_clip(cat, clip_seed(0, cat, i)).spec.instance_seed for i in range(3)}
        assert not sc & cl


def test_load_scene_errors(tmp_path):
    from abc_memory.errors import InputError

    with pytest.raises(InputError, match="rgb.png"):
        load_scene(tmp_path)


def test_config_is_frozen():
    import dataclasses

    with pytest.raises(dataclasses.FrozenInstanceError):
        SceneConfig().width = 3  # type: ignore[misc]
