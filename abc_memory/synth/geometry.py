"""Small rigid-body and camera maths of the synthetic worlds: poses, rotations, look-at, OpenGL matrices."""

from __future__ import annotations

import math

import numpy as np


def transform(R=None, t=None) -> np.ndarray:
    T = np.eye(4)
    if R is not None:
        T[:3, :3] = R
    if t is not None:
        T[:3, 3] = t
    return T


def rot_z(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


def smoothstep(x: float) -> float:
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
    return transform(np.stack([x, y, z], axis=1), eye)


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


def slerp(R0: np.ndarray, R1: np.ndarray, s: float) -> np.ndarray:
    from scipy.spatial.transform import Rotation, Slerp

    rots = Rotation.from_matrix(np.stack([R0, R1]))
    return Slerp([0.0, 1.0], rots)([s]).as_matrix()[0]
