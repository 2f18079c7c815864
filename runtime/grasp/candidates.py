"""The built-in antipodal grasp sampler on a point cloud (the grasp model is :mod:`runtime.grasp.model`,
the gripper geometry :mod:`runtime.grasp.gripper_geometry`; both re-exported here)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from runtime.grasp.gripper_geometry import (
    bar_rotations,
    collision_counts,
    frames_from_axes,
    pca_frames,
    table_clearance,
    to_gripper_frames,
    unit,
    usable_width,
    voxel_downsample,
)
from runtime.grasp.model import (  # noqa: F401  (re-exported: the grasp model lived here)
    GRASPNET_COLUMNS,
    Grasp,
    GripperConfig,
    from_graspnet,
    orthonormalize,
    to_graspnet,
    to_panda_rotation,
)


@dataclass(frozen=True)
class SamplerConfig:
    """The antipodal sampler: every parameter named, seeded."""

    voxel_size: float = 0.004  # downsampling of the object cloud
    normal_neighbours: int = 12  # k of the PCA neighbourhood for normals
    axis_neighbours: int = 30  # k of the PCA neighbourhood for a part's long axis
    friction_coef: float = 0.6  # friction cone half-angle = atan(mu)
    min_width: float = 0.003
    num_seeds: int = 32
    pairs_per_seed: int = 3  # antipodal partners kept per seed point
    enclosure_axes: int = 4  # horizontal closing axes per seed (first one across the part's long axis)
    # also close vertically (fingers above/below a horizontal bar, e.g. a drawer handle), approaching
    # horizontally from this many directions around the vertical (0 = off)
    vertical_yaws: int = 8
    vertical_tilts_deg: tuple[float, ...] = (0.0, 45.0)  # those approaches also tilted this much downwards
    # ... only for seeds this high above the table (lower, the palm would hit it anyway)
    vertical_min_height: float = 0.04
    # Bars (a local long axis within ``bar_max_slope_deg`` of horizontal: a drawer handle, a door
    # lever, a rail) also get approaches aligned with the bar: horizontal, across it from either
    # side (the collision check drops the side into the face it is mounted on), turned about the
    # vertical by these yaws and tilted downwards by ``bar_tilts_deg``; fingers above and below the
    # bar (these replace the ``vertical_yaws`` approaches for such a seed). Yawed approaches reach a
    # handle whose face is turned away from the robot; tilted ones keep the palm (0.21 m wide along
    # the closing axis) off the table under a low handle.
    bar_yaws_deg: tuple[float, ...] = (0.0, 30.0, -30.0, 60.0, -60.0)
    bar_tilts_deg: tuple[float, ...] = (0.0, 25.0, 45.0)
    bar_max_slope_deg: float = 30.0
    bar_slanted: bool = False  # also the yawed-about-the-vertical frames (:func:`bar_rotations`)
    approach_angles_deg: tuple[float, ...] = (0.0, 30.0, -30.0, 60.0, -60.0)
    focus_fraction: float = 0.7  # share of seeds drawn near p* (the rest uniformly)
    focus_radius: float = 0.03
    grasp_depth: float = 0.015  # grasp centre sits this far below the first surface hit
    # an enclosure candidate whose fingers would hit something at grasp_depth is tried again this
    # shallow (a bar close to the face it is mounted on: the fingertips must stop short of the face)
    fallback_depths: tuple[float, ...] = (0.008,)
    segment_gap: float = 0.008  # a gap this wide along the closing line separates two parts
    min_region_points: int = 4
    table_z: float | None = 0.0  # world z of the table top (None: no table known)
    table_margin: float = 0.004  # finger tips and palm stay this far above the table
    # Single-view occlusion: one view sees only the near side of a part, so along a closing
    # line that runs away from the camera the part's far end is often not observed (a bottle
    # closed front-to-back measures half its diameter, and the back finger would sweep into
    # its hidden half). With a visibility test (``hidden``, from the depth image), each end of
    # the enclosed segment is probed ``occlusion_probe`` beyond it at ``occlusion_samples``
    # depths along the pads; if more than ``occlusion_max_hidden`` of an end's probes lie
    # over ``occlusion_tolerance`` behind an observed surface, the part may go on there
    # unseen and the candidate is dropped.
    occlusion_probe: float = 0.006
    occlusion_samples: int = 4
    occlusion_tolerance: float = 0.01
    occlusion_max_hidden: float = 0.5
    # The enclosed part's outermost observed points must not have normals near-perpendicular to
    # the closing axis (mean |n . closing| at least ``min_antipodal``): pads closing across a flat
    # plate lying on the table (a spatula's head, a fork's tines, a glass's foot) press on its
    # rim and slide off. Not judged where either of those points lies on a face the camera sees
    # nearly head-on (|n . view ray| above ``antipodal_head_on``): such a face shows its extent,
    # not the sides the pads will meet (a bar's top seen from above). Nor where the fingertips
    # reach ``antipodal_min_reach`` or more past either of those points along the approach: a
    # part that tall has sides the pads will meet below the face seen (a box handle's top seen
    # at a slant), a plate lying flat has not. Needs the ``viewpoint``.
    min_antipodal: float = 0.2
    antipodal_head_on: float = 0.97
    antipodal_min_reach: float = 0.01
    # score = w_top * (approach . down) + w_antipodal * (normals along the closing axis)
    #         + w_narrow * (1 - width / usable opening): top-down, antipodal, across the part
    w_top: float = 0.4
    w_antipodal: float = 0.3
    w_narrow: float = 0.3
    chunk: int = 256
    seed: int = 0


# --------------------------------------------------------------------------- the sampler


def sample_antipodal(
    object_points: np.ndarray,
    scene_points: np.ndarray | None = None,
    focus: np.ndarray | None = None,
    up: np.ndarray = np.array([0.0, 0.0, 1.0]),
    cfg: SamplerConfig = SamplerConfig(),
    gripper: GripperConfig = GripperConfig(),
    hidden=None,
    viewpoint: np.ndarray | None = None,
) -> list[Grasp]:
    """Antipodal grasps on a (single-view) object cloud.

    ``hidden`` (optional): ``hidden(points [M, 3]) -> [M]`` metres each point lies behind the
    observed surface (:func:`runtime.grasp.pointcloud.hidden_depth`); with it, candidates
    whose enclosed part may extend unseen past either finger are dropped (``occlusion_*``).
    ``viewpoint`` (optional): the camera's position in the points' frame; without it the
    normals cannot be told from faces seen head-on and ``min_antipodal`` is not applied.

    Seeds are drawn near ``focus`` (p*) and uniformly; per seed, closing axes come from
    antipodal partners (both PCA normals inside the friction cone of the pair axis) and,
    because one view rarely sees both sides of a thin part, from horizontal axes across
    the part's long axis ("enclosure" axes: the fingers' sweep must find the part and
    nothing else). Each axis gets approach directions perpendicular to it, the most
    top-down first. Seeds above ``vertical_min_height`` also get vertical closings with
    horizontal (and tilted) approaches: across the bar when the seed lies on a roughly
    horizontal bar (a drawer handle, a door lever: :func:`bar_rotations`), else from
    ``vertical_yaws`` directions. Every candidate is pushed ``grasp_depth`` past the first
    surface, raised to clear the table, re-centred on the part it encloses, and kept only
    if it is *feasible here*: the enclosed part is between ``min_width`` and the usable
    opening wide, its outermost observed normals are not near-perpendicular to the closing
    axis (``min_antipodal``, judged only on faces not seen head-on, on parts too low for the
    pads to reach past the faces seen), and neither the open fingers (pad and the stretch
    back to the palm) nor the palm would hit an observed point. An enclosure candidate not
    kept at ``grasp_depth`` (typically: its fingertips would hit the face behind a bar) is tried again at each of
    ``fallback_depths``, kept only if the part is thin enough (<= twice that depth) that
    the closing line still passes through its middle. Score in [0, 1]: how top-down
    the approach is, how antipodal the enclosed part's normals are, and how narrow the
    grasp is (across a handle rather than along it), weighted by ``w_*``.
    """
    from scipy.spatial import cKDTree

    rng = np.random.default_rng(cfg.seed)
    up = unit(np.asarray(up, float))
    pts = voxel_downsample(np.asarray(object_points, float), cfg.voxel_size)
    if len(pts) < max(cfg.min_region_points, 3):
        return []
    scene = pts if scene_points is None or len(scene_points) == 0 else voxel_downsample(np.asarray(scene_points, float), cfg.voxel_size)
    normals, _ = pca_frames(pts, cfg.normal_neighbours)
    _, long_axis = pca_frames(pts, cfg.axis_neighbours)
    n = len(pts)

    # -- seeds
    n_seeds = min(cfg.num_seeds, n)
    if focus is not None:
        d2 = ((pts - np.asarray(focus, float)) ** 2).sum(1)
        w = np.exp(-d2 / (2 * cfg.focus_radius**2))
        prob = cfg.focus_fraction * w / max(w.sum(), 1e-12) + (1 - cfg.focus_fraction) / n
        prob /= prob.sum()
    else:
        prob = np.full(n, 1.0 / n)
    seeds = rng.choice(n, n_seeds, replace=False, p=prob)

    # -- closing axes and initial centres
    tree = cKDTree(pts)
    cos_cone = np.cos(np.arctan(cfg.friction_coef))
    axes, centres, kinds, owners = [], [], [], []
    for s in seeds:
        nb = np.array(tree.query_ball_point(pts[s], gripper.max_width), int)
        nb = nb[nb != s]
        if len(nb):
            d = pts[nb] - pts[s]
            dist = np.linalg.norm(d, axis=1)
            a = d / np.maximum(dist, 1e-9)[:, None]
            ok = (
                (dist >= cfg.min_width)
                & (np.abs(a @ normals[s]) >= cos_cone)
                & (np.abs(np.einsum("ij,ij->i", a, normals[nb])) >= cos_cone)
            )
            good = nb[ok]
            if len(good):
                pick = rng.choice(len(good), min(cfg.pairs_per_seed, len(good)), replace=False)
                for j in good[pick]:
                    axes.append(unit(pts[j] - pts[s]))
                    centres.append((pts[j] + pts[s]) / 2)
                    kinds.append(0)
                    owners.append(s)
        # enclosure axes: horizontal, the first across the local long axis
        across = np.cross(up, long_axis[s])
        if np.linalg.norm(across) < 1e-3:
            across = np.cross(up, normals[s])
        if np.linalg.norm(across) < 1e-3:
            across = np.cross(up, np.array([1.0, 0.0, 0.0]))
        across = unit(across)
        other = np.cross(up, across)
        for i in range(cfg.enclosure_axes):
            t = np.pi * i / cfg.enclosure_axes
            axes.append(np.cos(t) * across + np.sin(t) * other)
            centres.append(pts[s])
            kinds.append(1)
            owners.append(s)
    if not axes:
        return []
    axes = np.array(axes)
    centres = np.array(centres)
    kinds = np.array(kinds)
    owners = np.array(owners)
    angles = np.deg2rad(np.array(cfg.approach_angles_deg))
    # sideways fallback approach: away from the robot base (world origin), horizontal
    away = centres.mean(0) - (centres.mean(0) @ up) * up
    away = unit(away) if np.linalg.norm(away) > 1e-6 else np.cross(up, np.array([0.0, 1.0, 0.0]))
    rots = frames_from_axes(axes, up, angles, away)
    na = len(angles)
    centres = np.repeat(centres, na, axis=0)
    kinds = np.repeat(kinds, na)
    owners = np.repeat(owners, na)
    # fingers closing along the (tilted) vertical, approaching horizontally: across the bar for a
    # seed on a horizontal bar, else from ``vertical_yaws`` directions all around
    useeds = np.array(sorted(set(owners.tolist())), int)
    if cfg.table_z is not None:
        useeds = useeds[pts[useeds] @ up - cfg.table_z >= cfg.vertical_min_height]
    world_v = np.zeros((0, 3, 3))
    if cfg.vertical_yaws > 0:
        side = np.cross(up, np.array([1.0, 0.0, 0.0]))
        side = unit(side if np.linalg.norm(side) > 1e-3 else np.cross(up, np.array([0.0, 1.0, 0.0])))
        other = np.cross(side, up)
        vr = []
        for k in range(cfg.vertical_yaws):
            t = 2 * np.pi * k / cfg.vertical_yaws
            h = np.cos(t) * side + np.sin(t) * other
            for tilt in np.deg2rad(cfg.vertical_tilts_deg):
                x = np.cos(tilt) * h - np.sin(tilt) * up
                y = np.sin(tilt) * h + np.cos(tilt) * up
                vr.append(np.stack([x, y, np.cross(x, y)], axis=1))
        world_v = np.array(vr)
    extra_r, extra_c, extra_o = [rots], [centres], [owners]
    for s in useeds:
        br = np.zeros((0, 3, 3))
        if cfg.bar_yaws_deg:
            br = bar_rotations(long_axis[s], up, cfg.bar_yaws_deg, cfg.bar_tilts_deg, cfg.bar_max_slope_deg,
                               slanted=cfg.bar_slanted)
        if not len(br):
            br = world_v
        if len(br):
            extra_r.append(br)
            extra_c.append(np.repeat(pts[s][None], len(br), axis=0))
            extra_o.append(np.full(len(br), s))
    n_old = len(rots)
    rots, centres, owners = np.concatenate(extra_r), np.concatenate(extra_c), np.concatenate(extra_o)
    kinds = np.concatenate([kinds, np.ones(len(rots) - n_old, int)])

    # Evaluate seed by seed on the points near the seed only (bounded cost on big objects).
    scene_tree = cKDTree(scene)
    reach_obj = gripper.max_width + gripper.finger_depth + 2 * cfg.grasp_depth
    reach_scene = np.hypot(gripper.palm_offset + gripper.palm_depth, gripper.palm_width / 2) + reach_obj
    out = []
    for s in np.unique(owners):
        sel = owners == s
        li = np.array(tree.query_ball_point(pts[s], reach_obj), int)
        si = np.array(scene_tree.query_ball_point(pts[s], reach_scene), int)
        r_s, c_s, k_s = rots[sel], centres[sel], kinds[sel]
        res, kept = _evaluate(pts[li], normals[li], scene[si], r_s, c_s, k_s, up, cfg, gripper, cfg.grasp_depth,
                              hidden=hidden, viewpoint=viewpoint)
        out.extend(res)
        for depth in cfg.fallback_depths:
            left = np.setdiff1d(np.nonzero(k_s == 1)[0], kept)
            if not len(left):
                break
            # only while the closing line still passes through the part's middle (a thin bar)
            res, kept2 = _evaluate(pts[li], normals[li], scene[si], r_s[left], c_s[left], k_s[left], up, cfg,
                                   gripper, depth, max_width=2 * depth + cfg.voxel_size, hidden=hidden,
                                   viewpoint=viewpoint)
            out.extend(res)
            kept = np.concatenate([kept, left[kept2]])
    return out


def _end_hidden(centres, rots, lo, hi, x_lo, x_hi, mask, hidden, cfg: SamplerConfig) -> np.ndarray:
    """Per candidate (where ``mask``): whether either end of the enclosed segment [lo, hi]
    (closing-axis offsets from ``centres``, spanning approach offsets [x_lo, x_hi]) may
    continue unseen: most of its probes lie behind an observed surface."""
    out = np.zeros(len(centres), bool)
    idx = np.nonzero(mask)[0]
    t = np.linspace(0.0, 1.0, cfg.occlusion_samples)
    xp = x_lo[idx, None] + t[None] * (x_hi[idx] - x_lo[idx])[:, None]  # [K, S]
    for end in (lo[idx] - cfg.occlusion_probe, hi[idx] + cfg.occlusion_probe):
        probes = (centres[idx, None] + xp[..., None] * rots[idx, None, :, 0]
                  + end[:, None, None] * rots[idx, None, :, 1])  # [K, S, 3]
        behind = np.asarray(hidden(probes.reshape(-1, 3))).reshape(len(idx), -1) > cfg.occlusion_tolerance
        out[idx] |= behind.mean(axis=1) > cfg.occlusion_max_hidden
    return out


def _evaluate(
    pts, normals, scene, rots, centres, kinds, up, cfg: SamplerConfig, g: GripperConfig, depth: float,
    max_width: float | None = None, hidden=None, viewpoint=None,
) -> tuple[list[Grasp], np.ndarray]:
    """Depth, table, enclosure and collision steps for one seed's candidates; returns the
    grasps and the indices (into the inputs) of the candidates they come from."""
    none = (np.zeros(0, int))
    if len(pts) < cfg.min_region_points:
        return [], none
    idx = np.arange(len(rots))
    # -- push enclosure candidates ``depth`` past the first surface on the approach line
    q = to_gripper_frames(pts, centres, rots)
    line = (np.abs(q[..., 1]) <= g.finger_thickness / 2) & (np.abs(q[..., 2]) <= g.finger_width / 2)
    first = np.where(line, q[..., 0], np.inf).min(axis=1)
    first = np.where(np.isfinite(first), first, 0.0)
    shift = np.where(kinds == 1, first + depth, 0.0)
    centres = centres + shift[:, None] * rots[:, :, 0]

    # -- raise to clear the table (along -approach; only when the approach goes downwards)
    if cfg.table_z is not None:
        down = -(rots[:, :, 0] @ up)
        clear = table_clearance(rots, centres, g.max_width, g, cfg.table_z) - cfg.table_margin
        lack = np.where(clear < 0, -clear, 0.0)
        centres = centres - np.where(down > 0.3, lack / np.maximum(down, 1e-3), 0.0)[:, None] * rots[:, :, 0]

    # -- the part between the fingers: the segment of the closing line around the centre
    q = to_gripper_frames(pts, centres, rots)
    x, y, z = q[..., 0], q[..., 1], q[..., 2]
    region = (
        (x <= g.tip_offset)
        & (x >= g.tip_offset - g.finger_depth)
        & (np.abs(z) <= g.finger_width / 2)
        & (np.abs(y) <= g.max_width / 2 + g.open_clearance)
    )
    yv = np.where(region, y, np.nan)
    order = np.argsort(yv, axis=1)  # NaNs last
    ys = np.take_along_axis(yv, order, axis=1)
    cnt = region.sum(axis=1)
    gaps = np.diff(ys, axis=1) > cfg.segment_gap
    seg = np.concatenate([np.zeros((len(ys), 1), int), np.cumsum(gaps, axis=1)], axis=1)
    i0 = np.argmin(np.where(np.isnan(ys), np.inf, np.abs(ys)), axis=1)
    seg0 = seg[np.arange(len(ys)), i0]
    inseg = (seg == seg0[:, None]) & ~np.isnan(ys)
    nseg = inseg.sum(axis=1)
    ok = (cnt >= cfg.min_region_points) & (nseg >= cfg.min_region_points)
    lo = np.where(inseg, ys, np.inf).min(axis=1)
    hi = np.where(inseg, ys, -np.inf).max(axis=1)
    lo, hi = np.where(ok, lo, 0.0), np.where(ok, hi, 0.0)
    # voxel means sit up to half a voxel inside each edge: add it back
    widths = np.where(ok, hi - lo + cfg.voxel_size, np.inf)
    # antipodal quality: normals of the part's two outermost points against the closing axis
    cols = np.arange(ys.shape[1])[None]
    rr = np.arange(len(ys))
    lo_i = np.clip(np.where(inseg, cols, ys.shape[1]).min(axis=1), 0, ys.shape[1] - 1)
    hi_i = np.clip(np.where(inseg, cols, -1).max(axis=1), 0, ys.shape[1] - 1)
    yaxis = rots[:, :, 1]
    n_lo = normals[order[rr, lo_i]]
    n_hi = normals[order[rr, hi_i]]
    quality = np.where(
        ok, (np.abs((n_lo * yaxis).sum(1)) + np.abs((n_hi * yaxis).sum(1))) / 2, 0.0
    )
    keep = np.isfinite(widths) & (widths >= cfg.min_width) & (widths <= usable_width(g))
    if cfg.min_antipodal > 0 and viewpoint is not None:
        judged = np.ones(len(rots), bool)
        xs_end = np.take_along_axis(x, order, axis=1)
        shallow = np.ones(len(rots), bool)
        for end_i, n_end in ((lo_i, n_lo), (hi_i, n_hi)):
            ray = unit(pts[order[rr, end_i]] - np.asarray(viewpoint, float))
            judged &= np.abs((n_end * ray).sum(1)) <= cfg.antipodal_head_on
            shallow &= g.tip_offset - xs_end[rr, end_i] < cfg.antipodal_min_reach
        keep &= ~(judged & shallow) | (quality >= cfg.min_antipodal)
    if max_width is not None:
        keep &= widths <= max_width
    if hidden is not None and cfg.occlusion_samples > 0 and keep.any():
        xs = np.take_along_axis(x, order, axis=1)
        x_lo = np.where(inseg, xs, np.inf).min(axis=1)
        x_hi = np.where(inseg, xs, -np.inf).max(axis=1)
        keep &= ~_end_hidden(centres, rots, lo, hi, x_lo, x_hi, keep, hidden, cfg)
    centres = centres + ((hi + lo) / 2)[:, None] * rots[:, :, 1]
    if not keep.any():
        return [], none
    rots, centres, widths, quality, kinds = rots[keep], centres[keep], widths[keep], quality[keep], kinds[keep]
    idx = idx[keep]

    # -- the open fingers and the palm must not hit observed points
    hits = collision_counts(scene, rots, centres, widths, g, cfg.chunk)
    keep = hits == 0
    rots, centres, widths, quality, kinds = rots[keep], centres[keep], widths[keep], quality[keep], kinds[keep]
    idx = idx[keep]
    top = np.clip(-(rots[:, :, 0] @ up), 0.0, 1.0)
    narrow = np.clip(1.0 - widths / (g.max_width - 2 * g.open_clearance), 0.0, 1.0)
    score = cfg.w_top * top + cfg.w_antipodal * quality + cfg.w_narrow * narrow
    return [
        Grasp(
            rots[i].copy(),
            centres[i].copy(),
            float(widths[i]),
            float(score[i]),
            source="antipodal" if kinds[i] == 0 else "enclosure",
            info={"depth": float(depth), "antipodal": float(quality[i])} if kinds[i] == 1
            else {"antipodal": float(quality[i])},
        )
        for i in range(len(rots))
    ], idx
