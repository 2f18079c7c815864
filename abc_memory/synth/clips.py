"""Synthetic egocentric hand-object clips with ground truth (PyBullet TinyRenderer).

One clip: a textured table (and a wall behind it), one target object and a few
distractors, varied lighting, a skin-coloured articulated hand that enters the
view, approaches without covering the target (>= ~0.7 s at the default 3 s),
closes its fingers on the affordance part (first contact frame F_j), then moves
the object a little (portable) or pulls it (drawer slides, door swings). The
head-mounted camera (456x256, 30 fps) rotates and translates a little; the
scene is a near-planar tabletop so frame-to-frame homographies are well defined.

Layout of ``OUT/<category>/<clip_id>/`` (the contract other parts read):

* ``video.mp4`` (``mp4v``), ``frames/frame_0000000001.jpg`` (1-based), ``video.mcap``
  (``foxglove.CompressedImage`` JSON on ``/camera/image``, per-frame JSON on ``/ground_truth``)
* ``detections.jsonl`` (``FrameDetections.to_line()``, 0-based, every frame) and
  ``detections.pkl`` (EPIC-KITCHENS-100 HOA pickle, normalised boxes, 1-based)
* ``gt.json`` (clip meta), ``gt_frames.jsonl`` (one line per frame)
* ``masks.npz``: uint8 0/1 arrays ``object``, ``affordance``, ``hand`` of shape
  (T, H, W), written with fixed zip timestamps (byte-deterministic); read with
  :func:`abc_memory.synth.gt.load_clip_gt`.

Boxes are ``[x1, y1, x2, y2]`` in continuous pixel coordinates of the mask they
come from: ``x1`` = first column, ``x2`` = last column + 1. ``object_box`` is the
visible object (what the detections carry); ``object_box_amodal`` also covers
what the hand hides (from a second render without the hand).
``object_visible_fraction`` = visible / unoccluded object pixels.
"""

from __future__ import annotations

import math
import tempfile
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from abc_memory.synth import objects as O
from abc_memory.synth.hand import HandConfig, axis_rotation, build_hand, close_on_bar, make_hand, pose_hand

FORMATS = ("mp4", "frames", "mcap")
CLIP_STREAM = 1  # seed stream of clip instances; scenes use another (see scenes.SCENE_STREAM)
DISTRACTOR_POOL = ("bottle", "bowl", "cup", "mug", "wine_glass", "pen", "fork", "toothbrush", "knife", "spatula",
                   "scissors")


@dataclass(frozen=True)
class RealismConfig:
    """Camera artefacts applied to the rendered RGB (masks come from the clean render)."""

    motion_blur_prob: float = 0.12
    motion_blur_px: tuple[int, int] = (3, 9)
    noise_sigma: tuple[float, float] = (1.0, 3.5)
    jpeg_quality: tuple[int, int] = (78, 93)
    exposure_drift: float = 0.12
    exposure_jitter: float = 0.025
    gamma: tuple[float, float] = (0.9, 1.1)


@dataclass(frozen=True)
class ClipConfig:
    """Everything a clip's look and timing depend on; defaults follow EPIC-KITCHENS (456x256, 30 fps)."""

    width: int = 456
    height: int = 256
    fps: float = 30.0
    duration_s: float = 3.0
    vfov_deg: float = 52.0
    near: float = 0.02
    far: float = 8.0
    view_fill: float = 0.62
    camera_distance: tuple[float, float] = (0.5, 1.1)
    camera_elevation_deg: tuple[float, float] = (48.0, 62.0)
    stationary_elevation_deg: tuple[float, float] = (28.0, 40.0)
    head_rotation_deg: float = 2.5
    head_translation_m: float = 0.012
    n_distractors: tuple[int, int] = (2, 3)
    left_hand_prob: float = 0.2
    # timeline, as fractions of the clip: start -> hover (drift) -> reach -> grasp pose -> closed (F_j) -> move
    hover_at: float = 0.3
    reach_at: float = 0.39
    grasp_at: float = 0.47
    closed_at: float = 0.53
    move_start: float = 0.57
    move_end: float = 0.88
    lift_m: tuple[float, float] = (0.035, 0.06)
    toward_m: tuple[float, float] = (0.02, 0.045)
    hover_back_m: float = 0.18
    hover_out_m: float = 0.08
    hover_up_m: float = 0.02
    drift_fraction: float = 0.12
    shoulder_right_m: float = 0.2
    shoulder_down_m: float = 0.45
    shoulder_back_m: float = 0.1
    start_fraction: float = 1.0
    side_approach_deg: float = 40.0
    texture_px: int = 2048
    min_hand_pixels: int = 30
    occlusion_min_fraction: float = 0.01
    light_ambient: tuple[float, float] = (0.45, 0.7)
    light_diffuse: tuple[float, float] = (0.35, 0.6)
    light_specular: tuple[float, float] = (0.05, 0.3)
    hand: HandConfig = field(default_factory=HandConfig)
    realism: RealismConfig = field(default_factory=RealismConfig)

    def __post_init__(self) -> None:
        if self.width < 16 or self.height < 16 or self.fps <= 0 or self.duration_s <= 0:
            raise ValueError(f"clip size/fps/duration must be positive, got {self.width}x{self.height} "
                             f"{self.fps} fps {self.duration_s} s")
        marks = (self.hover_at, self.reach_at, self.grasp_at, self.closed_at, self.move_start, self.move_end)
        if not all(0 < a < b <= 1 for a, b in zip(marks, marks[1:])):
            raise ValueError(f"clip timeline fractions must increase within (0, 1], got {marks}")

    @property
    def n_frames(self) -> int:
        return int(round(self.duration_s * self.fps))

    @property
    def fy(self) -> float:
        return self.height / (2 * math.tan(math.radians(self.vfov_deg) / 2))

    def intrinsics(self) -> dict:
        f = round(self.fy, 6)
        return {"fx": f, "fy": f, "cx": self.width / 2, "cy": self.height / 2}

    def to_json(self) -> dict:
        return O._round_tree(asdict(self))


# ------------------------------------------------------------------------------------------ maths


def _T(R=None, t=None) -> np.ndarray:
    T = np.eye(4)
    if R is not None:
        T[:3, :3] = R
    if t is not None:
        T[:3, 3] = t
    return T


def _rz(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


def _smooth(x: float) -> float:
    x = min(max(x, 0.0), 1.0)
    return x * x * (3 - 2 * x)


def look_at(eye, target, up=(0, 0, 1)) -> np.ndarray:
    """cam_to_world (OpenCV: x right, y down, z forward) of a camera at ``eye`` looking at ``target``."""
    eye, target = np.asarray(eye, float), np.asarray(target, float)
    z = target - eye
    z /= np.linalg.norm(z)
    x = np.cross(z, np.asarray(up, float))
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    return _T(np.stack([x, y, z], axis=1), eye)


def view_matrix(cam_to_world: np.ndarray) -> list[float]:
    """pybullet view matrix (OpenGL, column-major) of an OpenCV cam_to_world."""
    V = np.diag([1.0, -1.0, -1.0, 1.0]) @ np.linalg.inv(cam_to_world)
    return V.T.reshape(-1).tolist()


def projection_matrix(fx, fy, cx, cy, w, h, near, far) -> list[float]:
    P = np.array(
        [
            [2 * fx / w, 0, 1 - 2 * cx / w, 0],
            [0, 2 * fy / h, 2 * cy / h - 1, 0],
            [0, 0, -(far + near) / (far - near), -2 * far * near / (far - near)],
            [0, 0, -1, 0],
        ]
    )
    return P.T.reshape(-1).tolist()


def mask_box(mask: np.ndarray) -> list[float] | None:
    """``[x1, y1, x2, y2]`` of a binary mask (x2, y2 exclusive), or None if empty."""
    ys = np.flatnonzero(mask.any(axis=1))
    if ys.size == 0:
        return None
    xs = np.flatnonzero(mask.any(axis=0))
    return [float(xs[0]), float(ys[0]), float(xs[-1] + 1), float(ys[-1] + 1)]


def _slerp(R0: np.ndarray, R1: np.ndarray, s: float) -> np.ndarray:
    from scipy.spatial.transform import Rotation, Slerp

    rots = Rotation.from_matrix(np.stack([R0, R1]))
    return Slerp([0.0, 1.0], rots)([s]).as_matrix()[0]


# ------------------------------------------------------------------------------------------- plan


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


def _place_target(spec: O.ObjectSpec, side_sign: float, rng) -> np.ndarray:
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
    R = _rz(yaw)
    pos = -R @ np.array([c[0], c[1], 0.0])
    return _T(R, pos)


def _extent(spec: O.ObjectSpec) -> float:
    """Half the diagonal of the object's bounds (a door handle's door does not count: the handle is the object)."""
    lo, hi = spec.aabb(("object",))
    return float(np.linalg.norm(hi - lo)) / 2


def _grasp_frame(spec, obj_pose, mode_dir, side_sign, hand, hcfg, side_deg: float = 40.0):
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
            n = _rz(side_sign * math.radians(side_deg)) @ d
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
    return _T(R, p), closed


def plan_clip(category: str, seed: int, config: ClipConfig = ClipConfig()) -> ClipPlan:
    rng = np.random.default_rng(seed)
    spec = O.sample_object(category, rng)
    side = "left" if rng.uniform() < config.left_hand_prob else "right"
    s = 1.0 if side == "right" else -1.0  # +1: the hand comes from the camera's right (-y world)
    hand = make_hand(rng, side, config.hand)
    obj_pose = _place_target(spec, s, rng)
    c_w = obj_pose[:3, :3] @ np.array(spec.center()) + obj_pose[:3, 3]

    # camera: the viewer stands at -x looking along +x
    stationary = category in O.STATIONARY_CATEGORIES
    E = _extent(spec)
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
    for _ in range(n_d):
        dspec = O.sample_object(pool[int(rng.integers(len(pool)))], rng)
        dE = _extent(dspec)
        for _try in range(30):
            ang = rng.uniform(math.radians(-20), math.radians(150)) * s
            rad = E + dE + rng.uniform(0.03, 0.12)
            pos = c_w[:2] + rad * np.array([math.cos(ang), math.sin(ang)])
            if all(np.linalg.norm(pos - q) > e + dE + 0.02 for q, e in placed):
                yaw = rng.uniform(-math.pi, math.pi)
                R = _rz(yaw)
                dc = np.array(dspec.center())
                T = _T(R, np.array([pos[0], pos[1], 0.0]) - R @ np.array([dc[0], dc[1], 0.0]))
                distractors.append((dspec, T))
                placed.append((pos, dE))
                break

    # hand path
    shoulder = (eye0 + cam_right * config.shoulder_right_m * s - np.array([0, 0, config.shoulder_down_m])
                - base_cam[:3, 2] * np.array([1.0, 1.0, 0.0]) * config.shoulder_back_m)
    d = c_w - shoulder
    d[2] = 0
    d /= np.linalg.norm(d)
    palm_g, closed = _grasp_frame(spec, obj_pose, d, s, hand, config.hand, config.side_approach_deg)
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
            u = _smooth(f / config.hover_at)
            P = _T(_slerp(R_start, R_hover, u), p_start + (p_hover - p_start) * (1 - (1 - u) ** 2))
        elif f < config.reach_at:
            u = (f - config.hover_at) / (config.reach_at - config.hover_at)
            P = _T(R_hover, p_hover + (p_drift - p_hover) * u)
        elif f < config.grasp_at:
            u = _smooth((f - config.reach_at) / (config.grasp_at - config.reach_at))
            P = _T(_slerp(R_hover, Rg, u), p_drift + (pg - p_drift) * u)
        else:
            P = palm_g.copy()
        c = 0.08
        if f >= config.grasp_at - 0.04:
            c = 0.08 + 0.92 * _smooth((f - config.grasp_at + 0.04) / (config.closed_at - config.grasp_at + 0.04))
        if f >= config.closed_at:
            c = 1.0
        m = _smooth((f - config.move_start) / (config.move_end - config.move_start))
        T_obj = obj_pose
        if m > 0:
            if spec.joint is None:
                Rm = axis_rotation(xg, tilt * m)
                P = _T(Rm @ palm_g[:3, :3], pg + move_vec * m)
                T_obj = P @ np.linalg.inv(palm_g) @ obj_pose
            elif spec.joint["type"] == "prismatic":
                q = pull * m
                axis_w = obj_pose[:3, :3] @ np.array(spec.joint["axis"], float)
                P = _T(palm_g[:3, :3], pg + axis_w * q)
            else:
                q = pull * m
                hinge = obj_pose[:3, :3] @ np.array(spec.joint["origin"]) + obj_pose[:3, 3]
                axis_w = obj_pose[:3, :3] @ np.array(spec.joint["axis"], float)
                H = _T(t=hinge) @ _T(axis_rotation(axis_w, q)) @ _T(t=-hinge)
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
    tint = rng.uniform(0.9, 1.0, size=3)
    light = {
        "direction": [round(float(v), 4) for v in ldir / np.linalg.norm(ldir)],
        "color": [round(float(v), 4) for v in tint / tint.max()],
        "ambient": round(float(rng.uniform(*config.light_ambient)), 4),
        "diffuse": round(float(rng.uniform(*config.light_diffuse)), 4),
        "specular": round(float(rng.uniform(*config.light_specular)), 4),
    }
    return ClipPlan(spec, obj_pose, distractors, side, palm_g, closed, palm_poses, closure, obj_poses, joint_q, cams,
                    contact_frame if contact_frame is not None else n - 1, light, hand)


# --------------------------------------------------------------------------------------- realism


def apply_realism(rgb: np.ndarray, t: int, rng: np.random.Generator, state: dict, cfg: RealismConfig,
                  fps: float) -> np.ndarray:
    """Motion blur (some frames), exposure drift and jitter, gamma, sensor noise. Returns uint8 RGB."""
    import cv2

    img = rgb
    if t in state["blurred"]:
        L, ang = state["blurred"][t]
        k = np.zeros((L, L), np.float32)
        c = (L - 1) / 2
        for i in range(L):
            u = i - c
            k[int(round(c + u * math.sin(ang))), int(round(c + u * math.cos(ang)))] = 1.0
        img = cv2.filter2D(img, -1, k / k.sum(), borderType=cv2.BORDER_REFLECT)
    # exposure gain and gamma as one lookup table, then additive sensor noise
    lut = 255.0 * np.power(np.clip(np.arange(256, dtype=np.float64) * state["gain"][t] / 255.0, 0, 1),
                           state["gamma"])
    img = cv2.LUT(img, np.clip(lut + 0.5, 0, 255).astype(np.uint8)).astype(np.float32)
    img += rng.standard_normal(img.shape, dtype=np.float32) * state["sigma"]
    return np.clip(img + 0.5, 0, 255).astype(np.uint8)


def realism_state(n: int, fps: float, rng: np.random.Generator, cfg: RealismConfig) -> dict:
    blurred = {}
    for t in range(n):
        if rng.uniform() < cfg.motion_blur_prob:
            L = int(rng.integers(cfg.motion_blur_px[0], cfg.motion_blur_px[1] + 1)) | 1
            blurred[t] = (L, float(rng.uniform(0, math.pi)))
    f, ph = rng.uniform(0.1, 0.4), rng.uniform(0, 2 * math.pi)
    gain = [
        float(math.exp(cfg.exposure_drift * math.sin(2 * math.pi * f * t / fps + ph) + cfg.exposure_jitter * rng.normal()))
        for t in range(n)
    ]
    return {
        "blurred": blurred,
        "gain": gain,
        "gamma": float(rng.uniform(*cfg.gamma)),
        "sigma": float(rng.uniform(*cfg.noise_sigma)),
        "jpeg_quality": int(rng.integers(cfg.jpeg_quality[0], cfg.jpeg_quality[1] + 1)),
    }


# ------------------------------------------------------------------------------------------ render


class _World:
    """One pybullet client holding a clip's static scene, the object, distractors and the hand."""

    def __init__(self, plan: ClipPlan, config: ClipConfig, rng: np.random.Generator, tmp: Path) -> None:
        import pybullet as p

        from abc_memory.synth.textures import make_texture, save_texture, textured_quad

        self.p = p
        self.cid = p.connect(p.DIRECT)
        kw = {"physicsClientId": self.cid}
        tp = config.texture_px
        table_tex = save_texture(make_texture(rng, tp, tp), tmp / "table.png")
        wall_tex = save_texture(make_texture(rng, tp // 2, tp // 4, density=0.8), tmp / "wall.png")
        c = plan.obj_pose[:3, 3]
        x0, x1, y0, y1 = c[0] - 1.5, c[0] + 2.5, c[1] - 2.5, c[1] + 2.5
        self.table = textured_quad(self.cid, np.array([[x0, y0, 0], [x1, y0, 0], [x1, y1, 0], [x0, y1, 0]]),
                                   table_tex)
        self.wall = textured_quad(self.cid, np.array([[x1, y1, -0.8], [x1, y0, -0.8], [x1, y0, 2.5],
                                                      [x1, y1, 2.5]]), wall_tex)
        self.obj = O.spawn_object(plan.spec, self.cid, plan.obj_pose[:3, 3], O.matrix_to_quat(plan.obj_pose[:3, :3]),
                                  fixed=True, collision=False)
        self.distractors = []
        for dspec, T in plan.distractors:
            self.distractors.append(O.spawn_object(dspec, self.cid, T[:3, 3], O.matrix_to_quat(T[:3, :3]),
                                                   fixed=True, collision=False))
        self.hand_model = plan.hand
        self.hand = build_hand(self.hand_model, self.cid)
        self.hand_links = np.array(self.hand_model.hand_links)
        self._hidden = False
        self.kw = kw
        intr = config.intrinsics()
        self.proj = projection_matrix(intr["fx"], intr["fy"], intr["cx"], intr["cy"], config.width, config.height,
                                      config.near, config.far)

    def pose(self, plan: ClipPlan, t: int, hide_hand: bool = False, no_hand: bool = False) -> None:
        """Pose frame ``t``; ``hide_hand`` also moves table and wall away (they never hide the object,
        and without them the extra occlusion render costs a fraction of a full one); ``no_hand`` moves the
        hand out of the scene only (the scene before the hand comes, for idle stretches)."""
        p = self.p
        far = [0, 0, -50] if hide_hand else [0, 0, 0]
        if hide_hand or self._hidden:
            p.resetBasePositionAndOrientation(self.table, far, [0, 0, 0, 1], **self.kw)
            p.resetBasePositionAndOrientation(self.wall, far, [0, 0, 0, 1], **self.kw)
            self._hidden = hide_hand
        if hide_hand or no_hand:
            p.resetBasePositionAndOrientation(self.hand, [0, 0, -50], [0, 0, 0, 1], **self.kw)
        else:
            pose_hand(self.hand, self.cid, plan.palm_poses[t], plan.closed * plan.closure[t])
        T = plan.obj_poses[t]
        p.resetBasePositionAndOrientation(self.obj.body_id, T[:3, 3].tolist(), list(O.matrix_to_quat(T[:3, :3])),
                                          **self.kw)
        if self.obj.joint_index is not None:
            p.resetJointState(self.obj.body_id, self.obj.joint_index, plan.joint_q[t], **self.kw)

    def render(self, cam: np.ndarray, config: ClipConfig, light: dict, seg: bool = True):
        p = self.p
        flags = p.ER_SEGMENTATION_MASK_OBJECT_AND_LINKINDEX if seg else p.ER_NO_SEGMENTATION_MASK
        _, _, rgba, depth, segm = p.getCameraImage(
            config.width, config.height, view_matrix(cam), self.proj, renderer=p.ER_TINY_RENDERER, flags=flags,
            lightDirection=light["direction"], lightColor=light["color"], lightAmbientCoeff=light["ambient"],
            lightDiffuseCoeff=light["diffuse"], lightSpecularCoeff=light["specular"], shadow=0, **self.kw)
        rgb = np.asarray(rgba, np.uint8).reshape(config.height, config.width, 4)[..., :3]
        return rgb, np.asarray(segm, np.int32).reshape(config.height, config.width)

    def masks(self, segm: np.ndarray):
        valid = segm >= 0
        uid = np.where(valid, segm & ((1 << 24) - 1), -1)
        link = np.where(valid, (segm >> 24) - 1, -2)
        on_obj = uid == self.obj.body_id
        obj = on_obj & np.isin(link, self.obj.object_links)
        aff = on_obj & np.isin(link, self.obj.affordance_links)
        hand = (uid == self.hand) & np.isin(link, self.hand_links)
        dis = [uid == d.body_id for d in self.distractors]
        return obj, aff, hand, dis

    def close(self) -> None:
        self.p.disconnect(self.cid)


def _r3(v) -> list[float]:
    return [round(float(x), 3) for x in v]


def render_clip(category: str, seed: int, clip_dir: Path, clip_id: str, formats=FORMATS,
                config: ClipConfig = ClipConfig()) -> Path:
    """Render one clip and write its files (see the module docstring for the layout)."""
    import cv2

    from abc_memory.detections.hoa_proto import dump_pickle, encode_frame
    from abc_memory.detections.types import FrameDetections, HandDetection, ObjectDetection
    from abc_memory.synth.writers import (
        McapWriter,
        Mp4Writer,
        dumps,
        frame_name,
        write_json,
        write_lines,
        write_npz_deterministic,
    )

    formats = tuple(formats)
    bad = [f for f in formats if f not in FORMATS]
    if bad:
        raise ValueError(f"unknown clip format(s) {bad}; choose from {FORMATS}")
    plan = plan_clip(category, seed, config)
    rng = np.random.default_rng([seed, 7])
    real = realism_state(config.n_frames, config.fps, rng, config.realism)
    clip_dir.mkdir(parents=True, exist_ok=True)
    W, H, n = config.width, config.height, config.n_frames
    masks = {k: np.zeros((n, H, W), np.uint8) for k in ("object", "affordance", "hand")}
    gt_lines, det_lines, pkl = [], [], []
    mp4 = Mp4Writer(clip_dir / "video.mp4", config.fps, W, H) if "mp4" in formats else None
    mcap = McapWriter(clip_dir / "video.mcap", config.fps) if "mcap" in formats else None
    if "frames" in formats:
        (clip_dir / "frames").mkdir(exist_ok=True)
    state = "portable_object" if plan.spec.contact_type == "portable" else "stationary_object"
    jpeg_params = [int(cv2.IMWRITE_JPEG_QUALITY), real["jpeg_quality"]]
    with tempfile.TemporaryDirectory(prefix="robo_abc_synth_") as tmp:
        world = _World(plan, config, np.random.default_rng([seed, 3]), Path(tmp))
        try:
            for t in range(n):
                world.pose(plan, t)
                rgb, segm = world.render(plan.cams[t], config, plan.light)
                obj, aff, hand, dis = world.masks(segm)
                hbox = mask_box(hand) if int(hand.sum()) >= config.min_hand_pixels else None
                obox = mask_box(obj)
                vis_px = int(obj.sum())
                frac, occl, amodal = 1.0, False, obox
                if hbox is not None and (obox is None or _overlap(hbox, obox, 4)):
                    # render again without the hand: what of the object does the hand hide?
                    world.pose(plan, t, hide_hand=True)
                    _, segm2 = world.render(plan.cams[t], config, plan.light)
                    full_mask = world.masks(segm2)[0]
                    full = int(full_mask.sum())
                    amodal = mask_box(full_mask)
                    frac = vis_px / full if full else 0.0
                    occl = (full - vis_px) > config.occlusion_min_fraction * full
                truncated = obox is not None and (obox[0] <= 0 or obox[1] <= 0 or obox[2] >= W or obox[3] >= H)
                masks["object"][t], masks["affordance"][t], masks["hand"][t] = obj, aff, hand
                cstate = state if t >= plan.contact_frame else "no_contact"
                cam = plan.cams[t]
                To = plan.obj_poses[t]
                gt = {
                    "frame": t,
                    "hand_box": hbox,
                    "hand_side": plan.side,
                    "contact_state": cstate,
                    "object_box": obox,
                    "object_visible_fraction": round(float(frac), 4),
                    "hand_occludes_object": bool(occl),
                    "object_truncated": bool(truncated),
                    "affordance_box": mask_box(aff),
                    "object_box_amodal": amodal,
                    "cam_to_world": [[round(float(v), 6) for v in row] for row in cam],
                    "object_position": [round(float(v), 6) for v in To[:3, 3]],
                    "object_orientation": [round(v, 6) for v in O.matrix_to_quat(To[:3, :3])],
                    "joint_position": round(float(plan.joint_q[t]), 6),
                    "finger_closure": round(float(plan.closure[t]), 4),
                    "blurred": t in real["blurred"],
                }
                gt_lines.append(dumps(gt))
                hands = ()
                if hbox is not None:
                    off = (0.0, 0.0)
                    if obox is not None:
                        off = ((obox[0] + obox[2] - hbox[0] - hbox[2]) / 2, (obox[1] + obox[3] - hbox[1] - hbox[3]) / 2)
                    hands = (HandDetection(tuple(hbox), 1.0, plan.side, cstate, off),)
                objs = [ObjectDetection(tuple(obox), 1.0)] if obox is not None else []
                for dm in dis:
                    db = mask_box(dm)
                    if db is not None and int(dm.sum()) >= config.min_hand_pixels:
                        objs.append(ObjectDetection(tuple(db), 1.0))
                det = FrameDetections(frame=t, width=W, height=H, hands=hands, objects=tuple(objs))
                det_lines.append(det.to_line())
                pkl.append(encode_frame(det, clip_id))

                img = apply_realism(rgb, t, rng, real, config.realism, config.fps)
                bgr = cv2.cvtColor(img, cv2.COLOR_RGB2BGR)
                if "frames" in formats or mcap is not None:
                    ok, buf = cv2.imencode(".jpg", bgr, jpeg_params)
                    if not ok:
                        raise RuntimeError("JPEG encoding failed")
                    jpeg = buf.tobytes()
                    if "frames" in formats:
                        (clip_dir / "frames" / frame_name(t)).write_bytes(jpeg)
                    if mcap is not None:
                        mcap.write_image(t, jpeg)
                        mcap.write_gt(t, gt_lines[-1])
                if mp4 is not None:
                    mp4.write(bgr)
        finally:
            world.close()
            if mp4 is not None:
                mp4.close()
            if mcap is not None:
                mcap.close()

    write_lines(clip_dir / "detections.jsonl", det_lines)
    dump_pickle(pkl, clip_dir / "detections.pkl")
    write_lines(clip_dir / "gt_frames.jsonl", gt_lines)
    write_npz_deterministic(clip_dir / "masks.npz", masks)
    hm = plan.hand
    meta = {
        "clip_id": clip_id,
        "category": category,
        "seed": int(seed),
        "fps": config.fps,
        "width": W,
        "height": H,
        "n_frames": n,
        "intrinsics": config.intrinsics(),
        "affordance_part": plan.spec.affordance_part,
        "contact_type": plan.spec.contact_type,
        "contact_events": [{"start_frame": plan.contact_frame, "end_frame": n - 1, "side": plan.side,
                            "state": state}],
        "object_spec": plan.spec.to_json(),
        "realism": {
            "jpeg_quality": real["jpeg_quality"],
            "noise_sigma": round(real["sigma"], 4),
            "gamma": round(real["gamma"], 4),
            "blurred_frames": sorted(real["blurred"]),
            "exposure_gain": [round(g, 4) for g in real["gain"]],
        },
        "hand": hm.to_json(),
        "light": plan.light,
        "distractors": [{"category": d.category, "position": _r3(T[:3, 3])} for d, T in plan.distractors],
        "formats": [f for f in FORMATS if f in formats],
        "files": {"masks": "masks.npz", "frames": "frames/frame_{:010d}.jpg (1-based)"},
        "config": config.to_json(),
    }
    write_json(clip_dir / "gt.json", meta)
    return clip_dir


def clip_jpeg_quality(seed: int, config: ClipConfig = ClipConfig()) -> int:
    """The JPEG quality ``render_clip(..., seed)`` writes its frames with."""
    return realism_state(config.n_frames, config.fps, np.random.default_rng([seed, 7]), config.realism)["jpeg_quality"]


def render_idle(category: str, seed: int, n: int, config: ClipConfig = ClipConfig()):
    """``n`` frames of a clip's scene before the hand comes, for the idle stretch before the clip
    (``abc_memory.synth.recording``); their JPEG quality is the clip's, ``clip_jpeg_quality(seed)``.

    The same table, object, distractors and light as ``render_clip(category, seed)``; no hand; the
    camera runs the clip's head motion backwards from frame ``n - 1`` to frame 0, so the last idle
    frame has the clip's first camera pose. Returns ``(rgb frames, [[object boxes] per frame])``; the
    first box of each frame is the target (``None`` when it is not in view), then the distractors.
    """
    plan = plan_clip(category, seed, config)
    n = max(1, min(int(n), config.n_frames))
    # the clip's own camera artefacts (gamma, noise level, the exposure of its first frame), so the cut
    # from the idle stretch into the clip shows no jump; blur and noise are drawn anew
    clip_real = realism_state(config.n_frames, config.fps, np.random.default_rng([seed, 7]), config.realism)
    rng = np.random.default_rng([seed, 11])
    real = {**realism_state(n, config.fps, rng, config.realism), "gamma": clip_real["gamma"],
            "sigma": clip_real["sigma"], "gain": [clip_real["gain"][0]] * n,
            "jpeg_quality": clip_real["jpeg_quality"]}
    frames, boxes = [], []
    with tempfile.TemporaryDirectory(prefix="robo_abc_idle_") as tmp:
        world = _World(plan, config, np.random.default_rng([seed, 3]), Path(tmp))
        try:
            for i in range(n):
                world.pose(plan, 0, no_hand=True)
                rgb, segm = world.render(plan.cams[n - 1 - i], config, plan.light)
                obj, _aff, _hand, dis = world.masks(segm)
                frame_boxes = [mask_box(obj)]
                frame_boxes += [mask_box(dm) for dm in dis if int(dm.sum()) >= config.min_hand_pixels]
                boxes.append(frame_boxes)
                frames.append(apply_realism(rgb, i, rng, real, config.realism, config.fps))
        finally:
            world.close()
    return frames, boxes


def _overlap(a, b, pad: float) -> bool:
    return not (a[2] + pad < b[0] or b[2] + pad < a[0] or a[3] + pad < b[1] or b[3] + pad < a[1])


def clip_seed(seed: int, category: str, index: int) -> int:
    """The seed of clip ``index`` of ``category``: independent of which other categories are asked for."""
    ss = np.random.SeedSequence([int(seed), CLIP_STREAM, O.ALL_CATEGORIES.index(category), int(index)])
    return int(ss.generate_state(1)[0])


def generate_clips(out, categories, per_category: int, seed: int, formats=FORMATS,
                   config: ClipConfig = ClipConfig(), progress=None) -> list[Path]:
    """Render ``per_category`` clips of each category under ``out`` and write ``out/index.json``."""
    from abc_memory.synth.writers import write_json

    out = Path(out)
    cats = [O.check_category(c) for c in categories]
    if per_category < 1:
        raise ValueError(f"per_category must be >= 1, got {per_category}")
    out.mkdir(parents=True, exist_ok=True)
    paths, entries = [], []
    for cat in cats:
        for i in range(per_category):
            clip_id = f"{cat}_{i:03d}"
            d = render_clip(cat, clip_seed(seed, cat, i), out / cat / clip_id, clip_id, formats, config)
            paths.append(d)
            entries.append({"clip_id": clip_id, "category": cat, "path": f"{cat}/{clip_id}"})
            if progress is not None:
                progress(clip_id)
    write_json(out / "index.json", {"kind": "clips", "seed": int(seed), "per_category": per_category,
                                    "categories": cats, "clips": entries})
    return paths
