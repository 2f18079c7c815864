"""The closed loop on a synthetic scene (query or ground-truth point) and ``robo-abc grasp``."""

from __future__ import annotations

import dataclasses
import json

import cv2
import numpy as np
import pytest

from abc_memory.store import MemoryStore
from abc_memory.store.schema import make_record
from robo_abc.cli import main
from runtime.correspondence.synthetic import points_near
from runtime.grasp.candidates import Grasp, to_graspnet
from runtime.grasp.pipeline import PipelineConfig, ScenePipeline, ground_truth_point, run_scene_grasp
from runtime.sim.scene import SimConfig

FAST = SimConfig(settle_time=0.1, move_time=0.6, approach_time=0.6, close_time=0.4, lift_time=0.8, hold_time=0.5,
                 video_size=(96, 72), video_fps=10)


@pytest.fixture(scope="module")
def scene_dir(tmp_path_factory):
    from abc_memory.synth.scenes import generate_scenes

    out = tmp_path_factory.mktemp("scenes")
    return generate_scenes(out, ["knife"], 1, seed=3)[0]


@pytest.fixture(scope="module")
def store(tmp_path_factory):
    """A store holding one knife memory: the crop of another knife (another scene seed: its own instance,
    light and pose) with contact points on its handle, as a built memory has them."""
    from abc_memory.encoders import get_encoder
    from abc_memory.synth.scenes import generate_scenes, load_scene

    sc = load_scene(generate_scenes(tmp_path_factory.mktemp("memory-scene"), ["knife"], 1, seed=11)[0])
    enc = get_encoder("default")
    root = tmp_path_factory.mktemp("store") / "s"
    st = MemoryStore.create(root, encoder_id=enc.id, embedding_dim=enc.dim)
    x1, y1, x2, y2 = (int(round(v)) for v in sc.box)
    crop = np.ascontiguousarray(sc.rgb[y1:y2, x1:x2])
    # like a built memory: 5 points within 4 px of one contact point on the handle
    gx, gy = ground_truth_point(sc.affordance_mask)
    pts = points_near(np.array([gx - x1, gy - y1]), 5, 4.0, seed=0, shape=crop.shape)
    rec = make_record(
        category="knife", crop=cv2.imencode(".png", cv2.cvtColor(crop, cv2.COLOR_RGB2BGR))[1].tobytes(),
        crop_format="png", crop_size=(crop.shape[1], crop.shape[0]), crop_box=[x1, y1, x2, y2], contact_points=pts,
        source_uri="test://knife", source_hash="0" * 16, frame_contact=0, frame_clear=0, hand_side="right",
        contact_state="portable_object", blur_score=100.0, homography_inliers=40, reprojection_error=0.5,
        detector="test", embedding=enc.encode([crop])[0], encoder_id=enc.id, config_hash="test",
    )
    st.append([rec])
    return MemoryStore.open(root, readonly=True)


def test_ground_truth_point_is_on_the_mask():
    m = np.zeros((20, 20), bool)
    m[2:18, 2:5] = True
    m[2:5, 2:18] = True  # an L: its centroid lies off the mask
    x, y = ground_truth_point(m)
    assert m[int(y), int(x)]


def test_closed_loop_with_ground_truth_point(scene_dir, tmp_path):
    cfg = PipelineConfig(point_source="ground_truth", sim=FAST)
    out = run_scene_grasp(None, scene_dir, video_path=tmp_path / "v.mp4", config=cfg, frame_path=tmp_path / "f.png")
    d = json.loads(json.dumps(out.to_json()))
    assert d["category"] == "knife" and d["point"] == d["gt_point"]
    assert out.lift_success and out.affordance_hit, d
    assert d["grasp"]["grasp"]["width"] <= 0.08
    assert (tmp_path / "v.mp4").stat().st_size > 1000 and cv2.imread(str(tmp_path / "f.png")) is not None
    assert {"grasp_query_total", "pointcloud", "candidates", "select", "sim"} <= set(d["timings_s"])


def test_closed_loop_with_the_query_and_given_candidates(scene_dir, store):
    pipe = ScenePipeline(store, PipelineConfig(sim=FAST))
    out = pipe.run(scene_dir)
    d = out.to_json()
    assert d["point_source"] == "query" and d["seen"] is True
    assert d["answer"]["chosen_category"] == "knife"
    assert "query_total" in d["timings_s"]
    assert out.lift_success and out.affordance_hit, d
    # the same loop with a user's GraspGroup array: the planner picks from it
    g = out.plan.grasp
    far = dataclasses.replace(g, translation=g.translation + np.array([0.0, 0.0, 0.2]))
    arr = to_graspnet([far, Grasp(g.rotation, g.translation, g.width, 0.9)], depth=0.015)
    out2 = pipe.run(scene_dir, candidates=arr)
    assert out2.plan.candidate_source == "graspnet" and out2.plan.counts["candidates"] == 2
    np.testing.assert_allclose(out2.plan.grasp.translation, g.translation, atol=1e-9)
    # the same grasp up to float rounding (the array round trip re-orthonormalises the rotation)
    assert out2.sim.lift_success and out2.sim.object_rise == pytest.approx(out.sim.object_rise, abs=1e-3)


def test_grasp_cli(scene_dir, store, tmp_path, capsys):
    rc = main(["grasp", "--scene", str(scene_dir), "--point", "ground-truth", "--json"])
    d = json.loads(capsys.readouterr().out)
    assert rc == 0 and d["point_source"] == "ground_truth" and "lift_success" in d
    rc = main(["grasp", "--store", str(store.root), "--scene", str(scene_dir), "--frame", str(tmp_path / "f.png")])
    text = capsys.readouterr().out
    assert rc == 0 and "lift success" in text and "affordance hit" in text
    # bad input: one line each, exit code 2
    assert main(["grasp", "--scene", str(tmp_path / "missing")]) == 2
    assert "no such scene" in capsys.readouterr().err
    assert main(["grasp", "--scene", str(scene_dir)]) == 2
    assert "--store is required" in capsys.readouterr().err
    assert main(["grasp", "--scene", str(scene_dir), "--point", "ground-truth", "--video", "x.avi"]) == 2
    np.save(tmp_path / "bad.npy", np.zeros((3, 5)))
    assert main(["grasp", "--scene", str(scene_dir), "--point", "ground-truth", "--candidates",
                 str(tmp_path / "bad.npy")]) == 2
    assert "N x 17" in capsys.readouterr().err
