"""The affordance query: where should a new object be held? Everything else calls this.

Robo-ABC at run time (Sec. 3.3 and the appendix, "Affordance Mapping"):

1. crop the object from the image (its box, or the box of its mask) and embed the
   crop with the store's encoder;
2. retrieve the top-k most similar memories (cosine), from the object's own
   category when that category is stored ("seen"), from all categories otherwise
   ("unseen");
3. map each memory's contact points (5 in crop pixels) to the target crop with
   the dense-correspondence backend and average the mapped points (a seen query
   with the weight-free backend's object vote, ``seen_vote``, not the paper's;
   a backend with ``map_many`` takes the k memories at once: DIFT computes the target's features
   once and reads the memories' from its source-feature cache; the default
   backend keeps each memory's descriptors in memory, ``source_cache_mb``);
4. answer with one memory's averaged mapped point, in pixels of the full image:
   the memory whose correspondence similarity is highest (the paper,
   ``selection="similarity"``), or the mapped point that the other memories'
   points, weighted by their similarity, support most (``"consensus"``, a
   switch not in the paper).

The answer names the encoder and backend that made it and times each stage.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field, replace
from typing import Any, ClassVar

import numpy as np

from abc_memory.errors import StoreError, UserError


@dataclass(frozen=True)
class QueryConfig:
    """Parameters of the query, the paper's values as defaults."""

    PAPER: ClassVar[dict[str, str]] = {
        "top_k": "k = 5 (Table 4)",
        "selection": "the memory with the highest correspondence similarity",
        "snap_to_mask": "false (the switch is not in the paper)",
    }
    DIFFERS: ClassVar[dict[str, str]] = {
        "in_box_margin": "none: the highest correspondence similarity among all k, wherever its point lands",
        "seen_vote": "none: the 5 contact points vote the variant and give the similarity for every query",
    }
    PAPER_VALUE: ClassVar[dict[str, object]] = {"in_box_margin": None, "seen_vote": None}

    top_k: int = 5  # memories retrieved (the paper's Table 4 picks k = 5)
    crop_margin: float = 0.1  # box grown by this fraction per side: the memory crops' margin (PostprocessConfig)
    min_box_px: float = 2.0  # a box narrower or lower than this is degenerate
    snap_to_mask: bool = False  # not in the paper: move a point that left the given mask onto its nearest pixel
    # How the answer is picked among the k mapped memories. "similarity" (the paper): the memory with the
    # highest correspondence similarity. "consensus" (not in the paper): the mapped point most supported by
    # the others, sum_j sim_j * exp(-d_ij^2 / (2 (sigma * crop diagonal)^2)). The paper's rule stays the
    # default: on benchmarks/affordance.py's tuning seeds (built-in memory, 6 clips per category) consensus
    # minus similarity in overall SR was +0.04 (seed 0), +0.13 (seed 3), -0.10 (seed 4): a mean of +0.02
    # with a standard error of 0.07, no evidence for a default that is not the paper's. The benchmark
    # reports consensus in the same run. consensus_sigma was not tuned.
    selection: str = "similarity"
    consensus_sigma: float = 0.1
    # Not the paper's: the rule above picks among the k memories whose mapped point lies inside the query's
    # box shrunk by this share of its width and height per side (among all k when none does); None: among
    # all k, the paper's. The query is given the object's box, so a point outside it, or on its rim, is off
    # the object. Chosen on benchmarks/selection.py's tuning seeds 0/3/4 (k = 5, built-in memory): 0.1 gave
    # SR +0.059 +- 0.027 seen, +0.076 +- 0.050 unseen over the paper's rule, below it on no seed; the
    # affordance benchmark reports the paper's rule beside it in the same run.
    in_box_margin: float | None = 0.1
    # Not the paper's: for a seen query (memories of the target's own category) a backend whose config has
    # ``variant_vote`` and ``similarity_of`` (the weight-free default's) maps with both set to this, for
    # every other query with its own config. "object": the rotation/flip variant and the similarity that
    # ranks the k memories come from the contact points plus a grid over the whole memory object, so the
    # variant that aligns the two objects wins. Within a category the objects correspond as wholes (a fork's
    # tine end and handle end both hold locally plausible matches for a handle point); across categories
    # they need not, so unseen queries keep the paper's points-only vote. Chosen on benchmarks/affordance.py's
    # tuning seeds (built-in memory, in-box default, 10 scenes per category): seen SR +0.033 (seed 0), +0.044
    # (seed 3), -0.011 (seed 4) over the paper's vote, a mean of +0.022 +- 0.017 (with 5 scenes, from the
    # object-vote rows of the earlier results: +0.067, 0, 0). The held-out seed's object-vote row was already
    # published when this was chosen, so its check there is not blind (README). The benchmark reports the
    # paper's vote in the same run. None: the backend's own config for every query (the paper's, for the
    # default backend).
    seen_vote: str | None = "object"
    workers: int = 2  # threads mapping the k memories (backends without map_many); the answer does not depend on it

    def __post_init__(self):
        if self.selection not in SELECTIONS:
            raise ValueError(f"QueryConfig.selection must be one of {SELECTIONS}, got {self.selection!r}")
        if self.top_k < 1 or self.workers < 1:
            raise ValueError("QueryConfig.top_k and workers must be >= 1")
        if self.in_box_margin is not None and not 0.0 <= self.in_box_margin < 0.5:
            raise ValueError(f"QueryConfig.in_box_margin must be None or in [0, 0.5), got {self.in_box_margin!r}")
        if self.seen_vote not in (None, "points", "object"):
            raise ValueError(f"QueryConfig.seen_vote must be None, 'points' or 'object', got {self.seen_vote!r}")


SELECTIONS = ("similarity", "consensus")


@dataclass
class RetrievedMemory:
    """One retrieved memory and what the correspondence made of it."""

    id: str
    category: str
    retrieval_similarity: float  # cosine similarity of the embeddings
    correspondence_similarity: float  # the backend's similarity for this memory's points
    mapped_point: tuple[float, float]  # mean of the mapped points, full-image pixels
    mapped_points: np.ndarray  # [N, 2] each mapped point, full-image pixels
    source_points: np.ndarray  # [N, 2] the memory's contact points, crop pixels
    variant: Any = None  # which rotation/flip of the source won, if the backend says
    source_uri: str = ""
    record: dict = field(default_factory=dict, repr=False)
    map: np.ndarray | None = field(default=None, repr=False)  # [Hc, Wc] mean similarity map over the target crop

    def to_json(self) -> dict:
        return {
            "id": self.id,
            "category": self.category,
            "retrieval_similarity": round(float(self.retrieval_similarity), 6),
            "correspondence_similarity": round(float(self.correspondence_similarity), 6),
            "mapped_point": [round(float(v), 3) for v in self.mapped_point],
            "mapped_points": np.round(self.mapped_points, 3).tolist(),
            "source_points": np.round(self.source_points, 3).tolist(),
            "variant": _jsonable(self.variant),
            "source_uri": self.source_uri,
        }


@dataclass
class AffordanceAnswer:
    """The contact point and how it was found."""

    point: tuple[float, float]  # (x, y) in full-image pixels
    chosen: int  # index into ``memories`` of the memory the point comes from
    memories: list[RetrievedMemory]  # in retrieval order (best retrieval similarity first)
    seen: bool  # True: retrieved within the object's stored category; False: across all categories
    category: str | None  # the label the query was given
    box: tuple[float, float, float, float]  # the object box used
    crop_box: tuple[int, int, int, int]  # the integer crop actually taken (box + margin, clipped)
    image_size: tuple[int, int]  # (width, height)
    encoder_id: str
    backend_id: str
    timings: dict[str, float]  # seconds: crop_embed, retrieval, correspondence, total
    k: int
    memory_version: int | None = None  # the memory table version the answer read (format 2.x stores)

    @property
    def best(self) -> RetrievedMemory:
        return self.memories[self.chosen]

    @property
    def similarity(self) -> float:
        return self.best.correspondence_similarity

    def similarity_map(self) -> np.ndarray | None:
        """The chosen memory's similarity map pasted into a full-image array (0 outside the crop)."""
        m = self.best.map
        if m is None:
            return None
        import cv2

        x1, y1, x2, y2 = self.crop_box
        full = np.zeros((self.image_size[1], self.image_size[0]), dtype=np.float32)
        if m.shape != (y2 - y1, x2 - x1):
            m = cv2.resize(m.astype(np.float32), (x2 - x1, y2 - y1), interpolation=cv2.INTER_LINEAR)
        full[y1:y2, x1:x2] = m
        return full

    def to_json(self) -> dict:
        return {
            "point": [round(float(v), 3) for v in self.point],
            "similarity": round(float(self.similarity), 6),
            "chosen": self.chosen,
            "chosen_id": self.best.id,
            "chosen_category": self.best.category,
            "seen": self.seen,
            "category": self.category,
            "k": self.k,
            "box": [round(float(v), 3) for v in self.box],
            "crop_box": list(self.crop_box),
            "image_size": list(self.image_size),
            "encoder_id": self.encoder_id,
            "backend_id": self.backend_id,
            "memory_version": self.memory_version,
            "timings_s": {k: round(float(v), 6) for k, v in self.timings.items()},
            "memories": [m.to_json() for m in self.memories],
        }


def _jsonable(v):
    if v is None or isinstance(v, (str, bool, int, float)):
        return v
    if isinstance(v, np.generic):
        return v.item()
    if isinstance(v, (list, tuple)):
        return [_jsonable(x) for x in v]
    if isinstance(v, dict):
        return {str(k): _jsonable(x) for k, x in v.items()}
    return str(v)


# ---------------------------------------------------------------- validation helpers
def as_rgb(rgb) -> np.ndarray:
    """An HxWx3 uint8 image from what a caller may hand in (gray, RGBA); UserError when it is not one."""
    if rgb is None:
        raise UserError("query image is missing")
    img = np.asarray(rgb)
    if img.size == 0:
        raise UserError(f"query image is empty (shape {img.shape})")
    if img.ndim == 2:
        img = np.repeat(img[..., None], 3, axis=2)
    if img.ndim != 3 or img.shape[2] not in (3, 4):
        raise UserError(f"query image must be HxWx3 RGB, got shape {img.shape}")
    img = img[..., :3]
    if img.dtype != np.uint8:
        if np.issubdtype(img.dtype, np.floating) and img.max() <= 1.0:
            img = img * 255.0
        img = np.clip(img, 0, 255).astype(np.uint8)
    return np.ascontiguousarray(img)


def box_from_mask(mask, shape: tuple[int, int]) -> tuple[float, float, float, float]:
    """Tight box [x1, y1, x2, y2) of a mask that must match the image's (H, W)."""
    m = np.asarray(mask)
    if m.ndim == 3 and m.shape[2] == 1:
        m = m[..., 0]
    if m.shape != tuple(shape):
        raise UserError(f"mask shape {m.shape} does not match the image (height, width) {tuple(shape)}")
    ys, xs = np.nonzero(m > 0)
    if len(xs) == 0:
        raise UserError("mask is empty: no object pixel is set")
    return (float(xs.min()), float(ys.min()), float(xs.max() + 1), float(ys.max() + 1))


def check_box(box, width: int, height: int, min_px: float = 2.0) -> tuple[float, float, float, float]:
    """The box clipped to the image; UserError when malformed, degenerate or outside the image."""
    try:
        x1, y1, x2, y2 = (float(v) for v in box)
    except (TypeError, ValueError) as exc:
        raise UserError(f"box must be 4 numbers x1,y1,x2,y2, got {box!r}") from exc
    if not all(math.isfinite(v) for v in (x1, y1, x2, y2)):
        raise UserError(f"box {box!r} has a non-finite coordinate")
    if x2 - x1 < min_px or y2 - y1 < min_px:
        raise UserError(f"box {[x1, y1, x2, y2]} is degenerate (needs x2 - x1 and y2 - y1 >= {min_px} px)")
    cx1, cy1, cx2, cy2 = max(0.0, x1), max(0.0, y1), min(float(width), x2), min(float(height), y2)
    if cx2 - cx1 < min_px or cy2 - cy1 < min_px:
        raise UserError(f"box {[x1, y1, x2, y2]} lies outside the {width}x{height} image")
    return (cx1, cy1, cx2, cy2)


def crop_region(box, width: int, height: int, margin: float) -> tuple[int, int, int, int]:
    """Integer crop of the box grown by ``margin`` of its size per side, clipped to the image."""
    x1, y1, x2, y2 = box
    dx, dy = (x2 - x1) * margin, (y2 - y1) * margin
    return (
        max(0, int(math.floor(x1 - dx))),
        max(0, int(math.floor(y1 - dy))),
        min(width, int(math.ceil(x2 + dx))),
        min(height, int(math.ceil(y2 + dy))),
    )


def default_encoder(encoder_id: str, encoder_path=None):
    """The encoder that made a store's embeddings (the weight-free default, or CLIP from a local folder)."""
    eid = (encoder_id or "").lower()
    if not eid.startswith(("default", "clip")):
        raise UserError(f"no known encoder makes {encoder_id!r} embeddings (expected a default... or clip... id)")
    if eid.startswith("clip") and not encoder_path:
        raise UserError(
            f"the store holds {encoder_id!r} embeddings: give the CLIP weights folder (--encoder-path DIR)"
        )
    from abc_memory.encoders import get_encoder

    enc = get_encoder("default") if eid.startswith("default") else get_encoder("clip", path=encoder_path)
    if enc.id != encoder_id:
        raise StoreError(
            f"the store holds {encoder_id!r} embeddings but the encoder available is {enc.id!r}; "
            "they cannot be compared (rebuild the store or give the matching weights)"
        )
    return enc


class AffordanceQuery:
    """Query a memory store for the contact point of a new object.

    ``encoder`` defaults to the one matching ``store.info.encoder_id``;
    ``backend`` to the weight-free default correspondence backend.
    ``feature_cache``: ``"auto"`` opens the source-feature cache the backend's
    config names (DIFT: ``dift.cache``, default ``<store>/cache/dift``; none for
    backends without one), None runs without, or a
    ``runtime.correspondence.dift_cache.SourceFeatureCache`` to share.
    """

    def __init__(self, store, encoder=None, backend=None, config: QueryConfig = QueryConfig(), encoder_path=None,
                 feature_cache="auto"):
        self.store = store
        self.config = config
        self.encoder = encoder if encoder is not None else default_encoder(store.info.encoder_id, encoder_path)
        if getattr(self.encoder, "id", None) != store.info.encoder_id:
            raise StoreError(
                f"encoder {getattr(self.encoder, 'id', None)!r} does not match the store's "
                f"{store.info.encoder_id!r} embeddings ({store.root})"
            )
        if backend is None:
            from runtime.correspondence import get_backend

            backend = get_backend("default")
        self.backend = backend
        if isinstance(feature_cache, str) and feature_cache == "auto":
            from runtime.correspondence.dift_cache import open_feature_cache

            feature_cache = open_feature_cache(backend, store.root)
        self.feature_cache = feature_cache
        self.seen_backend = seen_backend(backend, config.seen_vote)
        self._crops: dict[str, np.ndarray] = {}

    def _crop(self, hit) -> np.ndarray:
        if hit.id not in self._crops:
            if len(self._crops) > 256:
                self._crops.clear()
            self._crops[hit.id] = self.store.load_crop(hit)
        return self._crops[hit.id]

    def query(self, rgb, box=None, mask=None, category=None, k: int | None = None, return_maps=False,
              exclude_sources=()):
        """The contact point (full-image px) of the object in ``box`` (or ``mask``) of ``rgb``.

        ``exclude_sources`` leaves memories of those source URIs out (leave-one-out checks).
        """
        t0 = time.perf_counter()
        img = as_rgb(rgb)
        h, w = img.shape[:2]
        k = self.config.top_k if k is None else int(k)
        if k < 1:
            raise UserError(f"k must be >= 1, got {k}")
        mask_arr = None
        if mask is not None:
            mask_arr = np.asarray(mask)
            mbox = box_from_mask(mask_arr, (h, w))
            box = mbox if box is None else box
        if box is None:
            box = (0.0, 0.0, float(w), float(h))
        box = check_box(box, w, h, self.config.min_box_px)
        if self.store.count() == 0:
            raise StoreError(f"store {self.store.root} holds no memories; build one first (robo-abc build)")
        cx1, cy1, cx2, cy2 = crop_region(box, w, h, self.config.crop_margin)
        target = np.ascontiguousarray(img[cy1:cy2, cx1:cx2])
        vec = np.asarray(self.encoder.encode([target]), dtype=np.float32)
        t1 = time.perf_counter()

        label = category.strip().lower() if isinstance(category, str) and category.strip() else None
        seen = bool(label) and self.store.has_category(label)
        hits = self.store.retrieve(vec, k=k, category=label if seen else None, exclude_sources=tuple(exclude_sources),
                                   encoder_id=self.encoder.id)[0]
        if not hits:
            raise StoreError(
                f"store {self.store.root} has no memory to map from"
                + (f" once {len(exclude_sources)} source(s) are excluded" if exclude_sources else "")
            )
        t2 = time.perf_counter()

        backend = self.seen_backend if seen else self.backend
        offset = np.array([cx1, cy1], dtype=np.float32)
        sources = [(self._crop(hit), np.asarray(hit.record["contact_points"], np.float32).reshape(-1, 2))
                   for hit in hits]

        def map_one(item):
            return backend.map_points(item[0], item[1], target, category=label, return_maps=return_maps)

        if callable(getattr(backend, "map_many", None)):
            # One batch for the k memories (DIFT: the target's features once, the memories' source
            # features from the cache where it holds them); in retrieval order.
            results = backend.map_many([(hit.id, crop, pts) for hit, (crop, pts) in zip(hits, sources)],
                                            target, category=label, return_maps=return_maps, cache=self.feature_cache)
        elif self.config.workers > 1 and len(sources) > 1:
            from concurrent.futures import ThreadPoolExecutor

            with ThreadPoolExecutor(min(self.config.workers, len(sources))) as pool:
                results = list(pool.map(map_one, sources))  # in retrieval order, whatever finishes first
        else:
            results = [map_one(item) for item in sources]
        memories = []
        for hit, (_, src_pts), res in zip(hits, sources, results):
            tgt_pts, sim, maps = res[0], res[1], res[2]
            tgt_pts = np.asarray(tgt_pts, dtype=np.float32).reshape(-1, 2) + offset
            mean = tgt_pts.mean(axis=0)
            mean = np.array([np.clip(mean[0], 0, w - 1), np.clip(mean[1], 0, h - 1)], dtype=np.float32)
            smap = None
            if maps is not None:
                mm = np.asarray(maps, dtype=np.float32)
                smap = mm.mean(axis=0) if mm.ndim == 3 else mm
            memories.append(
                RetrievedMemory(
                    id=hit.id,
                    category=hit.category,
                    retrieval_similarity=float(hit.score),
                    correspondence_similarity=float(sim),
                    mapped_point=(float(mean[0]), float(mean[1])),
                    mapped_points=tgt_pts,
                    source_points=src_pts,
                    variant=getattr(res, "variant", None),
                    source_uri=str(hit.record.get("source_uri", "")),
                    record=hit.record,
                    map=smap,
                )
            )
        t3 = time.perf_counter()
        chosen = select(memories, self.config, math.hypot(cx2 - cx1, cy2 - cy1), box)
        point = memories[chosen].mapped_point
        if self.config.snap_to_mask and mask_arr is not None:
            point = snap_to_mask(point, mask_arr)
        return AffordanceAnswer(
            point=point,
            chosen=chosen,
            memories=memories,
            seen=seen,
            category=label,
            box=box,
            crop_box=(cx1, cy1, cx2, cy2),
            image_size=(w, h),
            encoder_id=self.encoder.id,
            backend_id=str(getattr(backend, "id", type(backend).__name__)),
            timings={"crop_embed": t1 - t0, "retrieval": t2 - t1, "correspondence": t3 - t2, "total": t3 - t0},
            k=k,
            memory_version=self.store.version,
        )


def seen_backend(backend, vote: str | None):
    """The backend a seen query maps with (``QueryConfig.seen_vote``): ``backend`` with its config's
    ``variant_vote`` and ``similarity_of`` set to ``vote``; ``backend`` itself when ``vote`` is None, when
    they already are, or when its config has no such fields (DIFT votes on the points only)."""
    import dataclasses

    cfg = getattr(backend, "config", None)
    if vote is None or not dataclasses.is_dataclass(cfg):
        return backend
    names = {f.name for f in dataclasses.fields(cfg)}
    if not {"variant_vote", "similarity_of"} <= names or (cfg.variant_vote, cfg.similarity_of) == (vote, vote):
        return backend
    cfg = replace(cfg, variant_vote=vote, similarity_of=vote)
    make = getattr(backend, "with_config", None)  # the default backend: one source-descriptor cache for both
    return make(cfg) if callable(make) else type(backend)(cfg)


def snap_to_mask(point, mask) -> tuple[float, float]:
    """The point itself when inside the mask, else the nearest mask pixel."""
    m = np.asarray(mask) > 0
    x, y = int(round(point[0])), int(round(point[1]))
    if m[min(max(y, 0), m.shape[0] - 1), min(max(x, 0), m.shape[1] - 1)]:
        return point
    ys, xs = np.nonzero(m)
    i = int(np.argmin((xs - point[0]) ** 2 + (ys - point[1]) ** 2))
    return (float(xs[i]), float(ys[i]))


def select(memories: list[RetrievedMemory], config: QueryConfig, crop_diagonal: float, box=None) -> int:
    """Index of the memory whose mapped point answers: ``config.selection`` among the memories whose point
    lies inside ``box`` shrunk by ``config.in_box_margin`` per side (all when none does, or no margin)."""
    pool = in_box(memories, box, config.in_box_margin)
    if len(pool) < len(memories):
        return pool[select([memories[i] for i in pool], replace(config, in_box_margin=None), crop_diagonal)]
    sims = np.array([m.correspondence_similarity for m in memories], dtype=np.float64)
    if config.selection == "similarity" or len(memories) == 1:
        return int(np.argmax(sims))
    pts = np.array([m.mapped_point for m in memories], dtype=np.float64)
    d2 = ((pts[:, None, :] - pts[None, :, :]) ** 2).sum(-1)
    sigma = max(1e-6, config.consensus_sigma * crop_diagonal)
    support = (np.exp(-d2 / (2 * sigma**2)) * np.clip(sims, 0, None)[None, :]).sum(axis=1)
    return int(np.argmax(support))


def in_box(memories: list[RetrievedMemory], box, margin: float | None) -> list[int]:
    """Indices of the memories whose mapped point lies inside ``box`` shrunk by ``margin`` of its width and
    height per side; every index when ``box`` or ``margin`` is None or no point lies inside."""
    every = list(range(len(memories)))
    if box is None or margin is None:
        return every
    x1, y1, x2, y2 = (float(v) for v in box)
    dx, dy = margin * (x2 - x1), margin * (y2 - y1)
    inside = [i for i, m in enumerate(memories)
              if x1 + dx <= m.mapped_point[0] <= x2 - dx and y1 + dy <= m.mapped_point[1] <= y2 - dy]
    return inside or every


def choose_among_first(answer: AffordanceAnswer, k: int, config: QueryConfig | None = None
                       ) -> tuple[int, tuple[float, float]]:
    """The answer a top-``k`` query would give, from an answer with at least ``k`` memories.

    Correspondence is computed per memory, independently of the others, and the
    memories are in retrieval order, so the top-k choice is the best correspondence
    among the first k (used by the Table 4 ablation to map each memory once).
    """
    sub = answer.memories[: max(1, k)]
    x1, y1, x2, y2 = answer.crop_box
    i = select(sub, config or QueryConfig(), math.hypot(x2 - x1, y2 - y1), answer.box)
    return i, sub[i].mapped_point
