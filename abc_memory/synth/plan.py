"""Planning a synthetic grasp clip (pure: no rendering): where the object stands, how the hand reaches,
closes and lifts, frame by frame, from a seed."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from abc_memory.synth import materials as MT
from abc_memory.synth import objects as O
from abc_memory.synth import skin_optics as SO
from abc_memory.synth.clip_config import DISTRACTOR_POOL, ClipConfig
from abc_memory.synth.geometry import look_at, rot_z, slerp, smoothstep, transform
from abc_memory.synth.hand import axis_rotation, close_on_bar, make_hand
from abc_memory.synth.look import Look, object_skin_slots, sample_look


@dataclass
class ClipPlan:
    """Everything sampled for one clip before rendering (deterministic in the clip seed)."""

    spec: O.ObjectSpec
    obj_pose: np.ndarray
    distractors: list[tuple[O.ObjectSpec, np.ndarray]]
    side: str
    palm_grasp: np.ndarray
    closed: np.ndarray
    palm_poses: list[np.ndarray]
    closure: list[float]
    obj_poses: list[np.ndarray]
    joint_q: list[float]
    cams: list[np.ndarray]
    contact_frame: int
    light: dict
    hand: object  # HandModel
    look: Look | None = None
    # the table texture's colours when the table is skin-like: (palette, base colours); None: a print
    table_colours: tuple | None = None
    # what is skin-like in the clip and how each part was painted (gt.json "look")
    look_meta: dict | None = None


def place_target(spec: O.ObjectSpec, side_sign: float, rng) -> np.ndarray:
    """Yaw the object so its held part faces the hand's side (-y world for a right hand)."""
    g = np.array(spec.grasp["center"], float)
    c = np.array(spec.center(), float)
    if spec.category in O.STATIONARY_CATEGORIES:
        yaw = math.pi + rng.uniform(-0.25, 0.25)
    else:
        h = g[:2] - c[:2]
        if spec.category in ("bowl", "frisbee"):
            h = g[:2]
        if np.linalg.norm(h) < 1e-3:
            yaw = rng.uniform(-math.pi, math.pi)
        else:
            want = math.atan2(-side_sign, 0.0) + side_sign * rng.uniform(-0.2, 0.5)
            yaw = want - math.atan2(h[1], h[0])
    R = rot_z(yaw)
    pos = -R @ np.array([c[0], c[1], 0.0])
    return transform(R, pos)


def extent(spec: O.ObjectSpec) -> float:
    """Half the diagonal of the object's bounds (a door handle's door does not count: the handle is the object)."""
    lo, hi = spec.aabb(("object",))
    return float(np.linalg.norm(hi - lo)) / 2


def grasp_frame(spec, obj_pose, mode_dir, side_sign, hand, hcfg, side_deg: float = 40.0):
    """Palm pose that holds the spec's grasp bar, and the finger angles closed on it."""
    g = spec.grasp
    R_o = obj_pose[:3, :3]
    c_w = obj_pose[:3, :3] @ np.array(g["center"]) + obj_pose[:3, 3]
    a_w = R_o @ np.array(g["axis"], float)
    a_w /= np.linalg.norm(a_w)
    d = mode_dir
    if g["mode"] == "front":
        n = R_o @ np.array(g["approach"], float)
        x = R_o @ np.array(g["fingers"], float)
    else:
        if g["mode"] == "top":
            n = np.array([0.0, 0.0, -1.0])
        elif "approach" in g:
            n = R_o @ np.array(g["approach"], float)
        else:
            n = rot_z(side_sign * math.radians(side_deg)) @ d
        n = n - a_w * np.dot(n, a_w)
        n /= np.linalg.norm(n)
        x = np.cross(a_w, n)
        if np.dot(x, d) < 0:
            x = -x
    x = x - n * np.dot(x, n)
    x /= np.linalg.norm(x)
    y = np.cross(n, x)
    R = np.stack([x, y, n], axis=1)
    r = float(g["radius"])
    ph = hand.palm_half
    x_off = ph[0] * hcfg.bar_position
    gap = 0.002
    p = c_w - n * (r + ph[2] + gap) - x * x_off
    closed = close_on_bar(hand, (x_off, 0.0, ph[2] + r + gap), (0.0, 1.0, 0.0), r, float(g["length"]) / 2, hcfg)
    return transform(R, p), closed


def plan_clip(category: str, seed: int, config: ClipConfig = ClipConfig()) -> ClipPlan:
    lc = config.look
    look = sample_look(seed, category, lc)
    stationary = category in O.STATIONARY_CATEGORIES
    rng = np.random.default_rng(seed)
    obj_slots = object_skin_slots(category, stationary) if "object" in look.skin_like_parts else ()
    spec = O.sample_object(category, rng, obj_slots, look.tone, lc.materials)
    side = "left" if rng.uniform() < config.left_hand_prob else "right"
    s = 1.0 if side == "right" else -1.0  # +1: the hand comes from the camera's right (-y world)
    skin = SO.skin_albedo(look.skin, look.illuminant, lc.skin)
    srng = look.paint_rng("sleeve")
    if "sleeve" in look.skin_like_parts:
        sleeve_mat, sleeve = MT.near_tone(lc.sleeve_materials, look.tone, srng, lc.materials)
    else:
        sleeve_mat, sleeve = MT.away_from_skin(lc.sleeve_materials, srng, lc.materials, val=(0.15, 0.7))
    sleeve = tuple(round(float(c), 4) for c in sleeve) + (1.0,)
    hand = make_hand(rng, side, config.hand, skin=tuple(round(c, 4) for c in skin) + (1.0,), sleeve=sleeve)
    obj_pose = place_target(spec, s, rng)
    c_w = obj_pose[:3, :3] @ np.array(spec.center()) + obj_pose[:3, 3]

    # camera: the viewer stands at -x looking along +x
    E = extent(spec)
    th = math.tan(math.radians(config.vfov_deg) / 2)
    dist = float(np.clip(E / (th * config.view_fill), *config.camera_distance)) * rng.uniform(0.95, 1.08)
    el = math.radians(rng.uniform(*(config.stationary_elevation_deg if stationary else config.camera_elevation_deg)))
    az = rng.uniform(-0.2, 0.2)
    target0 = c_w + np.array([0.0, s * -0.02, 0.0])
    eye0 = target0 + dist * np.array([-math.cos(el) * math.cos(az), -math.cos(el) * math.sin(az), math.sin(el)])
    base_cam = look_at(eye0, target0)
    cam_right = base_cam[:3, 0]

    # distractors, away from the hand's path and never in front of the target
    distractors = []
    placed = [(c_w[:2], E)]
    n_d = int(rng.integers(config.n_distractors[0], config.n_distractors[1] + 1))
    pool = [c for c in DISTRACTOR_POOL if c != category]
    skin_distractor = "distractor" in look.skin_like_parts  # the first distractor placed is skin-like
    for _ in range(n_d):
        dslots = ("*",) if skin_distractor else ()
        dspec = O.sample_object(pool[int(rng.integers(len(pool)))], rng, dslots, look.tone, lc.materials)
        dE = extent(dspec)
        for _try in range(30):
            ang = rng.uniform(math.radians(-20), math.radians(150)) * s
            rad = E + dE + rng.uniform(0.03, 0.12)
            pos = c_w[:2] + rad * np.array([math.cos(ang), math.sin(ang)])
            if all(np.linalg.norm(pos - q) > e + dE + 0.02 for q, e in placed):
                yaw = rng.uniform(-math.pi, math.pi)
                R = rot_z(yaw)
                dc = np.array(dspec.center())
                T = transform(R, np.array([pos[0], pos[1], 0.0]) - R @ np.array([dc[0], dc[1], 0.0]))
                distractors.append((dspec, T))
                placed.append((pos, dE))
                skin_distractor = skin_distractor and not dslots
                break

    # hand path
    shoulder = (eye0 + cam_right * config.shoulder_right_m * s - np.array([0, 0, config.shoulder_down_m])
                - base_cam[:3, 2] * np.array([1.0, 1.0, 0.0]) * config.shoulder_back_m)
    d = c_w - shoulder
    d[2] = 0
    d /= np.linalg.norm(d)
    palm_g, closed = grasp_frame(spec, obj_pose, d, s, hand, config.hand, config.side_approach_deg)
    Rg, pg = palm_g[:3, :3], palm_g[:3, 3]
    xg = Rg[:, 0]
    out = cam_right * s
    fwd = base_cam[:3, 2] * np.array([1.0, 1.0, 0.0])
    fwd /= np.linalg.norm(fwd)
    # hover nearer the viewer (lower in the image) and out to the hand's side, not higher: from a head-mounted
    # camera looking down, "higher" projects back onto the object
    if spec.grasp["mode"] == "front":  # a drawer or door faces the viewer: wait below and beside the handle
        p_hover = pg - fwd * config.hover_back_m * 0.5 + out * config.hover_out_m - np.array([0, 0, 0.1])
    else:
        p_hover = pg - fwd * config.hover_back_m + out * config.hover_out_m + np.array([0, 0, config.hover_up_m])
    p_drift = p_hover + (pg - p_hover) * config.drift_fraction
    p_start = p_hover + config.start_fraction * (shoulder - p_hover) + out * 0.05
    R_start = axis_rotation((0, 0, 1), s * 0.5) @ axis_rotation(cam_right, 0.3) @ Rg
    R_hover = axis_rotation((0, 0, 1), s * 0.2) @ Rg

    n = config.n_frames
    lift = rng.uniform(*config.lift_m)
    toward = rng.uniform(*config.toward_m)
    move_vec = np.array([0.0, 0.0, lift]) - base_cam[:3, 2] * np.array([1, 1, 0]) * toward
    tilt = rng.uniform(-0.15, 0.15)
    pull = float(spec.joint["pull"]) if spec.joint else 0.0
    palm_poses, closure, obj_poses, joint_q = [], [], [], []
    contact_frame = None
    for t in range(n):
        f = t / max(n - 1, 1)
        q = 0.0
        if f < config.hover_at:
            u = smoothstep(f / config.hover_at)
            P = transform(slerp(R_start, R_hover, u), p_start + (p_hover - p_start) * (1 - (1 - u) ** 2))
        elif f < config.reach_at:
            u = (f - config.hover_at) / (config.reach_at - config.hover_at)
            P = transform(R_hover, p_hover + (p_drift - p_hover) * u)
        elif f < config.grasp_at:
            u = smoothstep((f - config.reach_at) / (config.grasp_at - config.reach_at))
            P = transform(slerp(R_hover, Rg, u), p_drift + (pg - p_drift) * u)
        else:
            P = palm_g.copy()
        c = 0.08
        if f >= config.grasp_at - 0.04:
            c = 0.08 + 0.92 * smoothstep((f - config.grasp_at + 0.04) / (config.closed_at - config.grasp_at + 0.04))
        if f >= config.closed_at:
            c = 1.0
        m = smoothstep((f - config.move_start) / (config.move_end - config.move_start))
        T_obj = obj_pose
        if m > 0:
            if spec.joint is None:
                Rm = axis_rotation(xg, tilt * m)
                P = transform(Rm @ palm_g[:3, :3], pg + move_vec * m)
                T_obj = P @ np.linalg.inv(palm_g) @ obj_pose
            elif spec.joint["type"] == "prismatic":
                q = pull * m
                axis_w = obj_pose[:3, :3] @ np.array(spec.joint["axis"], float)
                P = transform(palm_g[:3, :3], pg + axis_w * q)
            else:
                q = pull * m
                hinge = obj_pose[:3, :3] @ np.array(spec.joint["origin"]) + obj_pose[:3, 3]
                axis_w = obj_pose[:3, :3] @ np.array(spec.joint["axis"], float)
                H = transform(t=hinge) @ transform(axis_rotation(axis_w, q)) @ transform(t=-hinge)
                P = H @ palm_g
        if contact_frame is None and c >= 1.0:
            contact_frame = t
        palm_poses.append(P)
        closure.append(c)
        obj_poses.append(T_obj)
        joint_q.append(q)

    # head motion: smooth small rotations and translations about the base view
    freqs = rng.uniform(0.15, 0.9, size=(6, 2))
    phases = rng.uniform(0, 2 * math.pi, size=(6, 2))
    amps = rng.uniform(0.5, 1.0, size=(6, 2))
    cams = []
    for t in range(n):
        ts = t / config.fps
        w = (amps * np.sin(2 * math.pi * freqs * ts + phases)).sum(axis=1) / 1.5
        rx, ry, rz = np.radians(config.head_rotation_deg) * w[:3]
        dt = config.head_translation_m * w[3:]
        R_off = axis_rotation((1, 0, 0), rx) @ axis_rotation((0, 1, 0), ry) @ axis_rotation((0, 0, 1), rz * 0.5)
        C = base_cam.copy()
        C[:3, :3] = base_cam[:3, :3] @ R_off
        C[:3, 3] = base_cam[:3, 3] + base_cam[:3, :3] @ dt
        cams.append(C)

    ldir = np.array([rng.uniform(-1, 1), rng.uniform(-1, 1), rng.uniform(0.8, 2.0)])
    # the light's colour is the scene illuminant, applied to the whole frame as the camera records it
    # (look.illuminant.cast, in realism): the renderer's own light stays white
    light = {
        "direction": [round(float(v), 4) for v in ldir / np.linalg.norm(ldir)],
        "color": [1.0, 1.0, 1.0],
        "ambient": round(float(rng.uniform(*config.light_ambient)), 4),
        "diffuse": round(float(rng.uniform(*config.light_diffuse)), 4),
        "specular": round(float(rng.uniform(*config.light_specular)), 4),
    }
    light["illuminant"] = look.illuminant.to_json()
    table_colours, table_info = None, {"material": "print", "skin_like": False}
    if "table" in look.skin_like_parts:
        trng = look.paint_rng("table")
        mat = lc.skin_like_table_materials[int(trng.integers(len(lc.skin_like_table_materials)))]
        pal, base, table_info = MT.table_palette(trng, 24, tone=look.tone, material=mat, config=lc.materials)
        table_colours = (pal, base)
    d_skin = [d for d, _ in distractors if any(v.get("skin_like") for v in d.extra.get("paint", {}).values())]
    realised = tuple(p for p in look.skin_like_parts if p != "distractor" or d_skin)
    look_meta = {
        "skin_like": bool(realised),
        "skin_like_parts": list(realised),
        "skin": look.skin.to_json(),
        "skin_albedo": [round(c, 4) for c in skin],
        "illuminant": look.illuminant.to_json(),
        "table": table_info,
        "sleeve": {"material": sleeve_mat, "skin_like": "sleeve" in realised, "srgb": list(sleeve[:3]),
                   "delta_e": round(MT.tone_distance(sleeve[:3], look.tone, lc.materials), 2)},
        "object": spec.extra.get("paint", {}),
        "distractors": [d.category for d in d_skin],
    }
    return ClipPlan(spec, obj_pose, distractors, side, palm_g, closed, palm_poses, closure, obj_poses, joint_q, cams,
                    contact_frame if contact_frame is not None else n - 1, light, hand, look, table_colours,
                    look_meta)
