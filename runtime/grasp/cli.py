"""``robo-abc grasp``: the simulated closed-loop grasp on one synthetic scene."""

from __future__ import annotations

import argparse


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "grasp",
        help="query the memory for a scene's contact point and grasp the object with a simulated Franka",
        description="Affordance query -> 3-D contact point -> grasp candidates -> nearest feasible grasp -> "
        "Franka Panda in PyBullet (DIRECT). Prints the point, the grasp, lift success, affordance hit, timings.",
    )
    p.add_argument("--store", help="memory store: a folder or s3://bucket/prefix (not needed with --point ground-truth)")
    p.add_argument("--scene", required=True, help="synthetic scene folder (robo-abc synth scenes)")
    p.add_argument("--video", help="record the scene camera as MP4 (mp4v) to this file")
    p.add_argument("--frame", help="write the final camera frame as PNG to this file")
    p.add_argument("--candidates", help="AnyGrasp/graspnetAPI GraspGroup array (.npy, N x 17) instead of the sampler")
    p.add_argument("--point", choices=["query", "ground-truth"], default=None,
                   help="contact point from the memory query (default) or the scene's ground truth "
                   "(= grasp.point_source)")
    p.add_argument("--k", type=int, default=None, help="memories to retrieve (default 5; = grasp.k)")
    p.add_argument("--no-category", action="store_true", help="do not pass the scene's category to the query")
    p.add_argument("--json", action="store_true", help="print the full outcome as JSON")
    p.add_argument("--record", metavar="EPISODE.rrd",
                   help="write the episode to this Rerun recording (.rrd): the image, depth as a world point cloud, the "
                   "grasp candidates, the chosen grasp, p*, the retrieved memories and the arm's trajectory (needs "
                   "pip install 'robo-abc-memory[rerun]'; view it with `rerun EPISODE.rrd`)")
    from abc_memory.config import add_config_args

    add_config_args(p, ["grasp", "query", "correspondence"])
    p.set_defaults(func=_run)


def _load_candidates(path: str):
    from pathlib import Path

    import numpy as np

    from abc_memory.errors import InputError

    f = Path(path)
    if not f.is_file():
        raise InputError(f"{f}: no such candidates file")
    try:
        arr = np.load(f, allow_pickle=False)
    except (ValueError, OSError) as exc:
        raise InputError(f"{f}: not a readable .npy array ({exc})") from None
    from runtime.grasp.candidates import from_graspnet

    return from_graspnet(arr, where=str(f))


def _run(args: argparse.Namespace) -> int:
    import json
    from dataclasses import replace
    from pathlib import Path

    from abc_memory.config import from_args
    from abc_memory.errors import InputError, UserError
    from runtime.grasp.pipeline import ScenePipeline

    scene = Path(args.scene)
    if not scene.is_dir():
        raise InputError(f"{scene}: no such scene folder")
    cfg = from_args(args, "grasp")  # [grasp] of --config / --set, then the flags where given
    changes = {"use_category": False} if args.no_category else {}
    if args.point is not None:
        changes["point_source"] = "ground_truth" if args.point == "ground-truth" else "query"
    if args.k is not None:
        changes["k"] = args.k
    cfg = replace(cfg, **changes)
    trajectory = None
    if args.record:  # before anything runs: the extra is there and the path can be one
        from runtime.grasp.record import check_record_path, require_rerun

        check_record_path(args.record)
        require_rerun()
        trajectory = []
    query = None
    if cfg.point_source == "query":
        if not args.store:
            raise UserError("--store is required unless --point ground-truth")
        from runtime.query_cli import open_query

        query = open_query(args)
    if args.video and not args.video.lower().endswith(".mp4"):
        raise UserError(f"--video {args.video}: the file name must end in .mp4")
    cands = _load_candidates(args.candidates) if args.candidates else None
    pipe = ScenePipeline(query, cfg)
    out = pipe.run(scene, video_path=args.video, frame_path=args.frame, candidates=cands, trajectory=trajectory)
    d = out.to_json()
    if args.record:
        from runtime.grasp.record import record_episode

        record_episode(args.record, out, scene, trajectory=trajectory, timestep=cfg.sim.timestep,
                       store=getattr(query, "store", None))
        d["recording"] = str(args.record)
    if args.json:
        print(json.dumps(d, indent=2))
        return 0 if out.sim is not None else 1
    _print(d)
    return 0 if out.sim is not None else 1


def _print(d: dict) -> None:
    from rich.console import Console
    from rich.table import Table

    c = Console()
    t = Table(title=f"grasp: {d['scene']}", show_header=False)
    t.add_row("category / part", f"{d['category']} / {d['affordance_part']}")
    t.add_row("point source", d["point_source"] + ("" if d["seen"] is None else (" (seen)" if d["seen"] else " (unseen)")))
    t.add_row("contact point 2-D", str(d["point"]) + f"   (ground truth {d['gt_point']})")
    g = d["grasp"] or {}
    t.add_row("contact point 3-D", str(g.get("contact_point_3d")))
    if g.get("grasp"):
        gg = g["grasp"]
        t.add_row("grasp centre", str(gg["translation"]))
        t.add_row("approach / width", f"{[round(r[0], 3) for r in gg['rotation']]} / {gg['width']:.4f} m")
        t.add_row("candidates", str(g["candidates"]))
    if d["sim"]:
        s = d["sim"]
        t.add_row("lift success", f"{d['lift_success']} ({s['mode']}: rise {s['object_rise']:.3f} m, pull {s['pull_motion']:.3f} m)")
        t.add_row("affordance hit", f"{d['affordance_hit']} (first contact links {s['first_contact_links']} "
                  f"in {s['first_contact_phase']})")
    if d["reason"]:
        t.add_row("reason", d["reason"])
    t.add_row("timings (s)", ", ".join(f"{k} {v:.3f}" for k, v in d["timings_s"].items()))
    if d["video"]:
        t.add_row("video", d["video"])
    if d["frame"]:
        t.add_row("frame", d["frame"])
    if d.get("recording"):
        t.add_row("recording", d["recording"])
    c.print(t)
