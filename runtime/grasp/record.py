"""A grasp episode as a Rerun recording (``.rrd``): ``robo-abc grasp ... --record episode.rrd``.

Needs the optional extra ``pip install 'robo-abc-memory[rerun]'`` (rerun-sdk 0.46.1: an
``.rrd`` file opens in the viewer of the same minor version, ``rerun episode.rrd``). The
file is written offline (no viewer is spawned, nothing is sent over a network), to a
temporary file beside the target that is renamed onto it once complete, so a crash never
leaves half a recording at the target path.

Entity paths (world frame: metres, z up, the table top at z = 0, the Panda's base at the
origin; "static" = shown at every time):

===================================  ==============================================================
``world``                            view coordinates: right-handed, z up (static)
``world/camera``                     Transform3D: the scene camera's ``cam_to_world`` (static)
``world/camera/image``               Pinhole: intrinsics, resolution, camera axes RDF (static)
``world/camera/image/rgb``           Image: the query image (static)
``world/camera/image/depth``         DepthImage: metres along the optical axis, invalid = 0 (static)
``world/camera/image/object_box``    Boxes2D: the object box given to the query (static)
``world/camera/image/p_star``        Points2D: the 2-D contact point p* (static)
``world/camera/image/gt_point``      Points2D: the scene's ground-truth point, if known (static)
``world/camera/image/memories/i``    Points2D: the points memory i mapped onto the image (static)
``world/points``                     Points3D: the depth image back-projected to the world, valid
                                     pixels every ``cloud_stride``-th row and column, RGB colours (static)
``world/contact_point``              Points3D: p* lifted to 3-D (static)
``world/grasp/candidates``           LineStrips3D: gripper glyphs of the ``max_candidates``
                                     highest-scored candidates, coloured by score, blue (low)
                                     to yellow (high) (static)
``world/grasp/candidate_centres``    Points3D: those candidates' centres, same colours (static)
``world/grasp/chosen``               Transform3D: the chosen grasp's pose (translation =
                                     fingertip midpoint, columns x approach, y closing) (static)
``world/grasp/chosen/gripper``       LineStrips3D: its finger pads, finger stretch and palm at its
                                     width, in the gripper frame (static)
``world/grasp/chosen/approach``      Arrows3D: the approach, from the pre-grasp to the centre (static)
``world/robot/ee_path``              LineStrips3D: the grasp target's path, one strip per phase (static)
``world/robot/links``                Points3D per step: the Panda's base and link frames (PyBullet
                                     ``getLinkState``)
``world/robot/skeleton``             LineStrips3D per step: the arm's chain through those frames
``world/object/position``            Points3D per step: the object's base
``robot/joints/arm``                 Scalars per step: the 7 arm joints (rad)
``robot/joints/fingers``             Scalars per step: the 2 finger joints (m)
``robot/phase``                      TextLog: each execution phase where it starts
``outcome/object_height``            Scalars per step: the object's base height (m)
``outcome/lift_success``             Scalars at the last step: 1 success, 0 not
``outcome/object_rise``              Scalars at the last step: metres the object rose
``outcome/summary``                  TextDocument (markdown): scene, point, grasp, result, reason (static)
``memories/i/crop``                  Image: retrieved memory i's crop, when the query answered
``memories/i/crop/contact_points``   Points2D: that memory's contact points on its crop
``memories/i/info``                  TextDocument: id, category, similarities, chosen or not
===================================  ==============================================================

Per-step data sit on two timelines: ``sim_step`` (sequence, one per simulation step) and
``sim_time`` (duration, seconds since the execution began). 2-D positions are Rerun's: the
top-left corner of the image is (0, 0), so the project's points (integer = pixel centre) are
logged shifted by half a pixel and the principal point with them; boxes (pixel edges) are not.
"""

from __future__ import annotations

import os
import uuid
from pathlib import Path

import numpy as np

from abc_memory.errors import UserError

EXTRA = "pip install 'robo-abc-memory[rerun]'"
RERUN_VERSION = "0.46"  # the minor version the recording (and its viewer) must match
APPLICATION_ID = "robo-abc-grasp"
PHASE_COLOURS = {
    "settle": (160, 160, 160), "move": (80, 160, 255), "approach": (60, 200, 120), "close": (255, 170, 0),
    "lift": (230, 60, 60), "pull": (230, 60, 60), "hold": (180, 80, 220),
}


def require_rerun():
    """The ``rerun`` module, or one :class:`UserError` line naming the extra to install."""
    try:
        import rerun as rr
    except ImportError:
        raise UserError(f"recording a grasp episode needs the optional rerun-sdk: {EXTRA}") from None
    version = str(getattr(rr, "__version__", ""))
    if not version.startswith(RERUN_VERSION + "."):
        raise UserError(f"recording a grasp episode needs rerun-sdk {RERUN_VERSION}.x, found {version or 'unknown'}: "
                        f"{EXTRA}")
    return rr


def check_record_path(path) -> Path:
    """The target ``.rrd`` path; a :class:`UserError` when it cannot be one."""
    p = Path(path)
    if p.suffix.lower() != ".rrd":
        raise UserError(f"--record {path}: the file name must end in .rrd")
    if p.is_dir():
        raise UserError(f"--record {path}: is a folder")
    if not p.parent.is_dir():
        raise UserError(f"--record {path}: no such folder {p.parent}")
    return p


def record_episode(
    path, outcome, scene=None, answer=None, trajectory=None, store=None, cloud_stride: int = 1,
    max_candidates: int = 200, timestep: float | None = None,
) -> Path:
    """Write one grasp episode to ``path`` (``.rrd``), atomically; returns the path.

    ``outcome``: the :class:`~runtime.grasp.pipeline.GraspOutcome`. ``scene``: its scene folder
    or the loaded :class:`~abc_memory.synth.scenes.Scene` (default: ``outcome.scene``).
    ``answer``: the query's :class:`~runtime.query.AffordanceAnswer` or its JSON (default:
    ``outcome.query_answer``, else ``outcome.answer``); with ``store`` (anything with
    ``load_crop(id)``) the retrieved memories' crops are logged too. ``trajectory``: the
    :class:`~runtime.sim.scene.TrajectoryStep` list of the execution (``ScenePipeline.run(...,
    trajectory=[])``); ``timestep`` only matters when its steps carry no time.
    """
    rr = require_rerun()
    target = check_record_path(path)
    sc = _load(scene if scene is not None else outcome.scene)
    if answer is None:
        answer = outcome.query_answer if getattr(outcome, "query_answer", None) is not None else outcome.answer
    # beside the target (same file system: the rename is atomic), created by the sink with the usual mode
    tmp = target.with_name(f".{target.name}.{os.getpid()}.{uuid.uuid4().hex[:8]}.part")
    rec = rr.RecordingStream(application_id=APPLICATION_ID)
    try:
        rec.save(tmp)
        rec.set_log_time_enabled(False)  # only the simulation's timelines
        rec.set_log_tick_enabled(False)
        rec.send_recording_name(f"grasp {Path(str(outcome.scene)).name}")
        _log_scene(rr, rec, sc, outcome, max(int(cloud_stride), 1))
        _log_grasps(rr, rec, outcome.plan, max(int(max_candidates), 0))
        _log_answer(rr, rec, answer, store)
        _log_trajectory(rr, rec, trajectory or [], outcome, timestep)
        _log_summary(rr, rec, outcome, trajectory or [], max_candidates)
        rec.flush()
        rec.disconnect()  # closes the file sink: the footer is written
        from rerun.chunk import RrdReader

        RrdReader(tmp).store()  # a complete file (its footer read back) or an error, before the rename
        os.replace(tmp, target)
    except BaseException:
        try:
            rec.disconnect()
        finally:
            Path(tmp).unlink(missing_ok=True)
        raise
    return target


# --------------------------------------------------------------------------- pieces
def _load(scene):
    if isinstance(scene, (str, os.PathLike)):
        from abc_memory.synth.scenes import load_scene

        return load_scene(scene)
    return scene


def _get(scene, key):
    return scene[key] if isinstance(scene, dict) else getattr(scene, key)


def _log_scene(rr, rec, sc, outcome, stride: int) -> None:
    from runtime.grasp.pointcloud import Camera, PointCloudConfig, backproject, valid_depth

    rgb, depth = np.asarray(_get(sc, "rgb")), np.asarray(_get(sc, "depth"), np.float32)
    cam = Camera.from_dict(_get(sc, "camera"))
    rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
    if cam.cam_to_world is not None:
        m = cam.cam_to_world
        rec.log("world/camera", rr.Transform3D(translation=m[:3, 3], mat3x3=m[:3, :3]), static=True)
    rec.log("world/camera/image", rr.Pinhole(
        image_from_camera=[[cam.fx, 0.0, cam.cx + 0.5], [0.0, cam.fy, cam.cy + 0.5], [0.0, 0.0, 1.0]],
        resolution=[cam.width, cam.height], camera_xyz=rr.ViewCoordinates.RDF, image_plane_distance=0.15,
    ), static=True)
    rec.log("world/camera/image/rgb", rr.Image(rgb), static=True)
    rec.log("world/camera/image/depth", rr.DepthImage(np.where(np.isfinite(depth), depth, 0.0), meter=1.0),
            static=True)
    x1, y1, x2, y2 = (float(v) for v in _get(sc, "box"))
    rec.log("world/camera/image/object_box", rr.Boxes2D(array=[x1, y1, x2, y2], array_format=rr.Box2DFormat.XYXY,
                                                         labels="object", colors=(255, 220, 0)), static=True)
    if outcome.point is not None:
        rec.log("world/camera/image/p_star", rr.Points2D([np.asarray(outcome.point, float) + 0.5], labels="p*",
                                                         colors=(255, 0, 0), radii=4.0), static=True)
    if outcome.gt_point is not None:
        rec.log("world/camera/image/gt_point", rr.Points2D([np.asarray(outcome.gt_point, float) + 0.5],
                                                           labels="ground truth", colors=(0, 255, 0), radii=3.0),
                static=True)
    # the depth image as a world point cloud (every stride-th pixel with a valid depth)
    sub = depth[::stride, ::stride]
    vv, uu = np.mgrid[0 : depth.shape[0] : stride, 0 : depth.shape[1] : stride]
    ok = valid_depth(sub, PointCloudConfig())
    pts = cam.to_world(backproject(uu[ok].astype(float), vv[ok].astype(float), sub[ok].astype(float), cam))
    colours = rgb[::stride, ::stride][ok] if rgb.shape[:2] == depth.shape else None
    rec.log("world/points", rr.Points3D(pts.astype(np.float32), colors=colours, radii=0.0015), static=True)
    plan = outcome.plan
    if plan is not None and plan.contact_3d is not None:
        rec.log("world/contact_point", rr.Points3D([np.asarray(plan.contact_3d, float)], labels="p*",
                                                   colors=(255, 0, 0), radii=0.006), static=True)


def _score_colours(scores: np.ndarray) -> np.ndarray:
    """Blue (lowest score) to yellow (highest), uint8 RGB."""
    s = np.asarray(scores, float)
    span = s.max() - s.min() if len(s) else 0.0
    a = (s - s.min()) / span if span > 1e-12 else np.ones_like(s)
    lo, hi = np.array([40.0, 60.0, 200.0]), np.array([255.0, 230.0, 30.0])
    return (lo + a[:, None] * (hi - lo)).round().astype(np.uint8)


def _glyph(g, width: float, gripper) -> list[np.ndarray]:
    """A candidate as two strips in the world: the U of fingers and palm, and the approach stem."""
    r, t = np.asarray(g.rotation, float), np.asarray(g.translation, float)
    w2, tip, palm = width / 2, gripper.tip_offset, -gripper.palm_offset
    u = np.array([[tip, w2, 0], [palm, w2, 0], [palm, -w2, 0], [tip, -w2, 0]])
    stem = np.array([[palm, 0, 0], [palm - gripper.palm_depth, 0, 0]])
    return [u @ r.T + t, stem @ r.T + t]


def _box_strips(centre, size) -> list[np.ndarray]:
    """The 12 edges of an axis-aligned box as 6 strips (bottom loop, top loop, 4 verticals)."""
    c, h = np.asarray(centre, float), np.asarray(size, float) / 2
    corners = np.array([[sx, sy, sz] for sz in (-1, 1) for sx, sy in ((-1, -1), (1, -1), (1, 1), (-1, 1))]) * h + c
    bottom, top = corners[:4], corners[4:]
    return [np.vstack([bottom, bottom[:1]]), np.vstack([top, top[:1]])] + [np.stack([bottom[i], top[i]]) for i in range(4)]


def _gripper_strips(width: float, gripper) -> tuple[list[np.ndarray], list[str]]:
    """The Franka hand at ``width`` in the gripper frame (x approach, y closing): pads, stretch, palm."""
    g = gripper
    strips, labels = [], []
    pad_x = g.tip_offset - g.finger_depth / 2
    for side, name in ((1, "finger +y"), (-1, "finger -y")):
        y = side * (width / 2 + g.finger_thickness / 2)
        pad = _box_strips([pad_x, y, 0.0], [g.finger_depth, g.finger_thickness, g.finger_width])
        strips += pad
        labels += [name] + [""] * (len(pad) - 1)
        # the open finger's stretch from the pad back to the palm face
        strips.append(np.array([[g.tip_offset - g.finger_depth, y, 0.0], [-g.palm_offset, y, 0.0]]))
        labels.append("")
    palm = _box_strips([-g.palm_offset - g.palm_depth / 2, 0.0, 0.0], [g.palm_depth, g.palm_width, g.palm_height])
    strips += palm
    labels += ["palm"] + [""] * (len(palm) - 1)
    return strips, labels


def _log_grasps(rr, rec, plan, cap: int) -> None:
    from runtime.grasp.candidates import GripperConfig

    if plan is None:
        return
    gripper = GripperConfig()
    cands = list(plan.candidates or [])
    if cands and cap:
        order = np.argsort([-float(g.score) for g in cands], kind="stable")[:cap]
        best = [cands[i] for i in order]
        colours = _score_colours(np.array([float(g.score) for g in best]))
        strips, strip_colours = [], []
        for g, c in zip(best, colours):
            s = _glyph(g, min(float(g.width), gripper.max_width), gripper)
            strips += s
            strip_colours += [c] * len(s)
        rec.log("world/grasp/candidates", rr.LineStrips3D(strips, colors=np.array(strip_colours), radii=0.0006),
                static=True)
        rec.log("world/grasp/candidate_centres", rr.Points3D(np.array([g.translation for g in best], float),
                                                             colors=colours, radii=0.002), static=True)
    g = plan.grasp
    if g is None:
        return
    r, t = np.asarray(g.rotation, float), np.asarray(g.translation, float)
    rec.log("world/grasp/chosen", rr.Transform3D(translation=t, mat3x3=r), static=True)
    strips, labels = _gripper_strips(float(g.width), gripper)
    rec.log("world/grasp/chosen/gripper", rr.LineStrips3D(strips, labels=labels, colors=(255, 60, 200), radii=0.001),
            static=True)
    rec.log("world/grasp/chosen/approach", rr.Arrows3D(origins=[[-0.10, 0.0, 0.0]], vectors=[[0.10, 0.0, 0.0]],
                                                       colors=(255, 60, 200), labels="approach"), static=True)


def _memories(answer) -> tuple[list[dict], int | None]:
    """The answer's memories as dicts (id, category, similarities, mapped / source points) and the chosen index."""
    if answer is None:
        return [], None
    if isinstance(answer, dict):
        return list(answer.get("memories") or []), answer.get("chosen")
    out = []
    for m in getattr(answer, "memories", []) or []:
        out.append({"id": m.id, "category": m.category, "retrieval_similarity": float(m.retrieval_similarity),
                    "correspondence_similarity": float(m.correspondence_similarity),
                    "mapped_points": np.asarray(m.mapped_points, float), "source_points": np.asarray(m.source_points, float),
                    "source_uri": m.source_uri})
    return out, getattr(answer, "chosen", None)


def _log_answer(rr, rec, answer, store) -> None:
    mems, chosen = _memories(answer)
    for i, m in enumerate(mems):
        tag = " (chosen)" if i == chosen else ""
        mapped = np.asarray(m.get("mapped_points", []), float).reshape(-1, 2)
        if len(mapped):
            rec.log(f"world/camera/image/memories/{i}", rr.Points2D(
                mapped + 0.5, colors=(255, 0, 0) if i == chosen else (0, 200, 255), radii=2.0,
                labels=[f"memory {i}{tag}"] + [""] * (len(mapped) - 1)), static=True)
        src = np.asarray(m.get("source_points", []), float).reshape(-1, 2)
        if store is not None:
            rec.log(f"memories/{i}/crop", rr.Image(store.load_crop(m["id"])), static=True)
            if len(src):
                rec.log(f"memories/{i}/crop/contact_points", rr.Points2D(src + 0.5, colors=(255, 0, 0), radii=2.0),
                        static=True)
        rec.log(f"memories/{i}/info", rr.TextDocument(
            f"**memory {i}{tag}**\n\n- id: `{m.get('id')}`\n- category: {m.get('category')}\n"
            f"- retrieval similarity: {float(m.get('retrieval_similarity', 0.0)):.4f}\n"
            f"- correspondence similarity: {float(m.get('correspondence_similarity', 0.0)):.4f}\n"
            f"- source: {m.get('source_uri', '')}\n", media_type=rr.MediaType.MARKDOWN), static=True)


def _log_trajectory(rr, rec, traj, outcome, timestep) -> None:
    from runtime.sim.panda import FINGER_LINKS, GRASP_TARGET_LINK, HAND_LINK

    if not traj:
        return
    n = len(traj)
    steps = np.array([s.step for s in traj], np.int64)
    if all(getattr(s, "time", None) is not None for s in traj):
        secs = np.array([s.time for s in traj], float)
    else:
        secs = (steps + 1) * float(timestep or 1.0 / 240.0)
    idx = [rr.TimeColumn("sim_step", sequence=steps), rr.TimeColumn("sim_time", duration=secs)]
    arm = np.stack([s.arm_q for s in traj]).astype(float)
    fingers = np.stack([s.finger_q for s in traj]).astype(float)
    links = np.stack([s.link_positions for s in traj]).astype(np.float32)  # [n, 1 + links, 3]
    obj = np.stack([s.object_position for s in traj]).astype(float)
    ee = links[:, GRASP_TARGET_LINK + 1]

    rec.log("robot/joints/arm", rr.SeriesLines(names=[f"panda_joint{j + 1}" for j in range(arm.shape[1])]), static=True)
    rec.log("robot/joints/fingers", rr.SeriesLines(names=["finger_joint1", "finger_joint2"][: fingers.shape[1]]),
            static=True)
    rec.send_columns("robot/joints/arm", indexes=idx, columns=rr.Scalars.columns(scalars=arm))
    rec.send_columns("robot/joints/fingers", indexes=idx, columns=rr.Scalars.columns(scalars=fingers))
    rec.send_columns("outcome/object_height", indexes=idx, columns=rr.Scalars.columns(scalars=obj[:, 2]))
    k = links.shape[1]
    rec.send_columns("world/robot/links", indexes=idx,
                     columns=rr.Points3D.columns(positions=links.reshape(-1, 3)).partition([k] * n))
    # the arm's chain: base -> link frames up to the hand -> grasp target; the hand -> each finger
    chain = list(range(0, HAND_LINK + 2)) + [GRASP_TARGET_LINK + 1]
    parts = [chain] + [[HAND_LINK + 1, f + 1] for f in FINGER_LINKS]  # +1: row 0 is the base
    per_step = [pos[c] for pos in links for c in parts]
    rec.send_columns("world/robot/skeleton", indexes=idx,
                     columns=rr.LineStrips3D.columns(strips=per_step).partition([len(parts)] * n))
    rec.send_columns("world/object/position", indexes=idx, columns=rr.Points3D.columns(positions=obj))
    # the end-effector path, one strip per phase (each starts where the previous ended)
    strips, labels, colours, start = [], [], [], 0
    phases = [s.phase for s in traj]
    for i in range(1, n + 1):
        if i == n or phases[i] != phases[start]:
            strips.append(ee[max(start - 1, 0) : i])
            labels.append(phases[start])
            colours.append(PHASE_COLOURS.get(phases[start], (255, 255, 255)))
            rec.set_time("sim_step", sequence=int(steps[start]))
            rec.set_time("sim_time", duration=float(secs[start]))
            rec.log("robot/phase", rr.TextLog(f"{phases[start]} starts", level="INFO"))
            start = i
    rec.log("world/robot/ee_path", rr.LineStrips3D(strips, labels=labels, colors=colours, radii=0.0015), static=True)
    sim = outcome.sim
    if sim is not None:
        rec.set_time("sim_step", sequence=int(steps[-1]))
        rec.set_time("sim_time", duration=float(secs[-1]))
        rec.log("outcome/lift_success", rr.Scalars(1.0 if sim.lift_success else 0.0))
        rec.log("outcome/object_rise", rr.Scalars(float(sim.object_rise)))
    rec.reset_time()


def _log_summary(rr, rec, outcome, traj, cap: int) -> None:
    d = outcome.to_json()
    g = (d.get("grasp") or {}).get("grasp")
    lines = [f"# grasp: {Path(str(d['scene'])).name}", "",
             f"- category / part: {d['category']} / {d['affordance_part']}",
             f"- point source: {d['point_source']}" + ("" if d["seen"] is None else (" (seen)" if d["seen"] else " (unseen)")),
             f"- p* (2-D): {d['point']}   ground truth: {d['gt_point']}"]
    plan = d.get("grasp") or {}
    if plan:
        lines.append(f"- p* (3-D, {plan.get('frame')}): {plan.get('contact_point_3d')}")
        n = (plan.get("candidates") or {}).get("candidates")
        lines.append(f"- candidates: {plan.get('candidates')} ({plan.get('candidate_source')}; the "
                     f"{min(cap, n or 0)} highest-scored of {n} drawn)")
    if g:
        lines.append(f"- chosen grasp: centre {g['translation']}, width {g['width']:.4f} m, score {g['score']:.3f}")
    if d["sim"]:
        s = d["sim"]
        lines.append(f"- lift success: **{d['lift_success']}** ({s['mode']}: object rise {s['object_rise']:.3f} m, "
                     f"pull {s['pull_motion']:.3f} m)")
        lines.append(f"- affordance hit: {d['affordance_hit']} (first contact links {s['first_contact_links']} in "
                     f"{s['first_contact_phase']})")
    lines.append(f"- simulation steps recorded: {len(traj)}")
    if d["reason"]:
        lines.append(f"- reason: {d['reason']}")
    rec.log("outcome/summary", rr.TextDocument("\n".join(lines), media_type=rr.MediaType.MARKDOWN), static=True)
