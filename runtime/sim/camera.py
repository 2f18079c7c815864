"""A pinhole camera for PyBullet renders, in the scene ``camera.json`` layout.

PyBullet's view matrix is OpenGL's (camera looks along -z, y up); the project's
``cam_to_world`` is OpenCV's (x right, y down, z forward), so the two differ by
diag(1, -1, -1) on the camera side. Depth buffers are converted to metres along
the optical axis. Points use the project's convention: integer coordinates are pixel centres.
"""

from __future__ import annotations

import numpy as np


def make_camera(
    eye=(1.0, 0.0, 0.6), target=(0.55, 0.0, 0.0), up=(0.0, 0.0, 1.0), width=640, height=480, fov_deg=50.0,
    near=0.05, far=5.0,
) -> dict:
    import pybullet as p

    view = p.computeViewMatrix(list(eye), list(target), list(up))
    proj = p.computeProjectionMatrixFOV(fov_deg, width / height, near, far)
    v = np.array(view, float).reshape(4, 4).T  # column-major -> world->GL camera
    cam_to_world = np.linalg.inv(v) @ np.diag([1.0, -1.0, -1.0, 1.0])
    f = (height / 2) / np.tan(np.deg2rad(fov_deg) / 2)
    return {
        "width": int(width), "height": int(height), "fx": float(f), "fy": float(f),
        "cx": (width - 1) / 2, "cy": (height - 1) / 2, "cam_to_world": cam_to_world.tolist(),
        "view_matrix": list(view), "projection_matrix": list(proj), "near": near, "far": far,
    }


def render_rgbd(client: int, camera: dict, seg: bool = False):
    """RGB uint8 [H, W, 3], depth float32 metres [H, W] (and the segmentation buffer)."""
    import pybullet as p

    w, h = camera["width"], camera["height"]
    _, _, rgba, zbuf, segbuf = p.getCameraImage(
        w, h, viewMatrix=camera["view_matrix"], projectionMatrix=camera["projection_matrix"],
        renderer=p.ER_TINY_RENDERER, physicsClientId=client,
    )
    rgb = np.asarray(rgba, np.uint8).reshape(h, w, 4)[:, :, :3].copy()
    zb = np.asarray(zbuf, np.float64).reshape(h, w)
    near, far = camera["near"], camera["far"]
    depth = (far * near / (far - (far - near) * zb)).astype(np.float32)
    if seg:
        return rgb, depth, np.asarray(segbuf, np.int64).reshape(h, w)
    return rgb, depth
