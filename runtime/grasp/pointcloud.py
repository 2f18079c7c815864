"""Depth + intrinsics -> object point cloud and the 3-D contact point p* (Robo-ABC Sec. 3.4).

Camera convention (the synthetic scenes' and OpenCV's): x right, y down, z forward;
``depth`` is metres along the optical axis (z), not along the ray. ``cam_to_world``
is a 4x4 rigid transform from that camera frame into the world frame (z up, table
top at z = 0 in the synthetic world). Without it, points stay in the camera frame.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from abc_memory.errors import InputError


@dataclass(frozen=True)
class PointCloudConfig:
    """How object points are cut out of a depth image."""

    min_depth: float = 0.05  # metres; closer readings are sensor noise
    max_depth: float = 5.0  # metres; farther readings are background / invalid
    # Points at or below table_z + table_margin (world z) are the table, not the object.
    # Only used when a world frame is known; None keeps every point.
    table_z: float | None = 0.0
    table_margin: float = 0.004
    # With only a box (no mask, no world frame), pixels farther than the box's
    # near-depth percentile + this slab are treated as background.
    box_depth_slab: float = 0.15
    box_near_percentile: float = 5.0
    max_points: int = 6000  # subsample (seeded) above this, to bound the sampler's cost
    seed: int = 0


@dataclass(frozen=True)
class Camera:
    """Pinhole intrinsics and the camera pose in the world."""

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float
    cam_to_world: np.ndarray | None = field(default=None, compare=False)

    @classmethod
    def from_dict(cls, d: dict, where: str = "camera") -> Camera:
        """Read the scene ``camera.json`` layout (extra keys are ignored)."""
        try:
            cam = cls(
                width=int(d["width"]),
                height=int(d["height"]),
                fx=float(d["fx"]),
                fy=float(d["fy"]),
                cx=float(d["cx"]),
                cy=float(d["cy"]),
                cam_to_world=None if d.get("cam_to_world") is None else np.asarray(d["cam_to_world"], float),
            )
        except KeyError as exc:
            raise InputError(f"{where}: missing intrinsics field {exc.args[0]!r}") from None
        except (TypeError, ValueError) as exc:
            raise InputError(f"{where}: bad intrinsics value ({exc})") from None
        cam.validate(where)
        return cam

    def validate(self, where: str = "camera") -> None:
        if self.width <= 0 or self.height <= 0:
            raise InputError(f"{where}: width and height must be positive")
        if not (np.isfinite([self.fx, self.fy, self.cx, self.cy]).all() and self.fx > 0 and self.fy > 0):
            raise InputError(f"{where}: fx, fy must be positive and finite, cx, cy finite")
        if self.cam_to_world is not None:
            m = self.cam_to_world
            if m.shape != (4, 4) or not np.isfinite(m).all():
                raise InputError(f"{where}: cam_to_world must be a finite 4x4 matrix")
            r = m[:3, :3]
            if not np.allclose(r @ r.T, np.eye(3), atol=1e-3) or np.linalg.det(r) < 0:
                raise InputError(f"{where}: cam_to_world rotation is not a proper rotation matrix")

    def to_world(self, pts_cam: np.ndarray) -> np.ndarray:
        if self.cam_to_world is None:
            return pts_cam
        return pts_cam @ self.cam_to_world[:3, :3].T + self.cam_to_world[:3, 3]


def check_depth(depth: np.ndarray, camera: Camera, where: str = "depth") -> np.ndarray:
    depth = np.asarray(depth)
    if depth.ndim != 2:
        raise InputError(f"{where}: depth must be a 2-D array, got shape {depth.shape}")
    if depth.shape != (camera.height, camera.width):
        raise InputError(
            f"{where}: depth is {depth.shape[1]}x{depth.shape[0]} but the intrinsics say "
            f"{camera.width}x{camera.height}"
        )
    if not np.issubdtype(depth.dtype, np.floating):
        raise InputError(f"{where}: depth must be float metres (got dtype {depth.dtype})")
    return depth.astype(np.float32, copy=False)


def valid_depth(depth: np.ndarray, cfg: PointCloudConfig) -> np.ndarray:
    return np.isfinite(depth) & (depth > cfg.min_depth) & (depth < cfg.max_depth)


def backproject(us: np.ndarray, vs: np.ndarray, zs: np.ndarray, camera: Camera) -> np.ndarray:
    """Pixel coordinates (u, v) with depth z -> camera-frame points [N, 3]. Integer
    coordinates are pixel centres (the project's point convention)."""
    x = (us - camera.cx) / camera.fx * zs
    y = (vs - camera.cy) / camera.fy * zs
    return np.stack([x, y, zs], axis=-1)


def box_to_mask(box, height: int, width: int, where: str = "box") -> np.ndarray:
    """A boolean mask of the pixels inside ``[x1, y1, x2, y2]``, clipped to the image."""
    try:
        x1, y1, x2, y2 = (float(v) for v in box)
    except (TypeError, ValueError):
        raise InputError(f"{where}: box must be four numbers [x1, y1, x2, y2]") from None
    if not np.isfinite([x1, y1, x2, y2]).all() or x2 <= x1 or y2 <= y1:
        raise InputError(f"{where}: box {list(box)} is empty or not finite")
    if x2 <= 0 or y2 <= 0 or x1 >= width or y1 >= height:
        raise InputError(f"{where}: box {list(box)} lies outside the {width}x{height} image")
    m = np.zeros((height, width), bool)
    m[max(int(np.floor(y1)), 0) : min(int(np.ceil(y2)), height), max(int(np.floor(x1)), 0) : min(int(np.ceil(x2)), width)] = True
    return m


@dataclass
class ObjectCloud:
    """Object points in the world (or camera) frame and the pixels they came from."""

    points: np.ndarray  # [N, 3] float64
    pixels: np.ndarray  # [N, 2] int (u, v)
    mask: np.ndarray  # [H, W] bool: the object pixels with valid depth that survived filtering
    world_frame: bool


def object_cloud(
    depth: np.ndarray,
    camera: Camera,
    mask: np.ndarray | None = None,
    box=None,
    cfg: PointCloudConfig = PointCloudConfig(),
) -> ObjectCloud:
    """Cut the object out of the depth image: mask if given, else box minus table / background."""
    depth = check_depth(depth, camera)
    h, w = depth.shape
    if mask is not None:
        mask = np.asarray(mask)
        if mask.shape != (h, w):
            raise InputError(f"mask: shape {mask.shape} does not match the {w}x{h} depth image")
        region = mask.astype(bool)
    elif box is not None:
        region = box_to_mask(box, h, w)
    else:
        region = np.ones((h, w), bool)
    region &= valid_depth(depth, cfg)
    vs, us = np.nonzero(region)
    if len(us) == 0:
        raise InputError("no valid depth inside the object box/mask")
    zs = depth[vs, us].astype(np.float64)
    if mask is None and camera.cam_to_world is None:
        # Box only and no world frame: keep the near surface, drop the far background.
        near = np.percentile(zs, cfg.box_near_percentile)
        keep = zs <= near + cfg.box_depth_slab
        us, vs, zs = us[keep], vs[keep], zs[keep]
    pts = camera.to_world(backproject(us.astype(float), vs.astype(float), zs, camera))
    if camera.cam_to_world is not None and cfg.table_z is not None:
        keep = pts[:, 2] > cfg.table_z + cfg.table_margin
        pts, us, vs = pts[keep], us[keep], vs[keep]
    if len(pts) == 0:
        raise InputError("the object box/mask holds only table or background points")
    out_mask = np.zeros((h, w), bool)
    out_mask[vs, us] = True
    return ObjectCloud(points=pts, pixels=np.stack([us, vs], 1), mask=out_mask, world_frame=camera.cam_to_world is not None)


def subsample_index(cloud: ObjectCloud, cfg: PointCloudConfig = PointCloudConfig()) -> np.ndarray:
    """Indices of at most ``cfg.max_points`` of the cloud's points (seeded, sorted)."""
    n = len(cloud.points)
    if n <= cfg.max_points:
        return np.arange(n)
    return np.sort(np.random.default_rng(cfg.seed).choice(n, cfg.max_points, replace=False))


def subsample(cloud: ObjectCloud, cfg: PointCloudConfig = PointCloudConfig()) -> np.ndarray:
    """At most ``cfg.max_points`` of the cloud's points, chosen with a seeded generator."""
    return cloud.points[subsample_index(cloud, cfg)]


def contact_point_3d(
    point_2d, depth: np.ndarray, camera: Camera, cloud: ObjectCloud, cfg: PointCloudConfig = PointCloudConfig()
) -> tuple[np.ndarray, tuple[int, int]]:
    """p*: the 3-D point under the 2-D contact point; if its depth is invalid (or off the
    object), the nearest valid object pixel stands in. Returns (p*, pixel used)."""
    try:
        x, y = (float(v) for v in point_2d)
    except (TypeError, ValueError):
        raise InputError("contact point must be two numbers (x, y)") from None
    if not np.isfinite([x, y]).all():
        raise InputError(f"contact point {point_2d} is not finite")
    u, v = int(np.clip(np.round(x), 0, camera.width - 1)), int(np.clip(np.round(y), 0, camera.height - 1))
    if not cloud.mask[v, u]:
        d2 = (cloud.pixels[:, 0] - x) ** 2 + (cloud.pixels[:, 1] - y) ** 2
        u, v = (int(c) for c in cloud.pixels[int(np.argmin(d2))])
    z = float(depth[v, u])
    p = camera.to_world(backproject(np.array([float(u)]), np.array([float(v)]), np.array([z]), camera))[0]
    return p, (u, v)


def project(points_world: np.ndarray, camera: Camera) -> np.ndarray:
    """World points -> pixel coordinates (x, y) [N, 2] (inverse of backproject + to_world)."""
    pts = np.atleast_2d(points_world).astype(float)
    if camera.cam_to_world is not None:
        inv = np.linalg.inv(camera.cam_to_world)
        pts = pts @ inv[:3, :3].T + inv[:3, 3]
    z = np.where(np.abs(pts[:, 2]) < 1e-9, 1e-9, pts[:, 2])
    return np.stack([pts[:, 0] / z * camera.fx + camera.cx, pts[:, 1] / z * camera.fy + camera.cy], 1)


def hidden_depth(points_world: np.ndarray, depth: np.ndarray, camera: Camera,
                 cfg: PointCloudConfig = PointCloudConfig()) -> np.ndarray:
    """How far (metres, along the camera's optical axis) each world point lies behind the
    surface the depth image observed on its pixel: > 0 means the point is hidden (occluded)
    by something seen, so whether it is free is unknown; <= 0 means it lies in observed free
    space. Points outside the image, behind the camera or on pixels without valid depth give 0."""
    pts = np.atleast_2d(np.asarray(points_world, float))
    cam = pts
    if camera.cam_to_world is not None:
        inv = np.linalg.inv(camera.cam_to_world)
        cam = pts @ inv[:3, :3].T + inv[:3, 3]
    out = np.zeros(len(pts))
    z = cam[:, 2]
    front = z > 1e-6
    u = np.full(len(pts), -1)
    v = np.full(len(pts), -1)
    u[front] = np.round(cam[front, 0] / z[front] * camera.fx + camera.cx).astype(int)
    v[front] = np.round(cam[front, 1] / z[front] * camera.fy + camera.cy).astype(int)
    inside = front & (u >= 0) & (u < depth.shape[1]) & (v >= 0) & (v < depth.shape[0])
    if inside.any():
        d = np.asarray(depth, float)[v[inside], u[inside]]
        ok = valid_depth(d, cfg)
        out[np.nonzero(inside)[0][ok]] = z[inside][ok] - d[ok]
    return out
