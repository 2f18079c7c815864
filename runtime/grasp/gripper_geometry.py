"""Gripper geometry on point clouds: local frames, the fingers' and palm's volumes, collisions, clearance.

Shared by the sampler (:mod:`runtime.grasp.candidates`) and the selection (:mod:`runtime.grasp.select`).
"""

from __future__ import annotations

import numpy as np

from runtime.grasp.model import GripperConfig


def voxel_downsample(points: np.ndarray, voxel: float) -> np.ndarray:
    """One point (the mean) per occupied voxel; deterministic order."""
    if voxel <= 0 or len(points) == 0:
        return points
    keys = np.floor(points / voxel).astype(np.int64)
    _, inv, counts = np.unique(keys, axis=0, return_inverse=True, return_counts=True)
    inv = inv.reshape(-1)
    out = np.zeros((len(counts), 3))
    np.add.at(out, inv, points)
    return out / counts[:, None]


def pca_frames(points: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
    """Per-point PCA over the k nearest neighbours: (normal = least-variance axis, long axis)."""
    from scipy.spatial import cKDTree

    k = int(min(max(k, 3), len(points)))
    _, idx = cKDTree(points).query(points, k=k)
    nb = points[idx.reshape(len(points), k)]
    nb = nb - nb.mean(axis=1, keepdims=True)
    cov = np.einsum("nki,nkj->nij", nb, nb) / k
    _, vecs = np.linalg.eigh(cov)
    return vecs[:, :, 0], vecs[:, :, 2]


def unit(v: np.ndarray, eps: float = 1e-9) -> np.ndarray:
    """Rows of ``v`` divided by their length (by ``eps`` at least)."""
    n = np.linalg.norm(v, axis=-1, keepdims=True)
    return v / np.maximum(n, eps)


def frames_from_axes(closing: np.ndarray, up: np.ndarray, angles: np.ndarray, fallback: np.ndarray) -> np.ndarray:
    """Rotations [C*A, 3, 3] whose y is ``closing`` and whose approach is the most top-down
    direction perpendicular to it (``-up`` projected), turned about the closing axis by ``angles``."""
    down = -up
    b0 = down[None] - (closing @ down)[:, None] * closing
    weak = np.linalg.norm(b0, axis=1) < 1e-3  # closing axis vertical: approach sideways
    if weak.any():
        fb = fallback[None] - (closing[weak] @ fallback)[:, None] * closing[weak]
        b0[weak] = fb
    b0 = unit(b0)
    b1 = np.cross(closing, b0)
    rots = []
    for ang in angles:
        x = np.cos(ang) * b0 + np.sin(ang) * b1
        z = np.cross(x, closing)
        rots.append(np.stack([x, closing, z], axis=2))
    return np.stack(rots, axis=1).reshape(-1, 3, 3)


def bar_rotations(
    axis: np.ndarray, up: np.ndarray, yaws_deg, tilts_deg, max_slope_deg: float = 30.0, slanted: bool = False
) -> np.ndarray:
    """Grasp frames [K, 3, 3] across a roughly horizontal bar with long axis ``axis``: the
    approach is horizontal and perpendicular to the bar (from both sides), tilted downwards
    about the bar by each tilt, the closing axis the vertical tilted with it (fingers above
    and below the bar); then the approach is turned towards the bar's direction by each yaw,
    about the closing axis, so the fingers still close straight across the bar (a yaw about
    the vertical would slant a tilted closing line along the bar, and the pads would meet
    it obliquely and slide along it). ``slanted``: also the frames yawed about the vertical
    (yawed and tilted, their closing line slants along the bar; under a low handle their palm
    sits differently and sometimes clears the table where the straight ones do not). Empty if
    the bar is steeper than ``max_slope_deg``."""
    up = unit(np.asarray(up, float))
    a = np.asarray(axis, float)
    a_h = a - (a @ up) * up
    if np.linalg.norm(a_h) < np.cos(np.deg2rad(max_slope_deg)) * max(np.linalg.norm(a), 1e-9):
        return np.zeros((0, 3, 3))
    across = unit(np.cross(up, unit(a_h)))
    out = []
    for side in (1.0, -1.0):
        h0 = side * across
        along = np.cross(up, h0)  # the bar's direction, horizontal
        for yaw in np.deg2rad(np.asarray(yaws_deg, float)):
            for tilt in np.deg2rad(np.asarray(tilts_deg, float)):
                h = np.cos(tilt) * h0 - np.sin(tilt) * up
                y = np.sin(tilt) * h0 + np.cos(tilt) * up
                x = np.cos(yaw) * h + np.sin(yaw) * along
                out.append(np.stack([x, y, np.cross(x, y)], axis=1))
                if slanted and abs(np.sin(yaw) * np.sin(tilt)) > 1e-9:
                    hv = np.cos(yaw) * h0 + np.sin(yaw) * along
                    x = np.cos(tilt) * hv - np.sin(tilt) * up
                    y = np.sin(tilt) * hv + np.cos(tilt) * up
                    out.append(np.stack([x, y, np.cross(x, y)], axis=1))
    return np.array(out)


def to_gripper_frames(points: np.ndarray, centres: np.ndarray, rots: np.ndarray) -> np.ndarray:
    """World points into each gripper frame: [C, N, 3] (q = R^T (p - c), as row vectors p R)."""
    return np.matmul(points[None] - centres[:, None], rots)


def gripper_corners(grasp_rot: np.ndarray, centre: np.ndarray, opening: float, g: GripperConfig) -> np.ndarray:
    """World corners [C, 24, 3] of the two open fingers and the palm, for table checks."""
    rot = np.atleast_3d(grasp_rot).reshape(-1, 3, 3)
    centre = np.atleast_2d(centre)
    opening = np.broadcast_to(np.asarray(opening, float), (len(rot),))
    xs = np.array([g.tip_offset, g.tip_offset - g.finger_depth])
    zs = np.array([-g.finger_width / 2, g.finger_width / 2])
    corners = []
    for i in range(len(rot)):
        half = opening[i] / 2
        ys = np.array([half, half + g.finger_thickness, -half, -half - g.finger_thickness])
        c = [(x, y, z) for x in xs for y in ys for z in zs]
        px = np.array([-g.palm_offset, -g.palm_offset - g.palm_depth])
        py = np.array([-g.palm_width / 2, g.palm_width / 2])
        pz = np.array([-g.palm_height / 2, g.palm_height / 2])
        c += [(x, y, z) for x in px for y in py for z in pz]
        corners.append(np.array(c))
    local = np.stack(corners)  # [C, 24, 3]
    return np.einsum("cnj,ckj->cnk", local, rot) + centre[:, None]


def table_clearance(rot: np.ndarray, centre: np.ndarray, opening, g: GripperConfig, table_z: float) -> np.ndarray:
    """Lowest gripper corner height above the table, per grasp."""
    return gripper_corners(rot, centre, opening, g)[:, :, 2].min(axis=1) - table_z


def usable_width(g: GripperConfig) -> float:
    """The widest part the hand closes on: its opening less the smallest pre-shape clearance."""
    return g.max_width - 2 * g.min_open_clearance


def open_half_width(widths, g: GripperConfig) -> np.ndarray:
    """Half the pre-shape opening for parts ``widths`` wide: ``open_clearance`` wider per
    side, capped at the hand's opening."""
    return np.minimum(np.asarray(widths, float) / 2 + g.open_clearance, g.max_width / 2)


def collision_counts(
    scene_points: np.ndarray, rots: np.ndarray, centres: np.ndarray, widths: np.ndarray, g: GripperConfig, chunk: int = 256
) -> np.ndarray:
    """Observed points inside the open fingers' and the palm's volumes, per grasp."""
    out = np.zeros(len(rots), int)
    if len(scene_points) == 0:
        return out
    for s in range(0, len(rots), chunk):
        q = to_gripper_frames(scene_points, centres[s : s + chunk], rots[s : s + chunk])
        x, y, z = q[..., 0], q[..., 1], q[..., 2]
        w2 = widths[s : s + chunk] / 2
        half = open_half_width(widths[s : s + chunk], g)[:, None]
        # the whole finger, pad and the stretch back to the palm (a wall there would cut it)
        in_x = (x <= g.tip_offset) & (x >= -g.palm_offset)
        in_z = np.abs(z) <= g.finger_width / 2
        # the fingers' sweep: from the object's edge out to the open finger's outer face
        in_y = (np.abs(y) > w2[:, None] + g.collision_tolerance) & (np.abs(y) <= half + g.finger_thickness)
        fingers = in_x & in_z & in_y
        palm = (
            (x <= -g.palm_offset)
            & (x >= -g.palm_offset - g.palm_depth)
            & (np.abs(y) <= g.palm_width / 2)
            & (np.abs(z) <= g.palm_height / 2)
        )
        out[s : s + chunk] = (fingers | palm).sum(axis=1)
    return out
