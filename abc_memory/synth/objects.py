"""Procedural household objects built from primitives, each with a named part that people hold.

An :class:`ObjectSpec` is plain data (JSON round trip) so a clip, a robot-view
scene and the grasp runtime can all rebuild the *same* instance. Conventions:

* Object frame: z up, ``z = 0`` is the surface the object rests on. Elongated
  objects lie along x with their handle towards -x; upright objects stand on z = 0.
* Sizes are metric (metres). Every portable object's affordance part is at most
  8 cm across its grasp (``grasp["width"]``), so a Franka parallel gripper fits.
* ``role`` of a part is ``"object"`` (belongs to the target: its masks and box)
  or ``"support"`` (the cabinet of a drawer, the door panel of a door handle).
* Articulated categories carry one joint (``drawer``: prismatic along +x,
  ``door_handle``: a revolute door about a vertical hinge); parts with
  ``joint`` set move with it.

:func:`spawn_object` builds ONE pybullet multibody: an invisible, shapeless base
at the object frame and one link per primitive part, so a segmentation mask
rendered with ``ER_SEGMENTATION_MASK_OBJECT_AND_LINKINDEX`` says which part every
pixel shows (``affordance_links``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from abc_memory.synth.materials import Painter

SEEN_CATEGORIES = (
    "bottle",
    "bowl",
    "cup",
    "drawer",
    "door_handle",
    "fork",
    "knife",
    "scissors",
    "wine_glass",
)
UNSEEN_CATEGORIES = ("axe", "badminton_racket", "baseball_bat", "frisbee", "hammer", "pen", "toothbrush")
EXTRA_CATEGORIES = ("mug", "pan", "spatula")
ALL_CATEGORIES = SEEN_CATEGORIES + UNSEEN_CATEGORIES + EXTRA_CATEGORIES
STATIONARY_CATEGORIES = ("drawer", "door_handle")
GRASPABLE_CATEGORIES = tuple(c for c in ALL_CATEGORIES if c not in STATIONARY_CATEGORIES)
UPRIGHT_CATEGORIES = ("bottle", "bowl", "cup", "mug", "wine_glass", "pan", "frisbee")

FRANKA_MAX_OPENING_M = 0.08
SHAPES = ("box", "cylinder", "capsule", "sphere")

# Colours come from materials (abc_memory.synth.materials): every builder paints its parts through the
# builder's Painter, whose draws have their own seed stream (PAINT_STREAM), so an instance's shape does
# not depend on its colours and a scene can make a part skin-like without changing the object.
PAINT_STREAM = 5


# --------------------------------------------------------------------------------------- geometry


def quat_from_axis_angle(axis, angle: float) -> tuple[float, float, float, float]:
    a = np.asarray(axis, dtype=float)
    a = a / np.linalg.norm(a)
    s = math.sin(angle / 2)
    return (float(a[0] * s), float(a[1] * s), float(a[2] * s), float(math.cos(angle / 2)))


def quat_mul(q1, q2) -> tuple[float, float, float, float]:
    x1, y1, z1, w1 = q1
    x2, y2, z2, w2 = q2
    return (
        w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
        w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
        w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2,
        w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2,
    )


def quat_to_matrix(q) -> np.ndarray:
    x, y, z, w = q
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def matrix_to_quat(m: np.ndarray) -> tuple[float, float, float, float]:
    m = np.asarray(m, dtype=float)
    t = np.trace(m)
    if t > 0:
        s = math.sqrt(t + 1.0) * 2
        w, x, y, z = 0.25 * s, (m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s
    elif m[0, 0] > m[1, 1] and m[0, 0] > m[2, 2]:
        s = math.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2]) * 2
        w, x, y, z = (m[2, 1] - m[1, 2]) / s, 0.25 * s, (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s
    elif m[1, 1] > m[2, 2]:
        s = math.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2]) * 2
        w, x, y, z = (m[0, 2] - m[2, 0]) / s, (m[0, 1] + m[1, 0]) / s, 0.25 * s, (m[1, 2] + m[2, 1]) / s
    else:
        s = math.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1]) * 2
        w, x, y, z = (m[1, 0] - m[0, 1]) / s, (m[0, 2] + m[2, 0]) / s, (m[1, 2] + m[2, 1]) / s, 0.25 * s
    return (float(x), float(y), float(z), float(w))


_Z_TO = {
    "z": (0.0, 0.0, 0.0, 1.0),
    "x": quat_from_axis_angle((0, 1, 0), math.pi / 2),
    "y": quat_from_axis_angle((1, 0, 0), -math.pi / 2),
}


def _r(v: float, nd: int = 5) -> float:
    return round(float(v), nd)


@dataclass(frozen=True)
class Part:
    """One primitive. ``size``: box half extents (3), cylinder/capsule (radius, length), sphere (radius,).

    Cylinders and capsules run along their local z axis (pybullet's convention);
    ``length`` of a capsule is its straight section, without the caps.
    """

    name: str
    shape: str
    size: tuple[float, ...]
    position: tuple[float, float, float]
    orientation: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 1.0)
    color: tuple[float, float, float, float] = (0.5, 0.5, 0.5, 1.0)
    role: str = "object"
    joint: str | None = None
    mass: float = 0.0

    def to_json(self) -> dict:
        return {
            "name": self.name,
            "shape": self.shape,
            "size": [_r(v) for v in self.size],
            "position": [_r(v) for v in self.position],
            "orientation": [_r(v, 6) for v in self.orientation],
            "color": [_r(v, 4) for v in self.color],
            "role": self.role,
            "joint": self.joint,
            "mass": _r(self.mass, 5),
        }

    @classmethod
    def from_json(cls, d: dict) -> Part:
        if d.get("shape") not in SHAPES:
            raise ValueError(f"part {d.get('name')!r} has unknown shape {d.get('shape')!r}; expected {SHAPES}")
        return cls(
            name=str(d["name"]),
            shape=str(d["shape"]),
            size=tuple(float(v) for v in d["size"]),
            position=tuple(float(v) for v in d["position"]),
            orientation=tuple(float(v) for v in d["orientation"]),
            color=tuple(float(v) for v in d["color"]),
            role=str(d.get("role", "object")),
            joint=d.get("joint"),
            mass=float(d.get("mass", 0.0)),
        )

    def volume(self) -> float:
        if self.shape == "box":
            return 8 * self.size[0] * self.size[1] * self.size[2]
        if self.shape == "cylinder":
            return math.pi * self.size[0] ** 2 * self.size[1]
        if self.shape == "capsule":
            r, h = self.size
            return math.pi * r * r * h + 4 / 3 * math.pi * r**3
        return 4 / 3 * math.pi * self.size[0] ** 3


@dataclass(frozen=True)
class ObjectSpec:
    """One object instance: its parts, the part people hold and how a hand closes on it.

    ``grasp``: ``center`` and ``axis`` (object frame) of the held part, modelled as a
    bar of radius ``radius``; ``width`` = the gripper opening it needs;
    ``mode`` says where the palm comes from (``side``: horizontal, ``top``: from
    above, ``front``: into the face of a drawer or door, fingers up, forearm from below);
    ``approach`` optionally fixes the palm normal (object frame).
    ``joint``: None or {name, type (prismatic|revolute), origin, axis, range, pull}.
    """

    category: str
    instance_seed: int
    affordance_part: str
    contact_type: str
    parts: tuple[Part, ...]
    grasp: dict[str, Any]
    joint: dict[str, Any] | None = None
    fixed: bool = False
    upright: bool = True
    extra: dict[str, Any] = field(default_factory=dict)

    def to_json(self) -> dict:
        return {
            "category": self.category,
            "instance_seed": int(self.instance_seed),
            "affordance_part": self.affordance_part,
            "contact_type": self.contact_type,
            "fixed": bool(self.fixed),
            "upright": bool(self.upright),
            "grasp": round_tree(self.grasp),
            "joint": round_tree(self.joint),
            "parts": [p.to_json() for p in self.parts],
            "extra": round_tree(self.extra),
        }

    @classmethod
    def from_json(cls, d: dict) -> ObjectSpec:
        if not isinstance(d, dict):
            raise ValueError(f"an object spec must be a JSON object, got {type(d).__name__}")
        for key in ("category", "affordance_part", "parts", "grasp"):
            if key not in d:
                raise ValueError(f"object spec is missing {key!r}")
        parts = tuple(Part.from_json(p) for p in d["parts"])
        if not any(p.name == d["affordance_part"] for p in parts):
            raise ValueError(f"object spec has no part named {d['affordance_part']!r} (its affordance part)")
        return cls(
            category=str(d["category"]),
            instance_seed=int(d.get("instance_seed", 0)),
            affordance_part=str(d["affordance_part"]),
            contact_type=str(d.get("contact_type", "portable")),
            parts=parts,
            grasp=dict(d["grasp"]),
            joint=d.get("joint"),
            fixed=bool(d.get("fixed", False)),
            upright=bool(d.get("upright", True)),
            extra=dict(d.get("extra") or {}),
        )

    @property
    def object_parts(self) -> list[int]:
        return [i for i, p in enumerate(self.parts) if p.role == "object"]

    @property
    def affordance_parts(self) -> list[int]:
        return [i for i, p in enumerate(self.parts) if p.name == self.affordance_part]

    def total_mass(self) -> float:
        return float(sum(p.mass for p in self.parts))

    def bounding_radius(self) -> float:
        """Radius of a sphere about the object-frame origin that holds every part."""
        r = 0.0
        for p in self.parts:
            if p.shape == "box":
                ext = float(np.linalg.norm(p.size))
            elif p.shape == "cylinder":
                ext = math.hypot(p.size[0], p.size[1] / 2)
            elif p.shape == "capsule":
                ext = p.size[1] / 2 + p.size[0]
            else:
                ext = p.size[0]
            r = max(r, float(np.linalg.norm(p.position)) + ext)
        return r

    def aabb(self, roles=("object",)) -> tuple[np.ndarray, np.ndarray]:
        """Axis-aligned bounds (object frame) of the parts with the given roles."""
        lo, hi = np.full(3, np.inf), np.full(3, -np.inf)
        for p in self.parts:
            if p.role not in roles:
                continue
            if p.shape == "box":
                half = np.array(p.size)
            elif p.shape == "sphere":
                half = np.full(3, p.size[0])
            else:
                r, h = p.size
                half = np.array([r, r, h / 2 + (r if p.shape == "capsule" else 0.0)])
            ext = np.abs(quat_to_matrix(p.orientation)) @ half
            lo = np.minimum(lo, np.array(p.position) - ext)
            hi = np.maximum(hi, np.array(p.position) + ext)
        return lo, hi

    def center(self) -> tuple[float, float, float]:
        """Centre of the object parts' bounds (object frame)."""
        lo, hi = self.aabb()
        c = (lo + hi) / 2
        return (float(c[0]), float(c[1]), float(c[2]))


def round_tree(v):
    if isinstance(v, float):
        return _r(v, 6)
    if isinstance(v, dict):
        return {k: round_tree(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [round_tree(x) for x in v]
    return v


# ------------------------------------------------------------------------------------- builders


class _Builder:
    """Collects parts; assigns masses from a density per part so totals are realistic."""

    def __init__(self, paint: Painter) -> None:
        self.parts: list[Part] = []
        self.paint = paint

    def add(self, name, shape, size, pos, orn=(0, 0, 0, 1), color=(0.5, 0.5, 0.5, 1), density=700.0,
            role="object", joint=None, axis: str | None = None) -> None:
        if axis is not None:
            orn = quat_mul(orn, _Z_TO[axis]) if tuple(orn) != (0, 0, 0, 1) else _Z_TO[axis]
        part = Part(name, shape, tuple(float(s) for s in size), tuple(float(v) for v in pos),
                    tuple(float(v) for v in orn), tuple(float(c) for c in color), role, joint)
        mass = 0.0 if role == "support" else density * part.volume()
        self.parts.append(Part(**{**part.__dict__, "mass": max(mass, 0.002) if role == "object" else 0.5}))

    def ring(self, name, center, ring_radius, tube, n, color, density=900.0, scale=(1.0, 1.0),
             role="object") -> None:
        """A torus in the xy plane (optionally elliptic) as ``n`` capsules."""
        cx, cy, cz = center
        for k in range(n):
            a0, a1 = 2 * math.pi * k / n, 2 * math.pi * (k + 1) / n
            p0 = np.array([cx + ring_radius * scale[0] * math.cos(a0), cy + ring_radius * scale[1] * math.sin(a0)])
            p1 = np.array([cx + ring_radius * scale[0] * math.cos(a1), cy + ring_radius * scale[1] * math.sin(a1)])
            mid, d = (p0 + p1) / 2, p1 - p0
            seg = float(np.linalg.norm(d))
            yaw = math.atan2(d[1], d[0])
            orn = quat_mul(quat_from_axis_angle((0, 0, 1), yaw), _Z_TO["x"])
            self.add(name, "capsule", (tube, seg), (mid[0], mid[1], cz), orn, color, density, role)


def _u(rng, lo, hi) -> float:
    return float(rng.uniform(lo, hi))


def _bottle(b: _Builder, rng):
    r, h = _u(rng, 0.028, 0.036), _u(rng, 0.16, 0.23)
    col = b.paint("held", ("plastic", "glass"), val=(0.3, 0.9))
    b.add("body", "cylinder", (r, h), (0, 0, h / 2), color=col, density=450)
    sh = _u(rng, 0.02, 0.035)
    b.add("shoulder", "cylinder", (r * 0.72, sh), (0, 0, h + sh / 2), color=col, density=300)
    nr, nh = _u(rng, 0.011, 0.015), _u(rng, 0.035, 0.06)
    b.add("neck", "cylinder", (nr, nh), (0, 0, h + sh + nh / 2), color=col, density=300)
    b.add("cap", "cylinder", (nr + 0.002, 0.016), (0, 0, h + sh + nh + 0.008), color=b.paint("cap", ("plastic",)))
    # the label is part of the body people hold (same part name: it counts in the affordance mask)
    b.add("body", "cylinder", (r + 0.0015, h * 0.35), (0, 0, h * 0.5), color=b.paint("held_label", ("paper", "plastic")),
          density=50)
    return "body", {"center": [0, 0, h * 0.5], "axis": [0, 0, 1], "radius": r + 0.0015, "length": h * 0.8,
                    "mode": "side"}


def _cup(b: _Builder, rng):
    r, h = _u(rng, 0.03, 0.038), _u(rng, 0.08, 0.11)
    col = b.paint("held", ("ceramic", "plastic", "paper"), val=(0.4, 0.95))
    b.add("body", "cylinder", (r, h), (0, 0, h / 2), color=col, density=250)
    b.add("inside", "cylinder", (r * 0.88, 0.002), (0, 0, h + 0.0005), color=(0.12, 0.1, 0.1, 1), density=10)
    # a decorative band on the body: same part name, so it counts in the affordance mask
    b.add("body", "cylinder", (r + 0.0015, h * 0.25), (0, 0, h * 0.45), color=b.paint("held_band", ("paper", "plastic")),
          density=20)
    return "body", {"center": [0, 0, h * 0.45], "axis": [0, 0, 1], "radius": r + 0.0015, "length": h * 0.8,
                    "mode": "side"}


def _mug(b: _Builder, rng):
    r, h = _u(rng, 0.035, 0.045), _u(rng, 0.08, 0.10)
    col = b.paint("held", ("ceramic",))
    b.add("body", "cylinder", (r, h), (0, 0, h / 2), color=col, density=900)
    b.add("inside", "cylinder", (r * 0.85, 0.002), (0, 0, h + 0.0005), color=(0.1, 0.08, 0.06, 1), density=10)
    t, reach, hh = _u(rng, 0.006, 0.008), _u(rng, 0.022, 0.03), h * _u(rng, 0.55, 0.7)
    xb = r + reach
    zc = h * 0.52
    b.add("handle", "capsule", (t, hh - 2 * t), (xb, 0, zc), color=col, density=900)
    for z in (zc - hh / 2 + t, zc + hh / 2 - t):
        b.add("handle", "capsule", (t, reach), (r + reach / 2, 0, z), color=col, density=900, axis="x")
    return "handle", {"center": [xb, 0, zc], "axis": [0, 0, 1], "radius": t + 0.003, "length": hh,
                      "mode": "side", "approach": [-1, 0, 0]}


def _wine_glass(b: _Builder, rng):
    col = (0.75, 0.85, 0.9, 1.0)
    br, sr, sl = _u(rng, 0.03, 0.038), _u(rng, 0.0045, 0.006), _u(rng, 0.07, 0.09)
    b.add("base", "cylinder", (br, 0.006), (0, 0, 0.003), color=col, density=2500)
    b.add("stem", "cylinder", (sr, sl), (0, 0, 0.006 + sl / 2), color=b.paint("held", ("steel",), val=(0.7, 0.9)),
          density=2500)
    gr, gh = _u(rng, 0.034, 0.042), _u(rng, 0.06, 0.08)
    z0 = 0.006 + sl
    b.add("bowl", "sphere", (gr * 0.85,), (0, 0, z0 + gr * 0.6), color=col, density=150)
    b.add("bowl", "cylinder", (gr, gh * 0.7), (0, 0, z0 + gr * 0.6 + gh * 0.35), color=col, density=150)
    b.add("wine", "cylinder", (gr * 0.9, 0.002), (0, 0, z0 + gr * 0.6 + gh * 0.7 + 0.001),
          color=(0.3, 0.04, 0.32, 1), density=10)
    return "stem", {"center": [0, 0, 0.006 + sl * 0.5], "axis": [0, 0, 1], "radius": sr + 0.004, "length": sl,
                    "mode": "side"}


def _bowl(b: _Builder, rng):
    rb, rt, h = _u(rng, 0.04, 0.05), _u(rng, 0.07, 0.085), _u(rng, 0.045, 0.065)
    col = b.paint("held", ("ceramic", "plastic", "wood"), val=(0.45, 0.95))
    b.add("bottom", "cylinder", (rb, 0.008), (0, 0, 0.004), color=col, density=900)
    n, th = 14, 0.004
    tilt = math.atan2(rt - rb, h)
    rm = (rb + rt) / 2
    seg = 2 * math.pi * rm / n * 0.62
    for k in range(n):
        a = 2 * math.pi * k / n
        orn = quat_mul(quat_from_axis_angle((0, 0, 1), a), quat_from_axis_angle((0, 1, 0), tilt))
        b.add("side", "box", (th, seg, h / 2 / math.cos(tilt) * 0.98), (rm * math.cos(a), rm * math.sin(a), h / 2),
              orn, col, 900)
    b.ring("side", (0, 0, h), rt, 0.006, n, col, 900)
    b.add("inside", "cylinder", (rb * 0.95, 0.002), (0, 0, 0.0085), color=b.paint("inside", ("enamel",)),
          density=10)
    return "side", {"center": [-rt, 0, h - 0.004], "axis": [0, 1, 0], "radius": 0.008, "length": 0.07,
                    "mode": "top", "rim_radius": rt}


def _drawer(b: _Builder, rng):
    w, d, hgt = _u(rng, 0.28, 0.38), _u(rng, 0.22, 0.3), _u(rng, 0.13, 0.18)
    wood = b.paint("support", ("wood", "paint"), sat=(0.2, 0.5), val=(0.3, 0.6))
    t = 0.012
    b.add("cabinet", "box", (d / 2, w / 2, t / 2), (0, 0, t / 2), color=wood, role="support")
    b.add("cabinet", "box", (d / 2, w / 2, t / 2), (0, 0, hgt - t / 2), color=wood, role="support")
    for s in (-1, 1):
        b.add("cabinet", "box", (d / 2, t / 2, hgt / 2), (0, s * (w / 2 - t / 2), hgt / 2), color=wood, role="support")
    b.add("cabinet", "box", (t / 2, w / 2, hgt / 2), (-d / 2 + t / 2, 0, hgt / 2), color=wood, role="support")
    front = b.paint("front", ("wood", "paint"), val=(0.4, 0.9))
    fz = hgt / 2
    b.add("front", "box", (0.009, w / 2 - t - 0.002, hgt / 2 - t - 0.002), (d / 2 - 0.009, 0, fz), color=front,
          density=600, joint="slide")
    for s in (-1, 1):
        b.add("drawer_box", "box", (d * 0.4, 0.004, hgt * 0.3), (d / 2 - 0.018 - d * 0.4, s * (w / 2 - t - 0.008),
              fz - hgt * 0.1), color=front, density=600, joint="slide")
    hl, hr, so = _u(rng, 0.08, 0.12), _u(rng, 0.006, 0.008), _u(rng, 0.022, 0.03)
    hcol = b.paint("held", ("steel", "rubber", "wood"), sat=(0.0, 0.2), val=(0.15, 0.35))
    hx = d / 2 + so
    b.add("handle", "capsule", (hr, hl), (hx, 0, fz), color=hcol, density=2000, joint="slide", axis="y")
    for s in (-1, 1):
        b.add("handle", "cylinder", (0.004, so), (d / 2 + so / 2, s * hl / 2, fz), color=hcol, density=2000,
              joint="slide", axis="x")
    joint = {"name": "slide", "type": "prismatic", "origin": [d / 2, 0, fz], "axis": [1, 0, 0],
             "range": [0.0, d * 0.8], "pull": _u(rng, 0.06, 0.1)}
    grasp = {"center": [hx, 0, fz], "axis": [0, 1, 0], "radius": hr + 0.003, "length": hl, "mode": "front",
             "approach": [-1, 0, 0], "fingers": [0, 0, 1]}
    return "handle", grasp, joint


def _door_handle(b: _Builder, rng):
    w, hgt, t = _u(rng, 0.32, 0.42), _u(rng, 0.38, 0.5), 0.025
    wood = b.paint("support", ("wood", "paint"), sat=(0.2, 0.6), val=(0.35, 0.75))
    frame = b.paint("frame", ("paint",), sat=(0.0, 0.3), val=(0.5, 0.9))
    b.add("frame", "box", (0.06, w / 2 + 0.05, 0.01), (-0.02, 0, 0.01), color=frame, role="support")
    for s in (-1, 1):
        b.add("frame", "box", (0.02, 0.02, hgt / 2), (-0.01, s * (w / 2 + 0.022), 0.02 + hgt / 2), color=frame,
              role="support")
    b.add("frame", "box", (0.02, w / 2 + 0.042, 0.02), (-0.01, 0, 0.04 + hgt), color=frame, role="support")
    zc = 0.02 + hgt / 2
    b.add("door", "box", (t / 2, w / 2 - 0.002, hgt / 2), (0, 0, zc), color=wood, role="support", joint="hinge")
    hz = 0.02 + hgt * _u(rng, 0.45, 0.55)
    hy = -w / 2 + _u(rng, 0.06, 0.08)
    metal = b.paint("held", ("steel",), val=(0.55, 0.8))
    b.add("rosette", "cylinder", (0.024, 0.01), (t / 2 + 0.005, hy, hz), color=metal, density=3000, joint="hinge",
          axis="x")
    nk = _u(rng, 0.035, 0.05)
    b.add("rosette", "cylinder", (0.008, nk), (t / 2 + nk / 2, hy, hz), color=metal, density=3000, joint="hinge",
          axis="x")
    ll, lr = _u(rng, 0.1, 0.13), _u(rng, 0.008, 0.011)
    lx = t / 2 + nk
    b.add("lever", "capsule", (lr, ll), (lx, hy + ll / 2, hz), color=metal, density=3000, joint="hinge", axis="y")
    joint = {"name": "hinge", "type": "revolute", "origin": [0, w / 2, zc], "axis": [0, 0, 1],
             "range": [0.0, 1.2], "pull": _u(rng, 0.2, 0.32)}
    grasp = {"center": [lx, hy + ll * 0.62, hz], "axis": [0, 1, 0], "radius": lr + 0.002, "length": ll * 0.8,
             "mode": "front", "approach": [-1, 0, 0], "fingers": [0, 0, 1]}
    return "lever", grasp, joint


def _fork(b: _Builder, rng):
    col = b.paint("metal", ("steel",), val=(0.6, 0.85))
    hl, hw, th = _u(rng, 0.09, 0.11), _u(rng, 0.008, 0.011), 0.004
    hcol = b.paint("held", ("plastic", "wood", "steel"), val=(0.6, 0.85))
    b.add("handle", "box", (hl / 2, hw, th), (-hl / 2, 0, th), color=hcol, density=5000)
    nl = 0.04
    b.add("neck", "box", (nl / 2, 0.005, 0.002), (nl / 2, 0, 0.003), color=col, density=7800)
    hd = _u(rng, 0.045, 0.055)
    b.add("head", "box", (0.008, 0.012, 0.0015), (nl + 0.008, 0, 0.003), color=col, density=7800)
    for k in range(4):
        b.add("tines", "box", (hd / 2, 0.0018, 0.0015), (nl + 0.016 + hd / 2, -0.0105 + 0.007 * k, 0.003),
              color=col, density=7800)
    return "handle", {"center": [-hl * 0.55, 0, th], "axis": [1, 0, 0], "radius": 0.009, "length": hl,
                      "mode": "top"}


def _knife(b: _Builder, rng):
    hl, hw, hh = _u(rng, 0.1, 0.12), _u(rng, 0.009, 0.012), _u(rng, 0.006, 0.008)
    b.add("handle", "box", (hl / 2, hw, hh), (-hl / 2, 0, hh), color=b.paint("held", ("plastic", "wood", "rubber"),
          val=(0.1, 0.5)), density=1200)
    bl, bw = _u(rng, 0.12, 0.19), _u(rng, 0.011, 0.016)
    b.add("blade", "box", (bl / 2, bw, 0.0012), (bl / 2, bw * 0.25, 0.0012), color=b.paint("blade", ("steel",), val=(0.7, 0.9)),
          density=7800)
    b.add("bolster", "box", (0.006, hw * 1.05, hh * 0.9), (0.006, 0, hh), color=b.paint("bolster", ("steel",)),
          density=7800)
    return "handle", {"center": [-hl * 0.5, 0, hh], "axis": [1, 0, 0], "radius": hw, "length": hl, "mode": "top"}


def _scissors(b: _Builder, rng):
    col = b.paint("held", ("plastic",), sat=(0.6, 1.0), val=(0.4, 0.9))
    metal = b.paint("blade", ("steel",), val=(0.65, 0.88))
    bl = _u(rng, 0.08, 0.1)
    z = 0.004
    for s in (-1, 1):
        orn = quat_from_axis_angle((0, 0, 1), s * 0.07)
        b.add("blades", "box", (bl / 2, 0.006, 0.0015), (bl / 2, s * 0.002, z), orn, metal, 7800)
    rr, tube = _u(rng, 0.014, 0.018), 0.004
    for s in (-1, 1):
        b.ring("handle", (-rr - 0.012, s * (rr + 0.003), z), rr, tube, 10, col, 1200)
    return "handle", {"center": [-rr - 0.012, 0, z], "axis": [1, 0, 0], "radius": 0.012, "length": 2 * rr,
                      "mode": "top"}


def _long_handle_tool(b: _Builder, rng, hl, hr, hcol, density=700):
    b.add("handle", "capsule", (hr, hl), (-hl / 2, 0, hr), color=hcol, density=density, axis="x")


def _axe(b: _Builder, rng):
    hl, hr = _u(rng, 0.35, 0.45), _u(rng, 0.013, 0.017)
    hcol = b.paint("held", ("wood", "plastic", "rubber"), sat=(0.5, 0.9), val=(0.2, 0.45))
    _long_handle_tool(b, rng, hl, hr, hcol)
    hw, hy = _u(rng, 0.11, 0.15), 0.02
    b.add("head", "box", (0.03, hw / 2, 0.012), (0.0, hy, 0.012), color=b.paint("head", ("steel",), val=(0.4, 0.6)),
          density=3500)
    b.add("edge", "box", (0.035, 0.008, 0.008), (0.0, hy + hw / 2, 0.008), color=b.paint("edge", ("steel",), val=(0.8, 0.95)),
          density=3500)
    return "handle", {"center": [-hl * 0.72, 0, hr], "axis": [1, 0, 0], "radius": hr, "length": hl * 0.5,
                      "mode": "top"}


def _hammer(b: _Builder, rng):
    hl, hr = _u(rng, 0.22, 0.3), _u(rng, 0.012, 0.015)
    hcol = b.paint("held", ("wood", "rubber", "plastic"), val=(0.15, 0.6))
    b.add("handle", "capsule", (hr, hl), (-hl / 2, 0, 0.016), color=hcol, density=700, axis="x")
    hw = _u(rng, 0.09, 0.12)
    b.add("head", "box", (0.016, hw / 2, 0.016), (0.012, 0.01, 0.016), color=b.paint("head", ("steel",), val=(0.35, 0.6)),
          density=7800)
    b.add("face", "cylinder", (0.014, 0.02), (0.012, 0.01 - hw / 2 - 0.01, 0.016), color=b.paint("face", ("steel",), val=(0.7, 0.9)),
          density=7800, axis="y")
    return "handle", {"center": [-hl * 0.62, 0, 0.016], "axis": [1, 0, 0], "radius": hr, "length": hl * 0.6,
                      "mode": "top"}


def _baseball_bat(b: _Builder, rng):
    col = b.paint("body", ("wood", "plastic", "steel"), sat=(0.4, 0.9), val=(0.2, 0.6))
    rb = _u(rng, 0.029, 0.033)
    L1, L2, L3 = _u(rng, 0.26, 0.3), 0.2, _u(rng, 0.28, 0.32)
    z = rb
    b.add("knob", "cylinder", (0.022, 0.012), (-L1 - 0.006, 0, z), color=col, density=700, axis="x")
    b.add("handle", "cylinder", (0.013, L1), (-L1 / 2, 0, z), color=b.paint("held", ("rubber", "fabric", "wood"), val=(0.1, 0.4)),
          density=700, axis="x")
    b.add("taper", "cylinder", (0.021, L2), (L2 / 2, 0, z), color=col, density=700, axis="x")
    b.add("barrel", "capsule", (rb, L3), (L2 + L3 / 2, 0, z), color=col, density=500, axis="x")
    return "handle", {"center": [-L1 * 0.55, 0, z], "axis": [1, 0, 0], "radius": 0.014, "length": L1,
                      "mode": "top"}


def _badminton_racket(b: _Builder, rng):
    gl, gr = _u(rng, 0.1, 0.12), _u(rng, 0.012, 0.014)
    z = gr
    b.add("handle", "cylinder", (gr, gl), (-gl / 2, 0, z), color=b.paint("held", ("rubber", "fabric", "plastic"), val=(0.2, 0.8)),
          density=600, axis="x")
    sl = _u(rng, 0.2, 0.25)
    col = b.paint("frame", ("plastic",), sat=(0.6, 1.0))
    b.add("shaft", "cylinder", (0.0035, sl), (sl / 2, 0, z), color=b.paint("shaft", ("steel",), val=(0.3, 0.5)),
          density=1500, axis="x")
    ax, ay = _u(rng, 0.11, 0.125), _u(rng, 0.085, 0.095)
    b.ring("frame", (sl + ax, 0, z), 1.0, 0.0045, 14, col, 1500, scale=(ax, ay))
    b.add("strings", "box", (ax * 0.7, ay * 0.7, 0.0006), (sl + ax, 0, z), color=(0.92, 0.92, 0.9, 1), density=300)
    return "handle", {"center": [-gl * 0.5, 0, z], "axis": [1, 0, 0], "radius": gr, "length": gl, "mode": "top"}


def _frisbee(b: _Builder, rng):
    """A flying disc as the thin shell it is: a shallow domed flight plate and a rim wall
    with a rolled lip, lying upside down (cavity up, resting on the dome), the way a disc
    is usually set down on a table. Its rim is what a hand pinches: thumb outside, fingers
    inside the cavity. (A disc lying dome-up rests on its rim's edge and has no pinchable
    rim from above.) Proportions of a 21-26 cm disc: 3 cm deep, wall 3 mm, lip 7 mm thick."""
    R = _u(rng, 0.105, 0.13)
    col = b.paint("held", ("plastic",), sat=(0.6, 1.0), val=(0.5, 1.0))
    # the dome's crown (the lowest point, upside down) and the flight plate above it
    crown_h, plate_t = _u(rng, 0.004, 0.006), 0.003
    b.add("dome", "cylinder", (R * 0.45, crown_h), (0, 0, crown_h / 2), color=col, density=600)
    b.add("dome", "cylinder", (R * 0.75, 0.002), (0, 0, crown_h + 0.001), color=col, density=600)
    z_plate = crown_h + 0.002
    b.add("plate", "cylinder", (R - 0.003, plate_t), (0, 0, z_plate + plate_t / 2), color=col, density=600)
    b.add("logo", "cylinder", (R * 0.35, 0.0008), (0, 0, z_plate + plate_t + 0.0004), color=b.paint("logo", ("paper",)),
          density=600)
    # the rim wall: tangent slabs around the circle (overlapping), then the rolled lip on top
    n, th = 20, 0.0015
    wall_h = _u(rng, 0.022, 0.026)
    z0 = z_plate
    rm = R - th
    seg = 2 * math.pi * rm / n * 0.62
    for k in range(n):
        a = 2 * math.pi * k / n
        orn = quat_from_axis_angle((0, 0, 1), a)
        b.add("rim", "box", (th, seg, wall_h / 2), (rm * math.cos(a), rm * math.sin(a), z0 + wall_h / 2), orn, col,
              600)
    lip = 0.0035
    z_lip = z0 + wall_h
    b.ring("rim", (0, 0, z_lip), R - lip, lip, n, col, 600)
    return "rim", {"center": [-(R - lip), 0, z_lip - 0.006], "axis": [0, 1, 0], "radius": lip + 0.0015,
                   "length": 0.07, "mode": "top", "rim_radius": R}


def _pen(b: _Builder, rng):
    L, r = _u(rng, 0.12, 0.14), _u(rng, 0.0045, 0.006)
    col = b.paint("body", ("plastic",))
    b.add("barrel", "capsule", (r, L * 0.6), (L * 0.2, 0, r), color=col, density=1200, axis="x")
    b.add("grip", "cylinder", (r + 0.001, L * 0.3), (-L * 0.25, 0, r), color=b.paint("held", ("rubber", "plastic"), val=(0.1, 0.5)),
          density=1200, axis="x")
    b.add("tip", "capsule", (0.002, 0.012), (-L * 0.42, 0, r), color=b.paint("tip", ("steel",), val=(0.7, 0.9)),
          density=7800, axis="x")
    b.add("clip", "box", (L * 0.12, 0.0015, 0.001), (L * 0.35, 0, 2 * r + 0.001), color=b.paint("clip", ("steel",), val=(0.6, 0.9)),
          density=7800)
    return "grip", {"center": [-L * 0.25, 0, r], "axis": [1, 0, 0], "radius": r + 0.003, "length": L * 0.3,
                    "mode": "top"}


def _toothbrush(b: _Builder, rng):
    hl = _u(rng, 0.12, 0.14)
    col = b.paint("held", ("plastic",), sat=(0.6, 1.0))
    b.add("handle", "capsule", (0.007, hl), (-hl / 2, 0, 0.007), color=col, density=1100, axis="x")
    b.add("neck", "capsule", (0.0035, 0.035), (0.02, 0, 0.006), color=col, density=1100, axis="x")
    b.add("head", "box", (0.013, 0.0055, 0.0025), (0.052, 0, 0.005), color=col, density=1100)
    b.add("bristles", "box", (0.012, 0.005, 0.005), (0.052, 0, 0.012), color=(0.95, 0.95, 0.97, 1), density=300)
    return "handle", {"center": [-hl * 0.55, 0, 0.007], "axis": [1, 0, 0], "radius": 0.009, "length": hl,
                      "mode": "top"}


def _pan(b: _Builder, rng):
    R, h = _u(rng, 0.1, 0.13), _u(rng, 0.035, 0.05)
    col = b.paint("body", ("steel",), val=(0.15, 0.35))
    b.add("body", "cylinder", (R, h), (0, 0, h / 2), color=col, density=900)
    b.add("inside", "cylinder", (R * 0.9, 0.002), (0, 0, h + 0.0005), color=b.paint("inside", ("steel",), val=(0.08, 0.18)),
          density=10)
    hl, hr = _u(rng, 0.15, 0.2), _u(rng, 0.011, 0.014)
    hz = h * 0.8
    hcol = b.paint("held", ("rubber", "plastic", "wood"), val=(0.1, 0.4))
    b.add("handle", "capsule", (hr, hl), (-(R + hl / 2 + 0.005), 0, hz), color=hcol, density=900, axis="x")
    return "handle", {"center": [-(R + hl * 0.6), 0, hz], "axis": [1, 0, 0], "radius": hr, "length": hl * 0.7,
                      "mode": "top"}


def _spatula(b: _Builder, rng):
    hl, hr = _u(rng, 0.15, 0.2), _u(rng, 0.008, 0.011)
    hcol = b.paint("held", ("plastic", "wood", "rubber"), val=(0.1, 0.6))
    b.add("handle", "capsule", (hr, hl), (-hl / 2, 0, hr), color=hcol, density=900, axis="x")
    b.add("neck", "box", (0.03, 0.006, 0.002), (0.03, 0, 0.004), color=b.paint("neck", ("steel",)),
          density=3000)
    hw, hd = _u(rng, 0.03, 0.04), _u(rng, 0.035, 0.045)
    b.add("head", "box", (hd, hw, 0.0018), (0.06 + hd, 0, 0.002),
          color=b.paint("head", ("plastic", "steel")), density=1500)
    return "handle", {"center": [-hl * 0.55, 0, hr], "axis": [1, 0, 0], "radius": hr + 0.002, "length": hl * 0.7,
                      "mode": "top"}


_BUILDERS = {
    "bottle": _bottle,
    "bowl": _bowl,
    "cup": _cup,
    "drawer": _drawer,
    "door_handle": _door_handle,
    "fork": _fork,
    "knife": _knife,
    "scissors": _scissors,
    "wine_glass": _wine_glass,
    "axe": _axe,
    "badminton_racket": _badminton_racket,
    "baseball_bat": _baseball_bat,
    "frisbee": _frisbee,
    "hammer": _hammer,
    "pen": _pen,
    "toothbrush": _toothbrush,
    "mug": _mug,
    "pan": _pan,
    "spatula": _spatula,
}
assert set(_BUILDERS) == set(ALL_CATEGORIES)


def check_category(category: str) -> str:
    if category not in _BUILDERS:
        raise ValueError(f"unknown object category {category!r}; known: {', '.join(ALL_CATEGORIES)}")
    return category


def sample_object(category: str, rng: np.random.Generator | int, skin_slots: tuple[str, ...] = (),
                  skin_tone: tuple[float, float, float] | None = None, materials=None) -> ObjectSpec:
    """A new random instance of ``category`` (sizes, proportions, colours vary; sizes are metric).

    Colours come from materials (:class:`~abc_memory.synth.materials.Painter`, seeded by the instance
    seed and ``PAINT_STREAM``): the colour slots named in ``skin_slots`` are painted near ``skin_tone``
    (linear sRGB, D65), every other slot away from skin; the shape is the same either way. What each
    slot was painted with is in ``extra["paint"]``.
    """
    from abc_memory.synth.materials import MaterialConfig

    check_category(category)
    if not isinstance(rng, np.random.Generator):
        rng = np.random.default_rng(int(rng))
    instance_seed = int(rng.integers(0, 2**31 - 1))
    irng = np.random.default_rng(instance_seed)
    painter = Painter(np.random.default_rng([instance_seed, PAINT_STREAM]), tuple(skin_slots),
                      None if skin_tone is None else tuple(skin_tone), materials or MaterialConfig())
    b = _Builder(painter)
    out = _BUILDERS[category](b, irng)
    joint = None
    if len(out) == 3:
        part, grasp, joint = out
    else:
        part, grasp = out
    grasp = dict(grasp)
    grasp["width"] = round(2 * float(grasp["radius"]), 5)
    stationary = category in STATIONARY_CATEGORIES
    parts = tuple(b.parts)
    if not stationary:
        parts = _scale_masses(parts, irng)
    return ObjectSpec(
        category=category,
        instance_seed=instance_seed,
        affordance_part=part,
        contact_type="stationary" if stationary else "portable",
        parts=parts,
        grasp=grasp,
        joint=joint,
        fixed=stationary,
        upright=category in UPRIGHT_CATEGORIES,
        extra={"paint": painter.used},
    )


def _scale_masses(parts: tuple[Part, ...], rng) -> tuple[Part, ...]:
    """Keep a portable object's total mass in 0.05-0.6 kg (solid primitives stand for hollow objects)."""
    total = sum(p.mass for p in parts)
    target = min(max(total, 0.06), 0.55)
    k = target / total if total > 0 else 1.0
    return tuple(Part(**{**p.__dict__, "mass": round(p.mass * k, 6)}) for p in parts)


# --------------------------------------------------------------------------------------- pybullet


@dataclass(frozen=True)
class SpawnedObject:
    body_id: int
    affordance_links: list[int]
    link_names: list[str]
    object_links: list[int]
    joint_index: int | None = None


def _shape_kwargs(p, part: Part, collision: bool = False) -> dict:
    if part.shape == "box":
        return {"shapeType": p.GEOM_BOX, "halfExtents": list(part.size)}
    if part.shape == "sphere":
        return {"shapeType": p.GEOM_SPHERE, "radius": part.size[0]}
    geom = p.GEOM_CYLINDER if part.shape == "cylinder" else p.GEOM_CAPSULE
    # pybullet names the same thing ``height`` for collision shapes and ``length`` for visual ones
    return {"shapeType": geom, "radius": part.size[0], ("height" if collision else "length"): part.size[1]}


def spawn_object(spec: ObjectSpec, client_id: int, position=(0.0, 0.0, 0.0), orientation=(0.0, 0.0, 0.0, 1.0),
                 fixed: bool | None = None, collision: bool = True, friction: float = 1.0) -> SpawnedObject:
    """Create ``spec`` as one multibody: a shapeless base at the object frame, one link per part.

    Parts on the spec's joint hang below a shapeless joint link (prismatic or
    revolute about ``joint.origin``); everything else is fixed to the base.
    ``fixed`` defaults to the spec's own (drawers and doors are fixed).
    """
    import pybullet as p

    fixed = spec.fixed if fixed is None else bool(fixed)
    kw = {"physicsClientId": client_id}
    masses, cols, vis, poss, orns, parents, jtypes, axes, names = [], [], [], [], [], [], [], [], []
    joint_index = None
    if spec.joint is not None:
        j = spec.joint
        masses.append(0.05)
        cols.append(-1)
        vis.append(-1)
        poss.append(list(j["origin"]))
        orns.append([0, 0, 0, 1])
        parents.append(0)
        jtypes.append(p.JOINT_PRISMATIC if j["type"] == "prismatic" else p.JOINT_REVOLUTE)
        axes.append(list(j["axis"]))
        names.append(f"joint:{j['name']}")
        joint_index = 0
    for part in spec.parts:
        shape = _shape_kwargs(p, part)
        col = p.createCollisionShape(**_shape_kwargs(p, part, True), **kw) if collision else -1
        v = p.createVisualShape(**shape, rgbaColor=list(part.color), specularColor=[0.2, 0.2, 0.2], **kw)
        pos = np.array(part.position, dtype=float)
        parent = 0
        if part.joint is not None and spec.joint is not None and part.joint == spec.joint["name"]:
            pos = pos - np.array(spec.joint["origin"], dtype=float)
            parent = joint_index + 1
        masses.append(0.0 if fixed and part.role == "support" else max(part.mass, 0.001))
        cols.append(col)
        vis.append(v)
        poss.append(pos.tolist())
        orns.append(list(part.orientation))
        parents.append(parent)
        jtypes.append(p.JOINT_FIXED)
        axes.append([0, 0, 1])
        names.append(part.name)
    n = len(masses)
    body = p.createMultiBody(
        baseMass=0.0 if fixed else 0.01,
        baseCollisionShapeIndex=-1,
        baseVisualShapeIndex=-1,
        basePosition=list(position),
        baseOrientation=list(orientation),
        linkMasses=masses,
        linkCollisionShapeIndices=cols,
        linkVisualShapeIndices=vis,
        linkPositions=poss,
        linkOrientations=orns,
        linkInertialFramePositions=[[0, 0, 0]] * n,
        linkInertialFrameOrientations=[[0, 0, 0, 1]] * n,
        linkParentIndices=parents,
        linkJointTypes=jtypes,
        linkJointAxis=axes,
        useMaximalCoordinates=False,
        **kw,
    )
    if body < 0:
        raise RuntimeError(f"pybullet could not create the {spec.category} multibody")
    # pybullet reorders links depth-first (children right after their parent); map back by link name
    order = []
    for li in range(n):
        name = p.getJointInfo(body, li, **kw)[12].decode()
        order.append(int(name[4:]) - 1 if name.startswith("link") else li)
    pos_of = {orig: li for li, orig in enumerate(order)}
    names = [names[orig] for orig in order]
    if joint_index is not None:
        joint_index = pos_of[0]
    offset = 0 if spec.joint is None else 1
    for li in range(-1, n):
        p.changeDynamics(body, li, lateralFriction=friction, rollingFriction=0.001, spinningFriction=0.001, **kw)
    if joint_index is not None:
        lo, hi = spec.joint["range"]
        p.changeDynamics(body, joint_index, jointLowerLimit=lo, jointUpperLimit=hi, **kw)
        p.setJointMotorControl2(body, joint_index, p.VELOCITY_CONTROL, targetVelocity=0, force=2.0, **kw)
    aff = sorted(pos_of[i + offset] for i in spec.affordance_parts)
    obj = sorted(pos_of[i + offset] for i in spec.object_parts)
    return SpawnedObject(body, aff, names, obj, joint_index)
