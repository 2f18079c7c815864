"""Write an evaluation's results: ``report.md``, ``metrics.json`` and its figures.

Tables are laid out like the paper's: Table 1 (methods x SR / NSS / DTM, seen and
unseen) and Table 4 (the top-k ablation). Every figure sits beside two floors from
the same run (object-box centre, random point in the box), and the report names
the encoder and correspondence backend that made it.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

FIGURES = {
    "per_category": "per_category.png",
    "sr_threshold": "sr_threshold.png",
    "predictions": "predictions.png",
}


def _f(v, digits=3) -> str:
    return "–" if v is None else f"{v:.{digits}f}"


def table1(res: dict) -> list[str]:
    """Methods by rows; seen, unseen and all by column groups of SR / NSS / DTM (the paper's Table 1)."""
    groups = [g for g in ("seen", "unseen", "overall") if res["summary"][g][res["main_method"]]["n"]]
    head = "| Method | " + " | ".join(f"{g} SR ↑ | {g} NSS ↑ | {g} DTM ↓" for g in groups) + " |"
    sep = "|---|" + "---:|" * (3 * len(groups))
    rows = [head, sep]
    for m in [res["main_method"], "box centre", "random in box"]:
        cells = []
        for g in groups:
            a = res["summary"][g][m]
            cells += [_f(a["sr"]), _f(a["nss"]), _f(a["dtm"])]
        label = f"**{m}**" if m == res["main_method"] else m
        rows.append(f"| {label} | " + " | ".join(cells) + " |")
    counts = ", ".join(f"{g}: {res['summary'][g][res['main_method']]['n']} images" for g in groups)
    rows.append("")
    rows.append(f"({counts})")
    return rows


def table4(res: dict) -> list[str]:
    """The top-k ablation (the paper's Table 4), overall, with seen / unseen SR beside."""
    rows = ["| top-k | SR ↑ | NSS ↑ | DTM ↓ | seen SR | unseen SR |", "|---:|---:|---:|---:|---:|---:|"]
    for k in res["config"]["top_k"]:
        m = f"robo-abc k={k}"
        a = res["summary"]["overall"][m]
        rows.append(
            f"| {k} | {_f(a['sr'])} | {_f(a['nss'])} | {_f(a['dtm'])} | "
            f"{_f(res['summary']['seen'][m]['sr'])} | {_f(res['summary']['unseen'][m]['sr'])} |"
        )
    return rows


def category_table(res: dict) -> list[str]:
    main = res["main_method"]
    rows = [
        "| category | seen | n | SR ↑ | NSS ↑ | DTM ↓ | centre SR | random SR |",
        "|---|:---:|---:|---:|---:|---:|---:|---:|",
    ]
    for c, d in res["per_category"].items():
        a = d[main]
        rows.append(
            f"| {c} | {'yes' if d['seen'] else 'no'} | {a['n']} | {_f(a['sr'])} | {_f(a['nss'])} | "
            f"{_f(a['dtm'])} | {_f(d['box centre']['sr'])} | {_f(d['random in box']['sr'])} |"
        )
    return rows


def markdown(res: dict, title: str = "Affordance evaluation") -> str:
    lat = res["latency"]
    from_gt = sum(1 for r in res.get("images", []) if r.get("box_source") == "heatmap")
    if from_gt:  # an oracle input: said first, where nobody can miss it
        title = (f"{title} (ORACLE boxes: {from_gt} of {len(res.get('images', []))} query boxes from the "
                 "ground-truth heat maps)")
    lines = [
        f"# {title}",
        "",
        f"- data: `{res['data']}` ({res['n_images']} images evaluated, {res['n_skipped']} skipped)",
        f"- boxes: {'`' + res['boxes_file'] + '`' if res['boxes_file'] else 'from the ground-truth heat maps (dilated)'}",
        f"- store: `{res['store']}`, memory version {res.get('memory_version')}",
        f"- encoder: `{res['encoder_id']}`; correspondence backend: `{res['backend_id']}`"
        + (f" (seen queries: `{res['seen_backend_id']}`)" if res.get("seen_backend_id", res["backend_id"])
           != res["backend_id"] else ""),
        f"- metrics (Robo-ABC Sec. 4.1.2): SR = share of points inside heat > {res['config']['gt_threshold']:g}; "
        "NSS = heat at the point / heat max; DTM = distance to the mask contour / image diagonal (0 inside; "
        "1.0 when the mask is empty)",
        "- seen = the category is stored in memory (retrieval within it); unseen = retrieval over all categories",
        "",
        f"## Results (top-k = {res['config']['main_k']}), laid out like the paper's Table 1",
        "",
        *table1(res),
        "",
        "## Top-k ablation (the paper's Table 4)",
        "",
        *table4(res),
        "",
        "## Per category",
        "",
        *category_table(res),
        "",
        f"![per-category SR]({FIGURES['per_category']})",
        "",
        "## SR versus the ground-truth threshold",
        "",
        f"![SR versus threshold]({FIGURES['sr_threshold']})",
        "",
        "## Where it loses",
        "",
        "SR of the chosen memory's point against the SR had the best of the retrieved memories been chosen "
        "(retrieval and mapping good, choice wrong), the mean over retrieved memories (how well "
        "correspondence maps a typical retrieved memory) and the share of answers from the object's own category.",
        "",
        "| group | SR chosen | SR best retrieved | SR mean retrieved | SR first retrieved | same category "
        "| SR other selection rule |",
        "|---|---:|---:|---:|---:|---:|---:|",
    ]
    for g, d in res["diagnostics"].items():
        lines.append(
            f"| {g} | {_f(d['sr_chosen'])} | {_f(d['sr_any_retrieved'])} | {_f(d['sr_mean_retrieved'])} | "
            f"{_f(d['sr_first_retrieved'])} | {_f(d['chosen_same_category'])} | "
            f"{_f(d['sr_other_selection'])} ({d['other_selection']}) |"
        )
    if res["unseen_chosen_categories"]:
        lines += ["", "Unseen categories answered from (memory category: count):", ""]
        for c, d in res["unseen_chosen_categories"].items():
            lines.append(f"- {c}: " + ", ".join(f"{k} {v}" for k, v in sorted(d.items(), key=lambda x: -x[1])))
    lines += [
        "",
        "## Query latency (seconds per image)",
        "",
        "| stage | p50 | p95 | mean |",
        "|---|---:|---:|---:|",
    ]
    for stage, d in lat.items():
        lines.append(f"| {stage} | {_f(d['p50_s'])} | {_f(d['p95_s'])} | {_f(d['mean_s'])} |")
    lines += ["", "## Predictions over the ground truth", "", f"![predictions]({FIGURES['predictions']})", ""]
    if res["warnings"]:
        lines += ["## Warnings", ""] + [f"- {w}" for w in res["warnings"]] + [""]
    return "\n".join(lines)


# ---------------------------------------------------------------- figures
def plot_per_category(res: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    cats = list(res["per_category"])
    methods = [res["main_method"], "box centre", "random in box"]
    colours = ["tab:green", "tab:gray", "lightgray"]
    x = np.arange(len(cats))
    fig, ax = plt.subplots(figsize=(max(6, 0.7 * len(cats) + 2), 4))
    width = 0.27
    for i, (m, c) in enumerate(zip(methods, colours)):
        vals = [res["per_category"][cat][m]["sr"] or 0.0 for cat in cats]
        ax.bar(x + (i - 1) * width, vals, width, label=m, color=c)
    ax.set_xticks(x)
    ax.set_xticklabels([f"{c}{'' if res['per_category'][c]['seen'] else '*'}" for c in cats], rotation=45, ha="right")
    ax.set_ylabel("SR")
    ax.set_ylim(0, 1.05)
    ax.set_title("SR per category (* = unseen)")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_sr_threshold(res: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    curves = res["curves"]
    thr = curves["thresholds"]
    fig, ax = plt.subplots(figsize=(6, 4))
    styles = {"seen": "-", "unseen": "--", "overall": ":"}
    colours = {res["main_method"]: "tab:green", "box centre": "tab:gray", "random in box": "silver"}
    for g in ("seen", "unseen"):
        if g not in curves:
            continue
        for m, col in colours.items():
            ax.plot(thr, curves[g][m], styles[g], color=col, label=f"{m} ({g})")
    ax.axvline(res["config"]["gt_threshold"], color="k", lw=0.6)
    ax.set_xlabel("ground-truth threshold (heat > t)")
    ax.set_ylabel("SR")
    ax.set_ylim(0, 1.02)
    ax.legend(fontsize=7)
    ax.set_title("SR versus threshold")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_predictions(res: dict, dataset, path: Path, max_images: int = 24) -> None:
    """A grid of images with the ground truth overlaid and the three points drawn."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from runtime.eval.agd20k import read_heat, read_rgb

    samples = {s.key: s for s in dataset.samples}
    images = res["images"]
    # spread the grid over categories: round-robin over categories, in order
    by_cat: dict[str, list] = {}
    for r in images:
        by_cat.setdefault(r["category"], []).append(r)
    chosen = []
    while len(chosen) < min(max_images, len(images)):
        for c in list(by_cat):
            if by_cat[c] and len(chosen) < max_images:
                chosen.append(by_cat[c].pop(0))
    cols = min(6, len(chosen))
    rows = int(np.ceil(len(chosen) / cols))
    fig, axes = plt.subplots(rows, cols, figsize=(2.6 * cols, 2.6 * rows), squeeze=False)
    main = res["main_method"]
    for ax in axes.ravel():
        ax.axis("off")
    for ax, r in zip(axes.ravel(), chosen):
        s = samples[r["key"]]
        rgb = read_rgb(s.image_path)
        heat = read_heat(s.gt_path)
        if heat.shape != rgb.shape[:2]:
            import cv2

            rgb = cv2.resize(rgb, (heat.shape[1], heat.shape[0]))
        ax.imshow(rgb)
        ax.imshow(np.ma.masked_less_equal(heat, 0), cmap="jet", alpha=0.45, vmin=0, vmax=255)
        ax.contour(heat > res["config"]["gt_threshold"], levels=[0.5], colors="white", linewidths=0.6)
        sx, sy = heat.shape[1] / r["size"][0], heat.shape[0] / r["size"][1]
        x1, y1, x2, y2 = r["box"]
        ax.add_patch(
            plt.Rectangle((x1 * sx, y1 * sy), (x2 - x1) * sx, (y2 - y1) * sy, fill=False, ec="yellow", lw=0.8)
        )
        for m, mk, col in ((RANDOM_KEY, "o", "silver"), (CENTRE_KEY, "x", "white"), (main, "*", "lime")):
            p = r["points"][m]
            ax.plot(p[0], p[1], mk, color=col, ms=11 if mk == "*" else 6, mec="black", mew=0.6)
        ok = "✓" if r["scores"][main]["sr"] else "✗"
        ax.set_title(f"{r['category']}{'' if r['seen'] else '*'} {ok} ({r['chosen_category']})", fontsize=8)
    fig.suptitle(f"{main} (★), box centre (x), random (o); GT > {res['config']['gt_threshold']:g} outlined", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


CENTRE_KEY = "box centre"
RANDOM_KEY = "random in box"


def write_report(res: dict, dataset, out_dir, title: str = "Affordance evaluation") -> dict[str, Path]:
    """report.md, metrics.json and the three figures in ``out_dir``; returns their paths."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths = {name: out / fname for name, fname in FIGURES.items()}
    plot_per_category(res, paths["per_category"])
    plot_sr_threshold(res, paths["sr_threshold"])
    plot_predictions(res, dataset, paths["predictions"])
    paths["metrics"] = out / "metrics.json"
    paths["metrics"].write_text(json.dumps(res, indent=1) + "\n")
    paths["report"] = out / "report.md"
    paths["report"].write_text(markdown(res, title))
    return paths
