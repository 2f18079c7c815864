"""``robo-abc demo``: the whole system end to end on embedded synthetic data, no downloads.

Synthetic egocentric clips of the paper's seen categories -> affordance memory
(built by the Prefect flow) -> synthetic robot-view scenes of seen and unseen
categories -> the affordance evaluation (SR / NSS / DTM) and simulated Franka
grasps -> ``demo_out/`` with the report, contact sheets, grasp videos and a
closing summary. Runs on the weight-free default backends.
"""

from __future__ import annotations

import argparse
from dataclasses import dataclass


@dataclass(frozen=True)
class DemoConfig:
    clips_per_category: int = 2
    scenes_per_category: int = 2
    grasp_videos: int = 4
    seed: int = 0


def register(sub) -> None:
    p = sub.add_parser(
        "demo",
        help="run the whole pipeline on synthetic data (clips -> memory -> scenes -> evaluation -> grasps)",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--out", default="demo_out", help="output folder (default demo_out/)")
    p.add_argument("--clips-per-category", type=int, default=DemoConfig.clips_per_category)
    p.add_argument("--scenes-per-category", type=int, default=DemoConfig.scenes_per_category)
    p.add_argument("--grasp-videos", type=int, default=DemoConfig.grasp_videos)
    p.add_argument("--seed", type=int, default=DemoConfig.seed)
    p.add_argument("--no-flow", action="store_true", help="build memory with a plain loop instead of Prefect")
    p.set_defaults(func=cmd_demo)


def cmd_demo(args) -> int:
    from robo_abc.demo_run import run_demo

    cfg = DemoConfig(args.clips_per_category, args.scenes_per_category, args.grasp_videos, args.seed)
    return run_demo(args.out, cfg, use_flow=not args.no_flow)
