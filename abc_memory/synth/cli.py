"""``robo-abc synth clips|scenes|recording|preview``: make and look at the synthetic data (heavy imports inside)."""

from __future__ import annotations

import argparse


def _categories(text: str | None) -> list[str]:
    from abc_memory.errors import UserError
    from abc_memory.synth.objects import (
        ALL_CATEGORIES,
        GRASPABLE_CATEGORIES,
        SEEN_CATEGORIES,
        UNSEEN_CATEGORIES,
    )

    groups = {"all": ALL_CATEGORIES, "seen": SEEN_CATEGORIES, "unseen": UNSEEN_CATEGORIES,
              "graspable": GRASPABLE_CATEGORIES}
    if not text:
        return list(ALL_CATEGORIES)
    out: list[str] = []
    for name in (t.strip() for t in text.split(",") if t.strip()):
        if name in groups:
            out += [c for c in groups[name] if c not in out]
        elif name in ALL_CATEGORIES:
            if name not in out:
                out.append(name)
        else:
            raise UserError(f"unknown category {name!r}; known: {', '.join(ALL_CATEGORIES)} "
                            f"(or one of {', '.join(groups)})")
    return out


def _progress(total: int, what: str):
    from rich.progress import Progress

    prog = Progress(transient=False)
    task = prog.add_task(f"rendering {what}", total=total)
    return prog, (lambda name: prog.update(task, advance=1, description=f"{what}: {name}")), task


def _clips(args) -> int:
    from abc_memory.errors import UserError
    from abc_memory.synth.clips import FORMATS, ClipConfig, generate_clips

    cats = _categories(args.categories)
    fmts = [f.strip() for f in args.formats.split(",") if f.strip()]
    bad = [f for f in fmts if f not in FORMATS]
    if bad or not fmts:
        raise UserError(f"--formats must be a comma list of {', '.join(FORMATS)}, got {args.formats!r}")
    if args.per_category < 1:
        raise UserError(f"--per-category must be >= 1, got {args.per_category}")
    if not 2.0 <= args.duration <= 4.0 and not args.allow_short:
        raise UserError(f"--duration must be within 2-4 s (got {args.duration}); pass --allow-short for tests")
    cfg = ClipConfig(duration_s=args.duration)
    prog, tick, _ = _progress(len(cats) * args.per_category, "clips")
    with prog:
        paths = generate_clips(args.out, cats, args.per_category, args.seed, tuple(fmts), cfg, progress=tick)
    print(f"wrote {len(paths)} clips ({cfg.n_frames} frames each, {', '.join(fmts)}) under {args.out}; "
          f"index: {args.out}/index.json")
    return 0


def _scenes(args) -> int:
    from abc_memory.errors import UserError
    from abc_memory.synth.scenes import generate_scenes

    cats = _categories(args.categories)
    if args.per_category < 1:
        raise UserError(f"--per-category must be >= 1, got {args.per_category}")
    prog, tick, _ = _progress(len(cats) * args.per_category, "scenes")
    with prog:
        paths = generate_scenes(args.out, cats, args.per_category, args.seed, progress=tick)
    print(f"wrote {len(paths)} scenes under {args.out} (AGD20K layout in {args.out}/agd20k)")
    return 0


def _recording(args) -> int:
    from abc_memory.errors import UserError
    from abc_memory.synth.recording import FORMATS, RecordingConfig, generate_recording

    cats = _categories(args.categories)
    fmts = [f.strip() for f in args.formats.split(",") if f.strip()]
    bad = [f for f in fmts if f not in FORMATS]
    if bad or not fmts:
        raise UserError(f"--formats must be a comma list of {', '.join(FORMATS)}, got {args.formats!r}")
    size = None
    if args.size:
        try:
            w, h = (int(v) for v in args.size.lower().split("x"))
            size = (w, h)
        except ValueError:
            raise UserError(f"--size must look like 1920x1080, got {args.size!r}") from None
    try:
        cfg = RecordingConfig(minutes=args.minutes, grasp_every_s=args.grasp_every,
                              clips_per_category=args.per_category, width=size[0] if size else None,
                              height=size[1] if size else None, video_id=args.video_id)
    except ValueError as exc:
        raise UserError(str(exc)) from exc
    from rich.progress import Progress

    with Progress(transient=False) as prog:
        task = prog.add_task("recording", total=None)

        def tick(stage: str, done: int, total: int) -> None:
            what = "rendering the clip pool" if stage == "pool" else "composing frames"
            prog.update(task, completed=done, total=total, description=what)

        out = generate_recording(args.out, cats, seed=args.seed, formats=tuple(fmts), config=cfg, progress=tick)
    import json

    meta = json.loads((out / "recording.json").read_text())
    print(f"wrote {meta['frames']} frames ({meta['seconds']:.0f} s at {meta['fps']:g} fps, "
          f"{meta['width']}x{meta['height']}) with {meta['grasps']} grasps under {out}; "
          f"video {', '.join(meta['files'].get(k, '') for k in ('mp4', 'frames', 'tar') if k in meta['files'])}")
    return 0


def _preview(args) -> int:
    from abc_memory.synth.preview import make_preview

    out = make_preview(args.dir, args.out, max_items=args.max_items)
    print(f"wrote {out}")
    return 0


def register(subparsers) -> None:
    p = subparsers.add_parser("synth", help="synthetic egocentric clips and robot-view scenes with ground truth")
    sub = p.add_subparsers(dest="synth_command", metavar="SUBCOMMAND")
    p.set_defaults(func=lambda args: (p.print_help(), 0)[1])

    c = sub.add_parser("clips", help="render egocentric hand-object clips (MP4, EPIC frames, MCAP) with GT")
    c.add_argument("--out", required=True, help="output folder (OUT/<category>/<clip_id>/...)")
    c.add_argument("--categories", default=None,
                   help="comma list of categories, or all|seen|unseen|graspable (default: all)")
    c.add_argument("--per-category", type=int, default=1, help="clips per category (default 1)")
    c.add_argument("--seed", type=int, default=0)
    c.add_argument("--formats", default="mp4,frames,mcap", help="comma list of mp4,frames,mcap (default all)")
    c.add_argument("--duration", type=float, default=3.0, help="seconds per clip, 2-4 (default 3)")
    c.add_argument("--allow-short", action="store_true", help=argparse.SUPPRESS)
    c.set_defaults(func=_clips)

    s = sub.add_parser("scenes", help="render robot-view RGB-D scenes (+ AGD20K-layout export)")
    s.add_argument("--out", required=True)
    s.add_argument("--categories", default=None)
    s.add_argument("--per-category", type=int, default=1)
    s.add_argument("--seed", type=int, default=0)
    s.set_defaults(func=_scenes)

    r = sub.add_parser("recording", help="one long recording of many grasps with idle stretches, its EPIC-format "
                       "action CSV, HOA pickle, JSON Lines and per-event ground truth")
    r.add_argument("--out", required=True, help="output folder")
    r.add_argument("--minutes", type=float, default=1.0, help="length in minutes (default 1)")
    r.add_argument("--categories", default=None, help="comma list, or all|seen|unseen|graspable (default all)")
    r.add_argument("--grasp-every", type=float, default=30.0, metavar="S",
                   help="mean seconds between grasps (default 30)")
    r.add_argument("--per-category", type=int, default=2, help="rendered clips per category, reused (default 2)")
    r.add_argument("--formats", default="mp4", help="comma list of mp4,frames,tar (default mp4)")
    r.add_argument("--size", default=None, metavar="WxH", help="frame size, e.g. 1920x1080 (default the clips', "
                   "456x256)")
    r.add_argument("--video-id", default="P90_01", help="EPIC-style video id (default P90_01)")
    r.add_argument("--seed", type=int, default=0)
    r.set_defaults(func=_recording)

    v = sub.add_parser("preview", help="contact sheet PNG of a clips or scenes folder with the GT drawn")
    v.add_argument("dir", help="a folder written by 'synth clips' or 'synth scenes'")
    v.add_argument("--out", required=True, help="PNG to write")
    v.add_argument("--max-items", type=int, default=None, help="at most this many clips/scenes")
    v.set_defaults(func=_preview)
