"""Which way to pull a handle: the outward normal of the surface it is mounted on.

A drawer slides, and a door starts to swing, along the normal of its front; the robot sees
that front in the depth image around the handle. :func:`support_normal` fits planes
(seeded RANSAC) to the observed scene points near the grasp, leaving out the handle itself,
and returns the normal of the best supported plane that the grasp centre stands in front of
and that faces the hand, pointing from the surface towards the handle. The grasp planner stores it as
``grasp.info["pull_direction"]``; the simulated executor pulls a fixed object's handle
along it (a door's arc departs from that line by ``s^2 / 2r``: about 1.5 cm after a 10 cm
pull at a 0.3 m radius, which the grip absorbs).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class PullConfig:
    """Plane fit for the pull direction; every parameter named, seeded."""

    radius: float = 0.08  # scene points this close to the grasp centre are considered
    exclude_radius: float = 0.02  # ... except these (the handle itself)
    inlier_dist: float = 0.003  # a point this close to a plane supports it
    iterations: int = 120  # RANSAC hypotheses per plane
    planes: int = 3  # planes extracted one after another (each one's inliers removed)
    min_inliers: int = 60
    min_offset: float = 0.006  # the grasp centre must stand this far in front of the plane ...
    max_offset: float = 0.08  # ... and no farther
    # ... and, given the grasp's approach, the plane must face the hand: normal . -approach at least this
    min_facing: float = 0.3
    max_points: int = 3000  # subsampled (seeded) above this
    seed: int = 0


def fit_plane(points: np.ndarray, rng: np.random.Generator, cfg: PullConfig) -> tuple[np.ndarray, float, np.ndarray] | None:
    """Best plane (unit normal n, offset d with n.p = d) by RANSAC, refined by least squares
    on its inliers; returns (n, d, inlier mask) or None."""
    n_pts = len(points)
    if n_pts < max(cfg.min_inliers, 3):
        return None
    best, best_count = None, 0
    for _ in range(cfg.iterations):
        i = rng.choice(n_pts, 3, replace=False)
        a, b, c = points[i]
        nrm = np.cross(b - a, c - a)
        ln = np.linalg.norm(nrm)
        if ln < 1e-9:
            continue
        nrm /= ln
        count = int((np.abs(points @ nrm - nrm @ a) <= cfg.inlier_dist).sum())
        if count > best_count:
            best, best_count = (nrm, float(nrm @ a)), count
    if best is None or best_count < cfg.min_inliers:
        return None
    nrm, d = best
    inl = np.abs(points @ nrm - d) <= cfg.inlier_dist
    q = points[inl]
    centroid = q.mean(0)
    _, _, vt = np.linalg.svd(q - centroid, full_matrices=False)
    nrm2 = vt[2] if vt[2] @ nrm >= 0 else -vt[2]
    d2 = float(nrm2 @ centroid)
    inl = np.abs(points @ nrm2 - d2) <= cfg.inlier_dist
    return nrm2, d2, inl


def support_normal(
    scene_points: np.ndarray | None, centre: np.ndarray, cfg: PullConfig = PullConfig(), approach: np.ndarray | None = None
) -> np.ndarray | None:
    """Outward unit normal of the surface behind the grasp centre (towards the handle): of the
    planes ``min_offset``-``max_offset`` behind it (and facing the hand, ``min_facing``, when
    the grasp's ``approach`` is given), the best supported one; None when there is none."""
    if scene_points is None or len(scene_points) == 0:
        return None
    centre = np.asarray(centre, float)
    pts = np.asarray(scene_points, float)
    dist = np.linalg.norm(pts - centre, axis=1)
    pts = pts[(dist <= cfg.radius) & (dist >= cfg.exclude_radius)]
    rng = np.random.default_rng(cfg.seed)
    if len(pts) > cfg.max_points:
        pts = pts[np.sort(rng.choice(len(pts), cfg.max_points, replace=False))]
    found = []
    for _ in range(cfg.planes):
        fit = fit_plane(pts, rng, cfg)
        if fit is None:
            break
        nrm, d, inl = fit
        off = float(nrm @ centre - d)
        if off < 0:
            nrm, off = -nrm, -off
        facing = approach is None or float(-(nrm @ np.asarray(approach, float))) >= cfg.min_facing
        if cfg.min_offset <= off <= cfg.max_offset and facing:
            found.append((int(inl.sum()), nrm))
        pts = pts[~inl]
    if not found:
        return None
    return max(found, key=lambda f: f[0])[1]
