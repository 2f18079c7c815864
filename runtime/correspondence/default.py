"""The weight-free default correspondence backend: dense DAISY on the crop and on
its silhouette, plus colour, foreground and position-in-object priors.

Why these descriptors. Memory crops and targets are tight object boxes of
*different* instances, often of different categories, so a local appearance
descriptor alone (SIFT, DAISY, ...) finds texture matches that mean nothing
semantically. What does carry over between a mug's handle and a cup's handle is
*shape*: where the point sits on the silhouette, how thin the part is there, and
where it lies relative to the object's extent. So each pixel gets a descriptor
made of unit-normalised blocks, weighted, whose cosine is the weighted mean of the
blocks' cosines:

- ``appearance``: DAISY (Tola et al., PAMI 2010) on the grey image. DAISY is
  SIFT's histogram-of-oriented-gradients idea laid out for *dense* matching:
  orientation maps are Gaussian-blurred once per ring, so a descriptor at every
  pixel costs a few filters and shifts, and points of both images are described
  by the same code (a self-match is exact).
- ``shape``: the same DAISY, at a larger radius, on the soft foreground mask:
  a shape-context-like histogram of silhouette edge directions around the point
  ("the end of the long thin part" looks the same on a mug and a saucepan).
- ``thinness``: the mask's distance transform over its maximum (thin handle vs.
  thick body), as a radial-basis embedding.
- ``position``: the point's place relative to the mask's centroid, in units of
  the mask's spread along x and y, as a radial-basis embedding -- a soft prior
  that the 8 rotation/flip variants make orientation-free.
- ``foreground``: ``[m, 1 - m]`` so an object point does not land on the table.
- ``colour``: Lab standardised over the object's own pixels (lighter/darker or
  more saturated than the rest of the object), small weight: colour rarely
  transfers between instances.

The foreground is estimated from the crop border: object boxes are tight, so
the border is mostly background. Its colours are clustered (k-means, k=3,
deterministic) and a pixel is foreground when its Lab distance to every major
border colour exceeds an Otsu threshold; the largest component, holes filled, is
kept; a centred ellipse stands in when that fails.

Each crop is resized so its long side fills a ``work_size`` square (edge
replicated around it). Optionally (``canonical_orientation``) it is first turned
so the object's major axis is horizontal, after which two objects in any poses
differ by one of the square's 8 symmetries plus shape. The 8 variants'
descriptors are read off the source's filtered maps (the filters commute with
the square's symmetries), so a map costs one filter pass per image; the last
target's dense descriptors are kept, since a query maps k memories onto one
target. A source's descriptors do not depend on the target either, and a query
maps the same few memories again and again, so they are kept too (least recently
used first out, ``source_cache_mb``; a backend and its siblings made by
``with_config`` share one such cache). The variant vote and the reported similarity use the source points (the
paper's rule, the default) or, with ``variant_vote`` / ``similarity_of`` =
"object", also a grid of points over the whole source object: then the variant
that aligns the objects wins, and the similarity that ranks a query's memories
says how well the whole memory object matches the target, not only its contact
region. The target is searched coarse to fine: descriptors every
``target_stride`` px, then full resolution around each peak. The reported
similarity and the variant vote use the coarse grid (the same for every
variant); ``maps`` are the coarse maps interpolated to target pixels.
"""

from __future__ import annotations

import threading
from collections import OrderedDict

import numpy as np

from .base import CorrespondenceResult, check_image, check_points, pick_variant
from .daisy import bilinear, daisy_dense, daisy_layers, daisy_sparse, direction, unit, variant_layers  # noqa: F401
from .default_config import BACKEND_VERSION, DaisyConfig, DefaultConfig  # noqa: F401  (re-exported)
from .foreground import estimate_foreground, prepare  # noqa: F401  (estimate_foreground: re-exported)
from .variants import VARIANT_NAMES, transform_points


class _ObjectFrame:
    """Per-image scalar fields -- position in the object (u, v), thinness,
    foreground and standardised Lab -- and their embeddings as descriptor blocks,
    either at every pixel (target) or at a few points (source)."""

    def __init__(self, prep_rgb: np.ndarray, mask: np.ndarray, cfg: DefaultConfig):
        import cv2

        self.cfg = cfg
        s = mask.shape[0]
        m = mask
        wsum = float(m.sum()) + 1e-6
        yy, xx = np.mgrid[0:s, 0:s].astype(np.float32)
        cx, cy = float((m * xx).sum() / wsum), float((m * yy).sum() / wsum)
        # sqrt(3) * std is the half-width of a uniform extent: u, v in ~[-1, 1] over the object.
        sx = float(np.sqrt((m * (xx - cx) ** 2).sum() / wsum)) * np.sqrt(3.0) + 1e-3
        sy = float(np.sqrt((m * (yy - cy) ** 2).sum() / wsum)) * np.sqrt(3.0) + 1e-3
        hard = (m > 0.5).astype(np.uint8)
        dt = cv2.distanceTransform(hard, cv2.DIST_L2, 5) if hard.any() else np.zeros((s, s), np.float32)
        t = dt / (float(dt.max()) + 1e-6)
        lab = cv2.cvtColor(prep_rgb, cv2.COLOR_RGB2LAB).astype(np.float32)
        lab = cv2.GaussianBlur(lab, (0, 0), cfg.colour_sigma)
        mean = (lab * m[..., None]).sum((0, 1)) / wsum
        std = np.sqrt(((lab - mean) ** 2 * m[..., None]).sum((0, 1)) / wsum) + 4.0
        col = (lab - mean) / std
        # Fields: u, v, thinness, mask, L, a, b.
        self.fields = np.concatenate(
            [((xx - cx) / sx)[..., None], ((yy - cy) / sy)[..., None], t[..., None], m[..., None], col], axis=-1
        ).astype(np.float32)

    def _embed(self, f: np.ndarray) -> list[np.ndarray]:
        cfg = self.cfg
        u, v, t, m = f[..., 0], f[..., 1], f[..., 2], f[..., 3]
        g = np.linspace(-cfg.position_extent, cfg.position_extent, cfg.position_grid, dtype=np.float32)
        k = np.float32(1.0 / (2 * cfg.position_sigma ** 2))
        eu = np.exp(-((u[..., None] - g) ** 2) * k)
        ev = np.exp(-((v[..., None] - g) ** 2) * k)
        position = (eu[..., :, None] * ev[..., None, :]).reshape(*u.shape, -1)
        c = np.linspace(0.0, 1.0, cfg.thinness_centres, dtype=np.float32)
        thin = np.exp(-((t[..., None] - c) ** 2) * np.float32(1.0 / (2 * cfg.thinness_sigma ** 2)))
        fg = np.stack([m, 1.0 - m], axis=-1)
        return [thin, position, fg, f[..., 4:7]]

    def dense(self, stride: int = 1) -> list[np.ndarray]:
        return self._embed(self.fields[::stride, ::stride])

    def at(self, xy: np.ndarray, variant: str = "rot0") -> list[np.ndarray]:
        """Blocks at points ``xy`` of variant ``variant`` (points in the variant's
        frame). Thinness, mask and colour are invariant; the object-normalised
        position (u, v) turns like a direction, because the variant's mask
        moments are the rotated/flipped moments of the original's."""
        from .variants import inverse_points

        s = self.fields.shape[0]
        po = inverse_points(xy, (s, s), variant) if variant != "rot0" else xy
        f = bilinear(self.fields, po[:, 0], po[:, 1])
        f[:, :2] = direction(f[:, :2], variant)
        return self._embed(f)


class DefaultBackend:
    """Weight-free dense correspondence on CPU (see the module docstring)."""

    name = "default"

    def __init__(self, config: DefaultConfig | None = None, source_cache: SourceDescriptorCache | None = None):
        self.config = config or DefaultConfig()
        self.id = self.config.tag
        self._target_cache: tuple[bytes, tuple] | None = None
        self.source_cache = source_cache if source_cache is not None else SourceDescriptorCache(
            int(self.config.source_cache_mb * 2**20))

    def with_config(self, config: DefaultConfig) -> DefaultBackend:
        """A backend with another config that shares this one's source-descriptor cache (its keys name
        the config that made each entry)."""
        return DefaultBackend(config, source_cache=self.source_cache)

    def _target(self, tgt: np.ndarray):
        """The target's working frame and dense descriptors ``[S*S, D]``. The last
        target is kept: a query maps the points of k memories onto one target."""
        import hashlib

        import cv2

        key = hashlib.blake2b(tgt.tobytes(), digest_size=16).digest() + repr(tgt.shape).encode()
        cached = self._target_cache  # one read: another thread may replace it meanwhile
        if cached is not None and cached[0] == key:
            return cached[1]
        cfg = self.config
        tp = prepare(tgt, cfg)
        grey = cv2.cvtColor(tp.rgb, cv2.COLOR_RGB2GRAY)[None].astype(np.float32) / 255.0
        app = daisy_layers(grey, cfg.appearance, cfg.pre_blur_sigma)
        shp = daisy_layers(tp.mask[None].astype(np.float32), cfg.shape, 0.0)
        st = cfg.target_stride
        blocks = [daisy_dense(app, 0, cfg.appearance, st), daisy_dense(shp, 0, cfg.shape, st)]
        frame = _ObjectFrame(tp.rgb, tp.mask, cfg)
        tdesc = self._assemble(blocks + frame.dense(st))  # [G, G, D]
        out = (tp, tdesc.reshape(-1, tdesc.shape[-1]), (app, shp, frame))
        self._target_cache = (key, out)
        return out

    # Block order: appearance DAISY, shape DAISY, then the _ObjectFrame blocks.
    def _weights(self) -> np.ndarray:
        c = self.config
        w = np.array([c.w_appearance, c.w_shape, c.w_thinness, c.w_position, c.w_foreground, c.w_colour], np.float64)
        if w.sum() <= 0:
            raise ValueError("DefaultConfig: at least one descriptor weight must be positive")
        return np.sqrt(w / w.sum()).astype(np.float32)

    def _assemble(self, blocks: list[np.ndarray]) -> np.ndarray:
        w = self._weights()
        return np.concatenate([unit(b) * wi for b, wi in zip(blocks, w)], axis=-1)

    def _source_descriptors(self, src: np.ndarray, pts: np.ndarray) -> np.ndarray:
        """``[V, N, D]``: the descriptors of the source points (then of the object grid, when it votes) in
        each variant's frame. The source is filtered once; the 8 variants are read off its maps exactly
        (see daisy_sparse and _ObjectFrame.at)."""
        import cv2

        cfg = self.config
        names = tuple(cfg.variants)
        sp = prepare(src, cfg, keep_points=pts)
        s = cfg.work_size
        wpts = sp.to_work(pts)
        if cfg.variant_vote == "object" or cfg.similarity_of == "object":
            wpts = np.concatenate([wpts, _object_samples(sp.mask, cfg.vote_samples)])
        v_pts = [transform_points(wpts, (s, s), n) for n in names]
        grey = cv2.cvtColor(sp.rgb, cv2.COLOR_RGB2GRAY)[None].astype(np.float32) / 255.0
        app_layers = daisy_layers(grey, cfg.appearance, cfg.pre_blur_sigma)
        shp_layers = daisy_layers(sp.mask[None].astype(np.float32), cfg.shape, 0.0)
        sframe = _ObjectFrame(sp.rgb, sp.mask, cfg)
        sdesc = []
        for n, xy in zip(names, v_pts):
            blocks = [
                daisy_sparse(app_layers, 0, cfg.appearance, xy, n),
                daisy_sparse(shp_layers, 0, cfg.shape, xy, n),
            ] + sframe.at(xy, n)
            sdesc.append(self._assemble(blocks))
        return np.stack(sdesc)  # [V, N, D]

    def map_points(self, source_rgb, source_points, target_rgb, category=None, return_maps=False):
        """Map ``source_points`` of ``source_rgb`` onto ``target_rgb``; ``category``
        is not used by this backend (it has no text conditioning)."""
        import cv2

        cfg = self.config
        src = check_image(source_rgb, "source image")
        tgt = check_image(target_rgb, "target image")
        pts = check_points(source_points, src, "source points")

        names = tuple(cfg.variants)
        if not names or any(n not in VARIANT_NAMES for n in names):
            raise ValueError(f"DefaultConfig.variants must be a non-empty subset of {VARIANT_NAMES}")
        tp, tflat, (t_app, t_shp, t_frame) = self._target(tgt)
        s = cfg.work_size
        n_pts = len(pts)
        key = self.source_cache.key(src, pts, cfg)
        sdesc = self.source_cache.get(key)
        if sdesc is None:
            sdesc = self._source_descriptors(src, pts)
            self.source_cache.put(key, sdesc)
        st = cfg.target_stride
        g = len(range(0, s, st))  # target descriptors sit on a g x g grid of working px 0, st, 2 st, ...
        sims = (sdesc.reshape(-1, sdesc.shape[-1]) @ tflat.T).reshape(len(names), sdesc.shape[1], g, g)

        # Only working pixels that come from inside the target are valid answers.
        valid = tp.valid[::st, ::st]
        flat = np.where(valid[None, None], sims, -np.inf).reshape(len(names), sims.shape[1], -1)
        best_all = flat.max(axis=-1)  # [V, N (+ samples)]
        best = best_all[:, :n_pts]
        vote = best_all if cfg.variant_vote == "object" else best
        scores = {n: float(vote[i].mean()) for i, n in enumerate(names)}
        win = pick_variant(scores)
        vi = names.index(win)
        report = best_all if cfg.similarity_of == "object" else best
        similarity = float(report[vi].mean())
        sims, flat = sims[:, :n_pts], flat[:, :n_pts]
        sdesc = sdesc[:, :n_pts]

        wout = np.empty((n_pts, 2), np.float64)
        r = st if cfg.refine and st > 1 else 0
        window = np.stack(np.meshgrid(np.arange(-r, r + 1), np.arange(-r, r + 1)), axis=-1).reshape(-1, 2)
        peaks = [divmod(int(np.argmax(flat[vi, j])), g) for j in range(n_pts)]  # (yy, xx) on the coarse grid
        if r:
            # Full-resolution search in the (2 st + 1)^2 working px around each coarse peak; the windows of
            # all the points described at once (the descriptors are per point, so this changes no value).
            cands = [(np.array([xx * st, yy * st]) + window).astype(np.float32) for yy, xx in peaks]
            allc = np.concatenate(cands)
            dall = self._assemble([daisy_sparse(t_app, 0, cfg.appearance, allc),
                                   daisy_sparse(t_shp, 0, cfg.shape, allc)] + t_frame.at(allc))
        for j in range(n_pts):
            yy, xx = peaks[j]
            if r:
                cand = cands[j]
                inside = np.all((cand >= 0) & (cand <= s - 1), axis=1)
                inside &= tp.valid[cand[:, 1].astype(int).clip(0, s - 1), cand[:, 0].astype(int).clip(0, s - 1)]
                d = dall[j * len(window):(j + 1) * len(window)]
                m = np.where(inside, d @ sdesc[vi, j], -np.inf).reshape(2 * r + 1, 2 * r + 1)
                base = (xx * st - r, yy * st - r)
            else:
                m, base = sims[vi, j], (0, 0)
            ly, lx = divmod(int(np.argmax(m)), m.shape[1])
            dx = dy = 0.0
            if cfg.subpixel:
                def at(y, x, _m=m):
                    ok = 0 <= y < _m.shape[0] and 0 <= x < _m.shape[1] and np.isfinite(_m[y, x])
                    return _m[y, x] if ok else None
                dx = _parabola(at(ly, lx - 1), m[ly, lx], at(ly, lx + 1))
                dy = _parabola(at(ly - 1, lx), m[ly, lx], at(ly + 1, lx))
            step = 1 if r or st == 1 else st
            wout[j] = (base[0] + (lx + dx) * step, base[1] + (ly + dy) * step)
        out = tp.to_orig(wout)
        out[:, 0] = np.clip(out[:, 0], 0, tp.orig_size[0] - 1)
        out[:, 1] = np.clip(out[:, 1], 0, tp.orig_size[1] - 1)

        maps = None
        if return_maps:
            w0, h0 = tp.orig_size
            maps = np.stack(
                [cv2.warpAffine(np.ascontiguousarray(sims[vi, j]), tp.affine / st, (w0, h0),
                                flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP, borderMode=cv2.BORDER_REPLICATE)
                 for j in range(n_pts)]
            ).astype(np.float32)
        return CorrespondenceResult(
            target_points=out,
            similarity=similarity,
            maps=maps,
            variant=win,
            variant_scores=scores,
            point_similarities=best[vi].astype(np.float32),
            backend_id=self.id,
        )


class SourceDescriptorCache:
    """Source descriptors by (source crop, points, config), least recently used first out once their
    bytes pass ``max_bytes`` (0: keep nothing). Thread-safe: a query maps its k memories in threads.
    Entries are read-only arrays, handed out as they are."""

    def __init__(self, max_bytes: int):
        self.max_bytes = max(0, int(max_bytes))
        self._entries: OrderedDict[bytes, np.ndarray] = OrderedDict()
        self._bytes = 0
        self._lock = threading.Lock()
        self.hits = self.misses = 0

    @staticmethod
    def key(src: np.ndarray, pts: np.ndarray, cfg: DefaultConfig) -> bytes:
        import hashlib

        h = hashlib.blake2b(digest_size=20)
        for part in (repr(src.shape), str(src.dtype), repr(cfg)):
            h.update(part.encode())
        h.update(np.ascontiguousarray(src).tobytes())
        h.update(np.ascontiguousarray(pts, np.float32).tobytes())
        return h.digest()

    def get(self, key: bytes) -> np.ndarray | None:
        with self._lock:
            value = self._entries.get(key)
            if value is None:
                self.misses += 1
                return None
            self._entries.move_to_end(key)
            self.hits += 1
            return value

    def put(self, key: bytes, value: np.ndarray) -> None:
        if value.nbytes > self.max_bytes:
            return
        value.setflags(write=False)
        with self._lock:
            old = self._entries.pop(key, None)
            if old is not None:
                self._bytes -= old.nbytes
            self._entries[key] = value
            self._bytes += value.nbytes
            while self._bytes > self.max_bytes:
                _, dropped = self._entries.popitem(last=False)
                self._bytes -= dropped.nbytes

    def __len__(self) -> int:
        return len(self._entries)

    @property
    def nbytes(self) -> int:
        return self._bytes


def _object_samples(mask: np.ndarray, n: int) -> np.ndarray:
    """About ``n`` working-frame points on a regular grid over the object (mask > 0.5)."""
    ys, xs = np.nonzero(mask > 0.5)
    if len(xs) == 0 or n <= 0:
        return np.zeros((0, 2), np.float32)
    step = max(1, int(np.sqrt(len(xs) / n)))
    keep = (ys % step == 0) & (xs % step == 0)
    xy = np.stack([xs[keep], ys[keep]], axis=1).astype(np.float32)
    if len(xy) > n:
        xy = xy[np.linspace(0, len(xy) - 1, n).astype(int)]
    return xy


def _parabola(left, centre, right) -> float:
    """Offset in [-0.5, 0.5] of the vertex of the parabola through three samples."""
    if left is None or right is None:
        return 0.0
    den = float(left) - 2.0 * float(centre) + float(right)
    if den >= -1e-12:
        return 0.0
    return float(np.clip(0.5 * (float(left) - float(right)) / den, -0.5, 0.5))
