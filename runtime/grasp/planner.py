"""RGB-D + a 2-D contact point -> the grasp to execute (Robo-ABC Sec. 3.4), as one call.

Shared by the simulated closed loop (``pipeline``) and the HTTP API: point cloud ->
p* -> candidates (built-in antipodal sampler, or the caller's GraspGroup array) ->
nearest feasible grasp. Times each stage.
"""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass, field

import numpy as np

from abc_memory.errors import InputError
from runtime.grasp.candidates import Grasp, GripperConfig, SamplerConfig, from_graspnet, sample_antipodal
from runtime.grasp.part import PartConfig, local_part_mask
from runtime.grasp.pointcloud import (
    Camera,
    PointCloudConfig,
    backproject,
    contact_point_3d,
    hidden_depth,
    object_cloud,
    subsample_index,
    valid_depth,
)
from runtime.grasp.pull import PullConfig, support_normal
from runtime.grasp.select import SelectConfig, select_grasp


@dataclass(frozen=True)
class GraspConfig:
    """Everything the grasp step needs; the table at world z = 0 when a world frame is known."""

    cloud: PointCloudConfig = PointCloudConfig()
    sampler: SamplerConfig = SamplerConfig()
    select: SelectConfig = SelectConfig()
    gripper: GripperConfig = GripperConfig()
    pull: PullConfig = PullConfig()  # the pull direction for a handle (see runtime.grasp.pull)
    part: PartConfig = PartConfig()  # the local part around p* (with an RGB image; runtime.grasp.part)
    scene_stride: int = 2  # every n-th pixel of the whole view feeds the collision check
    scene_radius: float = 0.2  # ... within this distance of the object cloud's centre
    transfer_clearance: float = 0.10  # the move to the pre-grasp passes this far above the observed scene
    scene_window: float = 0.75  # ... in a pixel window this many object sizes around the object
    # drop sampled candidates whose enclosed part may go on unseen behind what the camera saw
    # (SamplerConfig.occlusion_*; tested against the depth image)
    occlusion_check: bool = True


@dataclass
class GraspPlan:
    grasp: Grasp | None
    contact_2d: tuple[float, float]
    contact_3d: np.ndarray | None
    contact_pixel: tuple[int, int] | None
    counts: dict
    timings: dict
    reason: str = ""
    world_frame: bool = True
    ik_error: dict | None = None
    candidate_source: str = "antipodal"
    # every candidate the selection saw (sampled or given), for inspection; not part of to_json()
    candidates: list[Grasp] | None = field(default=None, repr=False)

    def to_json(self) -> dict:
        return {
            "grasp": None if self.grasp is None else self.grasp.to_json(),
            "contact_point_2d": [round(float(v), 3) for v in self.contact_2d],
            "contact_point_3d": None if self.contact_3d is None else np.round(self.contact_3d, 5).tolist(),
            "contact_pixel": None if self.contact_pixel is None else list(self.contact_pixel),
            "frame": "world" if self.world_frame else "camera",
            "candidates": self.counts,
            "candidate_source": self.candidate_source,
            "pull_direction": None if self.grasp is None else self.grasp.info.get("pull_direction"),
            "ik_error": self.ik_error,
            "timings_s": {k: round(float(v), 6) for k, v in self.timings.items()},
            "reason": self.reason,
        }


@dataclass
class GraspPlanner:
    """Holds the config and a lazily started IK checker (one private PyBullet client)."""

    config: GraspConfig = field(default_factory=GraspConfig)
    kinematics: object | None = None
    check_ik: bool = True

    def __post_init__(self):
        self._lock = threading.Lock()

    def _kin(self):
        if not self.check_ik:
            return None
        if self.kinematics is None:
            from runtime.sim.panda import PandaKinematics

            self.kinematics = PandaKinematics()
        return self.kinematics

    def plan(
        self,
        depth: np.ndarray,
        camera: Camera,
        point_2d,
        box=None,
        mask=None,
        candidates=None,
        rgb=None,
    ) -> GraspPlan:
        """``candidates``: None (built-in sampler), a list of :class:`Grasp`, or an N x 17 array.
        ``rgb`` (optional, same size as ``depth``) lets selection prefer grasps on the local part."""
        cfg = self.config
        t0 = time.perf_counter()
        cloud = object_cloud(depth, camera, mask=mask, box=box, cfg=cfg.cloud)
        world = cloud.world_frame
        p_star, pix = contact_point_3d(point_2d, depth, camera, cloud, cfg.cloud)
        scene_pts = None
        if cfg.scene_stride:
            scene_pts = self._scene_points(depth, camera, cloud)
        t1 = time.perf_counter()
        # Without a world frame the "up" direction is towards the camera and no table is known.
        up = np.array([0.0, 0.0, 1.0]) if world else np.array([0.0, 0.0, -1.0])
        sampler = cfg.sampler if world else _replace(cfg.sampler, table_z=None)
        select_cfg = cfg.select if world else _replace(cfg.select, table_z=None, check_ik=False)
        sub = subsample_index(cloud, cfg.cloud)
        obj_pts, on_part = cloud.points[sub], None
        part = local_part_mask(rgb, depth, cloud.mask, pix, cfg.part) if rgb is not None else None
        if part is not None:
            px = cloud.pixels[sub]
            on_part = part[px[:, 1], px[:, 0]]
        source = "antipodal"
        if candidates is None:
            def hidden(pts, _d=depth, _c=camera, _cfg=cfg.cloud):
                return hidden_depth(pts, _d, _c, _cfg)

            eye = camera.cam_to_world[:3, 3] if camera.cam_to_world is not None else np.zeros(3)
            grasps = sample_antipodal(obj_pts, scene_pts, p_star, up, sampler, cfg.gripper,
                                      hidden=hidden if cfg.occlusion_check else None, viewpoint=eye)
        elif isinstance(candidates, list) and all(isinstance(g, Grasp) for g in candidates):
            grasps, source = candidates, "given"
        else:
            grasps, source = from_graspnet(candidates, gripper=cfg.gripper), "graspnet"
        t2 = time.perf_counter()
        with self._lock:
            sel = select_grasp(grasps, p_star, scene_pts, self._kin() if select_cfg.check_ik else None, up,
                               select_cfg, cfg.gripper, object_points=obj_pts, on_part=on_part)
        t3 = time.perf_counter()
        if sel.grasp is not None and world and scene_pts is not None and len(scene_pts):
            # the arm's transfer height: above everything observed near the object
            sel.grasp.info["clear_z"] = float(scene_pts[:, 2].max() + cfg.transfer_clearance)
            # which way the handle would come out, should the object turn out to be fixed
            normal = support_normal(scene_pts, sel.grasp.translation, cfg.pull, approach=sel.grasp.approach)
            if normal is not None:
                sel.grasp.info["pull_direction"] = [float(v) for v in normal]
        return GraspPlan(
            grasp=sel.grasp,
            contact_2d=(float(point_2d[0]), float(point_2d[1])),
            contact_3d=p_star,
            contact_pixel=pix,
            counts=sel.counts,
            timings={"pointcloud": t1 - t0, "candidates": t2 - t1, "select": t3 - t2, "grasp_total": t3 - t0},
            reason=sel.reason,
            world_frame=world,
            ik_error=sel.ik_error,
            candidate_source=source,
            candidates=grasps,
        )


    def _scene_points(self, depth, camera, cloud) -> np.ndarray:
        """Every observed point (object, table-top clutter, cabinet) near the object, for the
        collision check: a pixel window around the object, every ``scene_stride``-th pixel."""
        cfg = self.config
        us, vs = cloud.pixels[:, 0], cloud.pixels[:, 1]
        grow = int(max(us.max() - us.min(), vs.max() - vs.min()) * cfg.scene_window)
        h, w = depth.shape
        u0, u1 = max(int(us.min()) - grow, 0), min(int(us.max()) + grow + 1, w)
        v0, v1 = max(int(vs.min()) - grow, 0), min(int(vs.max()) + grow + 1, h)
        st = max(cfg.scene_stride, 1)
        sub = depth[v0:v1:st, u0:u1:st]
        vv, uu = np.mgrid[v0:v1:st, u0:u1:st]
        ok = valid_depth(sub, cfg.cloud)
        pts = camera.to_world(backproject(uu[ok].astype(float), vv[ok].astype(float), sub[ok].astype(float), camera))
        if camera.cam_to_world is not None and cfg.cloud.table_z is not None:
            pts = pts[pts[:, 2] > cfg.cloud.table_z + cfg.cloud.table_margin]
        return pts[np.linalg.norm(pts - cloud.points.mean(0), axis=1) <= cfg.scene_radius]


def _replace(cfg, **kw):
    import dataclasses

    return dataclasses.replace(cfg, **kw)


def check_point(point_2d, width: int, height: int) -> tuple[float, float]:
    try:
        x, y = (float(v) for v in point_2d)
    except (TypeError, ValueError):
        raise InputError("point must be two numbers (x, y)") from None
    if not (np.isfinite([x, y]).all() and 0 <= x < width and 0 <= y < height):
        raise InputError(f"point ({x}, {y}) lies outside the {width}x{height} image")
    return x, y
