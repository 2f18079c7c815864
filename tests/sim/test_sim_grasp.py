"""The PyBullet Franka scene: executing a planned grasp, scoring it, recording it."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from runtime.grasp.candidates import Grasp
from runtime.grasp.pipeline import ground_truth_point
from runtime.grasp.planner import GraspPlanner
from runtime.grasp.pointcloud import Camera
from runtime.sim.primitives import ToolSpec, render_tool_scene, spawn_tool
from runtime.sim.scene import GraspScene, SimConfig, pull_direction

# shorter phases keep the suite fast; the benchmark uses the defaults
FAST = SimConfig(settle_time=0.1, move_time=0.6, approach_time=0.6, close_time=0.4, lift_time=0.8, hold_time=0.5)


@pytest.fixture(scope="module")
def planned():
    spec = ToolSpec()
    sc = render_tool_scene(spec)
    cam = Camera.from_dict(sc.camera)
    point = ground_truth_point(sc.affordance_mask)
    plan = GraspPlanner().plan(sc.depth, cam, point, mask=sc.object_mask)
    return spec, sc, plan


def test_plan_is_on_the_handle(planned):
    spec, sc, plan = planned
    g = plan.grasp
    assert g is not None, plan.reason
    assert np.linalg.norm(g.translation[:2] - np.array(sc.handle_centre[:2])) < 0.04
    assert 0.01 < g.width < 0.05
    assert g.approach[2] < -0.4  # from above
    assert set(plan.timings) >= {"pointcloud", "candidates", "select", "grasp_total"}


def test_execute_lifts_by_the_handle_and_records(planned, tmp_path):
    spec, sc, plan = planned
    video = tmp_path / "grasp.mp4"
    cfg = dataclasses.replace(FAST, video_size=(96, 72), video_fps=10)
    with GraspScene(cfg) as world:
        world.add_object(spawn_tool(spec))
        res = world.execute(plan.grasp, video_path=video, camera=sc.camera)
        frame = world.render(sc.camera["view_matrix"], sc.camera["projection_matrix"], 160, 120)
    assert res.executed and res.lift_success, res.to_json()
    assert res.object_rise >= 0.10 and res.fingers_in_contact
    assert res.affordance_hit and res.first_contact_links == [0]
    assert video.stat().st_size > 1000 and res.frames > 10
    import cv2

    cap = cv2.VideoCapture(str(video))
    ok, img = cap.read()
    cap.release()
    assert ok and img.shape[:2] == (72, 96)
    assert frame.shape == (120, 160, 3) and frame.std() > 5


def test_grasp_ik_falls_back_to_the_planners_home_seed(planned):
    """The planner checks reachability by IK from the home pose; execution seeds the grasp IK
    from the pre-grasp solution first and, if that lands on a bad branch, tries home too."""
    spec, sc, plan = planned
    centre = np.asarray(plan.grasp.translation, float)
    with GraspScene(FAST) as world:
        world.add_object(spawn_tool(spec))
        real_ik = world.robot.ik
        seeds = []

        def ik(position, rotation_panda, rest=None):
            q, perr, rerr = real_ik(position, rotation_panda, rest=rest)
            if np.allclose(position, centre):
                seeds.append(rest is None)
                if len(seeds) == 1:  # the pre-grasp seed converges to a pose off the target
                    return q, 1.0, 1.0
            return q, perr, rerr

        world.robot.ik = ik
        res = world.execute(plan.grasp)
    assert seeds[:2] == [False, True]  # then the approach's own IK steps
    assert res.executed and res.lift_success, res.to_json()


def test_deterministic_and_head_grasp_misses_the_affordance(planned):
    spec, sc, plan = planned
    outs = []
    for _ in range(2):
        with GraspScene(FAST) as world:
            world.add_object(spawn_tool(spec))
            outs.append(world.execute(plan.grasp))
    assert outs[0].object_rise == outs[1].object_rise
    assert outs[0].first_contact_links == outs[1].first_contact_links
    # the same grasp moved onto the head (the base link): not the affordance part
    head_x = spec.position[0] + spec.handle_length / 2 + spec.head_size[0] / 2
    g = dataclasses.replace(plan.grasp, translation=np.array([head_x, 0.0, plan.grasp.translation[2]]))
    g = dataclasses.replace(g, rotation=_top_down_across_y(), width=0.035)
    with GraspScene(FAST) as world:
        world.add_object(spawn_tool(spec))
        res = world.execute(g)
    assert res.executed and not res.affordance_hit and -1 in res.first_contact_links


def _top_down_across_y():
    x = np.array([0.0, 0.0, -1.0])
    y = np.array([0.0, 1.0, 0.0])
    return np.stack([x, y, np.cross(x, y)], axis=1)


def test_unreachable_grasp_is_not_executed():
    with GraspScene(FAST) as world:
        world.add_object(spawn_tool(ToolSpec()))
        res = world.execute(Grasp(_top_down_across_y(), np.array([1.6, 0.0, 0.02]), 0.03))
    assert not res.executed and not res.lift_success and "IK" in res.reason


def test_pull_direction():
    # a handle taken from the front is pulled back along the approach
    np.testing.assert_allclose(pull_direction(np.array([1.0, 0.0, 0.0]), np.array([0.6, 0.2, 0.1])), [-1, 0, 0])
    # from above: towards the robot base
    d = pull_direction(np.array([0.0, 0.0, -1.0]), np.array([0.6, 0.0, 0.1]))
    np.testing.assert_allclose(d, [-1, 0, 0], atol=1e-12)
