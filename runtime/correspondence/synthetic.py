"""Procedural object crops with ground truth, for measuring correspondence.

Each object is drawn from parts (body, handle, head, blade) in a canonical
frame, posed (rotation, scale, flip), composited on a textured background and
cropped to its box with a margin, like a detector's object crop. It comes with
its contact point (the middle of the handle, where a hand holds it) and the
handle's mask, so that a mapped point can be scored by distance (same object
under a known warp) or by whether it lands on the handle (another instance or
category). Seeded: the same arguments give the same pixels.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

CATEGORIES = ("mug", "pan", "knife", "hammer")


@dataclass
class SynthObject:
    rgb: np.ndarray  # uint8 [H, W, 3] object crop
    handle_mask: np.ndarray  # bool [H, W]
    object_mask: np.ndarray  # bool [H, W]: every part
    contact: np.ndarray  # float32 [2] (x, y) in the crop
    category: str
    affine: np.ndarray  # 2x3: canonical frame -> crop pixels


def _ellipse(cx, cy, rx, ry, a0=0, a1=360):
    import cv2

    pts = cv2.ellipse2Poly((0, 0), (1000, 1000), 0, a0, a1, 4).astype(np.float64) / 1000.0
    return np.stack([cx + rx * pts[:, 0], cy + ry * pts[:, 1]], axis=1)


def _rect(x0, y0, x1, y1):
    return np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]], np.float64)


def _parts(category: str, rng: np.random.Generator):
    """Canonical parts: list of (polygon, part, hole) and the contact point.
    Units ~ px at scale 1; the handle is on the right / the long part points right."""
    u = rng.uniform
    if category == "mug":
        w, h = u(50, 75), u(60, 90)
        hr = u(0.28, 0.4) * h
        t = u(6, 11)
        cy = u(-0.1, 0.1) * h
        parts = [
            (_ellipse(w / 2, cy, hr + t, hr), "handle", False),
            (_ellipse(w / 2, cy, hr, hr - t), "handle", True),
            (_rect(-w / 2, -h / 2, w / 2, h / 2), "body", False),
        ]
        contact = (w / 2 + hr + t / 2, cy)
    elif category == "pan":
        r = u(35, 50)
        hl, hw = u(55, 85), u(9, 14)
        parts = [
            (_rect(r * 0.8, -hw / 2, r * 0.8 + hl, hw / 2), "handle", False),
            (_ellipse(0, 0, r, r), "body", False),
        ]
        contact = (r * 0.8 + 0.65 * hl, 0.0)
    elif category == "knife":
        bl, bw = u(70, 100), u(14, 22)
        hl, hw = u(40, 55), u(9, 13)
        blade = np.array([[-bl, -bw * 0.2], [-bl * 0.15, -bw / 2], [0, -bw / 2], [0, bw / 2], [-bl, bw * 0.1]])
        parts = [(_rect(0, -hw / 2, hl, hw / 2), "handle", False), (blade, "body", False)]
        contact = (0.55 * hl, 0.0)
    elif category == "hammer":
        hl, hw = u(80, 110), u(8, 12)
        hh, hd = u(45, 60), u(14, 20)
        parts = [
            (_rect(0, -hw / 2, hl, hw / 2), "handle", False),
            (_rect(-hd, -hh / 2, 0, hh / 2), "body", False),
        ]
        contact = (0.7 * hl, 0.0)
    else:
        raise ValueError(f"unknown synthetic category {category!r}; choose one of {', '.join(CATEGORIES)}")
    return parts, np.array(contact, np.float64)


def _colour(rng):
    return rng.integers(20, 235, size=3).astype(np.float64)


def render_object(category: str, seed: int = 0, angle_deg: float | None = None, scale: float | None = None,
                  flip: bool | None = None, margin: float = 0.08, same_colours: bool = False) -> SynthObject:
    """One posed object crop. ``angle_deg``/``scale``/``flip`` default to random."""
    import cv2

    rng = np.random.default_rng(seed)
    parts, contact = _parts(category, rng)
    angle = float(rng.uniform(0, 360)) if angle_deg is None else float(angle_deg)
    sc = float(rng.uniform(0.6, 1.3)) if scale is None else float(scale)
    fl = bool(rng.integers(0, 2)) if flip is None else bool(flip)
    c_body, c_handle = _colour(rng), _colour(rng)
    if same_colours:
        c_handle = c_body.copy()
    bg = _colour(rng)
    while np.linalg.norm(bg - c_body) < 60 or np.linalg.norm(bg - c_handle) < 60:
        bg = _colour(rng)

    a = np.deg2rad(angle)
    rot = np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]]) * sc
    if fl:
        rot = rot @ np.diag([-1.0, 1.0])
    ss = 4  # supersampling for anti-aliased edges
    allp = np.concatenate([p for p, _, _ in parts]) @ rot.T
    lo, hi = allp.min(0), allp.max(0)
    ext = hi - lo
    m = margin * ext.max() + 2
    off = -lo + m
    wh = np.ceil(ext + 2 * m).astype(int)
    big = (wh[1] * ss, wh[0] * ss)
    masks = {"body": np.zeros(big, np.uint8), "handle": np.zeros(big, np.uint8)}
    for poly, part, hole in parts:
        q = ((poly @ rot.T + off) * ss).round().astype(np.int32)
        cv2.fillPoly(masks[part], [q], 0 if hole else 255, lineType=cv2.LINE_8)
    masks["handle"][masks["body"] > 0] = 0
    body = cv2.resize(masks["body"], tuple(wh), interpolation=cv2.INTER_AREA).astype(np.float64) / 255.0
    handle = cv2.resize(masks["handle"], tuple(wh), interpolation=cv2.INTER_AREA).astype(np.float64) / 255.0

    h, w = wh[1], wh[0]
    yy, xx = np.mgrid[0:h, 0:w]
    # Background: colour + gentle gradient + noise; objects: colour + shading.
    noise = rng.normal(0, 6, size=(h, w, 1))
    grad = ((xx / max(w, 1) - 0.5) * rng.uniform(-30, 30) + (yy / max(h, 1) - 0.5) * rng.uniform(-30, 30))[..., None]
    img = bg[None, None] + grad + noise
    shade = (1.0 - 0.25 * (xx / max(w, 1)))[..., None]
    img = img * (1 - body[..., None]) + (c_body * shade + noise * 0.5) * body[..., None]
    img = img * (1 - handle[..., None]) + (c_handle * shade + noise * 0.5) * handle[..., None]
    rgb = np.clip(img, 0, 255).astype(np.uint8)
    aff = np.concatenate([rot, off[:, None]], axis=1)
    # Pixel-centre convention: canonical coordinate c maps to c' = R c + off - 0.5 + 0.5/ss (close to -0.5).
    cpt = (rot @ contact + off - 0.5).astype(np.float32)
    return SynthObject(rgb=rgb, handle_mask=handle > 0.5, object_mask=(body + handle) > 0.5, contact=cpt, category=category, affine=aff)


def warp_pair(obj: SynthObject, seed: int = 0, k90: int | None = None, flip: bool | None = None,
              angle_jitter: float = 10.0, scale_range: tuple[float, float] = (0.7, 1.4)):
    """``obj``'s crop warped by a random similarity (a quarter-turn multiple plus
    jitter, scale, optional flip), re-cropped; returns ``(target_rgb, M)`` with
    ``M`` the 2x3 map from source to target pixels."""
    import cv2

    rng = np.random.default_rng(seed)
    k = int(rng.integers(0, 4)) if k90 is None else int(k90)
    fl = bool(rng.integers(0, 2)) if flip is None else bool(flip)
    ang = np.deg2rad(90.0 * k + rng.uniform(-angle_jitter, angle_jitter))
    sc = rng.uniform(*scale_range)
    h, w = obj.rgb.shape[:2]
    lin = np.array([[np.cos(ang), np.sin(ang)], [-np.sin(ang), np.cos(ang)]]) * sc
    if fl:
        lin = lin @ np.diag([-1.0, 1.0])
    c = np.array([(w - 1) / 2, (h - 1) / 2])
    corners = np.array([[0, 0], [w - 1, 0], [w - 1, h - 1], [0, h - 1]], np.float64)
    wc = (corners - c) @ lin.T
    lo, hi = wc.min(0), wc.max(0)
    t = -lo - c @ lin.T
    M = np.concatenate([lin, t[:, None]], axis=1)
    size = (int(np.ceil(hi[0] - lo[0])) + 1, int(np.ceil(hi[1] - lo[1])) + 1)
    out = cv2.warpAffine(obj.rgb, M, size, flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    return out, M.astype(np.float64)


def apply_affine(M: np.ndarray, pts) -> np.ndarray:
    p = np.asarray(pts, np.float64).reshape(-1, 2)
    return (p @ M[:, :2].T + M[:, 2]).astype(np.float32)


def points_near(contact, n: int = 5, radius: float = 4.0, seed: int = 0, shape=None) -> np.ndarray:
    """``n`` points within ``radius`` px of ``contact`` (the paper's 5 points
    sampled around the mean contact point), inside ``shape`` if given."""
    rng = np.random.default_rng(seed)
    r = radius * np.sqrt(rng.uniform(0, 1, n))
    a = rng.uniform(0, 2 * np.pi, n)
    p = np.asarray(contact, np.float64)[None] + np.stack([r * np.cos(a), r * np.sin(a)], axis=1)
    if shape is not None:
        p[:, 0] = np.clip(p[:, 0], 0, shape[1] - 1)
        p[:, 1] = np.clip(p[:, 1], 0, shape[0] - 1)
    return p.astype(np.float32)
