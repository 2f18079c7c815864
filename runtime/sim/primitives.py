"""Small primitive objects (a handle + head tool, a box) spawned straight into PyBullet.

Used by tests and by callers without the synthetic object generator: each has a
known affordance link, so grasp execution and scoring can be checked on their own.
"""

from __future__ import annotations

from dataclasses import dataclass

from runtime.sim.scene import SimObject


@dataclass(frozen=True)
class ToolSpec:
    """A T-shaped tool lying on the table: a handle (link 0, the affordance part) along x
    and a head (the base) at its far end."""

    handle_length: float = 0.14
    handle_width: float = 0.025
    handle_height: float = 0.025
    head_size: tuple[float, float, float] = (0.03, 0.09, 0.03)
    handle_mass: float = 0.08
    head_mass: float = 0.12
    friction: float = 1.0
    position: tuple[float, float] = (0.5, 0.0)  # xy of the handle centre
    yaw: float = 0.0


def spawn_tool(spec: ToolSpec = ToolSpec()):
    """A spawn callable for :meth:`GraspScene.add_object`."""

    def spawn(client: int) -> SimObject:
        import numpy as np
        import pybullet as p

        hx, hy, hz = (v / 2 for v in spec.head_size)
        head_col = p.createCollisionShape(p.GEOM_BOX, halfExtents=[hx, hy, hz], physicsClientId=client)
        head_vis = p.createVisualShape(p.GEOM_BOX, halfExtents=[hx, hy, hz], rgbaColor=[0.3, 0.3, 0.35, 1],
                                       physicsClientId=client)
        lh = [spec.handle_length / 2, spec.handle_width / 2, spec.handle_height / 2]
        h_col = p.createCollisionShape(p.GEOM_BOX, halfExtents=lh, physicsClientId=client)
        h_vis = p.createVisualShape(p.GEOM_BOX, halfExtents=lh, rgbaColor=[0.8, 0.45, 0.15, 1], physicsClientId=client)
        c, s = np.cos(spec.yaw), np.sin(spec.yaw)
        off = spec.handle_length / 2 + hx
        base = [spec.position[0] + c * off, spec.position[1] + s * off, hz]
        orn = p.getQuaternionFromEuler([0, 0, spec.yaw])
        body = p.createMultiBody(
            spec.head_mass, head_col, head_vis, base, orn,
            linkMasses=[spec.handle_mass], linkCollisionShapeIndices=[h_col], linkVisualShapeIndices=[h_vis],
            linkPositions=[[-off, 0, spec.handle_height / 2 - hz]], linkOrientations=[[0, 0, 0, 1]],
            linkInertialFramePositions=[[0, 0, 0]], linkInertialFrameOrientations=[[0, 0, 0, 1]],
            linkParentIndices=[0], linkJointTypes=[p.JOINT_FIXED], linkJointAxis=[[0, 0, 1]],
            physicsClientId=client,
        )
        for link in (-1, 0):
            p.changeDynamics(body, link, lateralFriction=spec.friction, physicsClientId=client)
        return SimObject(body, (0,), False, {-1: "head", 0: "handle"})

    return spawn


@dataclass
class RenderedScene:
    """One rendered view of a primitive object on the table, with its ground truth."""

    rgb: object
    depth: object
    camera: dict
    object_mask: object
    affordance_mask: object
    box: list[float]
    handle_centre: tuple[float, float, float]


def render_tool_scene(spec: ToolSpec = ToolSpec(), camera: dict | None = None, settle_steps: int = 30) -> RenderedScene:
    """Render ``spec`` (no robot in view) from ``camera`` (default: in front of and above the table)."""
    import numpy as np
    import pybullet as p

    from runtime.sim.camera import make_camera

    cam = camera or make_camera(eye=(0.95, 0.0, 0.55), target=(0.55, 0.0, 0.02))
    client = p.connect(p.DIRECT)
    try:
        col = p.createCollisionShape(p.GEOM_BOX, halfExtents=[0.8, 0.8, 0.025], physicsClientId=client)
        vis = p.createVisualShape(p.GEOM_BOX, halfExtents=[0.8, 0.8, 0.025], rgbaColor=[0.62, 0.5, 0.38, 1],
                                  physicsClientId=client)
        p.createMultiBody(0, col, vis, [0.5, 0, -0.025], physicsClientId=client)
        p.setGravity(0, 0, -9.81, physicsClientId=client)
        obj = spawn_tool(spec)(client)
        for _ in range(settle_steps):
            p.stepSimulation(physicsClientId=client)
        w, h = cam["width"], cam["height"]
        _, _, rgba, zbuf, seg = p.getCameraImage(
            w, h, viewMatrix=cam["view_matrix"], projectionMatrix=cam["projection_matrix"],
            renderer=p.ER_TINY_RENDERER, flags=p.ER_SEGMENTATION_MASK_OBJECT_AND_LINKINDEX, physicsClientId=client,
        )
        rgb = np.asarray(rgba, np.uint8).reshape(h, w, 4)[:, :, :3].copy()
        zb = np.asarray(zbuf, np.float64).reshape(h, w)
        near, far = cam["near"], cam["far"]
        depth = (far * near / (far - (far - near) * zb)).astype(np.float32)
        seg = np.asarray(seg, np.int64).reshape(h, w)
        body = np.where(seg >= 0, seg & ((1 << 24) - 1), -1)
        link = np.where(seg >= 0, (seg >> 24) - 1, -2)
        omask = body == obj.body_id
        amask = omask & np.isin(link, obj.affordance_links)
        ys, xs = np.nonzero(omask)
        box = [float(xs.min()), float(ys.min()), float(xs.max() + 1), float(ys.max() + 1)]
        hc = tuple(float(v) for v in p.getLinkState(obj.body_id, 0, physicsClientId=client)[0])
        return RenderedScene(rgb, depth, cam, omask, amask, box, hc)
    finally:
        p.disconnect(client)
