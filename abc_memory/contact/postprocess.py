"""The paper's post-processing: mean of the mapped contact points, 5 points within 4 px, crop of F_c.

Skin pixels scatter over the whole hand-object overlap; their mean is where the
hand holds the object, and a small cluster of points around it (sampled
uniformly in a disc of ``radius_px``) is what the memory stores. The crop is the
object box of F_c grown by ``crop_margin`` and clipped to the frame; points are
then in crop pixels. A point outside the crop rejects the event
(``points_outside_crop``): the mapping sent the contact off the object.

Not in the paper (``object_support``, on by default): detector boxes are loose
and a side grip puts skin beside the object, so the mean can fall just off it. A
colour model of F_c separates the object's pixels from the table around its box;
mapped points off the object are dropped and a mean still off it moves onto it.
Also not in the paper (``part_coverage``, off by default: the paper's plain mean): keep only the
points on the colours the hand's footprint hides for the most part -- the held part (a
drawer's handle) rather than the rest of the object the palm lies over (see ``covered_part``).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from abc_memory.boxes import Box
from abc_memory.contact.config import PostprocessConfig


@dataclass(frozen=True)
class Affordance:
    crop_box: tuple[int, int, int, int] | None  # integer pixel box [x1, y1, x2, y2) in F_c
    crop_bgr: np.ndarray | None
    points: np.ndarray | None  # [n_points, 2] in crop pixels
    mean: np.ndarray | None  # [2] in crop pixels
    reason: str | None = None
    detail: str = ""


def sample_in_disc(centre: np.ndarray, n: int, radius: float, rng: np.random.Generator) -> np.ndarray:
    """``n`` points uniform in the disc of ``radius`` around ``centre`` (area-uniform: r = R sqrt(u))."""
    r = radius * np.sqrt(rng.random(n))
    theta = 2 * np.pi * rng.random(n)
    return (np.asarray(centre, np.float64)[None, :] + np.stack([r * np.cos(theta), r * np.sin(theta)], 1)).astype(
        np.float32
    )


def crop_box(object_box: Box, shape: tuple[int, ...], margin: float) -> tuple[int, int, int, int]:
    """Object box grown by ``margin`` of its size, rounded outwards, clipped to the frame."""
    h, w = shape[:2]
    bw, bh = object_box[2] - object_box[0], object_box[3] - object_box[1]
    x1 = int(np.clip(np.floor(object_box[0] - margin * bw), 0, w - 1))
    y1 = int(np.clip(np.floor(object_box[1] - margin * bh), 0, h - 1))
    x2 = int(np.clip(np.ceil(object_box[2] + margin * bw), x1 + 1, w))
    y2 = int(np.clip(np.ceil(object_box[3] + margin * bh), y1 + 1, h))
    return x1, y1, x2, y2


def object_support(bgr: np.ndarray, object_box: Box, config: PostprocessConfig) -> tuple[np.ndarray, tuple]:
    """Boolean mask of the object's pixels inside ``object_box`` of F_c, and its (x1, y1) offset.

    A two-class colour histogram (``support_bins`` levels per BGR channel): the box
    against a ring of ``support_ring_px`` around it. Colours ``support_ratio`` times denser inside
    than in the ring are the object's; table colours, which fill the ring, are not (the box
    holds some table too, but at a lower density than the ring).
    """
    h, w = bgr.shape[:2]
    x1, y1 = int(max(0, np.floor(object_box[0]))), int(max(0, np.floor(object_box[1])))
    x2, y2 = int(min(w, np.ceil(object_box[2]))), int(min(h, np.ceil(object_box[3])))
    r = int(config.support_ring_px)
    X1, Y1, X2, Y2 = max(0, x1 - r), max(0, y1 - r), min(w, x2 + r), min(h, y2 + r)
    if x2 <= x1 or y2 <= y1:
        return np.zeros((0, 0), bool), (x1, y1)
    roi = bgr[Y1:Y2, X1:X2]
    q = (roi.astype(np.int32) * config.support_bins) // 256
    b = config.support_bins
    code = (q[..., 0] * b + q[..., 1]) * b + q[..., 2]
    inside = np.zeros(code.shape, bool)
    inside[y1 - Y1 : y2 - Y1, x1 - X1 : x2 - X1] = True
    n_in, n_ring = inside.sum(), (~inside).sum()
    if n_ring == 0:  # the box fills the frame: no background to compare with
        return np.ones((y2 - y1, x2 - x1), bool), (x1, y1)
    h_in = np.bincount(code[inside], minlength=b**3) / max(n_in, 1)
    h_ring = np.bincount(code[~inside], minlength=b**3) / n_ring
    obj_colour = h_in > config.support_ratio * h_ring
    mask = obj_colour[code[y1 - Y1 : y2 - Y1, x1 - X1 : x2 - X1]]
    mask = cv2.morphologyEx(mask.astype(np.uint8), cv2.MORPH_OPEN, np.ones((3, 3), np.uint8)).astype(bool)
    return mask, (x1, y1)


def keep_on_object(points: np.ndarray, support: np.ndarray, origin: tuple, config: PostprocessConfig) -> np.ndarray:
    """The mapped points that land on the object's support, if enough of them do; else all of them."""
    if support.sum() < config.support_min_pixels:
        return points
    on = _on_mask(points, support, origin)
    return points[on] if on.sum() >= config.support_min_points else points


def covered_part(points: np.ndarray, bgr: np.ndarray, support: np.ndarray, origin: tuple,
                 config: PostprocessConfig) -> np.ndarray:
    """The mapped points that lie on colours the hand hid almost entirely at F_j, if enough do.

    Not in the paper. The mapped skin points mark, in F_c, the footprint of the hand of F_j
    (each point grown by ``part_footprint_px``). A part the hand holds (a drawer handle, a knife
    handle) is mostly under that footprint, while the rest of the object (the drawer front,
    the blade) is mostly outside it. Colours (``support_bins`` levels per channel) of the object's
    support with at least ``part_coverage`` of their pixels under the footprint are the held
    part's; the points on them are kept when at least ``support_min_points`` are, else all points.
    """
    if config.part_coverage <= 0 or support.size == 0 or support.sum() < config.support_min_pixels:
        return points
    h, w = support.shape
    x0, y0 = origin
    roi = bgr[y0 : y0 + h, x0 : x0 + w]
    q = (roi.astype(np.int32) * config.support_bins) // 256
    b = config.support_bins
    code = (q[..., 0] * b + q[..., 1]) * b + q[..., 2]
    p = np.floor(np.asarray(points, np.float64).reshape(-1, 2) - np.array(origin)).astype(int)
    ok = (p[:, 0] >= 0) & (p[:, 0] < w) & (p[:, 1] >= 0) & (p[:, 1] < h)
    foot = np.zeros((h, w), np.uint8)
    foot[p[ok, 1], p[ok, 0]] = 1
    r = int(config.part_footprint_px)
    if r > 0:
        foot = cv2.dilate(foot, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1, 2 * r + 1)))
    foot = foot.astype(bool) & support
    n_all = np.bincount(code[support], minlength=b**3)
    n_under = np.bincount(code[foot], minlength=b**3)
    covered = n_under >= config.part_coverage * np.maximum(n_all, 1)
    covered &= n_all > 0
    on = np.zeros(len(p), bool)
    on[ok] = covered[code[p[ok, 1], p[ok, 0]]] & support[p[ok, 1], p[ok, 0]]
    return points[on] if on.sum() >= config.support_min_points else points


def snap_to_object(mean: np.ndarray, support: np.ndarray, origin: tuple, config: PostprocessConfig) -> np.ndarray:
    """``mean`` moved to the nearest support pixel at least ``snap_inset_px`` inside the support.

    The inset is capped at half the support's largest inner distance, so thin objects
    (a fork's handle) keep a target; a mean already that deep inside stays put. Support
    fragments smaller than ``snap_min_fragment_px`` are no target (0: all are).
    """
    if support.sum() < config.support_min_pixels:
        return mean
    if config.snap_min_fragment_px > 0:  # drop table texture that passed the colour test
        _, lab, stats, _ = cv2.connectedComponentsWithStats(support.astype(np.uint8), connectivity=8)
        big = stats[:, cv2.CC_STAT_AREA] >= config.snap_min_fragment_px
        big[0] = False
        if big[1:].any():
            support = big[lab]
    dist = cv2.distanceTransform(np.pad(support, 1).astype(np.uint8), cv2.DIST_L2, 3)[1:-1, 1:-1]
    inset = min(config.snap_inset_px, 0.5 * float(dist.max()))
    p = np.floor(np.asarray(mean, np.float64) - np.array(origin)).astype(int)
    h, w = support.shape
    if 0 <= p[0] < w and 0 <= p[1] < h and dist[p[1], p[0]] >= inset:
        return mean
    ys, xs = np.nonzero(dist >= inset)
    px = xs + origin[0] + 0.5
    py = ys + origin[1] + 0.5
    k = int(np.argmin((px - mean[0]) ** 2 + (py - mean[1]) ** 2))
    return np.array([px[k], py[k]], np.float64)


def _on_mask(points: np.ndarray, mask: np.ndarray, origin: tuple) -> np.ndarray:
    p = np.floor(np.asarray(points, np.float64).reshape(-1, 2) - np.array(origin)).astype(int)
    h, w = mask.shape[:2]
    ok = (p[:, 0] >= 0) & (p[:, 0] < w) & (p[:, 1] >= 0) & (p[:, 1] < h)
    out = np.zeros(len(p), bool)
    out[ok] = mask[p[ok, 1], p[ok, 0]]
    return out


def postprocess(
    mapped_points: np.ndarray,
    clear_bgr: np.ndarray,
    object_box: Box,
    config: PostprocessConfig,
    rng: np.random.Generator,
) -> Affordance:
    """From contact points already in F_c pixels to the crop and its ``n_points`` points."""
    pts = np.asarray(mapped_points, np.float64).reshape(-1, 2)
    if len(pts) == 0 or not np.all(np.isfinite(pts)):
        return Affordance(None, None, None, None, "points_not_finite", "mapped contact points are not finite")
    if config.object_support:
        support, origin = object_support(clear_bgr, object_box, config)
        pts = keep_on_object(pts, support, origin, config)
        pts = covered_part(pts, clear_bgr, support, origin, config)
        mean = snap_to_object(pts.mean(axis=0), support, origin, config)
    else:
        mean = pts.mean(axis=0)
    sampled = sample_in_disc(mean, config.n_points, config.radius_px, rng)
    box = crop_box(object_box, clear_bgr.shape, config.crop_margin)
    x1, y1, x2, y2 = box
    local = sampled - np.array([x1, y1], np.float32)
    local_mean = (mean - np.array([x1, y1])).astype(np.float32)
    cw, ch = x2 - x1, y2 - y1
    inside = (local[:, 0] >= 0) & (local[:, 0] < cw) & (local[:, 1] >= 0) & (local[:, 1] < ch)
    if not inside.all():
        return Affordance(
            box, None, None, None, "points_outside_crop",
            f"{int((~inside).sum())} of {len(local)} points outside crop {list(box)} "
            f"(mean at {mean[0]:.1f}, {mean[1]:.1f})",
        )
    return Affordance(box, clear_bgr[y1:y2, x1:x2].copy(), local, local_mean)


def encode_crop(crop_bgr: np.ndarray, config: PostprocessConfig) -> bytes:
    """PNG (lossless, deterministic) or JPEG bytes of a BGR crop."""
    if config.crop_format == "png":
        ok, buf = cv2.imencode(".png", crop_bgr, [cv2.IMWRITE_PNG_COMPRESSION, 3])
    else:
        ok, buf = cv2.imencode(".jpg", crop_bgr, [cv2.IMWRITE_JPEG_QUALITY, config.jpeg_quality])
    if not ok:
        raise ValueError("could not encode crop")
    return buf.tobytes()
