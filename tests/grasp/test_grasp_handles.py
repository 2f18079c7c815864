"""Handles on vertical faces (bar-aligned approaches, the pull direction), the local part
around p*, part-consistent selection and the smaller pre-shape clearance for wide parts."""

from __future__ import annotations

import numpy as np
import pytest

from runtime.grasp.candidates import SamplerConfig, sample_antipodal
from runtime.grasp.gripper_geometry import (
    bar_rotations,
    collision_counts,
    open_half_width,
    usable_width,
    voxel_downsample,
)
from runtime.grasp.model import Grasp, GripperConfig
from runtime.grasp.part import PartConfig, local_part_mask
from runtime.grasp.pull import PullConfig, support_normal
from runtime.grasp.select import SelectConfig, part_fractions, select_grasp

UP = np.array([0.0, 0.0, 1.0])


def _orthonormal(r):
    return np.allclose(r.T @ r, np.eye(3), atol=1e-9) and np.linalg.det(r) > 0


def test_bar_rotations_cross_the_bar_with_fingers_above_and_below():
    axis = np.array([0.0, 1.0, 0.0])  # a horizontal bar along y
    rots = bar_rotations(axis, UP, yaws_deg=(0.0, 30.0), tilts_deg=(0.0, 45.0))
    assert rots.shape == (2 * 2 * 2, 3, 3)
    assert all(_orthonormal(r) for r in rots)
    flat = [r for r in rots if abs(r[2, 0]) < 1e-9]  # untilted approaches are horizontal
    assert len(flat) == 4
    straight = [r for r in flat if abs(r[:, 0] @ axis) < 1e-9]  # yaw 0: perpendicular to the bar
    assert {round(float(r[0, 0]), 6) for r in straight} == {1.0, -1.0}  # from both sides
    for r in straight:
        assert r[:, 1] @ UP == pytest.approx(1.0)  # closing vertical: fingers above and below
    tilted = [r for r in rots if r[2, 0] < -1e-6]
    assert len(tilted) == 4
    assert all(r[2, 0] == pytest.approx(-np.sin(np.pi / 4) * (1.0 if abs(r[:, 0] @ axis) < 1e-9 else np.cos(np.pi / 6)))
               for r in tilted)
    # yawed approaches turn towards the bar by the yaw ...
    yawed = [r for r in rots if abs(r[:, 0] @ axis) > 1e-6]
    assert len(yawed) == 4 and all(abs(r[:, 0] @ axis) == pytest.approx(np.sin(np.pi / 6)) for r in yawed)
    # ... and every closing axis stays straight across the bar, tilted or not
    assert all(abs(r[:, 1] @ axis) < 1e-9 for r in rots)
    # slanted: the frames yawed about the vertical join, only where yaw and tilt are both
    # non-zero, and their closing line slants along the bar
    both = bar_rotations(axis, UP, yaws_deg=(0.0, 30.0), tilts_deg=(0.0, 45.0), slanted=True)
    assert both.shape == (2 * 2 * 2 + 2, 3, 3) and all(_orthonormal(r) for r in both)
    slanted = [r for r in both if abs(r[:, 1] @ axis) > 1e-6]
    assert len(slanted) == 2
    assert all(abs(r[:, 1] @ axis) == pytest.approx(np.sin(np.pi / 4) * np.sin(np.pi / 6)) for r in slanted)
    # a steep part is no bar
    assert bar_rotations(np.array([0.0, 0.3, 1.0]), UP, (0.0,), (0.0,)).shape == (0, 3, 3)


def _wall_and_bar(normal_yaw=0.9, gap=0.025, bar_r=0.007, bar_len=0.1, z=0.2, seed=0):
    """A vertical wall facing ``n`` (yaw) and a horizontal bar ``gap`` in front of it (points)."""
    rng = np.random.default_rng(seed)
    n = np.array([np.cos(normal_yaw), np.sin(normal_yaw), 0.0])
    t = np.cross(UP, n)
    centre = np.array([0.55, 0.0, z])
    wall = centre - gap * n + rng.uniform(-0.12, 0.12, (4000, 1)) * t + rng.uniform(-0.1, 0.1, (4000, 1)) * UP
    s = rng.uniform(-bar_len / 2, bar_len / 2, 1500)
    a = rng.uniform(0, np.pi, 1500)  # the visible half of the bar, facing +n
    bar = (centre + s[:, None] * t + bar_r * (np.cos(a)[:, None] * UP + np.sin(a)[:, None] * n))
    return wall, bar, n, t, centre


def test_support_normal_is_the_face_behind_the_handle():
    wall, bar, n, _, centre = _wall_and_bar()
    got = support_normal(np.concatenate([wall, bar]), centre)
    assert got is not None and got @ n > 0.99  # outward: from the face towards the handle
    # the same with the face seen from the other side: the normal still points at the handle
    got2 = support_normal(np.concatenate([wall + 2 * 0.025 * n, bar]), centre)
    assert got2 is not None and got2 @ n < -0.99
    # nothing behind the handle (or too little of it): no direction
    assert support_normal(bar, centre) is None
    assert support_normal(None, centre) is None
    assert support_normal(wall[:20], centre) is None
    # a shelf just under the handle: the plane that faces the hand is the one pulled from
    rng = np.random.default_rng(1)
    shelf = centre + np.array([0.0, 0.0, -0.03]) + np.c_[rng.uniform(-0.07, 0.07, (3000, 2)), np.zeros(3000)]
    both = np.concatenate([wall, shelf, bar])
    assert support_normal(both, centre, approach=-n) @ n > 0.99
    assert support_normal(both, centre, approach=-UP) @ UP > 0.99
    # a face farther than max_offset does not count
    assert support_normal(np.concatenate([wall - 0.2 * n, bar]), centre, PullConfig(max_offset=0.08)) is None


def test_sampler_grasps_a_bar_on_a_wall_across_it_without_touching_the_wall():
    wall, bar, n, t, centre = _wall_and_bar()
    scene = np.concatenate([wall, bar])
    cfg = SamplerConfig(table_z=None)
    grasps = sample_antipodal(bar, scene, focus=centre, cfg=cfg)
    bars = [g for g in grasps if abs(g.closing @ UP) > 0.85 and abs(g.approach @ t) < 0.9]
    assert bars, "vertical closings across the bar"
    g = GripperConfig()
    rots = np.stack([b.rotation for b in bars])
    ts = np.stack([b.translation for b in bars])
    ws = np.array([b.width for b in bars])
    # the sampler sees the scene voxelised; the wall it saw is clear of every finger and the palm
    assert (collision_counts(voxel_downsample(wall, cfg.voxel_size), rots, ts, ws, g) == 0).all()
    assert all(b.approach @ n < 0 for b in bars)  # from the open side, into the face
    assert all(ws < 0.03)  # across the 1.4 cm bar, not along it
    # none of the shallow (fallback) grasps is on a part wider than twice its depth
    for b in grasps:
        if b.info.get("depth", cfg.grasp_depth) < cfg.grasp_depth:
            assert b.width <= 2 * b.info["depth"] + cfg.voxel_size + 1e-9


def test_local_part_stops_at_colour_and_depth_edges():
    h, w = 60, 80
    rgb = np.zeros((h, w, 3), np.uint8)
    rgb[:, :40] = (200, 40, 40)  # a red part
    rgb[:, 40:] = (40, 40, 200)  # a blue part beside it
    rgb[:30, :40] = (100, 20, 20)  # the red part in shade: same chromaticity, darker
    depth = np.full((h, w), 0.8, np.float32)
    obj = np.ones((h, w), bool)
    obj[:, 75:] = False
    m = local_part_mask(rgb, depth, obj, (10, 45), PartConfig(value_tol=0.6))
    assert m is not None and m[:, :40].all() and not m[:, 40:].any()  # shading kept, colour edge cut
    m2 = local_part_mask(rgb, depth, obj, (60, 10))
    assert m2[:, 40:75].all() and not m2[:, 75:].any() and not m2[:, :40].any()  # inside the object mask
    depth2 = depth.copy()
    depth2[:, 20:40] = 0.7  # a step of 10 cm inside the red part
    m3 = local_part_mask(rgb, depth2, obj, (5, 45), PartConfig(value_tol=0.6))
    assert m3[:, :19].all() and not m3[:, 21:].any()
    assert local_part_mask(rgb, depth, obj, (5, 45), PartConfig(enabled=False)) is None
    assert local_part_mask(rgb, depth, obj, (78, 5)) is None  # off the object


def _top_down():
    x = np.array([0.0, 0.0, -1.0])
    y = np.array([0.0, 1.0, 0.0])
    return np.stack([x, y, np.cross(x, y)], axis=1)


def test_selection_prefers_the_grasp_whose_pads_close_on_the_part():
    # a 2 cm wide bar along x on the table: the part (x < 0.5) and another part (x >= 0.5)
    xs, ys, zs = np.meshgrid(np.arange(0.44, 0.56, 0.002), np.arange(-0.01, 0.0101, 0.002), [0.02])
    pts = np.stack([xs.ravel(), ys.ravel(), zs.ravel()], 1)
    on_part = pts[:, 0] < 0.5
    p_star = np.array([0.499, 0.0, 0.02])
    near_other = Grasp(_top_down(), np.array([0.505, 0.0, 0.01]), 0.02, 0.5)  # 6 mm from p*, on the other part
    on_it = Grasp(_top_down(), np.array([0.485, 0.0, 0.01]), 0.02, 0.5)  # 14 mm from p*, on the part
    frac = part_fractions(pts, on_part, np.stack([near_other.rotation, on_it.rotation]),
                          np.stack([near_other.translation, on_it.translation]), np.array([0.02, 0.02]),
                          GripperConfig(), 0.006)
    assert frac[0] < 0.5 and frac[1] == pytest.approx(1.0)
    cfg = SelectConfig(check_ik=False, table_z=None, score_weight=0.0)
    assert select_grasp([near_other, on_it], p_star, cfg=cfg).grasp is near_other  # nearest without a part
    sel = select_grasp([near_other, on_it], p_star, cfg=cfg, object_points=pts, on_part=on_part)
    assert sel.grasp is on_it and sel.counts["part"] == 1
    # no candidate on the part: the nearest feasible one still wins
    sel = select_grasp([near_other], p_star, cfg=cfg, object_points=pts, on_part=on_part)
    assert sel.grasp is near_other


def test_wide_parts_can_get_a_smaller_pre_shape_clearance():
    assert usable_width(GripperConfig()) == pytest.approx(0.08 - 2 * 0.012)  # off by default
    g = GripperConfig(min_open_clearance=0.005)
    assert usable_width(g) == pytest.approx(g.max_width - 2 * g.min_open_clearance)
    np.testing.assert_allclose(open_half_width([0.02, 0.07], g), [0.01 + g.open_clearance, g.max_width / 2])
    # a 6.6 cm cylinder standing on the table: grasped across its diameter, not by a chord
    a = np.linspace(0, 2 * np.pi, 400, endpoint=False)
    zz = np.arange(0.01, 0.12, 0.003)
    r = 0.033
    cyl = np.stack([0.55 + r * np.cos(a)[:, None].repeat(len(zz), 1), r * np.sin(a)[:, None].repeat(len(zz), 1),
                    np.broadcast_to(zz, (len(a), len(zz)))], -1).reshape(-1, 3)
    grasps = sample_antipodal(cyl, focus=np.array([0.55 - r, 0.0, 0.06]), gripper=g)
    widths = np.array([gr.width for gr in grasps])
    assert (widths <= usable_width(g) + 1e-9).all()
    assert (widths > 2 * r - 0.004).any(), "a diametral grasp exists"
    narrow = sample_antipodal(cyl, focus=np.array([0.55 - r, 0.0, 0.06]))
    assert all(gr.width <= usable_width(GripperConfig()) + 1e-9 for gr in narrow)
