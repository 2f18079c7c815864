"""Point cloud, p*, the antipodal sampler, GraspGroup import and the selection rule."""

from __future__ import annotations

import numpy as np
import pytest

from abc_memory.errors import InputError
from runtime.grasp.candidates import (
    Grasp,
    GripperConfig,
    SamplerConfig,
    from_graspnet,
    sample_antipodal,
    to_graspnet,
    to_panda_rotation,
)
from runtime.grasp.pointcloud import Camera, backproject, contact_point_3d, object_cloud, project
from runtime.grasp.select import SelectConfig, select_grasp

TOP_DOWN = np.array([[0.0, 0.0, -1.0], [0.0, 1.0, 0.0], [1.0, 0.0, 0.0]]).T  # columns: x=approach (-z), y, z


def top_down_rot():
    x = np.array([0.0, 0.0, -1.0])
    y = np.array([0.0, 1.0, 0.0])
    return np.stack([x, y, np.cross(x, y)], axis=1)


def overhead_camera(w=160, h=120, f=150.0, height=0.6):
    """Looking straight down from (0.5, 0, height): camera x = world -y... built explicitly."""
    r = np.array([[0.0, -1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])  # columns: cam x, y, z in world
    m = np.eye(4)
    m[:3, :3] = r
    m[:3, 3] = [0.5, 0.0, height]
    return Camera(w, h, f, f, (w - 1) / 2, (h - 1) / 2, m)


def box_depth(cam: Camera, size=(0.12, 0.03, 0.03), centre=(0.5, 0.0)):
    """Depth image of a box lying on the table (z = 0) seen by ``cam`` (ray casting)."""
    vs, us = np.mgrid[0 : cam.height, 0 : cam.width]
    rays = backproject(us.ravel().astype(float), vs.ravel().astype(float), np.ones(us.size), cam)
    r = cam.cam_to_world[:3, :3]
    dirs = rays @ r.T
    origin = cam.cam_to_world[:3, 3]
    # table plane
    t_table = -origin[2] / dirs[:, 2]
    z = t_table.copy()
    mask = np.zeros(us.size, bool)
    t_top = (size[2] - origin[2]) / dirs[:, 2]
    hit = origin[None] + t_top[:, None] * dirs
    on_top = (np.abs(hit[:, 0] - centre[0]) <= size[0] / 2) & (np.abs(hit[:, 1] - centre[1]) <= size[1] / 2)
    z[on_top] = t_top[on_top]
    mask[on_top] = True
    return z.reshape(cam.height, cam.width).astype(np.float32), mask.reshape(cam.height, cam.width)


def test_backproject_and_project_round_trip():
    cam = overhead_camera()
    pts = np.array([[0.5, 0.0, 0.0], [0.55, 0.05, 0.03], [0.45, -0.04, 0.01]])
    uv = project(pts, cam)
    m = np.linalg.inv(cam.cam_to_world)
    zc = (pts @ m[:3, :3].T + m[:3, 3])[:, 2]
    back = cam.to_world(backproject(uv[:, 0], uv[:, 1], zc, cam))
    np.testing.assert_allclose(back, pts, atol=1e-9)
    # the principal point looks straight down onto (0.5, 0)
    np.testing.assert_allclose(uv[0], [cam.cx, cam.cy], atol=1e-9)


def test_object_cloud_from_box_drops_the_table_and_p_star_falls_back():
    cam = overhead_camera()
    depth, mask = box_depth(cam)
    ys, xs = np.nonzero(mask)
    box = [xs.min() - 5, ys.min() - 5, xs.max() + 6, ys.max() + 6]
    cloud = object_cloud(depth, cam, box=box)
    assert cloud.world_frame
    assert np.all(cloud.points[:, 2] > 0.02)  # only the box's top, the table is gone
    np.testing.assert_allclose(cloud.points[:, 2], 0.03, atol=1e-4)
    assert cloud.mask.sum() == mask.sum()
    # a contact point with no depth falls back to the nearest valid object pixel
    d = depth.copy()
    u, v = int(xs.mean()), int(ys.mean())
    d[v, u] = np.nan
    cloud2 = object_cloud(d, cam, mask=mask)
    p, pix = contact_point_3d((u, v), d, cam, cloud2)
    assert pix != (u, v) and abs(pix[0] - u) + abs(pix[1] - v) == 1
    assert abs(p[2] - 0.03) < 1e-4
    # a point on the table outside the object snaps onto the object too
    p2, pix2 = contact_point_3d((2, 2), depth, cam, cloud2)
    assert cloud2.mask[pix2[1], pix2[0]] and p2[2] > 0.02


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"box": [500, 500, 600, 600]}, "outside"),
        ({"box": [10, 10, 5, 50]}, "empty"),
        ({"mask": np.ones((5, 5), bool)}, "does not match"),
    ],
)
def test_object_cloud_bad_input(kwargs, match):
    cam = overhead_camera()
    depth, _ = box_depth(cam)
    with pytest.raises(InputError, match=match):
        object_cloud(depth, cam, **kwargs)


def test_depth_and_camera_validation():
    cam = overhead_camera()
    with pytest.raises(InputError, match="float metres"):
        object_cloud(np.zeros((cam.height, cam.width), np.uint16), cam)
    with pytest.raises(InputError, match="intrinsics say"):
        object_cloud(np.zeros((10, 10), np.float32), cam)
    with pytest.raises(InputError, match="missing intrinsics field 'fy'"):
        Camera.from_dict({"width": 10, "height": 10, "fx": 1, "cx": 1, "cy": 1})
    with pytest.raises(InputError, match="rotation"):
        Camera.from_dict({"width": 10, "height": 10, "fx": 1, "fy": 1, "cx": 1, "cy": 1,
                          "cam_to_world": (2 * np.eye(4)).tolist()})
    with pytest.raises(InputError, match="holds only table"):
        # a box around a patch of bare table
        depth, _ = box_depth(cam)
        object_cloud(depth, cam, box=[0, 0, 10, 10])


def test_graspnet_round_trip_and_frame_conversion():
    r = top_down_rot()
    g = Grasp(r, np.array([0.5, 0.0, 0.015]), 0.03, 0.9)
    arr = to_graspnet([g], depth=0.02)
    assert arr.shape == (1, 17)
    # graspnet's translation sits `depth` back along the approach (here: above)
    np.testing.assert_allclose(arr[0, 13:16], [0.5, 0.0, 0.035])
    back = from_graspnet(arr)[0]
    np.testing.assert_allclose(back.translation, g.translation, atol=1e-12)
    np.testing.assert_allclose(back.rotation, r, atol=1e-12)
    assert back.width == pytest.approx(0.03) and back.score == pytest.approx(0.9)
    # the Franka hand frame: z = approach, y = closing
    pr = to_panda_rotation(r)
    np.testing.assert_allclose(pr[:, 2], r[:, 0])
    np.testing.assert_allclose(pr[:, 1], r[:, 1])
    assert np.linalg.det(pr) == pytest.approx(1.0)


@pytest.mark.parametrize(
    "arr, match",
    [
        (np.zeros((3, 16)), "N x 17"),
        (np.zeros(17), "N x 17"),
        (np.full((1, 17), np.nan), "NaN"),
        (np.zeros((1, 17)), "rotation"),
        (np.array([["a"] * 17]), "numeric"),
    ],
)
def test_graspnet_bad_arrays(arr, match):
    with pytest.raises(InputError, match=match):
        from_graspnet(arr)


def test_sampler_finds_top_down_grasps_across_a_bar():
    cam = overhead_camera(w=240, h=180, f=220.0)
    depth, mask = box_depth(cam, size=(0.14, 0.025, 0.025))
    cloud = object_cloud(depth, cam, mask=mask)
    grasps = sample_antipodal(cloud.points, focus=np.array([0.5, 0.0, 0.025]))
    assert len(grasps) > 10
    best = select_grasp(grasps, np.array([0.5, 0.0, 0.025]), cfg=SelectConfig(check_ik=False)).grasp
    # top-down, closing across the bar (world y), width about the bar's 2.5 cm
    assert best.approach[2] < -0.95
    assert abs(best.closing[1]) > 0.95
    assert best.width == pytest.approx(0.025, abs=0.006)
    assert 0.005 < best.translation[2] < 0.025
    assert np.linalg.norm(best.translation[:2] - [0.5, 0.0]) < 0.01
    # seeded: the same inputs give the same candidates
    again = sample_antipodal(cloud.points, focus=np.array([0.5, 0.0, 0.025]))
    assert len(again) == len(grasps)
    np.testing.assert_allclose(np.stack([g.translation for g in again]), np.stack([g.translation for g in grasps]))
    other = sample_antipodal(cloud.points, focus=np.array([0.5, 0.0, 0.025]), cfg=SamplerConfig(seed=1))
    assert len(other) != len(grasps) or not np.allclose(
        np.stack([g.translation for g in other]), np.stack([g.translation for g in grasps])
    )
    # nothing wider than the hand can close around: a 12 cm wide slab gives no grasp across it
    depth2, mask2 = box_depth(cam, size=(0.12, 0.12, 0.02))
    wide = sample_antipodal(object_cloud(depth2, cam, mask=mask2).points)
    assert all(g.width <= GripperConfig().max_width for g in wide)


def oblique_camera(w=240, h=180, f=220.0, eye=(0.2, 0.0, 0.35), target=(0.5, 0.0, 0.0)):
    """Looking down at the table at a slant (about 50 degrees), like the benchmark's scenes."""
    eye, target = np.asarray(eye, float), np.asarray(target, float)
    z = (target - eye) / np.linalg.norm(target - eye)
    x = np.cross(z, [0.0, 0.0, 1.0])
    x /= np.linalg.norm(x)
    m = np.eye(4)
    m[:3, :3] = np.stack([x, np.cross(z, x), z], axis=1)
    m[:3, 3] = eye
    return Camera(w, h, f, f, (w - 1) / 2, (h - 1) / 2, m)


def test_sampler_drops_closings_whose_contacts_face_away_from_the_closing_axis():
    """A spatula's flat head lying on the table, seen at a slant: pads closing across it press
    on faces whose normals are perpendicular to the closing axis (they slide off), so those
    candidates go. Seen from straight above, a face shows its extent and not the sides the pads
    will meet, so nothing is judged there: a bar's top-down grasps stay."""
    cam = oblique_camera()
    depth, mask = box_depth(cam, size=(0.05, 0.04, 0.006))
    plate = object_cloud(depth, cam, mask=mask).points
    focus, eye = np.array([0.5, 0.0, 0.006]), cam.cam_to_world[:3, 3]
    loose = sample_antipodal(plate, focus=focus, viewpoint=eye, cfg=SamplerConfig(min_antipodal=0.0))
    assert loose and min(g.info["antipodal"] for g in loose) < 0.1
    kept = sample_antipodal(plate, focus=focus, viewpoint=eye)
    assert all(g.info["antipodal"] >= SamplerConfig().min_antipodal for g in kept)
    assert len(kept) < len(loose)
    # without a viewpoint the rule cannot be applied: the same candidates as with it off
    assert len(sample_antipodal(plate, focus=focus)) == len(loose)
    top = overhead_camera(w=240, h=180, f=220.0)
    bar_depth, bar_mask = box_depth(top, size=(0.14, 0.025, 0.025))
    bar = sample_antipodal(object_cloud(bar_depth, top, mask=bar_mask).points, focus=np.array([0.5, 0.0, 0.025]),
                           viewpoint=top.cam_to_world[:3, 3])
    assert any(abs(g.closing[1]) > 0.95 and g.approach[2] < -0.95 for g in bar)


class FakeKinematics:
    def __init__(self, unreachable_x=()):
        self.unreachable_x = unreachable_x
        self.calls = 0

    def reachable(self, pos, rot):
        self.calls += 1
        ok = not any(abs(pos[0] - x) < 1e-6 for x in self.unreachable_x)
        return ok, None, 0.0 if ok else 1.0, 0.0


def g_at(x, width=0.03, rot=None, z=0.03):
    return Grasp(top_down_rot() if rot is None else rot, np.array([x, 0.0, z]), width, 0.5)


def test_select_nearest_feasible():
    p = np.array([0.5, 0.0, 0.03])
    cands = [g_at(0.6), g_at(0.52), g_at(0.49, width=0.09), g_at(0.5, z=0.001)]
    up_rot = top_down_rot().copy()
    up_rot[:, 0] *= -1  # approach from below
    up_rot[:, 2] *= -1
    cands.append(Grasp(up_rot, np.array([0.5, 0.0, 0.03]), 0.03, 0.5))
    cfg0 = SelectConfig(score_weight=0.0, reference_depth=0.0)
    sel = select_grasp(cands, p, kinematics=FakeKinematics(), cfg=cfg0)
    assert sel.grasp is cands[1]
    assert sel.distance == pytest.approx(0.02)
    assert sel.counts["width"] == 4 and sel.counts["approach"] == 3 and sel.counts["table"] == 2
    # IK refuses the nearest: the next one wins
    sel2 = select_grasp(cands, p, kinematics=FakeKinematics(unreachable_x=(0.52,)), cfg=cfg0)
    assert sel2.grasp is cands[0]
    none = select_grasp([cands[2]], p)
    assert none.grasp is None and "width" in none.reason
    # t(g) is graspnet's surface point: the fingertip midpoint moved back by the depth
    deep, shallow = g_at(0.5, z=0.015), g_at(0.5, z=0.045)
    pick = select_grasp([shallow, deep], p, cfg=SelectConfig(score_weight=0.0, check_ik=False)).grasp
    assert pick is deep


def test_select_collision_with_observed_points():
    p = np.array([0.5, 0.0, 0.03])
    g = g_at(0.5, width=0.02, z=0.03)
    # a wall of points right where the left open finger would go
    wall = np.array([[0.5 + dx, 0.0 + 0.025, 0.03 + dz] for dx in (-0.005, 0.0, 0.005) for dz in (0.0, 0.01)])
    sel = select_grasp([g], p, scene_points=wall, cfg=SelectConfig(check_ik=False))
    assert sel.grasp is None and sel.counts["collision"] == 0
    sel = select_grasp([g], p, scene_points=wall + [0, 0.2, 0], cfg=SelectConfig(check_ik=False))
    assert sel.grasp is g


def test_real_ik_refuses_an_unreachable_pose():
    from runtime.sim.panda import PandaKinematics

    kin = PandaKinematics()
    try:
        ok, _, perr, _ = kin.reachable([0.5, 0.0, 0.1], to_panda_rotation(top_down_rot()))
        assert ok and perr < 0.01
        far, _, perr_far, _ = kin.reachable([2.0, 0.0, 0.1], to_panda_rotation(top_down_rot()))
        assert not far and perr_far > 0.5
    finally:
        kin.close()


def test_hidden_depth_behind_and_in_front_of_the_observed_surface():
    from runtime.grasp.pointcloud import hidden_depth

    cam = overhead_camera()
    depth, _ = box_depth(cam)
    h = hidden_depth(np.array([[0.5, 0.0, 0.01], [0.5, 0.0, 0.05], [0.5, 0.1, 0.001]]), depth, cam)
    assert h[0] > 0.015  # inside the box, under its observed top
    assert h[1] < 0  # above it: observed free space
    assert h[2] < 0.002  # beside it, just above the table


def test_sampler_drops_closings_whose_far_end_is_hidden():
    """A vertical cylinder seen from -x shows only its front half: a closing line along x
    measures half its diameter, and the back finger would sweep into the hidden half."""
    r, c = 0.022, np.array([0.5, 0.0])
    ang = np.linspace(np.pi / 2, 3 * np.pi / 2, 40)  # the half facing -x
    zs = np.linspace(0.01, 0.12, 28)
    pts = np.array([[c[0] + r * np.cos(a), c[1] + r * np.sin(a), z] for a in ang for z in zs])

    def hidden(p):  # metres behind the front surface along +x (the view direction)
        dy = p[:, 1] - c[1]
        inside = np.abs(dy) < r
        front = c[0] - np.sqrt(np.clip(r**2 - dy**2, 0.0, None))
        return np.where(inside, p[:, 0] - front, -1.0)

    cfg = SamplerConfig(num_seeds=24, vertical_yaws=0, bar_yaws_deg=())
    free = sample_antipodal(pts, None, np.array([0.478, 0.0, 0.07]), cfg=cfg)
    seen = sample_antipodal(pts, None, np.array([0.478, 0.0, 0.07]), cfg=cfg, hidden=hidden)

    def along_view(gs):
        return [g for g in gs if abs(g.closing[0]) > 0.9 and abs(g.translation[1]) < 0.01 and g.width > 0.015]

    # without the test: many half-diameter grasps front to back; with it, fewer (13 of 23 remain here:
    # those whose pads lie half beside the cylinder, in observed free space, pass the probe)
    assert len(along_view(seen)) < len(along_view(free))
    assert any(abs(g.closing[1]) > 0.9 and g.width > 2 * r - 0.006 for g in seen)  # across the view stays
