"""Run the affordance query over an AGD20K-layout dataset and score it (the paper's Sec. 4.1).

For every image: query the store with the object box and the category label at
the largest k of the ablation, score the answer for every k of the ablation
(Table 4), and score two floors computed in the same run, the object-box centre
and a seeded uniform random point in the box. Seen / unseen follows the store:
an image is "seen" when its category is stored.

The top-k ablation maps every retrieved memory once: correspondence is computed
per memory, independently of the others, and memories come in retrieval order,
so a top-k query's answer is the best correspondence among the first k of the
top-max(k) answer (:func:`runtime.query.choose_among_first`). Each k's figures
are therefore exactly what separate queries would give, at a fraction of the cost.
"""

from __future__ import annotations

import zlib
from dataclasses import asdict, dataclass, field, replace
from typing import ClassVar

import numpy as np

from abc_memory.errors import StoreError, UserError
from runtime.eval import metrics as M
from runtime.eval.agd20k import Dataset, DatasetConfig

CENTRE = "box centre"
RANDOM = "random in box"


def method_name(k: int) -> str:
    return f"robo-abc k={k}"


@dataclass(frozen=True)
class EvalConfig:
    """What the evaluation measures; the paper's values as defaults."""

    PAPER: ClassVar[dict[str, str]] = {"top_k": "k = 1, 3, 5 (Table 4)", "main_k": "k = 5 (Table 4)"}

    top_k: tuple[int, ...] = (1, 3, 5)  # the ablation of the paper's Table 4
    main_k: int = 5  # the k of the headline table (the paper's choice)
    gt_threshold: float = M.GT_THRESHOLD  # heat > 122 is the ground-truth mask
    curve_thresholds: tuple[int, ...] = tuple(range(0, 256, 8))  # SR-versus-threshold curve
    seed: int = 0  # random-in-box floor: one generator per image, seeded by (seed, image key)
    dataset: DatasetConfig = field(default_factory=DatasetConfig)

    def ks(self) -> list[int]:
        return sorted({int(k) for k in self.top_k} | {int(self.main_k)})


@dataclass
class ImageResult:
    key: str
    category: str
    seen: bool
    box: list[float]
    box_source: str
    size: list[int]  # (width, height) of the image
    points: dict[str, list[float]]  # method -> (x, y) in heat-map pixels
    scores: dict[str, dict[str, float]]  # method -> {"sr", "nss", "dtm"}
    chosen_category: str
    chosen_id: str
    retrieval_similarity: float
    correspondence_similarity: float
    memory_sr: list[float]  # SR of every retrieved memory's mapped point (diagnostics)
    alt_selection: dict  # SR had the other selection rule picked among the same k memories
    memory_categories: list[str]
    timings: dict[str, float]

    def to_json(self) -> dict:
        return asdict(self)


def random_point_in_box(box, key: str, seed: int) -> tuple[float, float]:
    """Uniform in the box; the generator is seeded by the config seed and the image key (order-free)."""
    rng = np.random.default_rng([int(seed), zlib.crc32(key.encode())])
    x1, y1, x2, y2 = box
    return (float(rng.uniform(x1, x2)), float(rng.uniform(y1, y2)))


def _clip_point(p, w: int, h: int) -> tuple[float, float]:
    """Keep a floor point inside the image's pixel grid (a box edge at W rounds to pixel W otherwise)."""
    return (float(min(max(p[0], 0.0), w - 1)), float(min(max(p[1], 0.0), h - 1)))


def evaluate(dataset: Dataset, query, config: EvalConfig = EvalConfig(), progress: bool = True) -> dict:
    """Score ``query`` (an :class:`~runtime.query.AffordanceQuery`) on ``dataset``; returns the results dict."""
    from runtime.query import QueryConfig, choose_among_first

    ks = config.ks()
    kmax = max(ks)
    warnings = list(dataset.warnings)
    results: list[ImageResult] = []
    samples = dataset.samples

    def run_one(sample):
        from abc_memory.errors import InputError

        try:
            rgb, heat, box = sample.load(config.dataset)
        except InputError as exc:
            warnings.append(f"{sample.key}: skipped, {exc}")
            return
        h, w = rgb.shape[:2]
        hh, hw = heat.shape[:2]
        scale = np.array([hw / w, hh / h])
        if (hh, hw) != (h, w):
            warnings.append(f"{sample.key}: heat map is {hw}x{hh} but the image {w}x{h}; points are rescaled")
        try:
            ans = query.query(rgb, box=box, category=sample.category, k=kmax)
        except StoreError:
            raise
        except UserError as exc:  # e.g. a box from the box file outside this image
            warnings.append(f"{sample.key}: skipped, {exc}")
            return
        pts: dict[str, tuple[float, float]] = {}
        qcfg = getattr(query, "config", None)
        for k in ks:
            _, p = choose_among_first(ans, k, qcfg)
            pts[method_name(k)] = p
        # diagnostics: the other selection rule on the same mapped memories
        other = "consensus" if (qcfg is None or qcfg.selection == "similarity") else "similarity"
        alt_cfg = replace(qcfg, selection=other) if qcfg is not None else QueryConfig(selection=other)
        _, alt_point = choose_among_first(ans, config.main_k, alt_cfg)
        qb = ans.box  # the box clipped to the image
        pts[CENTRE] = _clip_point(((qb[0] + qb[2]) / 2, (qb[1] + qb[3]) / 2), w, h)
        pts[RANDOM] = _clip_point(random_point_in_box(qb, sample.key, config.seed), w, h)
        in_heat = {m: _clip_point(np.asarray(p) * scale, hw, hh) for m, p in pts.items()}
        scores = {m: M.score_point(p, heat, config.gt_threshold) for m, p in in_heat.items()}
        alt_sr = M.success(_clip_point(np.asarray(alt_point) * scale, hw, hh), heat, config.gt_threshold)
        mem_sr = [
            M.success(_clip_point(np.asarray(m.mapped_point) * scale, hw, hh), heat, config.gt_threshold)
            for m in ans.memories
        ]
        best = ans.best
        results.append(
            ImageResult(
                key=sample.key,
                category=sample.category,
                seen=bool(ans.seen),
                box=[round(float(v), 2) for v in qb],
                box_source=sample.box_source,
                size=[w, h],
                points={m: [round(float(v), 3) for v in p] for m, p in in_heat.items()},
                scores=scores,
                chosen_category=best.category,
                chosen_id=best.id,
                retrieval_similarity=float(best.retrieval_similarity),
                correspondence_similarity=float(best.correspondence_similarity),
                memory_sr=mem_sr,
                alt_selection={"rule": other, "sr": alt_sr},
                memory_categories=[m.category for m in ans.memories],
                timings={k: float(v) for k, v in ans.timings.items()},
            )
        )

    if progress:
        from rich.progress import Progress

        with Progress(transient=True) as bar:
            task = bar.add_task("evaluating", total=len(samples))
            for s in samples:
                run_one(s)
                bar.advance(task)
    else:
        for s in samples:
            run_one(s)
    if not results:
        raise UserError(f"{dataset.root}: no image could be evaluated ({len(warnings)} warnings: {warnings[:3]})")
    return summarise(results, config, warnings, query, dataset)


def _agg(rows: list[ImageResult], method: str) -> dict:
    if not rows:
        return {"n": 0, "sr": None, "nss": None, "dtm": None}
    s = [r.scores[method] for r in rows]
    return {
        "n": len(rows),
        "sr": float(np.mean([x["sr"] for x in s])),
        "nss": float(np.mean([x["nss"] for x in s])),
        "dtm": float(np.mean([x["dtm"] for x in s])),
    }


def _pct(values, q) -> float | None:
    return float(np.percentile(values, q)) if len(values) else None


def summarise(results: list[ImageResult], config: EvalConfig, warnings, query, dataset) -> dict:
    """Per-method metrics overall, seen, unseen and per category; curves, latency, diagnostics."""
    methods = [method_name(k) for k in config.ks()] + [CENTRE, RANDOM]
    groups = {
        "overall": results,
        "seen": [r for r in results if r.seen],
        "unseen": [r for r in results if not r.seen],
    }
    summary = {g: {m: _agg(rows, m) for m in methods} for g, rows in groups.items()}
    cats = sorted({r.category for r in results})
    per_category = {}
    for c in cats:
        rows = [r for r in results if r.category == c]
        per_category[c] = {"seen": rows[0].seen, **{m: _agg(rows, m) for m in methods}}
    # SR as a function of the ground-truth threshold
    curves = {}
    thr = list(config.curve_thresholds)
    heat_cache = {}
    samples = {s.key: s for s in dataset.samples}
    for r in results:
        from runtime.eval.agd20k import read_heat

        heat_cache[r.key] = read_heat(samples[r.key].gt_path)
    for g, rows in groups.items():
        if not rows:
            continue
        curves[g] = {
            m: M.sr_curve([r.points[m] for r in rows], [heat_cache[r.key] for r in rows], thr).tolist()
            for m in methods
        }
    main = method_name(config.main_k)
    # where does it lose? retrieval (right category?) versus correspondence (mapped points inside?)
    diag = {}
    for g, rows in groups.items():
        if not rows:
            continue
        diag[g] = {
            "sr_chosen": float(np.mean([r.scores[main]["sr"] for r in rows])),
            "sr_any_retrieved": float(np.mean([max(r.memory_sr) for r in rows])),
            "sr_mean_retrieved": float(np.mean([np.mean(r.memory_sr) for r in rows])),
            "sr_first_retrieved": float(np.mean([r.memory_sr[0] for r in rows])),
            "chosen_same_category": float(np.mean([r.chosen_category == r.category for r in rows])),
            "sr_other_selection": float(np.mean([r.alt_selection["sr"] for r in rows])),
            "other_selection": rows[0].alt_selection["rule"],
        }
    unseen_choice: dict[str, dict[str, int]] = {}
    for r in groups["unseen"]:
        unseen_choice.setdefault(r.category, {})
        unseen_choice[r.category][r.chosen_category] = unseen_choice[r.category].get(r.chosen_category, 0) + 1
    lat = {}
    for stage in ("crop_embed", "retrieval", "correspondence", "total"):
        v = [r.timings[stage] for r in results]
        lat[stage] = {"p50_s": _pct(v, 50), "p95_s": _pct(v, 95), "mean_s": float(np.mean(v))}
    return {
        "config": {
            "top_k": config.ks(),
            "main_k": config.main_k,
            "gt_threshold": config.gt_threshold,
            "seed": config.seed,
            "box_dilation": config.dataset.box_dilation,
            "query": asdict(query.config) if hasattr(query, "config") else {},
        },
        "data": str(dataset.root),
        "boxes_file": str(dataset.boxes_path) if dataset.boxes_path else None,
        "store": str(getattr(query.store, "root", "")),
        "memory_version": getattr(query.store, "version", None),
        "encoder_id": getattr(query.encoder, "id", ""),
        "backend_id": str(getattr(query.backend, "id", "")),
        # the backend seen queries map with (QueryConfig.seen_vote), when it is another
        "seen_backend_id": str(getattr(getattr(query, "seen_backend", query.backend), "id", "")),
        "n_images": len(results),
        "n_skipped": len(warnings),
        "methods": methods,
        "main_method": main,
        "summary": summary,
        "per_category": per_category,
        "curves": {"thresholds": thr, **curves},
        "diagnostics": diag,
        "unseen_chosen_categories": unseen_choice,
        "latency": lat,
        "warnings": warnings,
        "images": [r.to_json() for r in results],
    }
