"""``robo-abc correspond``: map points of one crop onto another and draw the heat map.

    robo-abc correspond SOURCE.png TARGET.png --points 40,31 42,30 [--backend dift --dift-path DIR]
        [--category mug] [--out pair.png] [--json]
"""

from __future__ import annotations

from abc_memory.cli_args import parse_point, read_image
from abc_memory.config import add_config_args


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "correspond",
        help="map contact points from one object crop onto another (dense correspondence)",
        description="Map points of SOURCE onto TARGET with a correspondence backend, trying the 8 "
        "rotation/flip variants of SOURCE; prints the mapped points and writes a heat-map picture.",
    )
    p.add_argument("source", help="source crop (PNG/JPEG)")
    p.add_argument("target", help="target crop (PNG/JPEG)")
    p.add_argument("--points", nargs="+", type=parse_point, required=True, metavar="X,Y",
                   help="points in SOURCE pixels")
    p.add_argument("--backend", default="default", choices=["default", "dift"])
    p.add_argument("--dift-path", metavar="DIR",
                   help="local Stable Diffusion 2.1 folder for --backend dift (never downloaded)")
    p.add_argument("--category", default=None, help="object category (DIFT's prompt)")
    p.add_argument("--out", metavar="PNG", help="write source | target heat map side by side")
    p.add_argument("--json", action="store_true", help="print the result as JSON")
    add_config_args(p, ["correspondence", "dift"])
    p.set_defaults(func=run)


def run(args) -> int:
    import json

    import numpy as np

    from abc_memory.errors import UserError

    from . import similarity_heatmap

    if args.dift_path and args.backend != "dift":
        raise UserError("--dift-path is only used with --backend dift")
    from runtime.query_cli import make_backend

    src, tgt = read_image(args.source), read_image(args.target)
    backend = make_backend(args.backend, args.dift_path, args)
    res = backend.map_points(src, np.asarray(args.points, np.float32), tgt, category=args.category,
                             return_maps=bool(args.out))
    if args.out:
        import cv2

        left = similarity_heatmap(np.zeros(src.shape[:2], np.float32), image=src, alpha=0.0, points=args.points)
        right = similarity_heatmap(res.maps, image=tgt, alpha=0.55, points=res.target_points)
        h = max(left.shape[0], right.shape[0])
        pad = [np.pad(im, ((0, h - im.shape[0]), (0, 4), (0, 0))) for im in (left, right)]
        if not cv2.imwrite(args.out, cv2.cvtColor(np.concatenate(pad, axis=1), cv2.COLOR_RGB2BGR)):
            raise UserError(f"{args.out}: cannot write the picture (unknown extension or unwritable folder)")
    out = {
        "backend": backend.id,
        "variant": res.variant,
        "similarity": round(float(res.similarity), 6),
        "target_points": [[round(float(x), 2), round(float(y), 2)] for x, y in res.target_points],
        "variant_scores": {k: round(v, 6) for k, v in res.variant_scores.items()},
    }
    if args.json:
        print(json.dumps(out, indent=2))
    else:
        pts = " ".join(f"{x:.1f},{y:.1f}" for x, y in out["target_points"])
        print(f"{backend.id}: variant {res.variant}, similarity {res.similarity:.3f}; target points {pts}")
        if args.out:
            print(f"wrote {args.out}")
    return 0
