"""Chained frame-to-frame homographies from F_j to F_c.

Nearby frames overlap far more than F_j and F_c do, so each link is easy to
estimate and the product maps F_j to F_c. A link spans up to ``max_step`` frames
(halved down to 1 when it fails its gates), which saves most of the feature work;
where frames are missing (a folder of every 6th frame, a frame that did not decode)
steps count the frames there are. Features (ORB or SIFT) are taken
outside the hand boxes, which move independently of the scene; matches pass
Lowe's ratio test and RANSAC. Every link must pass the gates (fewest inliers,
largest mean inlier reprojection error); the first link that fails rejects the
event with its reason. Features are computed only for the frames of the chain,
and cached per frame so events sharing frames share the work. Frames larger than
``work_max_side`` (1080p and up) are searched at that size and the homography is
scaled back: the gates and the RANSAC threshold keep their meaning in pixels of a
frame of EPIC's size, whatever the camera's resolution.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import cv2
import numpy as np

from abc_memory.boxes import Box
from abc_memory.contact.config import HomographyConfig


@dataclass(frozen=True)
class ChainResult:
    H: np.ndarray | None  # 3x3, maps F_j pixels to F_c pixels
    min_inliers: int
    max_error: float
    links: int
    reason: str | None = None
    frame: int | None = None  # the frame where the chain broke
    detail: str = ""


class FeatureCache:
    """Keypoints and descriptors per frame, with the hand boxes of that frame masked out."""

    def __init__(self, config: HomographyConfig):
        self.config = config
        if config.feature == "orb":
            self.detector = cv2.ORB_create(nfeatures=config.n_features, nlevels=config.orb_levels)
            self.norm = cv2.NORM_HAMMING
        else:
            self.detector = cv2.SIFT_create(nfeatures=config.n_features)
            self.norm = cv2.NORM_L2
        self.matcher = cv2.BFMatcher(self.norm)
        self._cache: dict[int, tuple[np.ndarray, np.ndarray | None]] = {}

    def drop_before(self, index: int) -> None:
        """Forget the features of frames before ``index`` (a long recording's cache stays bounded)."""
        for k in [k for k in self._cache if k < index]:
            del self._cache[k]

    def scale(self, shape: tuple[int, ...]) -> float:
        """Work-resolution factor of frames of ``shape``: features are found on frames at most
        ``work_max_side`` px on their longer side (1.0: the frame as it is)."""
        side = max(shape[0], shape[1])
        cap = self.config.work_max_side
        return 1.0 if not cap or side <= cap else cap / side

    def features(self, index: int, bgr: np.ndarray, hand_boxes: Sequence[Box]) -> tuple[np.ndarray, np.ndarray | None]:
        """Keypoints (in work-resolution pixels, see :meth:`scale`) and descriptors of frame ``index``."""
        if index not in self._cache:
            grey = cv2.cvtColor(bgr, cv2.COLOR_BGR2GRAY) if bgr.ndim == 3 else bgr
            s = self.scale(grey.shape)
            if s < 1.0:
                grey = cv2.resize(grey, (round(grey.shape[1] * s), round(grey.shape[0] * s)),
                                  interpolation=cv2.INTER_AREA)
                hand_boxes = [tuple(v * s for v in b) for b in hand_boxes]
            mask = hand_mask(grey.shape, hand_boxes, self.config.hand_mask_margin_px)
            kps, desc = self.detector.detectAndCompute(grey, mask)
            pts = np.array([k.pt for k in kps], np.float32).reshape(-1, 2)
            self._cache[index] = (pts, desc)
        return self._cache[index]


def hand_mask(shape: tuple[int, int], hand_boxes: Sequence[Box], margin: float) -> np.ndarray:
    """uint8 mask, 255 where features may be taken (outside every grown hand box)."""
    h, w = shape[:2]
    mask = np.full((h, w), 255, np.uint8)
    for b in hand_boxes:
        x1, y1 = int(max(0, np.floor(b[0] - margin))), int(max(0, np.floor(b[1] - margin)))
        x2, y2 = int(min(w, np.ceil(b[2] + margin))), int(min(h, np.ceil(b[3] + margin)))
        mask[y1:y2, x1:x2] = 0
    return mask


def estimate_link(
    a: tuple[np.ndarray, np.ndarray | None], b: tuple[np.ndarray, np.ndarray | None], cache: FeatureCache
) -> tuple[np.ndarray | None, int, float, str | None]:
    """Homography a -> b with (inliers, mean inlier error); reason when it cannot be found."""
    cfg = cache.config
    (pa, da), (pb, db) = a, b
    if da is None or db is None or len(pa) < 4 or len(pb) < 4:
        return None, 0, float("inf"), "homography_too_few_features"
    knn = cache.matcher.knnMatch(da, db, k=2)
    good = [m[0] for m in knn if len(m) == 2 and m[0].distance < cfg.ratio_test * m[1].distance]
    if len(good) < 4:
        return None, len(good), float("inf"), "homography_too_few_matches"
    src = pa[[m.queryIdx for m in good]]
    dst = pb[[m.trainIdx for m in good]]
    H, inl = cv2.findHomography(src, dst, cv2.RANSAC, cfg.ransac_reproj_px)
    if H is None or inl is None:
        return None, 0, float("inf"), "homography_not_found"
    inl = inl.ravel().astype(bool)
    n = int(inl.sum())
    proj = cv2.perspectiveTransform(src[inl].reshape(-1, 1, 2), H).reshape(-1, 2)
    err = float(np.linalg.norm(proj - dst[inl], axis=1).mean()) if n else float("inf")
    return H, n, err, None


def chain_homography(
    frames: Mapping[int, np.ndarray] | Sequence[np.ndarray],
    hand_boxes: Mapping[int, Sequence[Box]],
    frame_from: int,
    frame_to: int,
    config: HomographyConfig = HomographyConfig(),
    cache: FeatureCache | None = None,
) -> ChainResult:
    """H mapping ``frame_from`` pixels to ``frame_to`` pixels, the product of the per-link homographies."""
    cache = cache or FeatureCache(config)
    if frame_from == frame_to:
        return ChainResult(np.eye(3), 0, 0.0, 0)
    from abc_memory.contact.clear_frame import window_frames

    # the frames there are between the two (all of them in a clip; a sparse folder's or a window's own)
    path = window_frames(frames, min(frame_from, frame_to), max(frame_from, frame_to))
    if frame_to < frame_from:
        path = path[::-1]
    if not path or path[0] != frame_from or path[-1] != frame_to:
        raise ValueError(f"frames {frame_from} and {frame_to} must both be held to chain them")
    H = np.eye(3)
    min_inl, max_err = 10**9, 0.0
    pos, cur, links = 0, frame_from, 0
    fa = cache.features(cur, frames[cur], hand_boxes.get(cur, ()))
    while cur != frame_to:
        step = min(max(1, config.max_step), len(path) - 1 - pos)
        while True:  # the longest link that passes the gates, halving the step on failure
            nxt = path[pos + step]
            fb = cache.features(nxt, frames[nxt], hand_boxes.get(nxt, ()))
            Hl, n, err, reason = estimate_link(fa, fb, cache)
            if not reason and n < config.min_inliers:
                reason = "homography_inliers_below_gate"
            elif not reason and err > config.max_reprojection_px:
                reason = "homography_reprojection_above_gate"
            if not reason or step == 1:
                break
            step //= 2
        if reason:
            link = f"link {cur}->{nxt}"
            detail = {
                "homography_inliers_below_gate": f"{link}: {n} RANSAC inliers < gate {config.min_inliers}",
                "homography_reprojection_above_gate": f"{link}: mean inlier reprojection error {err:.2f} px "
                f"> gate {config.max_reprojection_px}",
            }.get(reason, f"{link}: {reason.replace('_', ' ')}")
            return ChainResult(None, n, err, links + 1, reason, cur, detail)
        H = Hl @ H
        links += 1
        min_inl, max_err = min(min_inl, n), max(max_err, err)
        pos, cur, fa = pos + step, nxt, fb
    s = cache.scale(frames[frame_from].shape)
    if s < 1.0:  # estimated at work resolution: H_full = S^-1 H_work S, errors in frame pixels
        S = np.diag([s, s, 1.0])
        H = np.linalg.inv(S) @ H @ S
        max_err /= s
    H = H / H[2, 2]
    return ChainResult(H, min_inl, max_err, links)


def apply_homography(H: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Map [N, 2] (x, y) points through H."""
    pts = np.asarray(points, np.float64).reshape(-1, 1, 2)
    return cv2.perspectiveTransform(pts, H).reshape(-1, 2).astype(np.float32)


def amodal_box(box_j: Box, box_c: Box, H: np.ndarray) -> Box:
    """The object's box at F_j grown by its unoccluded box at F_c mapped back through H^-1.

    Detectors (and ground truth) box the *visible* object; at F_j the hand hides the
    part it holds, so hand box ∩ visible box can miss the grip. The clear frame shows
    the whole object; mapped back to F_j it restores the hidden extent.
    """
    x1, y1, x2, y2 = box_c
    corners = np.array([[x1, y1], [x2, y1], [x2, y2], [x1, y2]], np.float32)
    back = apply_homography(np.linalg.inv(H), corners)
    if not np.all(np.isfinite(back)):
        return tuple(box_j)
    return (
        float(min(box_j[0], back[:, 0].min())),
        float(min(box_j[1], back[:, 1].min())),
        float(max(box_j[2], back[:, 0].max())),
        float(max(box_j[3], back[:, 1].max())),
    )
