"""The built-in detector's clip-level analysis: the object the hand moves and when the grasp begins.

Frames registered onto the first by table-plane homographies (camera motion
compensated); the moved object as what differs between the background before the
reach and the end of the clip; the contact onset from the object's motion or from
the hand coming to rest; the object at rest segmented in a reference frame before
the hand reaches it. A mixin of :class:`~abc_memory.detections.builtin.BuiltinDetector`
(it reads ``self.config``).
"""

from __future__ import annotations

import numpy as np

from abc_memory.detections.builtin_frame import HandRegion, disk, skin_mask


def hand_tip(mask: np.ndarray, view: np.ndarray, length_px: int, margin_px: int) -> np.ndarray:
    """The part of each piece of ``mask`` within ``length_px`` (8-connected steps) of its far end.

    A piece that touches the border of ``view`` (the frame's pixels) or of the image enters the view
    there (the arm); its far end is the pixel geodesically farthest from that entry. A piece that
    touches no border is kept whole (a hand whose sleeve is not skin).
    """
    import cv2

    h, w = mask.shape
    edge = np.zeros((h, w), bool)
    b = max(1, int(margin_px))
    edge[:b, :] = edge[-b:, :] = True
    edge[:, :b] = edge[:, -b:] = True
    edge |= cv2.dilate((~view).astype(np.uint8), np.ones((2 * b + 1, 2 * b + 1), np.uint8)).astype(bool)
    n, labels = cv2.connectedComponents(mask.astype(np.uint8), connectivity=8)
    step = np.ones((3, 3), np.uint8)
    out = np.zeros((h, w), bool)
    for k in range(1, n):
        piece = labels == k
        reached = piece & edge
        if not reached.any():
            out |= piece
            continue
        dist = np.zeros((h, w), np.int32)
        d = 0
        while True:  # breadth-first distance from the entry, one dilation per step
            ring = cv2.dilate(reached.astype(np.uint8), step).astype(bool) & piece & ~reached
            if not ring.any():
                break
            d += 1
            dist[ring] = d
            reached |= ring
        out |= piece & (dist >= d - length_px)
    return out


class ClipAnalysis:
    """Clip-level methods of the built-in detector (``self.config`` is its ``BuiltinDetectorConfig``)."""

    def _register(self, smalls: list[np.ndarray], skins: list[np.ndarray]) -> list[np.ndarray | None]:
        """Homography of every frame onto frame 0 (table plane; skin masked out), or None if it fails."""
        import cv2

        cfg = self.config
        orb = cv2.ORB_create(nfeatures=cfg.orb_features)
        matcher = cv2.BFMatcher(cv2.NORM_HAMMING)

        def feats(k):
            grey = cv2.cvtColor(smalls[k], cv2.COLOR_BGR2GRAY)
            if skins[k].mean() > cfg.register_skin_max_frac:  # skin-coloured scenery: RANSAC copes with the hand
                return orb.detectAndCompute(grey, None)
            mask = (~cv2.dilate(skins[k].astype(np.uint8), disk(9)).astype(bool)).astype(np.uint8) * 255
            return orb.detectAndCompute(grey, mask)

        kp0, d0 = feats(0)
        out: list[np.ndarray | None] = [np.eye(3)]
        for k in range(1, len(smalls)):
            kp, d = feats(k)
            H = None
            if d is not None and d0 is not None and len(kp) >= 8:
                pairs = matcher.knnMatch(d, d0, k=2)
                good = [m[0] for m in pairs if len(m) == 2 and m[0].distance < 0.75 * m[1].distance]
                if len(good) >= cfg.min_inliers:
                    src = np.float32([kp[m.queryIdx].pt for m in good])
                    dst = np.float32([kp0[m.trainIdx].pt for m in good])
                    H, inl = cv2.findHomography(src, dst, cv2.RANSAC, cfg.ransac_px)
                    if H is None or inl is None or int(inl.sum()) < cfg.min_inliers:
                        H = None
            out.append(H)
        return out

    def _moving_skin(self, smalls, skins, homs) -> list[np.ndarray]:
        """Each frame's skin-rule mask kept where the frame differs from the clip's background (see
        ``moving_skin``): skin-coloured things at rest are not the hand. Frames without a homography, and
        clips with too few, keep the rule's mask."""
        import warnings

        import cv2

        cfg = self.config
        n = len(smalls)
        h, w = smalls[0].shape[:2]
        ok = [k for k in range(n) if homs[k] is not None]
        if len(ok) < cfg.background_min_frames:
            return skins
        kb = max(1, int(cfg.foreground_blur_px)) | 1
        ones = np.full((h, w), 255, np.uint8)

        def warp(img, H, flags=cv2.INTER_LINEAR):
            return cv2.warpPerspective(img, H, (w, h), flags=flags)

        blurred = {k: cv2.GaussianBlur(smalls[k], (kb, kb), 0).astype(np.float32) for k in ok}
        early = [k for k in ok if k < max(cfg.background_min_frames, int(cfg.skin_background_until * n))]
        sample = early[:: max(1, int(cfg.background_stride))]
        stack = np.full((len(sample), h, w, 3), np.nan, np.float32)
        skin_at = np.zeros((len(sample), h, w), bool)
        near = disk(2 * cfg.background_skin_px + 1)
        for i, k in enumerate(sample):
            v = warp(ones, homs[k], cv2.INTER_NEAREST) > 0
            stack[i][v] = warp(blurred[k], homs[k])[v]
            skin_at[i] = warp(cv2.dilate(skins[k].astype(np.uint8), near), homs[k], cv2.INTER_NEAREST) > 0
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)  # pixels no frame covers stay NaN
            bg = np.nanmedian(stack, axis=0)
            # exposure drifts over a clip: one gain per frame and channel (median ratio to the background)
            gains = np.nanmedian(stack / np.maximum(bg, 1.0)[None], axis=(1, 2))
            stack /= np.maximum(gains, 1e-3)[:, None, None, :]
            # a pixel's background is the median of its earliest ``background_samples`` frames in which the
            # rule sees no skin near it (an arm that rests in one place for most of the frames is not the
            # background there); a pixel of skin colour in (nearly) every frame (a wooden table) takes its
            # earliest frames whatever the rule says: the scene before the hand came
            valid = ~np.isnan(stack[..., 0])
            k_max = max(1, int(cfg.background_samples))
            clean = valid & ~skin_at
            enough = clean.sum(axis=0) >= k_max
            use = np.where(enough[None], clean, valid)
            use &= np.cumsum(use, axis=0) <= k_max
            bg = np.nanmedian(np.where(use[..., None], stack, np.nan), axis=0)
        covered = ~np.isnan(bg).any(axis=2)
        bg = np.nan_to_num(bg, nan=0.0)
        grow = disk(2 * cfg.foreground_grow_px + 1)
        tol = np.ones((max(1, cfg.foreground_tolerance_px),) * 2, np.uint8)
        out = list(skins)
        fgs: list = [None] * n
        covs: list = [None] * n  # per frame: where the background is known
        for k in ok:
            Hi = np.linalg.inv(homs[k])
            bgk = warp(bg, Hi)
            cov = warp(covered.astype(np.uint8), Hi, cv2.INTER_NEAREST)
            # the background's rim blends with the warp's black border: not known there
            cov = cv2.erode(cov, disk(2 * kb + 1)) > 0
            covs[k] = cov
            img = blurred[k]
            stat = cov & ~skins[k]
            if stat.sum() < cfg.gain_min_plain_share * cov.sum():  # mostly skin colour: the median copes
                stat = cov
            gain = np.median(img[stat] / np.maximum(bgk[stat], 1.0), axis=0) if stat.sum() > 100 else np.ones(3)
            img = img / np.maximum(gain, 1e-3)
            # how far the frame lies outside the background's range over the tolerance window
            diff = np.maximum(cv2.erode(bgk, tol) - img, img - cv2.dilate(bgk, tol)).max(axis=2)
            fgs[k] = (diff > cfg.foreground_threshold) & cov  # no background known: not taken for the hand
        if cfg.foreground_persist:
            raw = list(fgs)
            for k in ok:
                near = [raw[j] for j in (k - 1, k + 1) if 0 <= j < n and raw[j] is not None]
                if near:
                    fgs[k] = raw[k] & cv2.dilate(np.logical_or.reduce(near).astype(np.uint8), grow).astype(bool)
        tight = list(fgs)  # before the grow: what the hand's colour is learnt from
        for k in ok:
            fgs[k] = cv2.dilate(fgs[k].astype(np.uint8), grow).astype(bool)
            out[k] = skins[k] & fgs[k]
        if cfg.hand_colour_model:
            out = self._hand_colours(smalls, out, fgs, tight, covs)
        return out

    def _hand_colours(self, smalls, moving, fgs, tight, covs=None) -> list[np.ndarray]:
        """The hand as the moving pixels of the hand's own colour (see ``hand_colour_model``); ``moving``:
        moving skin-rule pixels per frame, ``fgs``: foreground per frame (None: no background), ``tight``:
        the foreground before it was grown, ``covs``: per frame, where the background is known (None: the
        whole frame)."""
        import cv2

        cfg = self.config
        n = len(smalls)
        h, w = smalls[0].shape[:2]
        b = max(1, int(cfg.arm_entry_px))
        edge = np.zeros((h, w), bool)
        edge[:b, :] = edge[-b:, :] = True
        edge[:, :b] = edge[:, -b:] = True
        near_b = disk(2 * b + 1)

        def edge_of(k):
            # the arm enters through the frame border; the foreground stops short of it where the
            # warped background's rim is unknown, so with ``arm_entry_from_cover`` the border is that
            # of the covered region
            if not cfg.arm_entry_from_cover or covs is None or covs[k] is None:
                return edge
            return edge | cv2.dilate((~covs[k]).astype(np.uint8), near_b).astype(bool)

        kb = max(1, int(cfg.hand_colour_blur_px)) | 1

        def chroma(k):
            # on a lightly blurred frame: sensor noise and JPEG would make the mask's rim flicker
            f = cv2.GaussianBlur(smalls[k], (kb, kb), 0).astype(np.float32)
            s = f.sum(axis=2)
            return np.stack([f[..., 2], f[..., 1]], axis=-1) / np.maximum(s, 1.0)[..., None], s

        samples = []
        for k in range(min(n, int(cfg.hand_model_until * n))):
            if tight[k] is None:
                continue
            m = cv2.morphologyEx(tight[k].astype(np.uint8), cv2.MORPH_OPEN, disk(cfg.hand_open_px))
            n_cc, labels, stats, _ = cv2.connectedComponentsWithStats(m, connectivity=8)
            # the arm: the largest foreground region that enters the view through its border
            best, best_area = None, cfg.min_hand_area_frac * h * w
            edge_k = edge_of(k)
            for j in range(1, n_cc):
                if stats[j, cv2.CC_STAT_AREA] >= best_area:
                    blob = labels == j
                    if (blob & edge_k).sum() >= 3:
                        best, best_area = blob, stats[j, cv2.CC_STAT_AREA]
            if best is None:
                continue
            entry = best & edge_k
            d = cv2.distanceTransform((~entry).astype(np.uint8), cv2.DIST_L2, 3)
            tip = best & (d >= cfg.hand_distal_frac * float(d[best].max()))
            rg, s = chroma(k)
            # its interior (a rim blends with what lies behind), of skin colour by the rule where it can be
            tip = cv2.erode(tip.astype(np.uint8), disk(cfg.hand_model_erode_px)).astype(bool)
            ruled = tip & moving[k]
            px = rg[(ruled if ruled.sum() >= cfg.hand_model_rule_share * tip.sum() else tip)
                    & (s >= cfg.hand_min_intensity)]
            # every frame weighs alike (a forearm alone in view, before the hand, is one frame's worth)
            step = max(1, len(px) // max(1, cfg.hand_model_frame_pixels))
            samples.append(px[::step])
        pts = np.concatenate(samples) if samples else np.zeros((0, 2), np.float32)
        if len(pts) < cfg.hand_model_min_pixels:
            return moving
        # robust fit: the median and the MAD first, then the mean and covariance of the pixels within
        # ``hand_colour_max_sigma`` (what is left of a sleeve or the table goes)
        mu = np.median(pts, axis=0)
        mad = 1.4826 * np.median(np.abs(pts - mu), axis=0) + 1e-4
        cov = np.diag(mad**2)
        lim = cfg.hand_colour_max_sigma**2
        for _ in range(3):
            d2 = np.einsum("ni,ij,nj->n", pts - mu, np.linalg.inv(cov), pts - mu)
            core = pts[d2 < lim]
            if len(core) < cfg.hand_model_min_pixels:
                break
            mu, cov = core.mean(axis=0), np.cov(core.T) + np.eye(2) * 1e-6
        # a floor under the spread: the samples are the hand's interior in a few frames, its shading and
        # rim in other frames vary more
        ev, evec = np.linalg.eigh(cov)
        cov = evec @ np.diag(np.maximum(ev, cfg.hand_colour_min_sd**2)) @ evec.T
        icov = np.linalg.inv(cov)
        self._hand_model = (mu, cov)  # for inspection
        out = []
        for k in range(n):
            if fgs[k] is None:
                out.append(moving[k])
                continue
            rg, s = chroma(k)
            dlt = rg - mu
            d2 = np.einsum("...i,ij,...j->...", dlt, icov, dlt)
            m = (fgs[k] & (d2 < lim) & (s >= cfg.hand_min_intensity)).astype(np.uint8)
            out.append(cv2.morphologyEx(m, cv2.MORPH_OPEN, disk(cfg.hand_open_px)).astype(bool))
        return out

    def _moved_object(self, smalls, skins, homs) -> tuple[np.ndarray, np.ndarray] | None:
        """``(mask, background)`` in frame-0 coordinates: what moved between the start and the end of the
        clip next to a hand, and the median background before it moved; None if nothing did."""
        import cv2

        cfg = self.config
        n = len(smalls)
        h, w = smalls[0].shape[:2]
        ok = [k for k in range(n) if homs[k] is not None]
        before = [k for k in ok if k < max(1, int(cfg.background_until * n))]
        after = [k for k in ok if k >= int(cfg.after_from * n)]
        if len(before) < 3 or len(after) < 2:
            return None

        def stack(ks, avoid_hands: bool):
            imgs, valid = [], np.ones((h, w), bool)
            ones = np.full((h, w), 255, np.uint8)
            for k in ks:
                img = cv2.warpPerspective(smalls[k], homs[k], (w, h), flags=cv2.INTER_LINEAR).astype(
                    np.float32
                )
                if avoid_hands:
                    # a hand that lingers (hovering before the grasp) would leave a ghost in the median
                    near = cv2.warpPerspective(
                        skins[k].astype(np.uint8), homs[k], (w, h), flags=cv2.INTER_NEAREST
                    )
                    near = cv2.dilate(near, disk(2 * cfg.background_hand_px + 1)).astype(bool)
                    img[near] = np.nan
                imgs.append(img)
                valid &= cv2.warpPerspective(ones, homs[k], (w, h), flags=cv2.INTER_NEAREST) > 0
            st = np.stack(imgs)
            med = np.nanmedian(st, axis=0) if avoid_hands else np.median(st, axis=0)
            if avoid_hands:  # pixels always near a hand: plain median
                med = np.where(np.isnan(med), np.median(np.nan_to_num(st, nan=0.0), axis=0), med)
            return med.astype(np.uint8), valid

        import warnings

        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)  # all-NaN pixels are handled above
            bg, v1 = stack(before, cfg.background_hand_px > 0)
        end, v2 = stack(after, False)
        valid = cv2.erode((v1 & v2).astype(np.uint8), disk(5)).astype(bool)
        change = np.abs(end.astype(np.int16) - bg.astype(np.int16)).max(axis=2) > cfg.change_threshold
        end_skin = skin_mask(end, cfg)
        skin_any = cv2.dilate((end_skin | skin_mask(bg, cfg)).astype(np.uint8), disk(5)).astype(bool)
        m = (change & valid & ~skin_any).astype(np.uint8)
        m = cv2.morphologyEx(m, cv2.MORPH_OPEN, disk(cfg.change_open_px))
        m = cv2.morphologyEx(m, cv2.MORPH_CLOSE, disk(cfg.object_close_px))
        # label as is; if every candidate touches the border, erode first: the arm and the held object
        # can touch at the wrist, and once apart the arm reaches the border while the object does not
        near_hand = cv2.dilate(end_skin.astype(np.uint8), disk(31)).astype(bool)
        inner = np.zeros((h, w), bool)
        b = cfg.border_margin_px + 1
        inner[b : h - b, b : w - b] = True
        for split in (0, cfg.split_px):
            cut = cv2.erode(m, disk(2 * split + 1)) if split else m
            n_cc, labels, stats, _ = cv2.connectedComponentsWithStats(cut, connectivity=8)
            border = cv2.dilate((~valid | ~inner).astype(np.uint8), disk(2 * split + 3)).astype(bool)
            arm = np.zeros((h, w), bool)
            kept = []
            for k in range(1, n_cc):
                comp = labels == k
                if (comp & border).any():
                    arm |= comp  # the arm (it leaves the frame) or a registration artefact at the edge
                    continue
                if (
                    stats[k, cv2.CC_STAT_AREA] < cfg.min_moved_area_frac * h * w
                    or not (comp & near_hand).any()
                ):
                    continue
                kept.append(comp)
            if kept:
                break
        keep = np.zeros((h, w), bool)
        grow = disk(2 * split + 3)
        arm = cv2.dilate(arm.astype(np.uint8), grow).astype(bool)
        for comp in kept:
            comp = cv2.dilate(comp.astype(np.uint8), grow).astype(bool) & (m > 0) & ~arm
            # the hull of the region and the fingers holding it at the end fills the hole the hand leaves
            # in the change mask (the part it holds is hidden under it)
            hold = end_skin & cv2.dilate(comp.astype(np.uint8), disk(2 * cfg.hold_px + 1)).astype(bool)
            pts = np.argwhere(comp | hold)[:, ::-1].astype(np.int32)
            hull = cv2.convexHull(pts)
            canvas = keep.astype(np.uint8)
            cv2.fillConvexPoly(canvas, hull, 1)
            keep = canvas.astype(bool)
        return (keep, bg) if keep.any() else None

    def _motion_onset(self, smalls, skins, homs, footprint, background) -> int | None:
        """First frame where the object has visibly left its place (see ``motion_onset_frac``)."""
        import cv2

        cfg = self.config
        h, w = smalls[0].shape[:2]
        area = max(int(footprint.sum()), 1)
        fracs = []
        for k in range(len(smalls)):
            warped = cv2.warpPerspective(smalls[k], homs[k], (w, h), flags=cv2.INTER_LINEAR)
            skin = cv2.warpPerspective(skins[k].astype(np.uint8), homs[k], (w, h), flags=cv2.INTER_NEAREST)
            skin = cv2.dilate(skin, disk(5)).astype(bool)
            diff = (
                np.abs(warped.astype(np.int16) - background.astype(np.int16)).max(axis=2)
                > cfg.change_threshold
            )
            fracs.append(float((diff & footprint & ~skin).sum()) / area)
        win = max(1, int(cfg.motion_onset_frames))
        for k in range(len(fracs) - win + 1):
            if float(np.median(fracs[k : k + win])) > cfg.motion_onset_frac:
                # the first frame of the window that is itself above the threshold
                return next(j for j in range(k, k + win) if fracs[j] > cfg.motion_onset_frac)
        return None

    def _registered_hands(self, hands, homs, w, h) -> list[np.ndarray]:
        import cv2

        cfg = self.config
        out = []
        for k in range(len(hands)):
            m = np.zeros((h, w), np.uint8)
            for hd in hands[k]:
                m |= hd.mask.astype(np.uint8)
            if cfg.rest_mask_close_px > 0 and m.any():
                # the hand's outline, not its speckle: a closed mask with its holes filled
                m = cv2.morphologyEx(m, cv2.MORPH_CLOSE, disk(cfg.rest_mask_close_px))
                cnts, _ = cv2.findContours(m, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
                m = cv2.drawContours(np.zeros_like(m), cnts, -1, 1, -1)
            out.append(cv2.warpPerspective(m, homs[k], (w, h), flags=cv2.INTER_NEAREST) > 0)
        return out

    def _rest_onset(self, hands: list[list[HandRegion]], masks: list[np.ndarray], w: int, h: int) -> int | None:
        """First frame after the hand's reach where it comes to rest (see ``rest_change``), or None.
        ``masks``: each frame's hand mask registered onto frame 0."""
        return self._reach_and_rest(hands, masks, w, h)[1]

    def _reach_and_rest(self, hands, masks, w: int, h: int) -> tuple[int | None, int | None]:
        """``(reach frame, rest onset)`` of the first candidate reach (``reach_order``); see :meth:`_rest_onset`."""
        cands = self._reach_candidates(hands, masks, w, h)
        return cands[0] if cands else (None, None)

    def _reach_candidates(self, hands, masks, w: int, h: int) -> list[tuple[int, int]]:
        """``(reach, rest onset)`` pairs in ``reach_order``: local maxima of the hand-mask change of at least
        ``reach_rel`` of the largest, each with the first rest after it."""
        cfg = self.config
        n = len(hands)
        b = cfg.border_margin_px
        yy, xx = np.mgrid[0:h, 0:w]
        depth_of = np.minimum(np.minimum(xx, w - 1 - xx), np.minimum(yy, h - 1 - yy))

        def entering(hd) -> bool:
            x1, y1, x2, y2 = hd.box
            if not (x1 <= b or y1 <= b or x2 >= w - b or y2 >= h - b):
                return False
            # touching the border: still entering unless it reaches ``enter_depth_px`` into the view (an
            # arm whose sleeve passes for skin touches the border all along)
            return cfg.enter_depth_px <= 0 or int(depth_of[hd.mask].max()) < cfg.enter_depth_px

        border = [not hands[k] or any(entering(hd) for hd in hands[k]) for k in range(n)]
        change = np.ones(n)
        change[0] = 0.0  # no frame before the first
        for k in range(1, n):
            union = int((masks[k] | masks[k - 1]).sum())
            if union:
                change[k] = float((masks[k] ^ masks[k - 1]).sum()) / union
        win = max(1, int(cfg.reach_window))
        mean = np.convolve(change, np.ones(win) / win, mode="same")
        cands = [k for k in range(1, n) if not border[k] and not border[k - 1]]
        if not cands:
            return []
        maxima = [k for k in cands if mean[k] >= mean[k - 1] and (k + 1 == n or mean[k] >= mean[k + 1])]
        # the largest reach: of the local maxima (the hand coming into view leaves a falling edge in the
        # first frames after it, larger than the reach but no maximum of its own), or of every frame
        top = max((float(mean[k]) for k in (maxima if cfg.reach_top_of_peaks else cands)), default=0.0)
        if top < cfg.min_reach_change:
            return []
        peaks = [k for k in maxima if mean[k] >= cfg.reach_rel * top]
        span = max(1, int(cfg.rest_span))
        ahead = np.ones(n)  # change from frame k to frame k + span: the hand stays still from k on
        for k in range(n - span):
            union = int((masks[k] | masks[k + span]).sum())
            if union:
                ahead[k] = float((masks[k] ^ masks[k + span]).sum()) / union
        out = []
        order = (lambda k: k) if cfg.reach_order == "first" else (lambda k: (-mean[k], k))
        for reach in sorted(peaks, key=order):
            level = max(cfg.rest_change, cfg.rest_frac * float(mean[reach]))
            if cfg.rest_noise_factor > 0 and reach + 1 < n - span:
                # a mask learnt per clip flickers at its rim: the hand is at rest when its mask changes no
                # more than it does at its stillest after the reach
                floor = cfg.rest_noise_factor * float(np.percentile(ahead[reach + 1 : n - span], 20))
                level = max(level, min(floor, cfg.rest_noise_max))
            rest = next((k for k in range(reach, n) if ahead[k] < level and not border[k]), None)
            if rest is not None and all(rest != r for _, r in out):
                out.append((reach, rest))
        return out

    def _rest_object(self, smalls, skins, homs, hmasks, onset: int, debug: dict | None = None) -> np.ndarray | None:
        """The held object at rest, in frame-0 coordinates (see ``reference_clear_px``), or None.
        ``debug``: a dict that receives the intermediate images and masks (for inspection)."""
        debug = {} if debug is None else debug
        import cv2

        cfg = self.config
        n = len(smalls)
        h, w = smalls[0].shape[:2]
        hand = hmasks[onset]
        if cfg.hand_tip_px > 0 and hand.any():
            view = cv2.warpPerspective(np.full((h, w), 255, np.uint8), homs[onset], (w, h), flags=cv2.INTER_NEAREST)
            hand = hand_tip(hand, view > 0, cfg.hand_tip_px, cfg.border_margin_px + 1)
        at_onset = hand.astype(np.uint8)
        debug["hand"] = hand
        if not at_onset.any():
            return None
        near = cv2.dilate(at_onset, disk(2 * cfg.reference_clear_px + 1)).astype(bool)
        ref_k = max((k for k in range(onset) if not (hmasks[k] & near).any()), default=None)
        ends = list(range(max(onset + cfg.end_gap_frames, n - cfg.end_frames), n))
        debug["ref_k"] = ref_k
        if ref_k is None or len(ends) < 2:
            return None
        ones = np.full((h, w), 255, np.uint8)

        def warp(img, k, flags=cv2.INTER_LINEAR):
            return cv2.warpPerspective(img, homs[k], (w, h), flags=flags)

        ref = warp(smalls[ref_k], ref_k)
        valid = warp(ones, ref_k, cv2.INTER_NEAREST) > 0
        skin_end = np.zeros((h, w), bool)
        for k in ends:
            valid &= warp(ones, k, cv2.INTER_NEAREST) > 0
            skin_end |= warp(skins[k].astype(np.uint8), k, cv2.INTER_NEAREST) > 0
        valid = cv2.erode(valid.astype(np.uint8), disk(5)).astype(bool)
        skin_any = cv2.dilate(
            (skin_end | (warp(skins[ref_k].astype(np.uint8), ref_k, cv2.INTER_NEAREST) > 0)).astype(np.uint8), disk(5)
        ).astype(bool)
        ref_f = ref.astype(np.float32)
        stat = valid & ~skin_any & (ref_f.min(axis=2) > 8)
        imgs = []
        for k in ends:
            img = warp(smalls[k], k).astype(np.float32)
            if cfg.match_exposure and stat.sum() > 100:
                # exposure changes over a clip (auto exposure, lighting): one gain per channel, the
                # median ratio over the table, brings the frame to the reference's exposure
                gain = np.median(img[stat] / ref_f[stat], axis=0)
                img = img / np.maximum(gain, 1e-3)
            imgs.append(img)
        end = np.clip(np.median(np.stack(imgs), axis=0), 0, 255).astype(np.uint8)
        k_blur = max(1, int(cfg.change_blur_px)) | 1
        a_img = cv2.GaussianBlur(ref, (k_blur, k_blur), 0).astype(np.int16)
        e_img = cv2.GaussianBlur(end, (k_blur, k_blur), 0).astype(np.int16)
        change = np.abs(e_img - a_img).max(axis=2) > cfg.change_threshold
        m = (change & valid & ~skin_any).astype(np.uint8)
        m = cv2.morphologyEx(m, cv2.MORPH_OPEN, disk(cfg.change_open_px))
        search = cv2.dilate(at_onset, disk(2 * cfg.search_px + 1)).astype(bool)
        # what changed next to the hand: the object's old and new places, and the arm; the colour test
        # below keeps the pixels that look like the object in the reference frame
        cand = (m > 0) & search
        if cfg.drop_arm:
            # the arm at the end (a changed region that leaves the frame) is no object; it covers the
            # table next to the object, whose shapes would pass the colour test below
            n_cc, labels, stats, _ = cv2.connectedComponentsWithStats(m, connectivity=8)
            b = cfg.border_margin_px + 1
            edge = np.zeros((h, w), bool)
            edge[:b, :] = edge[-b:, :] = True
            edge[:, :b] = edge[:, -b:] = True
            edge |= cv2.dilate((~valid).astype(np.uint8), disk(3)).astype(bool)
            arm_ids = np.unique(labels[edge & (m > 0)])
            arm = np.isin(labels, arm_ids[arm_ids > 0])
            # bits of the arm cut off by the skin gap at the wrist go with it
            near_arm = cv2.dilate(arm.astype(np.uint8), disk(2 * cfg.arm_grow_px + 1)).astype(bool)
            # the sleeve of the hand in the reference frame (next to its skin) changed too
            ref_hand = warp(skins[ref_k].astype(np.uint8), ref_k, cv2.INTER_NEAREST)
            near_arm |= cv2.dilate(ref_hand, disk(2 * (cfg.arm_grow_px + 5) + 1)).astype(bool)
            n_c, lab_c = cv2.connectedComponents(cand.astype(np.uint8), connectivity=8)
            arm_c = np.unique(lab_c[near_arm & cand])
            drop = np.isin(lab_c, arm_c[arm_c > 0]) | arm
            if cfg.arm_keep_px > 0:
                # next to the hand the object and the arm touch: keep that part (the colour test sorts
                # it out: the sleeve's colours are seen at the end only)
                drop &= ~cv2.dilate(at_onset, disk(2 * cfg.arm_keep_px + 1)).astype(bool)
            if (cand & ~drop).sum() >= cfg.min_held_area_frac * h * w:
                cand &= ~drop
        debug.update(ref=ref, end=end, change=m > 0, cand=cand)
        if cand.sum() < cfg.min_held_area_frac * h * w:
            return None
        seeds = cand | hand
        if cfg.use_hull:
            # the change outlines the object (a uniform object changes only along its edges): its convex
            # hull, with what the hand covers at the onset, holds the object and some table
            pts = np.argwhere(seeds)[:, ::-1].astype(np.int32)
            canvas = np.zeros((h, w), np.uint8)
            cv2.fillConvexPoly(canvas, cv2.convexHull(pts), 1)
            region = canvas.astype(bool)
        else:
            region = seeds
        region = cv2.dilate(region.astype(np.uint8), disk(2 * cfg.object_grow_px + 1)).astype(bool) & valid
        ring = cv2.dilate(region.astype(np.uint8), disk(2 * cfg.ring_px + 1)).astype(bool) & ~region & valid
        ref_skin = warp(cv2.dilate(skins[ref_k].astype(np.uint8), disk(7)), ref_k, cv2.INTER_NEAREST) > 0
        ring &= ~ref_skin
        if cfg.ring_unchanged:
            # the table around the hull is what did not change: the moved object's far side (outside the
            # hull when it is larger than the search area) is left out of the table's colours
            ring &= ~cv2.dilate((m > 0).astype(np.uint8), disk(5)).astype(bool)
        region &= ~ref_skin  # the hand elsewhere in the reference frame is no object
        if region.sum() < 10 or ring.sum() < 10:
            return None
        q = (ref.astype(np.int32) * cfg.colour_bins) // 256
        code = (q[..., 0] * cfg.colour_bins + q[..., 1]) * cfg.colour_bins + q[..., 2]
        nb = cfg.colour_bins**3
        # the object's colours: those of the changed pixels (not of the whole hull, which holds table
        # shapes too), when there are enough of them
        model = region & cand if cfg.model_from_change and (region & cand).sum() >= 30 else region
        d_in = np.bincount(code[model], minlength=nb) / model.sum()
        if cfg.model_from_change and model is not region:
            # a colour of the object is seen in the changed pixels both before (its old place) and at
            # the end (its new place); a table shape it uncovers or covers is seen in one of them only
            qe = (end.astype(np.int32) * cfg.colour_bins) // 256
            code_e = (qe[..., 0] * cfg.colour_bins + qe[..., 1]) * cfg.colour_bins + qe[..., 2]
            d_end = np.bincount(code_e[model], minlength=nb) / model.sum()
            d_in = np.minimum(d_in, d_end)
        held_obj = np.zeros((h, w), bool)
        if cfg.held_part_colours and model is not region:
            # the part the hand holds is under the hand at the end, so the rule above misses its colours:
            # under the hand at the onset, pixels of colours rare in the ring are object too
            held = hand & region
            if held.sum() >= 30:
                d_held = np.bincount(code[held], minlength=nb) / held.sum()
                d_table = np.bincount(code[ring], minlength=nb) / ring.sum()
                if cfg.held_table_model:
                    # the table under the hand can hold shapes that the narrow ring misses; the rest of the
                    # table in view (unchanged, outside the hull) holds them too
                    far = valid & ~region & ~ref_skin & ~cv2.dilate((m > 0).astype(np.uint8), disk(5)).astype(bool)
                    if far.sum() >= 30:
                        d_table = np.maximum(d_table, np.bincount(code[far], minlength=nb) / far.sum())
                held_obj = held & (d_held > cfg.held_colour_ratio * d_table)[code]
                # ... where the end frames do not show the same thing (the part moved or is still under
                # the hand): table shapes the hand covered at the onset are back in view, unchanged
                hidden = cv2.dilate(skin_end.astype(np.uint8), disk(5)).astype(bool)
                held_obj &= change | hidden
        d_ring = np.bincount(code[ring], minlength=nb) / ring.sum()
        obj_bins = d_in > cfg.colour_ratio * d_ring
        obj = (region & obj_bins[code]) | held_obj
        debug.update(region=region, colour=obj)
        if cfg.grow_px > 0:
            # the object's colours continue beyond the hull (a pan's body far from its handle): pixels of
            # those colours within ``grow_px`` of the hull, connected to it, are the object too
            near = cv2.dilate(region.astype(np.uint8), disk(2 * cfg.grow_px + 1)).astype(bool) & valid
            grown = (obj_bins[code] & near & ~ref_skin) | obj
            n_g, lab_g = cv2.connectedComponents(grown.astype(np.uint8), connectivity=8)
            ids = np.unique(lab_g[obj])
            obj = np.isin(lab_g, ids[ids > 0])
        obj = cv2.morphologyEx(obj.astype(np.uint8), cv2.MORPH_OPEN, disk(3))
        obj = cv2.morphologyEx(obj, cv2.MORPH_CLOSE, disk(cfg.object_close_px))
        n_cc, labels, stats, _ = cv2.connectedComponentsWithStats(obj, connectivity=8)
        touch = cv2.dilate(at_onset, disk(2 * cfg.touch_px + 1)).astype(bool)
        # next to the hand, and next to the change or on the held part (a thin object that the hand
        # lifts towards the camera hardly changes)
        touch &= cv2.dilate(cand.astype(np.uint8), disk(7)).astype(bool) | held_obj
        keep = np.zeros((h, w), bool)
        for k in range(1, n_cc):
            comp = labels == k
            if stats[k, cv2.CC_STAT_AREA] >= cfg.min_held_area_frac * h * w and (comp & touch).any():
                keep |= comp
        if keep.any() and cfg.edge_erode_px > 0:
            # the rim pixels are blends of the object and the table (blur, anti-aliasing, shadow) and
            # pass the colour test; a box around them is too large by about a pixel each side
            keep = cv2.erode(keep.astype(np.uint8), disk(2 * cfg.edge_erode_px + 1)).astype(bool)
        if keep.any() and cfg.fill_holes:
            # holes (a mug's opening, a specular patch) are part of the object's box anyway
            inv = (~keep).astype(np.uint8)
            n_cc, labels = cv2.connectedComponents(inv, connectivity=4)
            outside = np.unique(np.concatenate([labels[0], labels[-1], labels[:, 0], labels[:, -1]]))
            keep |= ~np.isin(labels, outside) & (labels > 0)
        return keep if keep.any() else None
