"""Seeded procedural textures: strong, non-repetitive detail so ORB/SIFT homographies work.

A texture is multi-octave value noise (low-frequency shading) between two base colours, overlaid
with thousands of random shapes, strokes and glyphs at several scales. Its colours come from
:func:`abc_memory.synth.materials.table_palette`: busy prints in colours the generator's skin model
does not call skin-like, or (a skin-like table) a wood, cork or cardboard surface near the clip's
skin tone with its grain in lighter and darker shades. Surfaces are textured quads with their own
UVs (:func:`textured_quad`).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from abc_memory.synth.materials import table_palette


def value_noise(rng: np.random.Generator, h: int, w: int, octaves: int = 5) -> np.ndarray:
    import cv2

    acc = np.zeros((h, w), np.float32)
    amp, total = 1.0, 0.0
    for o in range(octaves):
        gh, gw = 3 * 2**o, 4 * 2**o
        g = rng.random((gh, gw), dtype=np.float32)
        acc += amp * cv2.resize(g, (w, h), interpolation=cv2.INTER_CUBIC)
        total += amp
        amp *= 0.55
    acc /= total
    return (acc - acc.min()) / max(float(acc.max() - acc.min()), 1e-6)


def make_texture(rng: np.random.Generator, width: int = 1024, height: int = 1024, density: float = 1.0,
                 base_hue: float | None = None, colours=None) -> np.ndarray:
    """An RGB uint8 texture, deterministic in ``rng``; ``colours``: ``(palette, two base colours)`` (uint8
    RGB tuples), else a print that is not skin-like (:func:`~abc_memory.synth.materials.table_palette`)."""
    import cv2

    if colours is None:
        pal, base, _ = table_palette(rng, 24, base_hue=base_hue)
    else:
        pal, base = colours
    n = value_noise(rng, height, width)[..., None]
    img = (np.array(base[0], np.float32) * n + np.array(base[1], np.float32) * (1 - n)).astype(np.uint8)
    img = np.ascontiguousarray(img)
    area = width * height / (1024 * 1024)
    n_shapes = int(500 * area * density)
    for _ in range(n_shapes):
        col = pal[int(rng.integers(len(pal)))]
        kind = int(rng.integers(6))
        x, y = int(rng.integers(width)), int(rng.integers(height))
        s = int(rng.choice([4, 8, 14, 24, 40])) + int(rng.integers(6))
        if kind == 0:
            cv2.circle(img, (x, y), s, col, -1 if rng.uniform() < 0.6 else 2, cv2.LINE_AA)
        elif kind == 1:
            cv2.rectangle(img, (x, y), (x + s, y + int(s * rng.uniform(0.3, 2))), col, -1)
        elif kind == 2:
            pts = (rng.integers(-s, s + 1, (int(rng.integers(3, 6)), 2)) + [x, y]).astype(np.int32)
            cv2.fillPoly(img, [pts], col, cv2.LINE_AA)
        elif kind == 3:
            pts = (np.cumsum(rng.integers(-s, s + 1, (5, 2)), axis=0) + [x, y]).astype(np.int32)
            cv2.polylines(img, [pts], False, col, int(rng.integers(1, 4)), cv2.LINE_AA)
        elif kind == 4:
            txt = "".join(chr(int(c)) for c in rng.integers(65, 91, int(rng.integers(2, 6))))
            cv2.putText(img, txt, (x, y), cv2.FONT_HERSHEY_SIMPLEX, s / 22, col, max(1, s // 12), cv2.LINE_AA)
        else:
            cv2.ellipse(img, (x, y), (s, max(2, s // 3)), float(rng.uniform(0, 180)), 0, 360, col, -1, cv2.LINE_AA)
    return img


def save_texture(img: np.ndarray, path: Path) -> Path:
    import cv2

    path.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(path), cv2.cvtColor(img, cv2.COLOR_RGB2BGR))
    return path


def textured_quad(client_id: int, corners: np.ndarray, texture_path: Path | None, rgba=(1, 1, 1, 1),
                  cells: int = 16) -> int:
    """A static body showing one textured rectangle (corners: 4x3, counter-clockwise seen from the front).

    The rectangle is tessellated into ``cells`` x ``cells`` quads: TinyRenderer does not
    clip triangles, and one huge triangle reaching behind the camera costs ~100 ms a frame.
    """
    import pybullet as p

    kw = {"physicsClientId": client_id}
    c = np.asarray(corners, float)
    normal = np.cross(c[1] - c[0], c[2] - c[0])
    normal = normal / np.linalg.norm(normal)
    g = np.linspace(0.0, 1.0, cells + 1)
    u, v = np.meshgrid(g, g, indexing="xy")
    u, v = u.reshape(-1), v.reshape(-1)
    verts = c[0][None] + u[:, None] * (c[1] - c[0])[None] + v[:, None] * (c[3] - c[0])[None]
    idx = []
    for j in range(cells):
        for i in range(cells):
            a = j * (cells + 1) + i
            b, d, e = a + 1, a + cells + 1, a + cells + 2
            idx += [a, b, e, a, e, d]
    uvs = np.stack([u, v], axis=1)
    vis = p.createVisualShape(p.GEOM_MESH, vertices=verts.tolist(), indices=idx, uvs=uvs.tolist(),
                              normals=[normal.tolist()] * len(verts), rgbaColor=list(rgba), **kw)
    body = p.createMultiBody(0, -1, vis, [0, 0, 0], **kw)
    if texture_path is not None:
        tex = p.loadTexture(str(texture_path), **kw)
        p.changeVisualShape(body, -1, textureUniqueId=tex, rgbaColor=list(rgba), **kw)
    return body
