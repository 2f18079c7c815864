"""The closed loop on one synthetic robot-view scene: affordance query -> grasp -> Franka in PyBullet.

``run_scene_grasp(store_or_query, scene_dir)`` loads the scene (RGB-D, camera, object
spec), asks the affordance query for the contact point (or takes the ground-truth
point: the affordance mask's centroid, snapped onto the mask), plans the grasp from
the depth image, re-spawns the object from its spec next to a Panda, executes and
scores the grasp. Pass one :class:`~runtime.query.AffordanceQuery` (or a
:class:`ScenePipeline`) to reuse models and caches across scenes.

``ScenePipeline.run(..., trajectory=[])`` also collects the arm's trajectory (one
:class:`~runtime.sim.scene.TrajectoryStep` per simulation step), e.g. for
:func:`runtime.grasp.record.record_episode`.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import ClassVar

import numpy as np

from abc_memory.errors import InputError
from runtime.grasp.planner import GraspConfig, GraspPlan, GraspPlanner
from runtime.grasp.pointcloud import Camera
from runtime.sim.scene import SimConfig, SimResult


@dataclass(frozen=True)
class PipelineConfig:
    PAPER: ClassVar[dict[str, str]] = {"point_source": "the query's answer p*"}
    DIFFERS: ClassVar[dict[str, str]] = {"use_part": "false: the feasible candidate nearest p*, whatever part it holds"}
    PAPER_VALUE: ClassVar[dict[str, object]] = {"use_part": False}

    grasp: GraspConfig = GraspConfig()
    sim: SimConfig = SimConfig()
    point_source: str = "query"  # "query" (Robo-ABC) or "ground_truth" (affordance-mask centroid)
    use_category: bool = True  # pass the scene's category label to the query (seen vs unseen is the store's call)
    # object points from the box minus the table, as a robot has them; True takes the renderer's object mask (ORACLE)
    use_object_mask: bool = False
    use_part: bool = True  # give the RGB image to the planner: grasps on the local part around p* first
    k: int | None = None  # memories retrieved; None = the query's default (5)
    frame_size: tuple[int, int] = (640, 480)


@dataclass
class GraspOutcome:
    """Everything one closed-loop grasp produced, JSON-ready via :meth:`to_json`."""

    scene: str
    category: str
    affordance_part: str
    point_source: str
    point: tuple[float, float] | None
    seen: bool | None
    plan: GraspPlan | None
    sim: SimResult | None
    timings: dict
    answer: dict | None = None
    video_path: str | None = None
    frame_path: str | None = None
    gt_point: tuple[float, float] | None = None
    reason: str = ""
    # the query's AffordanceAnswer itself (its memories and their points), not part of to_json()
    query_answer: object | None = field(default=None, repr=False)

    @property
    def lift_success(self) -> bool:
        return bool(self.sim and self.sim.lift_success)

    @property
    def affordance_hit(self) -> bool:
        return bool(self.sim and self.sim.affordance_hit)

    def to_json(self) -> dict:
        return {
            "scene": self.scene,
            "category": self.category,
            "affordance_part": self.affordance_part,
            "point_source": self.point_source,
            "point": None if self.point is None else [round(float(v), 3) for v in self.point],
            "gt_point": None if self.gt_point is None else [round(float(v), 3) for v in self.gt_point],
            "seen": self.seen,
            "lift_success": self.lift_success,
            "affordance_hit": self.affordance_hit,
            "grasp": None if self.plan is None else self.plan.to_json(),
            "sim": None if self.sim is None else self.sim.to_json(),
            "timings_s": {k: round(float(v), 6) for k, v in self.timings.items()},
            "answer": self.answer,
            "video": self.video_path,
            "frame": self.frame_path,
            "reason": self.reason,
        }


def ground_truth_point(affordance_mask: np.ndarray) -> tuple[float, float]:
    """The affordance mask's centroid, snapped to the nearest mask pixel (a curved part's
    centroid can fall outside it)."""
    m = np.asarray(affordance_mask) > 0
    ys, xs = np.nonzero(m)
    if len(xs) == 0:
        raise InputError("the scene's affordance mask is empty")
    cx, cy = xs.mean(), ys.mean()
    i = int(np.argmin((xs - cx) ** 2 + (ys - cy) ** 2))
    return float(xs[i]), float(ys[i])


def _spawner(obj: dict):
    """A spawn callable re-creating the scene's object from its spec at its pose."""
    from abc_memory.synth.objects import ObjectSpec, spawn_object
    from runtime.sim.scene import SimObject

    spec = ObjectSpec.from_json(obj["spec"])
    fixed = bool(obj.get("fixed", False))

    def spawn(client: int) -> SimObject:
        s = spawn_object(spec, client, obj["position"], obj["orientation"], fixed=fixed)
        return SimObject(s.body_id, tuple(s.affordance_links), fixed, dict(enumerate(getattr(s, "link_names", []) or [])))

    return spawn


class ScenePipeline:
    """Reusable closed loop: one affordance query and one grasp planner for many scenes."""

    def __init__(self, store_or_query=None, config: PipelineConfig = PipelineConfig()):
        self.config = config
        self.query = None
        if store_or_query is not None:
            if hasattr(store_or_query, "query") and callable(store_or_query.query):
                self.query = store_or_query
            else:
                from runtime.query import AffordanceQuery

                self.query = AffordanceQuery(store_or_query)
        if config.point_source == "query" and self.query is None:
            raise InputError("point_source='query' needs a memory store or an AffordanceQuery")
        if config.point_source not in ("query", "ground_truth"):
            raise InputError(f"point_source must be 'query' or 'ground_truth', got {config.point_source!r}")
        self.planner = GraspPlanner(config.grasp)

    def run(self, scene_dir, video_path=None, frame_path=None, candidates=None, point_source=None,
            trajectory: list | None = None) -> GraspOutcome:
        """One closed-loop grasp; ``trajectory`` (a list) receives the execution's steps, if it runs."""
        from abc_memory.synth.scenes import load_scene
        from runtime.sim.scene import GraspScene

        cfg = self.config
        src = point_source or cfg.point_source
        scene_dir = Path(scene_dir)
        t0 = time.perf_counter()
        sc = load_scene(scene_dir)
        rgb, depth, cam_d, obj = _get(sc, "rgb"), _get(sc, "depth"), _get(sc, "camera"), _get(sc, "object")
        obj_mask, aff_mask, box = _get(sc, "object_mask"), _get(sc, "affordance_mask"), _get(sc, "box")
        camera = Camera.from_dict(cam_d, where=str(scene_dir / "camera.json"))
        category = str(obj.get("category", ""))
        gt = ground_truth_point(aff_mask)
        timings: dict = {"load": time.perf_counter() - t0}
        answer, seen, ans = None, None, None
        tq = time.perf_counter()
        if src == "query":
            if self.query is None:
                raise InputError("point_source='query' needs a memory store or an AffordanceQuery")
            ans = self.query.query(rgb, box=box, category=category if cfg.use_category else None, k=cfg.k)
            point, seen, answer = tuple(ans.point), bool(ans.seen), ans.to_json()
            for k, v in ans.timings.items():
                timings[f"query_{k}"] = float(v)
        else:
            point = gt
        mask = (np.asarray(obj_mask) > 0) if cfg.use_object_mask else None
        plan = self.planner.plan(depth, camera, point, box=box, mask=mask, candidates=candidates,
                                 rgb=rgb if cfg.use_part else None)
        timings.update(plan.timings)
        timings["grasp_query_total"] = time.perf_counter() - tq
        outcome = GraspOutcome(
            scene=str(scene_dir), category=category, affordance_part=str(obj.get("affordance_part", "")),
            point_source=src, point=point, seen=seen, plan=plan, sim=None, timings=timings, answer=answer,
            gt_point=gt, query_answer=ans,
        )
        if plan.grasp is None:
            outcome.reason = plan.reason
            return outcome
        ts = time.perf_counter()
        with GraspScene(cfg.sim) as world:
            world.add_object(_spawner(obj))
            res = world.execute(plan.grasp, video_path=video_path, camera=cam_d, trajectory=trajectory)
            if frame_path is not None:
                import cv2

                w, h = cfg.frame_size
                img = world.render(cam_d["view_matrix"], cam_d["projection_matrix"], w, h)
                cv2.imwrite(str(frame_path), cv2.cvtColor(img, cv2.COLOR_RGB2BGR))
                outcome.frame_path = str(frame_path)
        timings["sim"] = time.perf_counter() - ts
        outcome.sim = res
        outcome.video_path = str(video_path) if video_path is not None and res.frames else None
        outcome.reason = res.reason
        return outcome


def _get(scene, key):
    if isinstance(scene, dict):
        return scene[key]
    return getattr(scene, key)


def run_scene_grasp(
    store_or_query, scene_dir, video_path=None, config: PipelineConfig = PipelineConfig(), frame_path=None,
    candidates=None,
) -> GraspOutcome:
    """One closed-loop grasp on ``scene_dir``; pass a :class:`ScenePipeline` to reuse it across scenes."""
    pipe = store_or_query if isinstance(store_or_query, ScenePipeline) else ScenePipeline(store_or_query, config)
    return pipe.run(scene_dir, video_path=video_path, frame_path=frame_path, candidates=candidates)
