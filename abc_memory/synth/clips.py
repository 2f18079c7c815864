"""Synthetic egocentric hand-object clips with ground truth (PyBullet TinyRenderer).

One clip: a textured table (and a wall behind it), one target object and a few
distractors, varied lighting (a warm to cool illuminant per clip, as the camera
records it after a partial white balance), a hand whose skin comes from an optical
skin model (light to dark; :mod:`abc_memory.synth.skin_optics`) that enters the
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
* ``gt.json`` (clip meta; ``look``: the skin tone and its ITA°, the illuminant, whether the clip is
  skin-like and which parts are: ``table``, ``object``, ``sleeve``, ``distractor``, see
  :mod:`abc_memory.synth.look`), ``gt_frames.jsonl`` (one line per frame)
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

import tempfile
from pathlib import Path

import numpy as np

from abc_memory.synth import objects as O
from abc_memory.synth.clip_config import (  # noqa: F401  (re-exported)
    CLIP_STREAM,
    DISTRACTOR_POOL,
    FORMATS,
    ClipConfig,
    RealismConfig,
)
from abc_memory.synth.geometry import (  # noqa: F401  (re-exported)
    look_at,
    mask_box,
    projection_matrix,
    rot_z,
    slerp,
    smoothstep,
    transform,
    view_matrix,
)
from abc_memory.synth.hand import build_hand, pose_hand
from abc_memory.synth.plan import ClipPlan, plan_clip  # noqa: F401  (re-exported)
from abc_memory.synth.realism import apply_realism, realism_state  # noqa: F401  (re-exported)

# ------------------------------------------------------------------------------------------ render


class ClipWorld:
    """One pybullet client holding a clip's static scene, the object, distractors and the hand."""

    def __init__(self, plan: ClipPlan, config: ClipConfig, rng: np.random.Generator, tmp: Path) -> None:
        import pybullet as p

        from abc_memory.synth.textures import make_texture, save_texture, textured_quad

        self.p = p
        self.cid = p.connect(p.DIRECT)
        kw = {"physicsClientId": self.cid}
        tp = config.texture_px
        table_tex = save_texture(make_texture(rng, tp, tp, colours=plan.table_colours), tmp / "table.png")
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
    real["cast"] = plan.look.illuminant.cast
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
        world = ClipWorld(plan, config, np.random.default_rng([seed, 3]), Path(tmp))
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
        "look": plan.look_meta,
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
            "jpeg_quality": clip_real["jpeg_quality"], "cast": plan.look.illuminant.cast}
    frames, boxes = [], []
    with tempfile.TemporaryDirectory(prefix="robo_abc_idle_") as tmp:
        world = ClipWorld(plan, config, np.random.default_rng([seed, 3]), Path(tmp))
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
