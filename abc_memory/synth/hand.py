"""An articulated, skin-coloured hand (palm, four 3-phalanx fingers, a 3-link thumb, wrist, sleeve).

Its skin colour comes from the generator's optical skin model (:mod:`abc_memory.synth.skin_optics`),
its sleeve from a fabric palette (:mod:`abc_memory.synth.materials`).

Palm frame: origin at the palm centre, x from the wrist to the knuckles, z out of
the palm (towards what it holds), y = z x x (the little-finger side of a right
hand; a left hand is the mirror image, thumb on +y). Fingers flex about -y, so a
positive angle curls them towards +z.

The same kinematic description drives two things: :func:`forward_kinematics`
(numpy, used to close the fingers on a part until they touch it) and
:func:`build_hand` (one pybullet multibody with revolute joints, posed each frame
with ``resetBasePositionAndOrientation`` / ``resetJointState``). Links 0.. are
the phalanges in ``HandModel.chains`` order, then the wrist, then the sleeve; the
hand mask is the palm (base, link -1) plus every link but the sleeve.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from abc_memory.synth.objects import matrix_to_quat, quat_to_matrix


@dataclass(frozen=True)
class HandConfig:
    """Adult hand sizes (metres) before the per-clip scale, and how far joints may bend."""

    palm_half: tuple[float, float, float] = (0.045, 0.041, 0.013)
    finger_lengths: tuple[tuple[float, float, float], ...] = (
        (0.044, 0.026, 0.021),  # index
        (0.049, 0.03, 0.022),  # middle
        (0.046, 0.028, 0.021),  # ring
        (0.036, 0.021, 0.018),  # little
    )
    finger_radii: tuple[float, ...] = (0.0085, 0.009, 0.0085, 0.0075)
    finger_y: tuple[float, ...] = (-0.029, -0.0095, 0.0095, 0.029)
    thumb_lengths: tuple[float, float, float] = (0.04, 0.032, 0.026)
    thumb_radius: float = 0.0105
    thumb_base: tuple[float, float, float] = (-0.022, -0.036, 0.004)
    # the open thumb points out of the palm, tilted towards the wrist, and curls towards the knuckles (+x):
    # it wraps a held bar from the side opposite the fingers, as in a cylindrical power grasp
    thumb_dir: tuple[float, float, float] = (-0.5, 0.0, 0.87)
    thumb_curl: tuple[float, float, float] = (1.0, 0.0, 0.0)
    max_flex_deg: float = 100.0
    # where a held bar crosses the palm, as a fraction of the palm half-length from its centre towards the
    # knuckles: deep in the palm (power grasp), so the fingers wrap it and the hand's skin centres on it
    bar_position: float = 0.5
    flex_step_deg: float = 1.5
    scale_range: tuple[float, float] = (0.92, 1.08)
    wrist_length: float = 0.05
    sleeve_length: float = 0.32
    sleeve_radius: float = 0.036


def axis_rotation(axis, angle) -> np.ndarray:
    """The 3x3 rotation by ``angle`` (radians) about ``axis`` (Rodrigues)."""
    a = np.asarray(axis, dtype=float)
    a = a / np.linalg.norm(a)
    x, y, z = a
    c, s = math.cos(angle), math.sin(angle)
    C = 1 - c
    return np.array(
        [
            [c + x * x * C, x * y * C - z * s, x * z * C + y * s],
            [y * x * C + z * s, c + y * y * C, y * z * C - x * s],
            [z * x * C - y * s, z * y * C + x * s, c + z * z * C],
        ]
    )


def _frame_from_x(xdir, zhint=(0, 0, 1)) -> np.ndarray:
    x = np.asarray(xdir, float)
    x = x / np.linalg.norm(x)
    z = np.asarray(zhint, float) - x * np.dot(zhint, x)
    z = z / np.linalg.norm(z)
    y = np.cross(z, x)
    return np.stack([x, y, z], axis=1)


@dataclass(frozen=True)
class Chain:
    """A digit: base position/orientation in the palm frame, bone lengths, radius, flexion axis (local)."""

    name: str
    base: tuple[float, float, float]
    base_rot: tuple[tuple[float, ...], ...]
    lengths: tuple[float, ...]
    radius: float
    axis: tuple[float, float, float] = (0.0, -1.0, 0.0)


@dataclass(frozen=True)
class HandModel:
    side: str
    scale: float
    skin: tuple[float, float, float, float]
    sleeve: tuple[float, float, float, float]
    palm_half: tuple[float, float, float]
    chains: tuple[Chain, ...]
    wrist_length: float
    sleeve_length: float
    sleeve_radius: float

    @property
    def n_joints(self) -> int:
        return sum(len(c.lengths) for c in self.chains)

    @property
    def hand_links(self) -> list[int]:
        """Links that count as hand (palm is the base, -1); the sleeve does not."""
        return [-1] + list(range(self.n_joints + 1))

    def to_json(self) -> dict:
        return {"side": self.side, "scale": round(self.scale, 5), "skin": [round(c, 4) for c in self.skin],
                "sleeve": [round(c, 4) for c in self.sleeve]}


def skin_tone(rng: np.random.Generator) -> tuple[float, float, float, float]:
    """A skin albedo (RGBA) from the optical skin model, light to dark, under neutral daylight."""
    from abc_memory.synth import skin_optics as SO

    rgb = SO.skin_albedo(SO.sample_skin(rng), SO.make_illuminant(6500.0, 1.0))
    return (round(rgb[0], 4), round(rgb[1], 4), round(rgb[2], 4), 1.0)


def make_hand(rng: np.random.Generator, side: str = "right", config: HandConfig = HandConfig(),
              skin: tuple[float, ...] | None = None, sleeve: tuple[float, ...] | None = None) -> HandModel:
    """A hand of ``side``; ``skin`` / ``sleeve``: RGBA albedos (drawn from ``rng`` when not given)."""
    if side not in ("left", "right"):
        raise ValueError(f"hand side must be 'left' or 'right', got {side!r}")
    k = float(rng.uniform(*config.scale_range))
    m = 1.0 if side == "right" else -1.0
    chains = []
    names = ("index", "middle", "ring", "little")
    splay = (0.06, 0.0, -0.05, -0.11)
    for i, name in enumerate(names):
        base = (config.palm_half[0] * k, m * config.finger_y[i] * k, 0.0)
        rot = _frame_from_x((math.cos(splay[i]), m * -math.sin(splay[i]), 0.0))
        chains.append(Chain(name, base, tuple(map(tuple, rot)), tuple(v * k for v in config.finger_lengths[i]),
                            config.finger_radii[i] * k))
    tb = config.thumb_base
    td = config.thumb_dir
    rot = _frame_from_x((td[0], m * td[1], td[2]), zhint=tuple(config.thumb_curl))
    chains.append(Chain("thumb", (tb[0] * k, m * tb[1] * k, tb[2] * k), tuple(map(tuple, rot)),
                        tuple(v * k for v in config.thumb_lengths), config.thumb_radius * k))
    return HandModel(
        side=side,
        scale=k,
        skin=tuple(skin) if skin is not None else skin_tone(rng),
        sleeve=tuple(sleeve) if sleeve is not None else _sleeve(rng),
        palm_half=tuple(v * k for v in config.palm_half),
        chains=tuple(chains),
        wrist_length=config.wrist_length * k,
        sleeve_length=config.sleeve_length,
        sleeve_radius=config.sleeve_radius * k,
    )


def _sleeve(rng: np.random.Generator) -> tuple[float, float, float, float]:
    from abc_memory.synth.materials import away_from_skin

    _, rgb = away_from_skin(("fabric",), rng)
    return (round(rgb[0], 4), round(rgb[1], 4), round(rgb[2], 4), 1.0)


def forward_kinematics(hand: HandModel, angles: np.ndarray) -> list[tuple[np.ndarray, np.ndarray]]:
    """Per phalanx (chain order): (start, end) points in the palm frame for joint ``angles`` (radians)."""
    out = []
    j = 0
    for ch in hand.chains:
        R = np.array(ch.base_rot)
        t = np.array(ch.base)
        for L in ch.lengths:
            R = R @ axis_rotation(ch.axis, angles[j])
            end = t + R[:, 0] * L
            out.append((t, end))
            t = end
            j += 1
    return out


def _seg_line_dist(a, b, c, u, half_len) -> float:
    """Smallest distance between segment ab and the axis segment c + s u, |s| <= half_len (sampled)."""
    ts = np.linspace(0.0, 1.0, 7)[:, None]
    pts = a[None] + ts * (b - a)[None]
    s = np.clip((pts - c) @ u, -half_len, half_len)
    d = pts - (c[None] + s[:, None] * u[None])
    return float(np.sqrt((d * d).sum(axis=1)).min())


def close_on_bar(hand: HandModel, center, axis, radius: float, half_len: float,
                 config: HandConfig = HandConfig()) -> np.ndarray:
    """Joint angles that wrap the hand around a bar (palm frame), proximal joints first, until touching.

    Each joint bends in small steps until a phalanx at or beyond it would enter the
    bar (distance < bar radius + phalanx radius); a digit that misses the bar
    curls fully, as a real one does.
    """
    c = np.asarray(center, float)
    u = np.asarray(axis, float)
    u = u / np.linalg.norm(u)
    angles = np.zeros(hand.n_joints)
    step = math.radians(config.flex_step_deg)
    amax = math.radians(config.max_flex_deg)
    j0 = 0
    for ch in hand.chains:
        n = len(ch.lengths)
        lim = amax * (0.75 if ch.name == "thumb" else 1.0)
        for j in range(j0, j0 + n):
            while angles[j] + step <= lim:
                angles[j] += step
                segs = forward_kinematics(hand, angles)[j:j0 + n]
                if any(_seg_line_dist(a, b, c, u, half_len) < radius + ch.radius for a, b in segs):
                    angles[j] -= step
                    break
        j0 += n
    return angles


def build_hand(hand: HandModel, client_id: int) -> int:
    """The hand as one kinematic pybullet multibody (no collision shapes; posed, not simulated)."""
    import pybullet as p

    kw = {"physicsClientId": client_id}
    palm = p.createVisualShape(p.GEOM_BOX, halfExtents=list(hand.palm_half), rgbaColor=list(hand.skin), **kw)
    along_x = matrix_to_quat(axis_rotation((0, 1, 0), math.pi / 2))
    vis, poss, orns, parents, jtypes, axes = [], [], [], [], [], []
    idx = 0
    for ch in hand.chains:
        for k, L in enumerate(ch.lengths):
            r = ch.radius * (1.0 - 0.08 * k)
            v = p.createVisualShape(p.GEOM_CAPSULE, radius=r, length=max(L - r, 0.002), rgbaColor=list(hand.skin),
                                    visualFramePosition=[L / 2, 0, 0], visualFrameOrientation=list(along_x), **kw)
            vis.append(v)
            if k == 0:
                poss.append(list(ch.base))
                orns.append(list(matrix_to_quat(np.array(ch.base_rot))))
                parents.append(0)
            else:
                poss.append([ch.lengths[k - 1], 0, 0])
                orns.append([0, 0, 0, 1])
                parents.append(idx)  # 1-based index of the previous link
            jtypes.append(p.JOINT_REVOLUTE)
            axes.append(list(ch.axis))
            idx += 1
    ph = hand.palm_half
    wr = p.createVisualShape(p.GEOM_CAPSULE, radius=ph[2] * 1.9, length=hand.wrist_length,
                             rgbaColor=list(hand.skin), visualFrameOrientation=list(along_x), **kw)
    vis.append(wr)
    poss.append([-ph[0] - hand.wrist_length / 2 + 0.01, 0, 0])
    orns.append([0, 0, 0, 1])
    parents.append(0)
    jtypes.append(p.JOINT_FIXED)
    axes.append([0, 0, 1])
    sl = p.createVisualShape(p.GEOM_CAPSULE, radius=hand.sleeve_radius, length=hand.sleeve_length,
                             rgbaColor=list(hand.sleeve), visualFrameOrientation=list(along_x), **kw)
    vis.append(sl)
    poss.append([-ph[0] - hand.wrist_length - hand.sleeve_length / 2 + 0.005, 0, -0.003])
    orns.append([0, 0, 0, 1])
    parents.append(0)
    jtypes.append(p.JOINT_FIXED)
    axes.append([0, 0, 1])
    n = len(vis)
    body = p.createMultiBody(
        baseMass=0.0, baseCollisionShapeIndex=-1, baseVisualShapeIndex=palm,
        linkMasses=[0.0] * n, linkCollisionShapeIndices=[-1] * n, linkVisualShapeIndices=vis,
        linkPositions=poss, linkOrientations=orns,
        linkInertialFramePositions=[[0, 0, 0]] * n, linkInertialFrameOrientations=[[0, 0, 0, 1]] * n,
        linkParentIndices=parents, linkJointTypes=jtypes, linkJointAxis=axes, **kw,
    )
    if body < 0:
        raise RuntimeError("pybullet could not create the hand")
    return body


def pose_hand(body: int, client_id: int, palm_to_world: np.ndarray, angles: np.ndarray) -> None:
    import pybullet as p

    kw = {"physicsClientId": client_id}
    p.resetBasePositionAndOrientation(body, palm_to_world[:3, 3].tolist(), list(matrix_to_quat(palm_to_world[:3, :3])),
                                      **kw)
    for j, a in enumerate(angles):
        p.resetJointState(body, j, float(a), **kw)


__all__ = [
    "HandConfig", "HandModel", "Chain", "make_hand", "forward_kinematics", "close_on_bar", "build_hand",
    "pose_hand", "skin_tone", "quat_to_matrix",
]
