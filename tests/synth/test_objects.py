"""Procedural objects: categories, metric sizes a Franka gripper fits, JSON round trip, pybullet parts."""

import numpy as np
import pytest

from abc_memory.synth import objects as O


def test_category_lists_cover_the_paper():
    assert set(O.SEEN_CATEGORIES) == {"bottle", "bowl", "cup", "drawer", "door_handle", "fork", "knife", "scissors",
                                      "wine_glass"}
    assert set(O.UNSEEN_CATEGORIES) == {"axe", "badminton_racket", "baseball_bat", "frisbee", "hammer", "pen",
                                        "toothbrush"}
    assert {"mug", "pan", "spatula"} <= set(O.ALL_CATEGORIES)
    assert len(O.ALL_CATEGORIES) >= 16 and len(set(O.ALL_CATEGORIES)) == len(O.ALL_CATEGORIES)
    assert "drawer" not in O.GRASPABLE_CATEGORIES and "door_handle" not in O.GRASPABLE_CATEGORIES


@pytest.mark.parametrize("category", O.ALL_CATEGORIES)
def test_instances_vary_fit_the_gripper_and_round_trip(category):
    rng = np.random.default_rng(123)
    specs = [O.sample_object(category, rng) for _ in range(6)]
    sizes = {tuple(np.round(s.aabb()[1] - s.aabb()[0], 4)) for s in specs}
    assert len(sizes) == 6, "per-instance size variation"
    for s in specs:
        assert s.affordance_parts, "has its affordance part"
        assert s.grasp["width"] <= O.FRANKA_MAX_OPENING_M
        lo, hi = s.aabb()
        assert lo[2] >= -0.003, "rests on z = 0"
        if category in O.GRASPABLE_CATEGORIES:
            assert 0.05 <= s.total_mass() <= 0.6
            assert s.contact_type == "portable" and not s.fixed
        else:
            assert s.contact_type == "stationary" and s.fixed and s.joint is not None
        d = s.to_json()
        assert O.ObjectSpec.from_json(d).to_json() == d
    # same generator state -> same instance
    assert O.sample_object(category, 5).to_json() == O.sample_object(category, 5).to_json()


def test_affordance_part_centre_is_inside_its_part_bounds():
    for cat in O.ALL_CATEGORIES:
        s = O.sample_object(cat, 1)
        parts = [s.parts[i] for i in s.affordance_parts]
        pts = np.array([p.position for p in parts])
        c = np.array(s.grasp["center"])
        assert np.linalg.norm(pts - c, axis=1).min() < 0.12, cat


def test_from_json_names_the_problem():
    d = O.sample_object("mug", 0).to_json()
    d["affordance_part"] = "spout"
    with pytest.raises(ValueError, match="spout"):
        O.ObjectSpec.from_json(d)
    d = O.sample_object("mug", 0).to_json()
    d["parts"][0]["shape"] = "cone"
    with pytest.raises(ValueError, match="cone"):
        O.ObjectSpec.from_json(d)
    with pytest.raises(ValueError, match="unknown object category"):
        O.sample_object("teapot", 0)


def test_colours_come_from_materials_and_avoid_skin_unless_asked():
    """Colours are the materials' (abc_memory.synth.materials), judged by the generator's own skin model:
    not skin-like by default; the slots a scene asks for are painted near its skin tone, shape unchanged."""
    from abc_memory.synth import materials as MT
    from abc_memory.synth import skin_optics as SO

    rng = np.random.default_rng(0)
    for cat in O.ALL_CATEGORIES:
        for _ in range(3):
            s = O.sample_object(cat, rng)
            assert s.extra["paint"] and not any(v["skin_like"] for v in s.extra["paint"].values())
            for p in s.parts:
                assert not MT.is_skin_like(p.color[:3]), (cat, p.name, p.color)
    tone = SO.skin_tone(0.05, 0.03, 0.75).linear_rgb
    a = O.sample_object("spatula", 4)
    b = O.sample_object("spatula", 4, skin_slots=("held*",), skin_tone=tone)
    assert [p.size for p in a.parts] == [p.size for p in b.parts]
    handle = [p for p in b.parts if p.name == "handle"]
    assert handle and all(MT.tone_distance(p.color[:3], tone) < MT.MaterialConfig().skin_like_delta_e
                          for p in handle)
    assert b.extra["paint"]["held"]["skin_like"] and not b.extra["paint"]["neck"]["skin_like"]


def test_spawn_object_links_and_physics():
    import pybullet as p

    cid = p.connect(p.DIRECT)
    try:
        p.setGravity(0, 0, -9.81, physicsClientId=cid)
        col = p.createCollisionShape(p.GEOM_BOX, halfExtents=[1, 1, 0.02], physicsClientId=cid)
        p.createMultiBody(0, col, -1, [0, 0, -0.02], physicsClientId=cid)
        spec = O.sample_object("mug", 3)
        so = O.spawn_object(spec, cid, [0.5, 0.0, 0.002])
        assert so.link_names[so.affordance_links[0]] == "handle"
        assert len(so.link_names) == p.getNumJoints(so.body_id, physicsClientId=cid)
        for _ in range(240):
            p.stepSimulation(physicsClientId=cid)
        pos, orn = p.getBasePositionAndOrientation(so.body_id, physicsClientId=cid)
        assert abs(pos[2]) < 0.01 and abs(pos[0] - 0.5) < 0.02, "rests upright on the table"
        assert abs(orn[0]) < 0.05 and abs(orn[1]) < 0.05
        d = O.spawn_object(O.sample_object("drawer", 3), cid, [0.5, 0.5, 0.0])
        assert d.joint_index == 0
        p.resetJointState(d.body_id, 0, 0.05, physicsClientId=cid)
        assert p.getJointState(d.body_id, 0, physicsClientId=cid)[0] == pytest.approx(0.05)
        # segmentation marks the affordance links
        view = p.computeViewMatrix([0.9, 0, 0.35], [0.5, 0, 0.05], [0, 0, 1])
        proj = p.computeProjectionMatrixFOV(45, 1.0, 0.05, 4)
        seg = np.asarray(p.getCameraImage(128, 128, view, proj, renderer=p.ER_TINY_RENDERER,
                                          flags=p.ER_SEGMENTATION_MASK_OBJECT_AND_LINKINDEX,
                                          physicsClientId=cid)[4]).reshape(128, 128)
        ok = seg >= 0
        link = np.where(ok, (seg >> 24) - 1, -2)
        uid = np.where(ok, seg & 0xFFFFFF, -1)
        assert (uid == so.body_id).any()
        seen = set(np.unique(link[uid == so.body_id]).tolist())
        assert set(so.affordance_links) & seen, "the mug's handle links show up in the segmentation"
        assert seen <= set(so.object_links)
    finally:
        p.disconnect(cid)


def test_frisbee_is_a_shell_with_a_pinchable_rim():
    """A flying disc is a thin domed plate with a rim wall, not a solid slab: lying cavity-up,
    its rim stands clear of the plate so a finger fits inside and the jaw pinches the wall."""
    for seed in range(4):
        s = O.sample_object("frisbee", seed)
        lo, hi = s.aabb()
        diameter, depth = hi[0] - lo[0], hi[2] - lo[2]
        assert 0.2 <= diameter <= 0.27 and 0.025 <= depth <= 0.04
        rim = [s.parts[i] for i in s.affordance_parts]
        plate_top = max(p.position[2] + p.size[1] / 2 for p in s.parts if p.name in ("plate", "logo"))
        rim_top = max(p.position[2] + (p.size[2] if p.shape == "box" else p.size[0]) for p in rim)
        assert rim_top - plate_top >= 0.018, "a finger fits into the cavity inside the rim"
        walls = [p for p in rim if p.shape == "box"]
        assert walls and all(2 * p.size[0] <= 0.005 for p in walls), "thin wall"
        assert s.grasp["width"] <= 0.015, "the pinch closes on the rim, not across the disc"
        assert 0.1 <= s.total_mass() <= 0.3
        gz = s.grasp["center"][2]
        assert plate_top < gz < rim_top
