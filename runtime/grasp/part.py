"""The local part around the contact point: the pixels of the object that belong to the same
part as p*, found by growing a region from the contact pixel over similar colour and
continuous depth.

Robo-ABC transfers a contact *point*; a grasp closes the fingers on a patch around it, and
that patch should lie on the part the point is on (a bottle's body, not its label; a
glass's stem, not its foot). Objects are made of parts of different colour and a part
ends where the depth jumps, so a flood fill from the contact pixel in a shading-invariant
colour space (chromaticity), stopped at depth discontinuities and the object mask,
approximates the part. Grasp selection prefers candidates whose fingers close on these
points (:func:`runtime.grasp.select.select_grasp`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class PartConfig:
    """Region growing from the contact pixel; every parameter named."""

    enabled: bool = True
    # a coloured seed grows over pixels of its chromaticity (r, g over r+g+b): shading changes
    # brightness, not chromaticity, so a part's lit and shaded faces stay together
    chroma_tol: float = 0.02
    saturated: float = 0.15  # seed saturation (max-min over max) from which its colour is trusted
    # a grey seed (metal, plastic) grows over grey pixels of similar brightness
    value_tol: float = 0.5  # |brightness - seed| at most this fraction of the seed's
    dark_value: float = 0.06  # pixels darker than this (of 1) carry no colour: never joined
    depth_step: float = 0.006  # metres between neighbouring pixels: more is an edge between parts
    seed_radius: int = 2  # the seed colour is the median over this pixel radius
    edge_grow: int = 2  # pixels of the region's own colour this close to it rejoin it (its silhouette rim)
    min_pixels: int = 25  # a smaller region is not trusted (the caller ignores it)


def local_part_mask(rgb: np.ndarray, depth: np.ndarray, object_mask: np.ndarray, pixel, cfg: PartConfig = PartConfig()):
    """Boolean mask of the part under ``pixel`` = (u, v), inside ``object_mask``; None when
    disabled or when the region is smaller than ``min_pixels``."""
    import cv2

    if not cfg.enabled or rgb is None:
        return None
    rgb = np.asarray(rgb)
    h, w = object_mask.shape
    if rgb.shape[:2] != (h, w):
        return None
    u, v = int(pixel[0]), int(pixel[1])
    if not (0 <= u < w and 0 <= v < h) or not object_mask[v, u]:
        return None
    f = rgb[..., :3].astype(np.float32) / 255.0
    s = f.sum(axis=2) + 1e-6
    chroma = f[..., :2] / s[..., None]
    value = f.max(axis=2)
    sat = (value - f.min(axis=2)) / np.maximum(value, 1e-6)
    r = cfg.seed_radius
    win = (slice(max(v - r, 0), v + r + 1), slice(max(u - r, 0), u + r + 1))
    inwin = object_mask[win]
    c0 = np.median(chroma[win][inwin], axis=0)
    v0 = float(np.median(value[win][inwin]))
    s0 = float(np.median(sat[win][inwin]))
    ok = object_mask & (value >= cfg.dark_value)
    if s0 >= cfg.saturated and v0 >= cfg.dark_value:
        ok &= (np.abs(chroma - c0) <= cfg.chroma_tol).all(axis=2)
    else:
        ok &= (sat < cfg.saturated) & (np.abs(value - v0) <= cfg.value_tol * max(v0, 1e-3))
    # depth edges cut the region: a pixel whose right or lower neighbour is farther than depth_step
    d = np.asarray(depth, np.float32)
    edge = np.zeros((h, w), bool)
    dx = np.abs(np.diff(d, axis=1)) > cfg.depth_step
    dy = np.abs(np.diff(d, axis=0)) > cfg.depth_step
    edge[:, :-1] |= dx
    edge[:, 1:] |= dx
    edge[:-1, :] |= dy
    edge[1:, :] |= dy
    colour_ok = ok.copy()
    ok &= ~edge
    ok[v, u] = True
    _, labels = cv2.connectedComponents(ok.astype(np.uint8), connectivity=4)
    region = labels == labels[v, u]
    if cfg.edge_grow > 0:
        # the pixels along a depth edge were cut on both sides: give the region back its own rim
        k = np.ones((2 * cfg.edge_grow + 1, 2 * cfg.edge_grow + 1), np.uint8)
        region |= (cv2.dilate(region.astype(np.uint8), k) > 0) & colour_ok
    if region.sum() < cfg.min_pixels:
        return None
    return region
