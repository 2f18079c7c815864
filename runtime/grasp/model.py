"""The grasp model: a parallel-jaw gripper (the Franka hand), one grasp in it, and AnyGrasp /
graspnetAPI ``GraspGroup`` arrays in and out.

Gripper frame (graspnetAPI's convention, used for every :class:`Grasp` here):
x = approach direction (from the palm towards the object), y = closing direction
(the line the fingers move along), z = x cross y. ``translation`` is the grasp
centre: the midpoint between the two fingertip pads. The Franka hand's own frame
(``panda_hand``/``panda_grasptarget``) has z = approach, y = closing, so its rotation
is ``[-z, y, x]`` of ours (:func:`to_panda_rotation`).

GraspGroup rows (N x 17): score, width, height, depth, rotation (9, row-major 3x3),
translation (3), object id. graspnetAPI's translation is the gripper's reference
point at the object surface and the fingers reach ``depth`` further along the
approach, so the fingertip midpoint is ``t + depth * x``; :func:`from_graspnet`
applies that shift and :func:`to_graspnet` undoes it.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from abc_memory.errors import InputError

GRASPNET_COLUMNS = 17


@dataclass(frozen=True)
class GripperConfig:
    """Franka hand geometry in the gripper frame (metres)."""

    max_width: float = 0.08  # maximum opening between the finger pads
    finger_depth: float = 0.04  # length of the finger pads along the approach
    tip_offset: float = 0.007  # fingertips lie this far beyond the grasp centre
    finger_thickness: float = 0.02  # along the closing axis
    finger_width: float = 0.02  # along the gripper z axis
    palm_offset: float = 0.047  # grasp centre -> palm face, along -approach
    palm_depth: float = 0.06
    palm_width: float = 0.21  # along closing
    palm_height: float = 0.065  # along gripper z
    open_clearance: float = 0.012  # each finger opens this much wider than the object ...
    # ... or, for a part too wide for that, as wide as the hand opens, if that leaves this much
    min_open_clearance: float = 0.012
    # observed points this close outside the enclosed part's edges still count as the part
    # (voxel averaging and depth noise move surface points by a few millimetres)
    collision_tolerance: float = 0.004


@dataclass
class Grasp:
    """A 7-DoF parallel-jaw grasp: rotation (x approach, y closing), centre, width, score."""

    rotation: np.ndarray
    translation: np.ndarray
    width: float
    score: float = 0.0
    source: str = "antipodal"
    info: dict = field(default_factory=dict)

    @property
    def approach(self) -> np.ndarray:
        return self.rotation[:, 0]

    @property
    def closing(self) -> np.ndarray:
        return self.rotation[:, 1]

    def to_json(self) -> dict:
        return {
            "rotation": np.asarray(self.rotation, float).round(6).tolist(),
            "translation": np.asarray(self.translation, float).round(6).tolist(),
            "width": round(float(self.width), 6),
            "score": round(float(self.score), 6),
            "source": self.source,
            "convention": "gripper frame: x approach, y closing; translation = fingertip midpoint (metres)",
        }


def to_panda_rotation(rotation: np.ndarray) -> np.ndarray:
    """Our gripper rotation -> the Franka hand's (z approach, y closing)."""
    r = np.asarray(rotation, float)
    return np.stack([-r[:, 2], r[:, 1], r[:, 0]], axis=1)


def orthonormalize(r: np.ndarray) -> np.ndarray:
    u, _, vt = np.linalg.svd(r)
    out = u @ vt
    if np.linalg.det(out) < 0:
        u[:, -1] *= -1
        out = u @ vt
    return out


def from_graspnet(array, where: str = "candidates", gripper: GripperConfig = GripperConfig()) -> list[Grasp]:
    """AnyGrasp / graspnetAPI ``GraspGroup.grasp_group_array`` (N x 17) -> grasps."""
    a = np.asarray(array)
    if a.dtype == object or not np.issubdtype(a.dtype, np.number):
        raise InputError(f"{where}: candidate array must be numeric, got dtype {a.dtype}")
    if a.ndim != 2 or a.shape[1] != GRASPNET_COLUMNS:
        raise InputError(
            f"{where}: candidate array must be N x {GRASPNET_COLUMNS} (score, width, height, depth, "
            f"rotation 9, translation 3, object id), got shape {a.shape}"
        )
    a = a.astype(np.float64)
    if not np.isfinite(a).all():
        raise InputError(f"{where}: candidate array holds NaN or infinite values")
    grasps = []
    for i, row in enumerate(a):
        r = row[4:13].reshape(3, 3)
        if not np.allclose(r @ r.T, np.eye(3), atol=1e-2) or np.linalg.det(r) < 0:
            raise InputError(f"{where}: row {i} rotation is not a proper rotation matrix")
        r = orthonormalize(r)
        t = row[13:16] + row[3] * r[:, 0]
        grasps.append(
            Grasp(r, t, float(row[1]), float(row[0]), source="graspnet", info={"row": i, "object_id": int(row[16]), "depth": float(row[3])})
        )
    return grasps


def to_graspnet(grasps: list[Grasp], height: float = 0.02, depth: float = 0.02) -> np.ndarray:
    """Grasps -> a GraspGroup array (N x 17), the inverse of :func:`from_graspnet`."""
    out = np.zeros((len(grasps), GRASPNET_COLUMNS))
    for i, g in enumerate(grasps):
        r = np.asarray(g.rotation, float)
        out[i, 0], out[i, 1], out[i, 2], out[i, 3] = g.score, g.width, height, depth
        out[i, 4:13] = r.reshape(-1)
        out[i, 13:16] = np.asarray(g.translation, float) - depth * r[:, 0]
        out[i, 16] = -1
    return out
