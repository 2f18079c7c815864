"""The Franka Panda of ``pybullet_data``: loading, inverse kinematics with a reachability
check, and joint / finger control. Everything runs in a given PyBullet client (DIRECT)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

ARM_JOINTS = (0, 1, 2, 3, 4, 5, 6)
FINGER_JOINTS = (9, 10)
FINGER_LINKS = (9, 10)
HAND_LINK = 8
GRASP_TARGET_LINK = 11  # panda_grasptarget: 0.105 m from the hand, between the fingertip pads


@dataclass(frozen=True)
class PandaConfig:
    """Robot parameters: home pose, IK settings and tolerances, motor forces."""

    urdf: str = "franka_panda/panda.urdf"
    base_position: tuple[float, float, float] = (0.0, 0.0, 0.0)
    home: tuple[float, ...] = (0.0, -0.4, 0.0, -2.4, 0.0, 2.0, 0.785)
    ik_iterations: int = 200
    ik_restarts: int = 3  # IK re-seeded from these many rest poses when the first misses
    ik_residual: float = 1e-5
    ik_pos_tol: float = 0.01  # metres: a pose is reachable if IK lands this close ...
    ik_rot_tol: float = 0.1  # ... and within this angle (radians)
    arm_force: float = 240.0  # N m, per arm joint motor
    arm_max_velocity: float = 1.5  # rad/s
    finger_force: float = 100.0  # N, per finger when closing (the Franka hand: 70 N continuous, 140 N peak)
    finger_friction: float = 1.5  # rubber pads; Bullet multiplies it with the object's
    position_gain: float = 0.3
    seed: int = 0


def quat_from_matrix(r: np.ndarray) -> tuple[float, float, float, float]:
    from scipy.spatial.transform import Rotation

    return tuple(float(v) for v in Rotation.from_matrix(np.asarray(r, float)).as_quat())  # xyzw


def matrix_from_quat(q) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    return Rotation.from_quat(np.asarray(q, float)).as_matrix()


def rotation_angle(r1: np.ndarray, r2: np.ndarray) -> float:
    c = (np.trace(r1.T @ r2) - 1) / 2
    return float(np.arccos(np.clip(c, -1.0, 1.0)))


class Panda:
    """One Panda in one PyBullet client."""

    def __init__(self, client: int, cfg: PandaConfig = PandaConfig()):
        import pybullet as p
        import pybullet_data

        self.p = p
        self.client = client
        self.cfg = cfg
        p.setAdditionalSearchPath(pybullet_data.getDataPath(), physicsClientId=client)
        self.body = p.loadURDF(
            cfg.urdf,
            basePosition=cfg.base_position,
            useFixedBase=True,
            flags=p.URDF_USE_SELF_COLLISION_EXCLUDE_PARENT,
            physicsClientId=client,
        )
        info = [p.getJointInfo(self.body, j, physicsClientId=client) for j in ARM_JOINTS]
        self.lower = np.array([i[8] for i in info])
        self.upper = np.array([i[9] for i in info])
        for link in FINGER_LINKS:
            p.changeDynamics(
                self.body,
                link,
                lateralFriction=cfg.finger_friction,
                spinningFriction=0.002,
                frictionAnchor=True,
                physicsClientId=client,
            )
        self.reset(cfg.home, 0.04)

    # ---------------------------------------------------------------- state
    def reset(self, arm_q, finger_opening: float) -> None:
        p = self.p
        for j, q in zip(ARM_JOINTS, arm_q):
            p.resetJointState(self.body, j, float(q), physicsClientId=self.client)
        for j in FINGER_JOINTS:
            p.resetJointState(self.body, j, float(finger_opening) / 2, physicsClientId=self.client)
        self.hold_arm(arm_q)
        self.set_fingers(finger_opening)

    def arm_q(self) -> np.ndarray:
        return np.array([self.p.getJointState(self.body, j, physicsClientId=self.client)[0] for j in ARM_JOINTS])

    def finger_q(self) -> np.ndarray:
        return np.array([self.p.getJointState(self.body, j, physicsClientId=self.client)[0] for j in FINGER_JOINTS])

    def target_pose(self) -> tuple[np.ndarray, np.ndarray]:
        st = self.p.getLinkState(self.body, GRASP_TARGET_LINK, computeForwardKinematics=True, physicsClientId=self.client)
        return np.array(st[4]), matrix_from_quat(st[5])

    # ---------------------------------------------------------------- kinematics
    def ik(self, position, rotation_panda: np.ndarray, rest=None) -> tuple[np.ndarray, float, float]:
        """Arm joints putting the grasp target at (position, rotation); returns (q, pos err, rot err).

        The error is measured by forward kinematics on the solution (state is restored)."""
        p = self.p
        orn = quat_from_matrix(rotation_panda)
        saved = [p.getJointState(self.body, j, physicsClientId=self.client)[:2] for j in ARM_JOINTS + FINGER_JOINTS]
        rests = [np.asarray(rest if rest is not None else self.cfg.home, float)]
        rng = np.random.default_rng(self.cfg.seed)
        for _ in range(max(self.cfg.ik_restarts - 1, 0)):
            rests.append(self.lower + rng.random(len(ARM_JOINTS)) * (self.upper - self.lower))
        best = (None, np.inf, np.inf)
        for r in rests:
            for j, q in zip(ARM_JOINTS, r):
                p.resetJointState(self.body, j, float(q), physicsClientId=self.client)
            sol = p.calculateInverseKinematics(
                self.body,
                GRASP_TARGET_LINK,
                list(map(float, position)),
                orn,
                lowerLimits=list(self.lower),
                upperLimits=list(self.upper),
                jointRanges=list(self.upper - self.lower),
                restPoses=list(r),
                maxNumIterations=self.cfg.ik_iterations,
                residualThreshold=self.cfg.ik_residual,
                physicsClientId=self.client,
            )
            q = np.clip(np.array(sol[: len(ARM_JOINTS)]), self.lower, self.upper)
            for j, v in zip(ARM_JOINTS, q):
                p.resetJointState(self.body, j, float(v), physicsClientId=self.client)
            pos, rot = self.target_pose()
            perr = float(np.linalg.norm(pos - np.asarray(position, float)))
            rerr = rotation_angle(rot, rotation_panda)
            if perr + 0.1 * rerr < best[1] + 0.1 * best[2]:
                best = (q, perr, rerr)
            if perr <= self.cfg.ik_pos_tol and rerr <= self.cfg.ik_rot_tol:
                break
        for (q, v), j in zip(saved, ARM_JOINTS + FINGER_JOINTS):
            p.resetJointState(self.body, j, q, v, physicsClientId=self.client)
        return best

    def reachable(self, position, rotation_panda: np.ndarray) -> tuple[bool, np.ndarray, float, float]:
        q, perr, rerr = self.ik(position, rotation_panda)
        return (perr <= self.cfg.ik_pos_tol and rerr <= self.cfg.ik_rot_tol), q, perr, rerr

    # ---------------------------------------------------------------- control
    def hold_arm(self, q) -> None:
        self.p.setJointMotorControlArray(
            self.body,
            list(ARM_JOINTS),
            self.p.POSITION_CONTROL,
            targetPositions=[float(v) for v in q],
            forces=[self.cfg.arm_force] * len(ARM_JOINTS),
            positionGains=[self.cfg.position_gain] * len(ARM_JOINTS),
            physicsClientId=self.client,
        )

    def set_fingers(self, opening: float, force: float | None = None) -> None:
        f = self.cfg.finger_force if force is None else force
        for j in FINGER_JOINTS:
            self.p.setJointMotorControl2(
                self.body,
                j,
                self.p.POSITION_CONTROL,
                targetPosition=float(np.clip(opening / 2, 0.0, 0.04)),
                force=f,
                maxVelocity=0.2,
                physicsClientId=self.client,
            )


class PandaKinematics:
    """A private DIRECT client holding only a Panda: IK reachability checks for grasp
    selection, with no simulation state to disturb. Not thread-safe: guard with a lock."""

    def __init__(self, cfg: PandaConfig = PandaConfig()):
        import pybullet as p

        self._p = p
        self.client = p.connect(p.DIRECT)
        self.robot = Panda(self.client, cfg)

    def reachable(self, position, rotation_panda):
        return self.robot.reachable(position, rotation_panda)

    def close(self) -> None:
        try:
            self._p.disconnect(self.client)
        except Exception:  # already gone
            pass

    def __del__(self):  # pragma: no cover - best effort
        self.close()
