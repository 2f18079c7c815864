"""Closed loop on synthetic scenes the grasp step used to fail: a drawer opened by a real
close-and-pull along the perceived face normal, a door whose lever turns in the grip, and a
frisbee lifted by pinching its rim."""

from __future__ import annotations

import json

import numpy as np
import pytest

from abc_memory.synth.objects import ObjectSpec, quat_to_matrix
from runtime.grasp.candidates import Grasp
from runtime.grasp.pipeline import PipelineConfig, ScenePipeline, _spawner
from runtime.sim.scene import GraspScene, SimConfig


@pytest.fixture(scope="module")
def scenes(tmp_path_factory):
    from abc_memory.synth.scenes import render_scene, scene_seed

    out = tmp_path_factory.mktemp("scenes")
    # the grasp benchmark's second drawer scene and first frisbee scene (seed 1)
    return {
        "drawer": render_scene("drawer", scene_seed(1, "drawer", 1), out / "drawer", "drawer")[0],
        "frisbee": render_scene("frisbee", scene_seed(1, "frisbee", 0), out / "frisbee", "frisbee")[0],
    }


def _world_axes(scene_dir):
    o = json.loads((scene_dir / "object.json").read_text())
    spec = ObjectSpec.from_json(o["spec"])
    r = quat_to_matrix(o["orientation"])
    return o, spec, r


def test_drawer_is_pulled_open_along_the_face_normal(scenes):
    pipe = ScenePipeline(None, PipelineConfig(point_source="ground_truth"))
    out = pipe.run(scenes["drawer"])
    o, spec, r = _world_axes(scenes["drawer"])
    g = out.plan.grasp
    assert g is not None, out.reason
    # across the bar: fingers above and below it (closing within 30 degrees of vertical)
    assert abs(g.closing[2]) > np.cos(np.radians(30))
    # the pull direction is perceived, not read from the spec: it matches the drawer's slide
    pull = np.asarray(g.info["pull_direction"])
    assert pull @ (r @ np.array(spec.joint["axis"], float)) > 0.98
    assert out.sim.mode == "pull" and out.lift_success and out.affordance_hit, out.to_json()["sim"]
    assert out.sim.pull_motion >= 0.03


def _door_pull(seed: int, lift_m: float = 0.0, push_m: float = -0.01):
    """Execute a pinch of a door lever (door front facing the robot, a little sideways) and a
    pull along the door's normal; the grasp ``lift_m`` above the lever, ``push_m`` out of the face."""
    from abc_memory.synth.objects import matrix_to_quat, sample_object

    spec = sample_object("door_handle", seed)
    yaw = np.radians(-150.0)
    r = np.array([[np.cos(yaw), -np.sin(yaw), 0], [np.sin(yaw), np.cos(yaw), 0], [0, 0, 1]])
    g = np.array(spec.grasp["center"])
    pos = np.array([0.62, 0.0, 0.0]) - r @ np.array([g[0], g[1], 0.0])
    obj = {"spec": spec.to_json(), "position": pos.tolist(), "orientation": list(matrix_to_quat(r)), "fixed": True}
    n = r @ np.array([1.0, 0.0, 0.0])  # the door's outward normal
    c = r @ g + pos + np.array([0.0, 0.0, lift_m])
    x = -n  # into the face, fingers above and below the lever
    y = np.array([0.0, 0.0, 1.0])
    grasp = Grasp(np.stack([x, y, np.cross(x, y)], axis=1), c + push_m * n, spec.grasp["width"],
                  info={"pull_direction": n.tolist()})
    with GraspScene(SimConfig()) as world:
        world.add_object(_spawner(obj))
        return world.execute(grasp)


@pytest.mark.parametrize("seed", [0, 3])
def test_door_lever_turns_in_the_grip(seed):
    """Fingers pinching a lever must let the door swing (torsion of a pad, not of a 1 m patch)
    and the pull must follow the door's arc."""
    res = _door_pull(seed)
    assert res.executed and res.affordance_hit and res.first_contact_links == [4], res.to_json()
    # the door swings open well past the 3 cm mark (it stayed shut, < 1 cm, under a 1 m torsion patch)
    assert res.pull_motion >= 0.05, res.to_json()
    # scored as opened: the lever moved >= 3 cm while both fingers held it
    assert res.lift_success and res.pull_motion_held >= 0.03, res.to_json()


def test_frisbee_is_lifted_by_a_rim_pinch(scenes):
    pipe = ScenePipeline(None, PipelineConfig(point_source="ground_truth"))
    out = pipe.run(scenes["frisbee"])
    g = out.plan.grasp
    assert g is not None, out.reason
    assert g.approach[2] < -0.9 and g.width < 0.02  # from above, on the thin rim wall
    assert out.lift_success and out.affordance_hit, out.to_json()["sim"]


def test_pull_is_not_scored_when_the_fingers_miss_the_handle():
    """A hand that closes 12 cm above the lever, in the air in front of the door, and pulls
    moves nothing while holding it."""
    res = _door_pull(0, lift_m=0.12, push_m=0.02)
    assert res.executed and not res.lift_success and res.pull_motion_held < 0.03, res.to_json()
