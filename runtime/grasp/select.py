"""Grasp selection (Robo-ABC Sec. 3.4): g* = argmin ||t(g) - p*|| over feasible candidates.

A candidate is *feasible* when the hand can execute it without hitting anything it has
seen: checked in this order (cheap first):
1. width <= ``max_width`` (0.08 m, the Franka hand's opening) and > 0;
2. the approach is not from below the table: approach . up <= ``max_approach_up``;
3. the open fingers and the palm stay ``table_margin`` above the table top (world z);
4. no observed scene point inside the open fingers' sweep or the palm (when a cloud is given);
5. the grasp and the pre-grasp pose are reachable by IK within tolerance (a Panda in a
   private PyBullet client), checked lazily, nearest candidate first, so only a few IK
   solves run.
Among feasible candidates, those that are *part-consistent* go first (when the caller gives
the object points and which of them lie on the local part around p*,
:mod:`runtime.grasp.part`): at least ``min_part_fraction`` of the object points within
``contact_band`` inside the two finger pads (where the fingers first touch) lie on that
part, so the jaw closes on the part p* is on and not on a neighbouring one. If none of them
is reachable, the other feasible candidates follow, nearest first.
t(g) is compared the way the paper compares AnyGrasp's output: graspnet's translation is
the point where the gripper meets the object surface, with the fingertips ``depth``
further in. Our translation is the fingertip midpoint, so t(g) = translation -
depth * approach, with the candidate's own depth (GraspGroup column 3) or
``reference_depth`` (= the sampler's ``grasp_depth``). p* is a surface point too, so
this keeps a top-down grasp centred under p* from losing to a slanted one that merely
ends nearer the surface. ``score_weight`` (metres per unit score) lets a better-scored
grasp win over a slightly nearer one; 0 is the paper's pure nearest rule.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from runtime.grasp.gripper_geometry import collision_counts, table_clearance, to_gripper_frames
from runtime.grasp.model import Grasp, GripperConfig, to_panda_rotation


@dataclass(frozen=True)
class SelectConfig:
    DIFFERS: ClassVar[dict[str, str]] = {"score_weight": "0: the feasible candidate nearest p*"}
    PAPER_VALUE: ClassVar[dict[str, object]] = {"score_weight": 0.0}

    max_width: float = 0.08
    max_approach_up: float = 0.1  # approach . world-up above this is "from below"
    table_z: float | None = 0.0
    table_margin: float = 0.003
    check_collisions: bool = True
    check_ik: bool = True
    pregrasp_distance: float = 0.10
    max_ik_checks: int = 40
    score_weight: float = 0.03
    reference_depth: float = 0.015
    open_clearance: float = 0.012
    # Part preference (when the local part around p* is known): candidates whose finger pads
    # close on at least this share of part points go first (then the rest, nearest first).
    min_part_fraction: float = 0.75
    contact_band: float = 0.006  # object points this close inside each pad count as its contacts
    part_candidates: int = 300  # the part test runs on at most this many nearest feasible candidates


@dataclass
class Selection:
    grasp: Grasp | None
    distance: float | None
    counts: dict  # candidates surviving each check
    reason: str = ""
    ik_error: dict | None = None


def select_grasp(
    candidates: list[Grasp],
    p_star: np.ndarray,
    scene_points: np.ndarray | None = None,
    kinematics=None,
    up: np.ndarray = np.array([0.0, 0.0, 1.0]),
    cfg: SelectConfig = SelectConfig(),
    gripper: GripperConfig = GripperConfig(),
    object_points: np.ndarray | None = None,
    on_part: np.ndarray | None = None,
) -> Selection:
    """Pick the feasible grasp nearest to p*, part-consistent ones first (``object_points``
    [N, 3] with the boolean ``on_part`` [N]); ``kinematics.reachable(pos, panda_rot)`` does IK."""
    counts = {"candidates": len(candidates)}
    if not candidates:
        return Selection(None, None, counts, "no grasp candidates")
    rots = np.stack([np.asarray(g.rotation, float) for g in candidates])
    ts = np.stack([np.asarray(g.translation, float) for g in candidates])
    widths = np.array([float(g.width) for g in candidates])
    scores = np.array([float(g.score) for g in candidates])
    up = np.asarray(up, float) / np.linalg.norm(up)

    ok = (widths > 0) & (widths <= cfg.max_width)
    counts["width"] = int(ok.sum())
    ok &= rots[:, :, 0] @ up <= cfg.max_approach_up
    counts["approach"] = int(ok.sum())
    opening = np.minimum(widths + 2 * cfg.open_clearance, cfg.max_width)
    if cfg.table_z is not None and ok.any():
        clear = np.full(len(candidates), -np.inf)
        idx = np.nonzero(ok)[0]
        clear[idx] = table_clearance(rots[idx], ts[idx], opening[idx], gripper, cfg.table_z)
        ok &= clear >= cfg.table_margin
    counts["table"] = int(ok.sum())
    if cfg.check_collisions and scene_points is not None and ok.any():
        idx = np.nonzero(ok)[0]
        hits = collision_counts(np.asarray(scene_points, float), rots[idx], ts[idx], widths[idx], gripper)
        ok[idx[hits > 0]] = False
    counts["collision"] = int(ok.sum())
    if not ok.any():
        return Selection(None, None, counts, "no candidate passes the width/approach/table/collision checks")

    depth = np.array([float(g.info.get("depth", cfg.reference_depth)) for g in candidates])
    refs = ts - depth[:, None] * rots[:, :, 0]
    dist = np.linalg.norm(refs - np.asarray(p_star, float), axis=1)
    cost = dist - cfg.score_weight * scores
    order = [i for i in np.argsort(cost, kind="stable") if ok[i]]
    if object_points is not None and on_part is not None and np.any(on_part) and order:
        head = np.array(order[: cfg.part_candidates])
        frac = part_fractions(np.asarray(object_points, float), np.asarray(on_part, bool), rots[head], ts[head],
                              widths[head], gripper, cfg.contact_band)
        good = set(head[frac >= cfg.min_part_fraction].tolist())
        counts["part"] = len(good)
        order = [i for i in order if i in good] + [i for i in order if i not in good]
    if not cfg.check_ik or kinematics is None:
        i = order[0]
        counts["ik"] = None
        return Selection(candidates[i], float(dist[i]), counts)
    tried = 0
    for i in order[: cfg.max_ik_checks]:
        tried += 1
        r = to_panda_rotation(rots[i])
        reach, _, perr, rerr = kinematics.reachable(ts[i], r)
        if not reach:
            continue
        reach_pre, _, perr2, rerr2 = kinematics.reachable(ts[i] - cfg.pregrasp_distance * rots[i][:, 0], r)
        if reach_pre:
            counts["ik_checked"] = tried
            return Selection(
                candidates[i], float(dist[i]), counts,
                ik_error={"grasp_m": round(perr, 5), "grasp_rad": round(rerr, 4), "pregrasp_m": round(perr2, 5)},
            )
    counts["ik_checked"] = tried
    return Selection(None, None, counts, f"none of the {tried} nearest feasible grasps is reachable by IK")


def part_fractions(
    points: np.ndarray, on_part: np.ndarray, rots: np.ndarray, centres: np.ndarray, widths: np.ndarray,
    g: GripperConfig, band: float, chunk: int = 128,
) -> np.ndarray:
    """Per grasp: the share of part points among the object points the finger pads close on
    first (inside the pads' footprint, within ``band`` of each pad's closed-on face, i.e.
    ``|y|`` in [w/2 - band, w/2 + tolerance]); 0 where the pads touch nothing observed."""
    out = np.zeros(len(rots))
    if len(points) == 0:
        return out
    for s in range(0, len(rots), chunk):
        q = to_gripper_frames(points, centres[s : s + chunk], rots[s : s + chunk])
        x, y, z = q[..., 0], q[..., 1], q[..., 2]
        w2 = (widths[s : s + chunk] / 2)[:, None]
        pad = (
            (x <= g.tip_offset) & (x >= g.tip_offset - g.finger_depth) & (np.abs(z) <= g.finger_width / 2)
            & (np.abs(y) >= w2 - band) & (np.abs(y) <= w2 + g.collision_tolerance)
        )
        n = pad.sum(axis=1)
        hit = (pad & on_part[None]).sum(axis=1)
        out[s : s + chunk] = np.where(n > 0, hit / np.maximum(n, 1), 0.0)
    return out
