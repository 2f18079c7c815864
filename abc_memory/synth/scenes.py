"""Robot-view RGB-D scenes: one object on a table in front of a Franka Panda, seen by a fixed camera.

World frame (shared with the grasp runtime): z up, the table top at z = 0, the
Franka base at (0, 0, 0) facing +x (not rendered). The object rests on the table
at x in [0.45, 0.65], y in [-0.15, 0.15]; portable objects are dropped and
settled with physics so the saved pose is stable; drawers and door handles are
fixed, their front turned 15-35 degrees sideways from facing the robot, and seen by a
camera beside the robot's base (over its shoulder, on the side the front turns to),
since a robot opens a drawer or a door from the side its handle is on. Otherwise the
camera sits at about (1.1, 0, 0.6), across the table from the robot, looking at
(0.55, 0, 0.05).

Layout of ``OUT/<category>/<scene_id>/``: ``rgb.png``, ``depth.npy`` (float32,
metres along the optical axis), ``camera.json`` (intrinsics, OpenCV
``cam_to_world``, pybullet view/projection matrices, near/far), ``object.json``
(category, affordance part, ObjectSpec json, position, orientation xyzw, fixed),
``object_mask.png`` and ``affordance_mask.png`` (0/255), ``box.json``,
``scene.json``. Plus ``OUT/agd20k/`` (AGD20K layout: egocentric images, Gaussian
heat-map GT, boxes.json) and ``OUT/index.json``.
"""

from __future__ import annotations

import json
import math
import tempfile
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from abc_memory.errors import InputError
from abc_memory.synth import objects as O

SCENE_STREAM = 2  # clips use stream 1: scene instances never repeat clip instances


@dataclass(frozen=True)
class SceneConfig:
    width: int = 640
    height: int = 480
    vfov_deg: float = 45.0
    near: float = 0.05
    far: float = 4.0
    camera_eye: tuple[float, float, float] = (1.1, 0.0, 0.6)
    camera_target: tuple[float, float, float] = (0.55, 0.0, 0.05)
    eye_jitter_m: float = 0.03
    target_jitter_m: float = 0.015
    x_range: tuple[float, float] = (0.45, 0.65)
    y_range: tuple[float, float] = (-0.15, 0.15)
    # drawers and doors: the front faces the robot (-x), turned this far towards the camera's side,
    # and the camera sits beside the robot's base (y mirrored to that side), looking at the handle
    stationary_yaw_deg: tuple[float, float] = (15.0, 35.0)
    stationary_camera_eye: tuple[float, float, float] = (-0.05, 0.4, 0.75)
    settle_steps: int = 360
    physics_hz: float = 240.0
    texture_px: int = 1024
    agd_sigma_px: float = 9.0
    light_ambient: tuple[float, float] = (0.45, 0.7)
    light_diffuse: tuple[float, float] = (0.35, 0.6)
    light_specular: tuple[float, float] = (0.05, 0.3)
    table_extent: tuple[float, float, float, float] = field(default=(-0.4, 1.8, -1.2, 1.2))

    @property
    def fy(self) -> float:
        return self.height / (2 * math.tan(math.radians(self.vfov_deg) / 2))


@dataclass
class Scene:
    scene_id: str
    path: Path
    rgb: np.ndarray
    depth: np.ndarray
    camera: dict
    object: dict
    object_mask: np.ndarray
    affordance_mask: np.ndarray
    box: list[float]
    meta: dict

    @property
    def spec(self) -> O.ObjectSpec:
        return O.ObjectSpec.from_json(self.object["spec"])


def scene_seed(seed: int, category: str, index: int) -> int:
    ss = np.random.SeedSequence([int(seed), SCENE_STREAM, O.ALL_CATEGORIES.index(category), int(index)])
    return int(ss.generate_state(1)[0])


def _settle(spec: O.ObjectSpec, pos, orn, config: SceneConfig) -> tuple[list[float], list[float]]:
    """Drop a portable object on a table and let it come to rest (its own pybullet client)."""
    import pybullet as p

    cid = p.connect(p.DIRECT)
    kw = {"physicsClientId": cid}
    try:
        p.setGravity(0, 0, -9.81, **kw)
        p.setTimeStep(1.0 / config.physics_hz, **kw)
        col = p.createCollisionShape(p.GEOM_BOX, halfExtents=[2, 2, 0.025], **kw)
        table = p.createMultiBody(0, col, -1, [0.5, 0, -0.025], **kw)
        p.changeDynamics(table, -1, lateralFriction=1.0, **kw)
        body = O.spawn_object(spec, cid, pos, orn, fixed=False).body_id
        for _ in range(config.settle_steps):
            p.stepSimulation(**kw)
        pos, orn = p.getBasePositionAndOrientation(body, **kw)
        return list(pos), list(orn)
    finally:
        p.disconnect(cid)


def render_scene(category: str, seed: int, scene_dir: Path, scene_id: str, config: SceneConfig = SceneConfig()):
    import cv2
    import pybullet as p

    from abc_memory.synth.clips import look_at, mask_box, projection_matrix, view_matrix
    from abc_memory.synth.textures import make_texture, save_texture, textured_quad
    from abc_memory.synth.writers import write_json

    rng = np.random.default_rng(seed)
    spec = O.sample_object(category, rng)
    x = float(rng.uniform(*config.x_range))
    y = float(rng.uniform(*config.y_range))
    c = np.array(spec.center())
    side = 1.0
    if spec.fixed:
        side = 1.0 if rng.uniform() < 0.5 else -1.0
        # the front (object +x) faces -x, towards the robot, turned towards the camera's side (+-y)
        yaw = math.pi - side * math.radians(float(rng.uniform(*config.stationary_yaw_deg)))
    else:
        yaw = float(rng.uniform(-math.pi, math.pi))
        h = np.array(spec.grasp["center"][:2]) - c[:2]
        if category in ("mug", "pan") and np.linalg.norm(h) > 1e-3:
            # turn the handle towards the camera side (within +-70 degrees) so the part is in view
            yaw = float(rng.uniform(-1.2, 1.2)) - math.atan2(h[1], h[0])
    R = np.array([[math.cos(yaw), -math.sin(yaw), 0], [math.sin(yaw), math.cos(yaw), 0], [0, 0, 1]])
    pos = np.array([x, y, 0.0]) - R @ np.array([c[0], c[1], 0.0])
    orn = O.matrix_to_quat(R)
    if not spec.fixed:
        pos[2] = 0.003
        spos, sorn = _settle(spec, pos.tolist(), list(orn), config)
        # keep where physics put it to rest, but bring the centre back to the sampled spot
        Rs = O.quat_to_matrix(sorn)
        cw = Rs @ c + np.array(spos)
        spos = [spos[0] + x - cw[0], spos[1] + y - cw[1], spos[2]]
        pos, orn = np.array(spos), tuple(sorn)
    if spec.fixed:
        ex, ey, ez = config.stationary_camera_eye
        eye = np.array([ex, side * ey, ez]) + rng.uniform(-1, 1, 3) * config.eye_jitter_m
        handle = O.quat_to_matrix(orn) @ np.array(spec.grasp["center"], float) + pos
        target = handle + rng.uniform(-1, 1, 3) * config.target_jitter_m
    else:
        eye = np.array(config.camera_eye) + rng.uniform(-1, 1, 3) * config.eye_jitter_m
        target = np.array(config.camera_target) + rng.uniform(-1, 1, 3) * config.target_jitter_m
    cam = look_at(eye, target)
    fy = config.fy
    W, H = config.width, config.height
    intr = {"fx": round(fy, 6), "fy": round(fy, 6), "cx": W / 2, "cy": H / 2}
    view = view_matrix(cam)
    proj = projection_matrix(fy, fy, W / 2, H / 2, W, H, config.near, config.far)
    ldir = np.array([rng.uniform(-1, 1), rng.uniform(-1, 1), rng.uniform(0.8, 2.0)])
    light = {"direction": (ldir / np.linalg.norm(ldir)).round(4).tolist(), "ambient": round(float(rng.uniform(
        *config.light_ambient)), 4), "diffuse": round(float(rng.uniform(*config.light_diffuse)), 4),
        "specular": round(float(rng.uniform(*config.light_specular)), 4)}
    cid = p.connect(p.DIRECT)
    kw = {"physicsClientId": cid}
    try:
        with tempfile.TemporaryDirectory(prefix="robo_abc_scene_") as tmp:
            trng = np.random.default_rng([seed, 3])
            tex = save_texture(make_texture(trng, config.texture_px, config.texture_px), Path(tmp) / "table.png")
            floor = save_texture(make_texture(trng, 512, 512, density=0.6), Path(tmp) / "floor.png")
            x0, x1, y0, y1 = config.table_extent
            textured_quad(cid, np.array([[x0, y0, 0], [x1, y0, 0], [x1, y1, 0], [x0, y1, 0]]), tex)
            textured_quad(cid, np.array([[-3, -3, -0.75], [4, -3, -0.75], [4, 3, -0.75], [-3, 3, -0.75]]), floor)
            obj = O.spawn_object(spec, cid, pos.tolist(), list(orn), fixed=True, collision=False)
            _, _, rgba, depth_buf, segm = p.getCameraImage(
                W, H, view, proj, renderer=p.ER_TINY_RENDERER, flags=p.ER_SEGMENTATION_MASK_OBJECT_AND_LINKINDEX,
                lightDirection=light["direction"], lightAmbientCoeff=light["ambient"],
                lightDiffuseCoeff=light["diffuse"], lightSpecularCoeff=light["specular"], shadow=0, **kw)
    finally:
        p.disconnect(cid)
    rgb = np.asarray(rgba, np.uint8).reshape(H, W, 4)[..., :3]
    zb = np.asarray(depth_buf, np.float32).reshape(H, W)
    n, f = config.near, config.far
    depth = (f * n / (f - (f - n) * zb)).astype(np.float32)
    segm = np.asarray(segm, np.int32).reshape(H, W)
    valid = segm >= 0
    uid = np.where(valid, segm & ((1 << 24) - 1), -1)
    link = np.where(valid, (segm >> 24) - 1, -2)
    on = uid == obj.body_id
    om = on & np.isin(link, obj.object_links)
    am = on & np.isin(link, obj.affordance_links)
    box = mask_box(om)
    if box is None or not am.any():
        raise RuntimeError(f"scene {scene_id}: the object or its {spec.affordance_part} is not in view")

    scene_dir.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(scene_dir / "rgb.png"), cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
    np.save(scene_dir / "depth.npy", depth)
    cv2.imwrite(str(scene_dir / "object_mask.png"), om.astype(np.uint8) * 255)
    cv2.imwrite(str(scene_dir / "affordance_mask.png"), am.astype(np.uint8) * 255)
    camera = {"width": W, "height": H, **intr,
              "cam_to_world": [[round(float(v), 6) for v in row] for row in cam],
              "view_matrix": [round(float(v), 7) for v in view],
              "projection_matrix": [round(float(v), 7) for v in proj],
              "near": config.near, "far": config.far}
    write_json(scene_dir / "camera.json", camera)
    write_json(scene_dir / "object.json", {
        "category": category, "affordance_part": spec.affordance_part, "spec": spec.to_json(),
        "position": [round(float(v), 6) for v in pos], "orientation": [round(float(v), 6) for v in orn],
        "fixed": bool(spec.fixed)})
    write_json(scene_dir / "box.json", {"box": box})
    write_json(scene_dir / "scene.json", {
        "scene_id": scene_id, "category": category, "seed": int(seed), "table_height": 0.0,
        "table_extent": list(config.table_extent), "robot_base": [0.0, 0.0, 0.0], "robot_facing": [1.0, 0.0, 0.0],
        "light": light, "config": O.round_tree(asdict(config))})
    return scene_dir, rgb, am, box


def agd_heatmap(aff_mask: np.ndarray, sigma: float) -> np.ndarray:
    """AGD20K-style GT: the part mask blurred with a Gaussian, scaled to a peak of 255."""
    import cv2

    h = cv2.GaussianBlur(aff_mask.astype(np.float32), (0, 0), sigma)
    m = float(h.max())
    return np.zeros_like(h, np.uint8) if m <= 0 else np.clip(np.round(h / m * 255.0), 0, 255).astype(np.uint8)


def generate_scenes(out, categories, per_category: int, seed: int, config: SceneConfig = SceneConfig(),
                    progress=None) -> list[Path]:
    """Render ``per_category`` scenes per category under ``out`` with the AGD20K export and index.json."""
    import cv2

    from abc_memory.synth.writers import write_json

    out = Path(out)
    cats = [O.check_category(c) for c in categories]
    if per_category < 1:
        raise ValueError(f"per_category must be >= 1, got {per_category}")
    paths, entries, boxes = [], [], {}
    for cat in cats:
        for i in range(per_category):
            sid = f"{cat}_s{i:03d}"
            d, rgb, am, box = render_scene(cat, scene_seed(seed, cat, i), out / cat / sid, sid, config)
            ego = out / "agd20k" / "egocentric" / "hold" / cat
            gtd = out / "agd20k" / "GT" / "hold" / cat
            ego.mkdir(parents=True, exist_ok=True)
            gtd.mkdir(parents=True, exist_ok=True)
            cv2.imwrite(str(ego / f"{sid}.jpg"), cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR),
                        [int(cv2.IMWRITE_JPEG_QUALITY), 95])
            cv2.imwrite(str(gtd / f"{sid}.png"), agd_heatmap(am, config.agd_sigma_px))
            boxes[f"hold/{cat}/{sid}.jpg"] = box
            paths.append(d)
            entries.append({"scene_id": sid, "category": cat, "path": f"{cat}/{sid}"})
            if progress is not None:
                progress(sid)
    write_json(out / "agd20k" / "boxes.json", dict(sorted(boxes.items())))
    write_json(out / "index.json", {"kind": "scenes", "seed": int(seed), "per_category": per_category,
                                    "categories": cats, "scenes": entries})
    return paths


def _read_json(p: Path) -> dict:
    try:
        return json.loads(p.read_text())
    except (OSError, ValueError) as exc:
        raise InputError(f"cannot read {p}: {exc}") from exc


def load_scene(scene_dir) -> Scene:
    """A scene folder back in memory: RGB (uint8, RGB order), depth, camera, object, masks, box."""
    import cv2

    d = Path(scene_dir)
    img = cv2.imread(str(d / "rgb.png"), cv2.IMREAD_COLOR)
    if img is None:
        raise InputError(f"cannot read scene image {d / 'rgb.png'}")
    try:
        depth = np.load(d / "depth.npy", allow_pickle=False)
    except (OSError, ValueError) as exc:
        raise InputError(f"cannot read depth {d / 'depth.npy'}: {exc}") from exc
    masks = []
    for name in ("object_mask.png", "affordance_mask.png"):
        m = cv2.imread(str(d / name), cv2.IMREAD_GRAYSCALE)
        if m is None:
            raise InputError(f"cannot read mask {d / name}")
        masks.append(m > 127)
    meta = _read_json(d / "scene.json")
    return Scene(
        scene_id=str(meta.get("scene_id", d.name)), path=d, rgb=cv2.cvtColor(img, cv2.COLOR_BGR2RGB), depth=depth,
        camera=_read_json(d / "camera.json"), object=_read_json(d / "object.json"), object_mask=masks[0],
        affordance_mask=masks[1], box=_read_json(d / "box.json")["box"], meta=meta)
