"""The PyBullet grasp scene: table, Franka Panda, one object; grasp execution and scoring.

Execution (all at 240 Hz, position control, deterministic in DIRECT mode):
home -> pre-grasp (``pregrasp_distance`` back along the approach, joint-space move)
-> straight-line approach -> close the fingers with ``finger_force`` -> lift
``lift_height`` straight up -> hold ``hold_time``. For an object fixed to the world
(drawer, door handle) the lift is replaced by a pull of ``pull_distance`` along
``grasp.info["pull_direction"]`` (the planner's estimate of the outward normal of the face
the handle is mounted on, :mod:`runtime.grasp.pull`), or, without one, horizontally
(:func:`pull_direction`); the pull then follows the handle's own motion (a door's arc).

Scoring:
- lift success (free objects): the object's base rose at least ``success_height`` and
  both fingers touch it at the end of the hold;
- pull success (fixed objects: drawer on its slide, door on its hinge): during the pull
  and the hold, the part moved at least ``pull_success`` from where it was while both
  fingers touched it (a door that swings on out of the grip after opening still counts;
  a handle that slips before it moved does not)
  — fixed handles are scored on a real close-and-pull, not on the point alone (reported
  under ``lift_success`` with ``mode = "pull"``);
- affordance hit: at the first simulation step with any finger-object contact, at least
  ``hit_fraction`` of those contacts lie on the object's affordance links.

Trajectory (optional, for recordings such as :mod:`runtime.grasp.record`): pass a list as
``execute(..., trajectory=[])`` and it receives one :class:`TrajectoryStep` per simulation
step (the joints, every Panda link frame and the object's position after that step). Reading
the state does not change the simulation: the outcome is the same with or without it.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import asdict, dataclass, field

import numpy as np

from runtime.grasp.candidates import Grasp, to_panda_rotation
from runtime.sim.panda import ARM_JOINTS, FINGER_JOINTS, FINGER_LINKS, GRASP_TARGET_LINK, Panda, PandaConfig


@dataclass(frozen=True)
class SimConfig:
    """Simulation and grasp-execution parameters (times in seconds, lengths in metres)."""

    timestep: float = 1.0 / 240.0
    gravity: float = -9.81
    table_size: tuple[float, float, float] = (1.6, 1.6, 0.05)  # x, y, thickness
    table_centre_xy: tuple[float, float] = (0.5, 0.0)
    table_friction: float = 0.8
    settle_time: float = 0.25
    move_time: float = 1.0
    pregrasp_distance: float = 0.10
    hover_height: float = 0.12  # the joint-space move ends this far above the pre-grasp, then descends
    approach_time: float = 1.0
    close_time: float = 0.6
    lift_height: float = 0.15
    lift_time: float = 1.0
    hold_time: float = 1.0
    pull_distance: float = 0.10
    # The pull follows the handle: each step starts from where the hand is and heads along the
    # pull direction turned this much (0-1) towards the hand's measured motion, so a door's arc
    # (or any constrained path) is followed instead of fought; at most pull_time_factor x lift_time.
    pull_follow: float = 0.5
    pull_time_factor: float = 2.0
    success_height: float = 0.10
    # Bullet's point contacts have no torsional friction; a finger pad's contact patch has.
    # Bullet combines spinning friction as spin_a * lateral_b + spin_b * lateral_a (metres), so
    # the fingers carry this value, the object none: finger-object torsion = this * the object's
    # lateral friction (about 1 N m per pad at 100 N). (An object spin of 1 would make every
    # contact of the object, the table's included, resist twisting as a 1 m wide patch: a door
    # held in the fingers could not turn on its hinge.)
    pad_torsional_friction: float = 0.01
    pull_success: float = 0.03  # metres the handle must move with the pull
    hit_fraction: float = 0.5
    ik_every: int = 4  # Cartesian segments re-solve IK every this many steps
    open_clearance: float = 0.012  # pre-shape: fingers open this much wider than the grasp per side
    video_fps: int = 30
    video_size: tuple[int, int] = (320, 240)
    panda: PandaConfig = PandaConfig()


@dataclass
class SimObject:
    body_id: int
    affordance_links: tuple[int, ...]
    fixed: bool = False
    link_names: dict = field(default_factory=dict)


@dataclass
class SimResult:
    """What happened when the grasp was executed."""

    executed: bool
    lift_success: bool
    affordance_hit: bool
    mode: str  # "lift" or "pull"
    first_contact_links: list[int]
    first_contact_phase: str | None
    object_rise: float
    pull_motion: float
    fingers_in_contact: bool
    ik_error: dict
    sim_time: float
    reason: str = ""
    frames: int = 0
    pull_motion_held: float = 0.0  # how far the part moved while both fingers touched it (pull mode)

    def to_json(self) -> dict:
        d = asdict(self)
        for k in ("object_rise", "pull_motion", "pull_motion_held", "sim_time"):
            d[k] = round(float(d[k]), 5)
        return d


@dataclass
class TrajectoryStep:
    """The robot and the object after one simulation step (world frame, metres, radians)."""

    step: int  # 0-based simulation step of the execution
    time: float  # seconds since the execution began, at the end of this step
    phase: str  # settle, move, approach, close, lift or pull, hold
    arm_q: np.ndarray  # [7] arm joint positions (ARM_JOINTS)
    finger_q: np.ndarray  # [2] finger joint positions (FINGER_JOINTS), metres each
    link_positions: np.ndarray  # [1 + links, 3]: the Panda's base, then each link frame in URDF joint order
    object_position: np.ndarray  # [3] the object's base

    @property
    def ee_position(self) -> np.ndarray:
        """The grasp target (fingertip midpoint, ``panda_grasptarget``)."""
        return self.link_positions[GRASP_TARGET_LINK + 1]


def pull_direction(approach: np.ndarray, centre: np.ndarray) -> np.ndarray:
    """Horizontal pull for a fixed handle: back along the approach when it is mostly
    horizontal (a handle taken from the front), else towards the robot base."""
    back = -np.array([approach[0], approach[1], 0.0])
    if np.linalg.norm(back) < 0.5:
        back = -np.array([centre[0], centre[1], 0.0])
    return back / max(np.linalg.norm(back), 1e-9)


class _Recorder:
    """Renders the scene camera every few steps into an MP4 (``mp4v``)."""

    def __init__(self, p, client, path, view, proj, fps, size, timestep):
        import cv2

        self.p, self.client, self.view, self.proj = p, client, view, proj
        self.size = size
        self.every = max(int(round(1.0 / (fps * timestep))), 1)
        self.writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), fps, size)
        if not self.writer.isOpened():
            from abc_memory.errors import UserError

            raise UserError(f"{path}: cannot open an mp4v video writer here")
        self.count = 0
        self.step = 0

    def render(self, size=None):
        w, h = size or self.size
        img = self.p.getCameraImage(
            w, h, viewMatrix=self.view, projectionMatrix=self.proj, renderer=self.p.ER_TINY_RENDERER,
            physicsClientId=self.client,
        )[2]
        return np.asarray(img, np.uint8).reshape(h, w, 4)[:, :, :3]

    def tick(self):
        if self.step % self.every == 0:
            import cv2

            self.writer.write(cv2.cvtColor(self.render(), cv2.COLOR_RGB2BGR))
            self.count += 1
        self.step += 1

    def close(self):
        self.writer.release()


class GraspScene:
    """A DIRECT PyBullet world with the table (top at z = 0) and the Panda at the origin."""

    def __init__(self, cfg: SimConfig = SimConfig()):
        import pybullet as p

        self.p = p
        self.cfg = cfg
        self.client = p.connect(p.DIRECT)
        p.resetSimulation(physicsClientId=self.client)
        p.setPhysicsEngineParameter(
            fixedTimeStep=cfg.timestep, numSolverIterations=150, deterministicOverlappingPairs=1,
            physicsClientId=self.client,
        )
        p.setGravity(0, 0, cfg.gravity, physicsClientId=self.client)
        sx, sy, sz = cfg.table_size
        col = p.createCollisionShape(p.GEOM_BOX, halfExtents=[sx / 2, sy / 2, sz / 2], physicsClientId=self.client)
        vis = p.createVisualShape(
            p.GEOM_BOX, halfExtents=[sx / 2, sy / 2, sz / 2], rgbaColor=[0.62, 0.5, 0.38, 1], physicsClientId=self.client
        )
        self.table = p.createMultiBody(
            0, col, vis, [cfg.table_centre_xy[0], cfg.table_centre_xy[1], -sz / 2], physicsClientId=self.client
        )
        p.changeDynamics(self.table, -1, lateralFriction=cfg.table_friction, physicsClientId=self.client)
        self.robot = Panda(self.client, cfg.panda)
        self.obj: SimObject | None = None
        self._trajectory: list | None = None  # execute(trajectory=...): one TrajectoryStep per step
        self._trajectory_start = 0
        self._phase = {"name": "settle"}

    def close(self) -> None:
        try:
            self.p.disconnect(self.client)
        except Exception:
            pass

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    # ---------------------------------------------------------------- set-up
    def add_object(self, spawn: Callable[[int], SimObject]) -> SimObject:
        """``spawn(client_id) -> SimObject`` creates the object in this client."""
        self.obj = spawn(self.client)
        p = self.p
        for link in range(-1, p.getNumJoints(self.obj.body_id, physicsClientId=self.client)):
            p.changeDynamics(self.obj.body_id, link, spinningFriction=0.0, physicsClientId=self.client)
        for link in FINGER_LINKS:
            p.changeDynamics(self.robot.body, link, spinningFriction=self.cfg.pad_torsional_friction,
                             physicsClientId=self.client)
        return self.obj

    def _step(self, n: int, rec: _Recorder | None, on_step=None) -> None:
        for _ in range(n):
            self.p.stepSimulation(physicsClientId=self.client)
            if self._trajectory is not None:
                self._trajectory.append(self._sample())
            if on_step is not None:
                on_step()
            if rec is not None:
                rec.tick()

    def _sample(self) -> TrajectoryStep:
        """The state after the step just taken (reads only: no simulation state changes)."""
        p, c, body = self.p, self.client, self.robot.body
        links = p.getLinkStates(body, list(range(p.getNumJoints(body, physicsClientId=c))),
                                computeForwardKinematics=True, physicsClientId=c)
        base = p.getBasePositionAndOrientation(body, physicsClientId=c)[0]
        q = [s[0] for s in p.getJointStates(body, list(ARM_JOINTS + FINGER_JOINTS), physicsClientId=c)]
        obj = p.getBasePositionAndOrientation(self.obj.body_id, physicsClientId=c)[0]
        i = len(self._trajectory) - self._trajectory_start
        return TrajectoryStep(
            step=i, time=(i + 1) * self.cfg.timestep, phase=self._phase["name"],
            arm_q=np.array(q[: len(ARM_JOINTS)]), finger_q=np.array(q[len(ARM_JOINTS):]),
            link_positions=np.array([base] + [s[4] for s in links], float), object_position=np.array(obj, float),
        )

    def _finger_contacts(self, link_filter=None) -> list[tuple[int, int]]:
        """(finger link, object link) for every current finger-object contact."""
        out = []
        for c in self.p.getContactPoints(bodyA=self.robot.body, bodyB=self.obj.body_id, physicsClientId=self.client):
            if c[3] in FINGER_LINKS and (link_filter is None or c[4] in link_filter):
                out.append((c[3], c[4]))
        return out

    def _affordance_position(self) -> np.ndarray:
        """World position of the first affordance link (the base if it is the base)."""
        links = self.obj.affordance_links or (-1,)
        if links[0] == -1:
            return np.array(self.p.getBasePositionAndOrientation(self.obj.body_id, physicsClientId=self.client)[0])
        return np.array(self.p.getLinkState(self.obj.body_id, links[0], physicsClientId=self.client)[0])

    def render(self, view, proj, width: int, height: int) -> np.ndarray:
        img = self.p.getCameraImage(
            width, height, viewMatrix=view, projectionMatrix=proj, renderer=self.p.ER_TINY_RENDERER,
            physicsClientId=self.client,
        )[2]
        return np.asarray(img, np.uint8).reshape(height, width, 4)[:, :, :3]

    # ---------------------------------------------------------------- execution
    def _cartesian(self, start, end, rot_panda, duration, rec, on_step=None):
        """Move the grasp target along a straight line, re-solving IK every few steps."""
        steps = max(int(round(duration / self.cfg.timestep)), 1)
        seg = self.cfg.ik_every
        for s in range(0, steps, seg):
            a = min((s + seg) / steps, 1.0)
            target = (1 - a) * np.asarray(start) + a * np.asarray(end)
            q, _, _ = self.robot.ik(target, rot_panda, rest=self.robot.arm_q())
            self.robot.hold_arm(q)
            self._step(min(seg, steps - s), rec, on_step)

    def _pull(self, start, direction, rot_panda, rec, on_step=None):
        """Pull the closed hand ``pull_distance`` along a path that starts along ``direction``
        and bends with the handle's own motion (a door swings on an arc, a drawer slides
        straight): each segment re-solves IK from the hand's measured position."""
        cfg = self.cfg
        seg = cfg.ik_every
        n_seg = max(int(round(cfg.lift_time / cfg.timestep / seg)), 1)
        step_len = cfg.pull_distance / n_seg
        d = np.asarray(direction, float) / max(np.linalg.norm(direction), 1e-9)
        pos = np.asarray(start, float)
        travelled = 0.0
        for _ in range(int(np.ceil(n_seg * cfg.pull_time_factor))):
            if travelled >= cfg.pull_distance:
                break
            target = pos + step_len * d
            q, _, _ = self.robot.ik(target, rot_panda, rest=self.robot.arm_q())
            self.robot.hold_arm(q)
            self._step(seg, rec, on_step)
            new = self.robot.target_pose()[0]
            moved = new - pos
            dist = float(np.linalg.norm(moved))
            if dist > 0.3 * step_len:
                d = (1 - cfg.pull_follow) * d + cfg.pull_follow * moved / dist
                d /= max(np.linalg.norm(d), 1e-9)
            travelled += max(float(moved @ d), 0.0)
            pos = new

    def execute(self, grasp: Grasp, video_path=None, camera: dict | None = None,
                trajectory: list | None = None) -> SimResult:
        """Run the grasp on the object added with :meth:`add_object` and score it.

        ``trajectory``: a list that receives one :class:`TrajectoryStep` per simulation step."""
        cfg, p = self.cfg, self.p
        assert self.obj is not None, "add_object() first"
        rec = None
        if video_path is not None and camera is not None:
            w, h = cfg.video_size
            proj = camera["projection_matrix"]
            rec = _Recorder(p, self.client, video_path, camera["view_matrix"], proj, cfg.video_fps, (w, h), cfg.timestep)
        self._trajectory = trajectory
        self._trajectory_start = len(trajectory) if trajectory is not None else 0
        try:
            return self._execute(grasp, rec)
        finally:
            self._trajectory = None
            if rec is not None:
                rec.close()

    def _execute(self, grasp: Grasp, rec) -> SimResult:
        cfg, p, robot, obj = self.cfg, self.p, self.robot, self.obj
        phase = self._phase = {"name": "settle"}
        rot = to_panda_rotation(grasp.rotation)
        approach = np.asarray(grasp.rotation)[:, 0]
        centre = np.asarray(grasp.translation, float)
        pre = centre - cfg.pregrasp_distance * approach
        opening = float(min(grasp.width + 2 * cfg.open_clearance, 0.08))
        robot.reset(cfg.panda.home, opening)
        self._step(int(cfg.settle_time / cfg.timestep), rec)
        base0 = np.array(p.getBasePositionAndOrientation(obj.body_id, physicsClientId=self.client)[0])
        aff0 = self._affordance_position()

        hover = pre + np.array([0.0, 0.0, cfg.hover_height])
        if "clear_z" in grasp.info:  # the planner saw taller things nearby (a door, a cabinet)
            hover[2] = max(hover[2], float(grasp.info["clear_z"]))
        q_hover, _, _ = robot.ik(hover, rot)
        q_pre, e_pre, r_pre = robot.ik(pre, rot, rest=q_hover)
        if e_pre > cfg.panda.ik_pos_tol or r_pre > cfg.panda.ik_rot_tol:
            q_pre, e_pre, r_pre = robot.ik(pre, rot)
        q_grasp, e_g, r_g = robot.ik(centre, rot, rest=q_pre)
        if e_g > cfg.panda.ik_pos_tol or r_g > cfg.panda.ik_rot_tol:
            # the planner checked reachability from the home pose: try that seed too
            q_grasp, e_g, r_g = min((q_grasp, e_g, r_g), robot.ik(centre, rot), key=lambda t: t[1] + 0.1 * t[2])
        ik_error = {"pregrasp_m": round(e_pre, 5), "grasp_m": round(e_g, 5), "pregrasp_rad": round(r_pre, 4),
                    "grasp_rad": round(r_g, 4)}
        tol_p, tol_r = cfg.panda.ik_pos_tol, cfg.panda.ik_rot_tol
        if e_pre > tol_p or e_g > tol_p or r_pre > tol_r or r_g > tol_r:
            return SimResult(False, False, False, "pull" if obj.fixed else "lift", [], None, 0.0, 0.0, False,
                             ik_error, 0.0, reason="grasp or pre-grasp pose not reachable by IK",
                             frames=rec.count if rec else 0)

        first: dict = {"links": [], "phase": None}
        phase["name"] = "move"

        aff_links = set(obj.affordance_links)
        held = {"motion": 0.0}

        def watch():
            if first["phase"] is None:
                cs = self._finger_contacts()
                if cs:
                    first["links"] = [c[1] for c in cs]
                    first["phase"] = phase["name"]
            if obj.fixed and phase["name"] in ("pull", "hold"):
                if set(FINGER_LINKS) <= {c[0] for c in self._finger_contacts(aff_links)}:
                    held["motion"] = max(held["motion"], float(np.linalg.norm(self._affordance_position() - aff0)))

        # move in joint space to above the pre-grasp, then straight down to it
        q0 = robot.arm_q()
        steps = int(round(cfg.move_time / cfg.timestep))
        for s in range(0, steps, cfg.ik_every):
            a = min((s + cfg.ik_every) / steps, 1.0)
            a = 0.5 - 0.5 * np.cos(np.pi * a)
            robot.hold_arm((1 - a) * q0 + a * q_hover)
            self._step(min(cfg.ik_every, steps - s), rec, watch)
        self._cartesian(hover, pre, rot, cfg.approach_time / 2, rec, watch)
        phase["name"] = "approach"
        self._cartesian(pre, centre, rot, cfg.approach_time, rec, watch)
        phase["name"] = "close"
        robot.set_fingers(0.0)
        self._step(int(round(cfg.close_time / cfg.timestep)), rec, watch)

        if obj.fixed:
            phase["name"] = "pull"
            given = grasp.info.get("pull_direction")
            back = pull_direction(approach, centre) if given is None else np.asarray(given, float)
            back = back / max(np.linalg.norm(back), 1e-9)
            self._pull(centre, back, rot, rec, watch)
        else:
            phase["name"] = "lift"
            top = centre + np.array([0.0, 0.0, cfg.lift_height])
            self._cartesian(centre, top, rot, cfg.lift_time, rec, watch)
        phase["name"] = "hold"
        self._step(int(round(cfg.hold_time / cfg.timestep)), rec, watch)

        base1 = np.array(p.getBasePositionAndOrientation(obj.body_id, physicsClientId=self.client)[0])
        contacts = self._finger_contacts()
        fingers = {c[0] for c in contacts}
        both = set(FINGER_LINKS) <= fingers
        rise = float(base1[2] - base0[2])
        hits = [link for link in first["links"] if link in aff_links]
        hit = bool(first["links"]) and len(hits) / len(first["links"]) >= cfg.hit_fraction
        pull = 0.0
        if obj.fixed:
            pull = float(np.linalg.norm(self._affordance_position() - aff0))
            success = held["motion"] >= cfg.pull_success
            mode = "pull"
        else:
            success = both and rise >= cfg.success_height
            mode = "lift"
        if success:
            reason = ""
        elif obj.fixed:
            reason = (f"the handle moved {held['motion'] * 100:.1f} cm while held (needs "
                      f"{cfg.pull_success * 100:.0f} cm)")
        else:
            reason = "fingers lost the object" if not both else "object not raised enough"
        sim_time = (
            cfg.settle_time + cfg.move_time + 1.5 * cfg.approach_time + cfg.close_time + cfg.lift_time + cfg.hold_time
        )
        return SimResult(
            True, bool(success), hit, mode, sorted(set(first["links"])), first["phase"], rise, pull, both, ik_error,
            sim_time, reason=reason, frames=rec.count if rec else 0, pull_motion_held=held["motion"],
        )
