"""``robo-abc query``: where should this object be held? One image in, a point and a picture out."""

from __future__ import annotations

import argparse

from abc_memory.cli_args import parse_box, read_image, read_mask
from abc_memory.config import add_config_args
from abc_memory.store.cli import add_as_of_arg


def add_model_options(p: argparse.ArgumentParser) -> None:
    """The options every command that runs a query shares."""
    p.add_argument("--backend", default="default", choices=["default", "dift"],
                   help="dense-correspondence backend (default: the weight-free one)")
    p.add_argument("--dift-path", metavar="DIR",
                   help="local Stable Diffusion 2.1 folder for --backend dift (never downloaded)")
    p.add_argument("--encoder-path", metavar="DIR",
                   help="local CLIP ViT-B/32 folder, needed when the store holds CLIP embeddings")


QUERY_STAGES = ["query", "correspondence", "dift"]  # the config tables a query reads (abc_memory.config)


def make_backend(name: str, dift_path=None, args=None):
    """The correspondence backend ``name``, with its ``[correspondence]`` / ``[dift]`` config from ``args``."""
    from abc_memory.errors import UserError
    from runtime.correspondence import get_backend

    config = stage_config(args, "dift" if name == "dift" else "correspondence")
    if name == "dift":
        opts = {"model_path": dift_path} if dift_path else {}
        return get_backend("dift", config=config, **opts)
    if dift_path:
        raise UserError("--dift-path is only used with --backend dift")
    return get_backend(name, config=config)


def stage_config(args, stage: str):
    """The stage's config from ``--config`` / ``--set`` when the command takes them, else None (defaults)."""
    if args is None or stage not in getattr(args, "config_stages", ()):
        return None
    from abc_memory.config import from_args

    return from_args(args, stage)


def query_config(args, **shortcuts):
    """``[query]`` from ``--config`` / ``--set``, then the command's own flags (``--k``) where given."""
    from dataclasses import replace

    from runtime.query import QueryConfig

    cfg = stage_config(args, "query") or QueryConfig()
    given = {k: v for k, v in shortcuts.items() if v is not None}
    if not given:
        return cfg
    try:
        return replace(cfg, **given)
    except ValueError as exc:
        from abc_memory.errors import UserError

        raise UserError(str(exc)) from None


def open_query(args, config=None):
    """An AffordanceQuery over ``args.store`` with the backend, encoder and configs the options name."""
    from abc_memory.store import MemoryStore
    from runtime.query import AffordanceQuery

    store = MemoryStore.open(args.store, readonly=True, as_of=getattr(args, "as_of", None))
    backend = make_backend(getattr(args, "backend", "default"), getattr(args, "dift_path", None), args)
    return AffordanceQuery(store, backend=backend, config=config or query_config(args),
                           encoder_path=getattr(args, "encoder_path", None))


def render_answer(rgb, answer, store, path) -> None:
    """The picture: target with point and similarity map | chosen memory with its points; the others below."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    others = [i for i in range(len(answer.memories)) if i != answer.chosen]
    ncols = max(2, len(others))
    rows = 2 if others else 1
    fig = plt.figure(figsize=(2.4 * max(4, ncols), 7.2 if others else 4.8))
    gs = fig.add_gridspec(rows, 2 * ncols, height_ratios=[2.4, 1.2][:rows])
    half = ncols
    ax_t = fig.add_subplot(gs[0, :half])
    ax_m = fig.add_subplot(gs[0, half:])
    ax_t.imshow(rgb)
    smap = answer.similarity_map()
    x1, y1, x2, y2 = answer.crop_box
    if smap is not None:
        crop = smap[y1:y2, x1:x2]
        lo, hi = float(np.min(crop)), float(np.max(crop))
        norm = (crop - lo) / (hi - lo + 1e-9)
        rgba = plt.get_cmap("jet")(norm)
        rgba[..., 3] = 0.65 * norm  # transparent where the similarity is low
        ax_t.imshow(rgba, extent=(x1 - 0.5, x2 - 0.5, y2 - 0.5, y1 - 0.5))
    bx1, by1, bx2, by2 = answer.box
    ax_t.add_patch(plt.Rectangle((bx1, by1), bx2 - bx1, by2 - by1, fill=False, ec="yellow", lw=1))
    best = answer.best
    ax_t.plot(best.mapped_points[:, 0], best.mapped_points[:, 1], "o", ms=4, color="white", mec="black", mew=0.5)
    ax_t.plot(*answer.point, "*", ms=18, color="lime", mec="black", mew=1)
    # zoom onto the object with some context: small objects in large images stay visible
    cw, ch = x2 - x1, y2 - y1
    ax_t.set_xlim(max(-0.5, x1 - 0.5 * cw), min(rgb.shape[1] - 0.5, x2 + 0.5 * cw))
    ax_t.set_ylim(min(rgb.shape[0] - 0.5, y2 + 0.5 * ch), max(-0.5, y1 - 0.5 * ch))
    label = answer.category or "no label"
    ax_t.set_title(
        f"target ({label}, {'seen' if answer.seen else 'unseen'}): point ({answer.point[0]:.0f}, "
        f"{answer.point[1]:.0f}), corr {answer.similarity:.3f}", fontsize=9)
    ax_t.axis("off")
    src = store.load_crop(best.id)
    ax_m.imshow(src)
    ax_m.plot(best.source_points[:, 0], best.source_points[:, 1], "o", ms=7, color="lime", mec="black", mew=0.8)
    ax_m.set_title(f"chosen memory: {best.category}\nretrieval {best.retrieval_similarity:.3f}, "
                   f"correspondence {best.correspondence_similarity:.3f}", fontsize=9)
    ax_m.axis("off")
    for j, i in enumerate(others):
        m = answer.memories[i]
        ax = fig.add_subplot(gs[1, 2 * j: 2 * j + 2] if 2 * j + 2 <= 2 * ncols else gs[1, -2:])
        ax.imshow(store.load_crop(m.id))
        ax.plot(m.source_points[:, 0], m.source_points[:, 1], "o", ms=4, color="orange", mec="black", mew=0.5)
        ax.set_title(f"#{i + 1} {m.category}\nret {m.retrieval_similarity:.2f} / corr "
                     f"{m.correspondence_similarity:.2f}", fontsize=8)
        ax.axis("off")
    fig.suptitle(f"encoder {answer.encoder_id} | correspondence {answer.backend_id}", fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def summary_lines(answer) -> list[str]:
    t = answer.timings
    lines = [
        f"contact point: ({answer.point[0]:.1f}, {answer.point[1]:.1f}) px   "
        f"[{'seen' if answer.seen else 'unseen'}: retrieval {'within ' + str(answer.category) if answer.seen else 'over all categories'}]",
        f"chosen memory: #{answer.chosen + 1} {answer.best.category} {answer.best.id[:12]} "
        f"(retrieval {answer.best.retrieval_similarity:.3f}, correspondence {answer.best.correspondence_similarity:.3f})",
    ]
    for i, m in enumerate(answer.memories):
        mark = "*" if i == answer.chosen else " "
        lines.append(f" {mark} #{i + 1} {m.category:<16} ret {m.retrieval_similarity:.3f}  corr "
                     f"{m.correspondence_similarity:.3f}  -> ({m.mapped_point[0]:.1f}, {m.mapped_point[1]:.1f})")
    lines.append(f"encoder {answer.encoder_id}; correspondence {answer.backend_id}")
    lines.append(f"time: crop+embed {t['crop_embed']:.3f}s, retrieval {t['retrieval']:.3f}s, "
                 f"correspondence {t['correspondence']:.3f}s, total {t['total']:.3f}s")
    return lines


def cmd_query(args) -> int:
    import json
    from pathlib import Path

    rgb = read_image(args.image)
    mask = read_mask(args.mask) if args.mask else None
    q = open_query(args, query_config(args, top_k=args.k))
    answer = q.query(rgb, box=args.box, mask=mask, category=args.category, k=q.config.top_k,
                     return_maps=bool(args.out))
    if args.out:
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        render_answer(rgb, answer, q.store, args.out)
    if args.json:
        print(json.dumps(answer.to_json(), indent=1))
    else:
        for line in summary_lines(answer):
            print(line)
        if args.out:
            print(f"picture: {args.out}")
    return 0


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "query",
        help="find where to hold an object in an image, from the memory",
        description="Crop the object (box or mask), retrieve the top-k most similar memories (same category "
        "when it is stored, all otherwise), map their contact points onto it, and answer with the memory "
        "whose correspondence is best.",
    )
    p.add_argument("image", help="RGB image file")
    p.add_argument("--store", required=True, metavar="DIR", help="memory store: a folder or s3://bucket/prefix")
    add_as_of_arg(p)
    g = p.add_mutually_exclusive_group()
    g.add_argument("--box", type=parse_box, metavar="x1,y1,x2,y2", help="object box in pixels")
    g.add_argument("--mask", metavar="FILE", help="object mask image (non-zero = object), same size as IMAGE")
    p.add_argument("--category", help="object category label (retrieval within it when it is stored)")
    p.add_argument("--k", type=int, default=None, help="memories to retrieve (default 5, the paper's; = query.top_k)")
    add_model_options(p)
    add_config_args(p, QUERY_STAGES)
    p.add_argument("--out", metavar="FILE.png", help="write the picture of the answer here")
    p.add_argument("--json", action="store_true", help="print the full answer as JSON")
    p.set_defaults(func=cmd_query)
