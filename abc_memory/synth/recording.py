"""Synthetic long egocentric recordings: many grasps of different objects, idle stretches between them.

What EPIC-KITCHENS users have is long: minutes to an hour per video, dozens to
hundreds of grasps, object names in action annotations. A recording here is
*composed*, not rendered frame by frame (rendering runs at ~15 frames/s, an hour
at 30 fps is 108,000 frames):

* a **pool** of clips is rendered once (:func:`~abc_memory.synth.clips.generate_clips`,
  ``clips_per_category`` per category) and every grasp of the recording is one
  of them, in a seeded order that cycles through the categories (a clip shown
  twice gives the same memory twice, at other frame numbers);
* the **idle stretch** before a grasp shows that clip's scene before the hand
  comes (:func:`~abc_memory.synth.clips.render_idle`: hand-less frames with the
  clip's head motion), played forwards and backwards as a person looks around,
  ending on the clip's first camera pose; idle stretches last so that a grasp
  starts every ``grasp_every_s`` seconds on average (uniform in 0.5-1.5 times the
  mean gap), at least ``min_idle_s``;
* clip frames are the clip's own JPEG bytes in the frame folder and the tar, so a
  recording's frames equal its clips' frames byte for byte (the test that a long
  build gives the clips' memory relies on it); the MP4 is a fresh ``mp4v`` encode.

Frames can be upscaled (``width`` x ``height``, e.g. 1920x1080): frames are
resized, detections and ground truth scaled.

Layout of ``OUT/`` (EPIC-KITCHENS-100 names where EPIC has them)::

    recording.json                        meta: size, fps, frames, grasps, seed, files
    <video_id>.mp4                        formats: mp4 (mp4v)
    rgb_frames/<P>/<video_id>/frame_*.jpg formats: frames (1-based numbers, EPIC layout)
    <video_id>.tar                        formats: tar (EPIC's per-video frame archive)
    hand-objects/<P>/<video_id>.pkl       EPIC HOA pickle, one message per frame
    detections/<video_id>.jsonl           JSON Lines detections, one line per frame
    EPIC_100_train.csv                    action segments as EPIC publishes them (overlapping)
    EPIC_100_noun_classes.csv             the noun vocabulary (id, key, instances, category)
    annotations.csv                       the plain per-segment labels (0-based, no overlaps)
    events.jsonl                          ground truth, one line per grasp
    clips/<category>/<clip_id>/           the pool (per-frame masks for scoring; ``pool_dir`` may put it
                                          elsewhere, shared by several recordings; its ``idle/`` holds the
                                          clip's rendered idle frames)
"""

from __future__ import annotations

import csv
import io
import json
import math
import os
import tarfile
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from abc_memory.synth import objects as O
from abc_memory.synth.clips import ClipConfig

FORMATS = ("mp4", "frames", "tar")
RECORDING_STREAM = 5  # seed stream of recording timelines (clips: 1, scenes: 2)
#: EPIC noun keys of the synthetic categories (head noun first, modifiers after colons)
NOUN_KEYS = {"door_handle": "handle:door", "wine_glass": "glass:wine", "badminton_racket": "racket:badminton",
             "baseball_bat": "bat:baseball"}
EPIC_HEADER = ["narration_id", "participant_id", "video_id", "narration_timestamp", "start_timestamp",
               "stop_timestamp", "start_frame", "stop_frame", "narration", "verb", "verb_class", "noun",
               "noun_class", "all_nouns", "all_noun_classes"]
DISTRACTOR_NOUNS = ("tap", "cupboard", "sponge")  # idle-time actions: no hand-object contact in view


@dataclass(frozen=True)
class RecordingConfig:
    """A long recording's timeline and output; the clips' look is ``clip``."""

    minutes: float = 1.0
    grasp_every_s: float = 30.0
    min_idle_s: float = 1.0
    clips_per_category: int = 2
    idle_render_frames: int = 30
    width: int | None = None  # None: the clips' size
    height: int | None = None
    video_id: str = "P90_01"
    clip: ClipConfig = ClipConfig()

    def __post_init__(self) -> None:
        if self.minutes <= 0 or self.grasp_every_s <= 0 or self.min_idle_s < 0:
            raise ValueError("minutes and grasp_every_s must be > 0, min_idle_s >= 0")
        if self.clips_per_category < 1 or self.idle_render_frames < 2:
            raise ValueError("clips_per_category must be >= 1 and idle_render_frames >= 2")
        if (self.width is None) != (self.height is None) or (self.width is not None and min(self.width,
                                                                                            self.height) < 16):
            raise ValueError("give both width and height (at least 16 px), or neither")
        if "_" not in self.video_id:
            raise ValueError(f"video_id must look like EPIC's P01_01, got {self.video_id!r}")


def noun_key(category: str) -> str:
    return NOUN_KEYS.get(category, category)


def _timestamp(frame0: int, fps: float) -> str:
    s = frame0 / fps
    return f"{int(s // 3600):02d}:{int(s % 3600 // 60):02d}:{s % 60:05.2f}"


def _pingpong(n: int, length: int) -> list[int]:
    """``length`` indices into ``n`` rendered idle frames, forwards and backwards, ending on ``n - 1``."""
    period = list(range(n)) + list(range(n - 2, 0, -1)) if n > 1 else [0]
    reps = length // len(period) + 2
    seq = period * reps
    end = len(seq) - len(period) + (n - 1) + 1  # the last element is index n - 1 of the last period
    return seq[end - length:end]


def plan_timeline(n_total: int, clip_frames: int, fps: float, config: RecordingConfig,
                  rng: np.random.Generator) -> list[tuple[int, int]]:
    """``[(idle_start, clip_start)]`` of each grasp; the idle stretch runs up to the clip's start."""
    mean_gap = max(config.grasp_every_s * fps - clip_frames, 0.0)
    min_idle = int(round(config.min_idle_s * fps))
    out, pos = [], 0
    while True:
        gap = max(min_idle, int(round(mean_gap * rng.uniform(0.5, 1.5))))
        if pos + gap + clip_frames > n_total:
            break
        out.append((pos, pos + gap))
        pos += gap + clip_frames
    return out


def generate_recording(out, categories, seed: int = 0, formats=("mp4",), config: RecordingConfig = RecordingConfig(),
                       progress: Callable[[str, int, int], None] | None = None, pool_dir=None,
                       pool_formats=("frames",)) -> Path:
    """Write one long recording under ``out`` (see the module docstring); returns ``out``.

    ``pool_dir``: where the pool's clips live (default ``out/clips``); recordings of one seed can share
    it (the clips and their idle frames are rendered once). ``pool_formats``: the clips' own formats
    (``frames`` is always written; add ``mp4`` to build each clip on its own from its video)."""
    import cv2

    from abc_memory.detections.hoa_proto import dump_pickle, encode_frame
    from abc_memory.detections.track import rescale
    from abc_memory.detections.types import FrameDetections, ObjectDetection
    from abc_memory.synth.clips import clip_jpeg_quality, clip_seed, render_clip, render_idle
    from abc_memory.synth.writers import Mp4Writer, frame_name, write_json

    out = Path(out)
    formats = tuple(formats)
    bad = [f for f in formats if f not in FORMATS]
    if bad or not formats:
        raise ValueError(f"recording formats must be some of {FORMATS}, got {formats}")
    cats = [O.check_category(c) for c in categories]
    if not cats:
        raise ValueError("give at least one category")
    ccfg = config.clip
    fps, cw, ch = ccfg.fps, ccfg.width, ccfg.height
    W, H = (config.width, config.height) if config.width else (cw, ch)
    sx, sy = W / cw, H / ch
    n_total = int(round(config.minutes * 60 * fps))
    out.mkdir(parents=True, exist_ok=True)

    # --- the pool: clips (frames + masks) and their idle frames
    pool_root = Path(pool_dir) if pool_dir is not None else out / "clips"
    pool_formats = tuple(dict.fromkeys(("frames", *pool_formats)))
    pool = []
    have = {p.parent.name for p in pool_root.glob("*/*/gt.json")} if pool_root.exists() else set()
    for cat in cats:
        for i in range(config.clips_per_category):
            clip_id = f"{cat}_{i:03d}"
            d = pool_root / cat / clip_id
            complete = (d / "masks.npz").exists() and ("mp4" not in pool_formats or (d / "video.mp4").exists())
            if clip_id not in have or not complete:  # the clip generate_clips(seed) makes
                tmp = pool_root / ".pool-tmp" / clip_id
                render_clip(cat, clip_seed(seed, cat, i), tmp, clip_id, pool_formats, ccfg)
                d.parent.mkdir(parents=True, exist_ok=True)
                if d.exists():
                    import shutil

                    shutil.rmtree(d)
                os.replace(tmp, d)
            pool.append((cat, i, d))
            if progress is not None:
                progress("pool", len(pool), len(cats) * config.clips_per_category)
    rng = np.random.default_rng([int(seed), RECORDING_STREAM])
    order = []  # interleave categories, shuffled within each round
    for i in range(config.clips_per_category):
        rnd = [p for p in pool if p[1] == i]
        order += [rnd[j] for j in rng.permutation(len(rnd))]
    clip_frames = ccfg.n_frames
    timeline = plan_timeline(n_total, clip_frames, fps, config, rng)
    idle_cache: dict[Path, tuple[list[bytes], list]] = {}

    def idle_of(entry):
        """The clip's idle frames (JPEG bytes) and their object boxes, rendered once and kept in the pool."""
        cat, i, d = entry
        if d not in idle_cache:
            meta = d / "idle" / "idle.json"
            n = config.idle_render_frames
            if meta.exists() and json.loads(meta.read_text()).get("frames") == n:
                boxes = json.loads(meta.read_text())["boxes"]
                jpegs = [(d / "idle" / f"idle_{r:04d}.jpg").read_bytes() for r in range(len(boxes))]
            else:
                cs = clip_seed(seed, cat, i)
                frames, boxes = render_idle(cat, cs, n, ccfg)
                q = [int(cv2.IMWRITE_JPEG_QUALITY), clip_jpeg_quality(cs, ccfg)]
                jpegs = [cv2.imencode(".jpg", cv2.cvtColor(f, cv2.COLOR_RGB2BGR), q)[1].tobytes() for f in frames]
                (d / "idle").mkdir(exist_ok=True)
                for r, data in enumerate(jpegs):
                    (d / "idle" / f"idle_{r:04d}.jpg").write_bytes(data)
                write_json(meta, {"frames": n, "boxes": boxes})
            idle_cache[d] = (jpegs, boxes)
        return idle_cache[d]

    # --- what each frame shows: (kind, entry, index) with kind "idle" (index into the idle frames) or "clip"
    grasps = []
    spans = []  # (start, stop, entry, kind)
    for k, (idle_start, clip_start) in enumerate(timeline):
        entry = order[k % len(order)]
        spans.append((idle_start, clip_start, entry, "idle"))
        spans.append((clip_start, clip_start + clip_frames, entry, "clip"))
        grasps.append((k, clip_start, entry))
    tail_entry = order[len(timeline) % len(order)]
    last = spans[-1][1] if spans else 0
    if last < n_total:
        spans.append((last, n_total, tail_entry, "idle"))

    participant = config.video_id.split("_")[0]
    files = {"detections_jsonl": f"detections/{config.video_id}.jsonl",
             "hoa": f"hand-objects/{participant}/{config.video_id}.pkl",
             "epic_csv": "EPIC_100_train.csv", "noun_classes": "EPIC_100_noun_classes.csv",
             "annotations": "annotations.csv", "events": "events.jsonl"}
    mp4 = None
    if "mp4" in formats:
        files["mp4"] = f"{config.video_id}.mp4"
        mp4 = Mp4Writer(out / files["mp4"], fps, W, H)
    frames_dir = None
    if "frames" in formats:
        files["frames"] = f"rgb_frames/{participant}/{config.video_id}"
        frames_dir = out / files["frames"]
        frames_dir.mkdir(parents=True, exist_ok=True)
    tar = None
    if "tar" in formats:
        files["tar"] = f"{config.video_id}.tar"
        tar = tarfile.open(out / (files["tar"] + ".tmp"), "w")  # noqa: SIM115 - closed below
    (out / "detections").mkdir(exist_ok=True)
    jsonl = open(out / (files["detections_jsonl"] + ".tmp"), "w", encoding="utf-8")  # noqa: SIM115
    pkl: list[bytes] = []
    resize = (W, H) != (cw, ch)
    written = 0
    try:
        for start, stop, entry, kind in spans:
            cat, i, d = entry
            if kind == "idle":
                jpegs, boxes = idle_of(entry)
                seq = _pingpong(len(jpegs), stop - start)
                clip_dets = None
            else:
                clip_dets = [json.loads(line) for line in (d / "detections.jsonl").read_text().splitlines()
                             if line.strip()]
            for t in range(start, stop):
                if kind == "idle":
                    r = seq[t - start]
                    data = jpegs[r]
                    objs = tuple(ObjectDetection(tuple(b), 1.0) for b in boxes[r] if b is not None)
                    det = FrameDetections(t, cw, ch, (), objs)
                else:
                    u = t - start
                    data = (d / "frames" / frame_name(u)).read_bytes()
                    det = FrameDetections.from_json({**clip_dets[u], "frame": t})
                if resize:
                    det = rescale(det, W, H)
                bgr = None
                if resize or mp4 is not None:
                    bgr = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
                    if resize:
                        bgr = cv2.resize(bgr, (W, H), interpolation=cv2.INTER_LINEAR)
                        data = cv2.imencode(".jpg", bgr, [int(cv2.IMWRITE_JPEG_QUALITY), 90])[1].tobytes()
                if frames_dir is not None:
                    (frames_dir / frame_name(t)).write_bytes(data)
                if tar is not None:
                    info = tarfile.TarInfo(f"./{frame_name(t)}")
                    info.size, info.mtime, info.mode = len(data), 0, 0o644
                    tar.addfile(info, io.BytesIO(data))
                if mp4 is not None:
                    mp4.write(bgr)
                jsonl.write(det.to_line() + "\n")
                pkl.append(encode_frame(det, config.video_id))
                written += 1
                if progress is not None and written % 1000 == 0:
                    progress("frames", written, n_total)
    finally:
        jsonl.close()
        if mp4 is not None:
            mp4.close()
        if tar is not None:
            tar.close()
    os.replace(out / (files["detections_jsonl"] + ".tmp"), out / files["detections_jsonl"])
    if tar is not None:
        os.replace(out / (files["tar"] + ".tmp"), out / files["tar"])
    dump_pickle(pkl, out / files["hoa"])

    # --- labels and ground truth
    keys = sorted({noun_key(c) for c in cats} | set(DISTRACTOR_NOUNS))
    class_of = {k: n for n, k in enumerate(keys)}
    with open(out / files["noun_classes"], "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["id", "key", "instances", "category"])
        for k in keys:
            w.writerow([class_of[k], k, f"['{k}']", "synthetic"])
    epic_rows, plain_rows, events = [], [], []
    for k, clip_start, (cat, _i, d) in grasps:
        gt = json.loads((d / "gt.json").read_text())
        key = noun_key(cat)
        words = " ".join(reversed(key.split(":")))
        clip_stop = clip_start + clip_frames - 1
        # EPIC style: a "take" over the clip, and a "put down" that overlaps its end (EPIC's actions overlap)
        for n, (verb, a, b) in enumerate([("take", clip_start, clip_stop),
                                         ("put-down", clip_stop - 10, min(n_total - 1, clip_stop + 15))]):
            epic_rows.append([f"{config.video_id}_{2 * k + n}", participant, config.video_id,
                              _timestamp(a, fps), _timestamp(a, fps), _timestamp(b, fps), a + 1, b + 1,
                              f"{verb.replace('-', ' ')} {words}", verb, 0 if verb == "take" else 1, key,
                              class_of[key], f"['{key}']", f"[{class_of[key]}]"])
        plain_rows.append([config.video_id, clip_start, clip_stop, cat])
        for ev in gt["contact_events"]:
            events.append({"grasp": k, "category": cat, "side": ev["side"], "clip": os.path.relpath(d, out),
                           "clip_id": gt["clip_id"], "offset": clip_start,
                           "frame_contact": clip_start + int(ev["start_frame"]),
                           "clip_frame_contact": int(ev["start_frame"]), "clip_frames": clip_frames,
                           "scale": [sx, sy]})
    for m, (idle_start, clip_start) in enumerate(timeline[::3]):  # idle-time actions without contact in view
        noun = DISTRACTOR_NOUNS[m % len(DISTRACTOR_NOUNS)]
        a, b = idle_start, max(idle_start, min(clip_start - 1, idle_start + int(2 * fps)))
        epic_rows.append([f"{config.video_id}_i{m}", participant, config.video_id, _timestamp(a, fps),
                          _timestamp(a, fps), _timestamp(b, fps), a + 1, b + 1, f"turn {noun}", "turn", 2, noun,
                          class_of[noun], f"['{noun}']", f"[{class_of[noun]}]"])
    epic_rows.sort(key=lambda r: (r[6], r[7]))
    with open(out / files["epic_csv"], "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(EPIC_HEADER)
        w.writerows(epic_rows)
    with open(out / files["annotations"], "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["video", "start_frame", "stop_frame", "category"])
        w.writerows(plain_rows)
    (out / files["events"]).write_text("".join(json.dumps(e) + "\n" for e in events))
    meta = {"kind": "recording", "video_id": config.video_id, "fps": fps, "width": W, "height": H,
            "clip_width": cw, "clip_height": ch, "frames": n_total, "minutes": config.minutes,
            "seconds": round(n_total / fps, 3), "grasps": len(grasps), "grasp_every_s": config.grasp_every_s,
            "categories": cats, "clips_per_category": config.clips_per_category, "seed": int(seed),
            "formats": [f for f in FORMATS if f in formats], "files": files,
            "mean_grasp_interval_s": round(n_total / fps / max(1, len(grasps)), 2),
            "pool": [os.path.relpath(d, out) for _, _, d in pool]}
    write_json(out / "recording.json", meta)
    if (pool_root / ".pool-tmp").exists():
        import shutil

        shutil.rmtree(pool_root / ".pool-tmp", ignore_errors=True)
    return out


def load_events(recording: str | Path) -> list[dict]:
    """The ground-truth grasps of a recording (``events.jsonl``)."""
    return [json.loads(line) for line in (Path(recording) / "events.jsonl").read_text().splitlines() if line]


def frame_to_clip(event: dict, frame: int) -> int:
    """The clip frame a recording frame of ``event``'s clip shows."""
    return int(frame) - int(event["offset"])


def score_record(record: dict, events: list[dict], recording: str | Path, cache: dict | None = None) -> dict | None:
    """``{"event", "hit", "points_in"}`` of a record against the grasp whose clip holds its clear frame,
    or None when the record matches no grasp (its F_j is in no clip of the recording)."""
    from abc_memory.synth.gt import load_clip_gt

    fj = int(record["frame_contact"])
    ev = next((e for e in events if e["offset"] <= fj < e["offset"] + e["clip_frames"]
               and e["side"] == record["hand_side"]), None)
    if ev is None:
        return None
    cache = {} if cache is None else cache
    if ev["clip"] not in cache:
        cache[ev["clip"]] = load_clip_gt(Path(recording) / ev["clip"])
    gt = cache[ev["clip"]]
    u = frame_to_clip(ev, record["frame_clear"])
    if not 0 <= u < ev["clip_frames"]:
        return {"event": ev, "hit": False, "points_in": 0, "points": len(record["contact_points"])}
    mask = np.asarray(gt.affordance_mask(u)).astype(bool)
    sx, sy = ev["scale"]
    ox, oy = record["crop_box"][0], record["crop_box"][1]

    def inside(x, y):
        xi, yi = int(math.floor((x + ox) / sx)), int(math.floor((y + oy) / sy))
        return 0 <= yi < mask.shape[0] and 0 <= xi < mask.shape[1] and bool(mask[yi, xi])

    mx, my = record["contact_mean"]
    pts = [inside(x, y) for x, y in record["contact_points"]]
    return {"event": ev, "hit": inside(mx, my), "points_in": sum(pts), "points": len(pts)}
