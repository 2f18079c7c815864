"""Long recordings: the memory of a recording is the memory of its clips, from any container, with per-event
labels, in bounded memory; damage costs only the events that need the damaged frames; builds resume."""

from __future__ import annotations

import csv
import json
import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest

from abc_memory.build import (
    SourceSpec,
    build,
    build_clip,
    build_into_store,
    labels_for,
    open_annotations,
)
from abc_memory.encoders import get_encoder
from abc_memory.errors import UserError
from abc_memory.store import MemoryStore


@pytest.fixture(scope="module")
def rec(request) -> Path:
    from tests.support.longrec import recording

    return recording(request.config.cache.mkdir("robo-abc-long-recording"))


@pytest.fixture(scope="module")
def enc():
    return get_encoder("default")


@pytest.fixture(scope="module")
def events(rec):
    return [json.loads(line) for line in (rec / "events.jsonl").read_text().splitlines()]


def _frames(rec: Path) -> Path:
    return rec / "rgb_frames" / "P90" / "P90_01"


def _by_grasp(records, events):
    out = {}
    for r in records:
        ev = next(e for e in events if e["offset"] <= r["frame_contact"] < e["offset"] + e["clip_frames"])
        out[ev["grasp"]] = r
    return out


@pytest.fixture(scope="module")
def clip_memory(rec, events, enc):
    """Each grasp's clip built on its own with its own detections file (the reference for the long builds)."""
    out = {}
    for detector in ("jsonl", "hoa"):
        for ev in events:
            d = rec / ev["clip"]
            res = build_clip(SourceSpec(d / "frames", d), ev["category"], detector=detector, encoder=enc)
            assert len(res.records) == 1, res.rejects
            out[detector, ev["grasp"]] = res.records[0]
    return out


@pytest.mark.parametrize("media,detector,dets", [
    ("rgb_frames/P90/P90_01", "jsonl", "detections/P90_01.jsonl"),
    ("P90_01.tar", "hoa", "hand-objects"),
])
def test_long_recording_gives_the_memory_of_its_clips(rec, events, enc, clip_memory, media, detector, dets):
    ann = open_annotations(rec / "annotations.csv", nouns="all")
    spec = SourceSpec(rec / media)
    res = build_clip(spec, labels=labels_for(ann, spec), detector=detector, detections_path=rec / dets, encoder=enc)
    assert res.rejects == [] and len(res.records) == len(events) >= 4
    got = _by_grasp(res.records, events)
    for ev in events:
        a, b = got[ev["grasp"]], clip_memory[detector, ev["grasp"]]
        assert a["category"] == ev["category"]  # from the annotation segment, not the file
        assert a["frame_contact"] - ev["offset"] == b["frame_contact"]
        assert a["frame_clear"] - ev["offset"] == b["frame_clear"]
        assert a["crop"] == b["crop"] and a["crop_box"] == b["crop_box"]
        assert np.abs(np.array(a["contact_points"]) - np.array(b["contact_points"])).max() <= 0.5
        assert np.abs(np.array(a["contact_mean"]) - np.array(b["contact_mean"])).max() <= 0.5
        assert np.allclose(a["embedding"], b["embedding"])
    # only the events' windows were decoded, never more than one window held
    frames = json.loads((rec / "recording.json").read_text())["frames"]
    assert res.read["frames_decoded"] <= len(events) * 46 < frames
    assert res.read["peak_frames_held"] <= 46


def test_epic_layout_tree_segment_folder_labels_by_noun(rec, events, enc, tmp_path):
    """rgb_frames/P90/P90_01 holding a segment of the video's frame numbers, hand-objects/P90/P90_01.pkl and
    EPIC_100_train.csv: records labelled by noun, frames the folder lacks reported (not fatal)."""
    epic = tmp_path / "EPIC-KITCHENS"
    seg = epic / "rgb_frames" / "P90" / "P90_01"
    seg.mkdir(parents=True)
    first, last = events[0]["offset"] + 1, events[2]["offset"] + 89  # 1-based numbers: grasps 0..2 inside
    for n in range(first, last + 1):
        shutil.copy(_frames(rec) / f"frame_{n:010d}.jpg", seg / f"frame_{n:010d}.jpg")
    shutil.copytree(rec / "hand-objects", epic / "hand-objects")
    for f in ("EPIC_100_train.csv", "EPIC_100_noun_classes.csv"):
        shutil.copy(rec / f, epic / f)
    summary = build([seg], tmp_path / "store", annotations=open_annotations(epic / "EPIC_100_train.csv"),
                    detector="hoa", detections=epic / "hand-objects", progress=False)
    store = MemoryStore.open(tmp_path / "store")
    rows = store.sql("SELECT category, frame_contact FROM memory_light ORDER BY frame_contact").to_pylist()
    kept = [e for e in events[:3] if e["category"] != "mug"]  # mug is not among the paper's categories
    assert [r["category"] for r in rows] == [e["category"] for e in kept]
    assert [r["frame_contact"] for r in rows] == [e["frame_contact"] for e in kept]
    rej = store.sql("SELECT stage, reason, frame, detail FROM rejects ORDER BY frame").to_pylist()
    reasons = {(r["stage"], r["reason"]) for r in rej}
    assert ("detections", "frames_missing") in reasons and ("labels", "noun_not_kept") in reasons
    missing = next(r for r in rej if r["reason"] == "frames_missing")
    assert missing["frame"] == 0 and f"holds {last - first + 1}" in missing["detail"]
    # the event after the segment has no frames there: rejected, not fatal
    assert ("decode", "contact_frame_missing") in reasons
    assert summary.accepted == len(kept) and summary.clips_rejected == 0
    src = store.sql("SELECT category, labels_hash, records FROM sources").to_pylist()
    assert src == [{"category": "(annotations)", "labels_hash": src[0]["labels_hash"], "records": len(kept)}]
    assert src[0]["labels_hash"]


def test_the_same_frames_from_a_tar_and_from_a_folder(rec, enc):
    ann = open_annotations(rec / "EPIC_100_train.csv", nouns="all")
    out = []
    for media in ("rgb_frames/P90/P90_01", "P90_01.tar"):
        spec = SourceSpec(rec / media)
        res = build_clip(spec, labels=labels_for(ann, spec), detector="hoa", detections_path=rec / "hand-objects",
                         encoder=enc)
        out.append([(r["category"], r["frame_clear"], r["crop"], r["contact_points"]) for r in res.records])
    assert out[0] == out[1] and len(out[0]) >= 4


def test_every_sixth_frame_folder_anchors_contact_on_held_frames(rec, events, enc, tmp_path):
    sub = tmp_path / "P90_01"
    sub.mkdir()
    for n in range(1, 901, 6):
        shutil.copy(_frames(rec) / f"frame_{n:010d}.jpg", sub / f"frame_{n:010d}.jpg")
    res = build_clip(SourceSpec(sub), "thing", detector="jsonl", detections_path=rec / "detections" / "P90_01.jsonl",
                     encoder=enc)
    assert res.frames == 150
    assert [r["reason"] for r in res.rejects if r["stage"] == "detections"] == ["frames_missing"]
    # every grasp still gives an event: its F_j is the first held frame of its contact run
    fjs = sorted(r["frame_contact"] for r in res.records) + sorted(
        r["frame"] for r in res.rejects if r["stage"] not in ("detections",))
    assert len(fjs) == len(events)
    for fj, ev in zip(sorted(fjs), events):
        assert fj % 6 == 0 and 0 <= fj - ev["frame_contact"] < 6
    assert len(res.records) >= 2


def test_truncated_video_keeps_the_events_before_the_damage(rec, events, enc, tmp_path):
    avi = tmp_path / "P90_01.avi"
    w = cv2.VideoWriter(str(avi), cv2.VideoWriter_fourcc(*"MJPG"), 30.0, (456, 256))
    for n in range(1, 901):
        w.write(cv2.imread(str(_frames(rec) / f"frame_{n:010d}.jpg")))
    w.release()
    cut_at = events[2]["offset"] + 20  # a frame in the third grasp's clip, before its contact
    data = avi.read_bytes()
    # cut in the middle of that frame's chunk ('00dc' + size): frames differ in size (a plain wooden
    # table compresses far better than a busy print), so a cut in proportion to the frame count misses it
    pos = data.index(b"00dc")
    while data[pos + 8 : pos + 10] != b"\xff\xd8":  # the first frame chunk (a JPEG), not the header's index
        pos = data.index(b"00dc", pos + 4)
    for _ in range(cut_at):
        size = int.from_bytes(data[pos + 4 : pos + 8], "little")
        pos += 8 + size + (size & 1)
    assert data[pos : pos + 4] == b"00dc"
    avi.write_bytes(data[: pos + 8 + int.from_bytes(data[pos + 4 : pos + 8], "little") // 2])
    res = build_clip(SourceSpec(avi), "thing", detector="jsonl", detections_path=rec / "detections" / "P90_01.jsonl",
                     encoder=enc)
    before = [e for e in events if e["frame_contact"] < cut_at - 2]
    assert len(res.records) == len(before) >= 2
    bad = [r for r in res.rejects if r["reason"] == "decode_error"]
    assert len(bad) == len(events) - len(before)
    assert all(abs(r["frame"] - cut_at) <= 3 for r in bad), bad  # the frame where decoding failed
    assert all("P90_01.avi" in r["detail"] and "F_j=" in r["detail"] for r in bad)


def test_both_hands_and_many_objects_each_event_its_own_record(rec, events, enc, tmp_path):
    """A second hand holding the same object (and an idle third hand, more objects): one record per hand."""
    from abc_memory.detections.types import FrameDetections, HandDetection, ObjectDetection

    ev = events[0]
    d = rec / ev["clip"]
    lines = []
    for line in (d / "detections.jsonl").read_text().splitlines():
        det = FrameDetections.from_json(json.loads(line))
        extra = []
        for h in det.hands:
            other = "left" if h.side == "right" else "right"
            extra.append(HandDetection(h.box, 0.9, other, h.state, h.offset))
        idle = HandDetection((5.0, 200.0, 40.0, 250.0), 0.95, "left", "no_contact")
        objs = det.objects + (ObjectDetection((400.0, 10.0, 450.0, 60.0), 0.9),)
        lines.append(FrameDetections(det.frame, det.width, det.height, det.hands + tuple(extra) + (idle,),
                                     objs).to_line())
    p = tmp_path / "two_hands.jsonl"
    p.write_text("\n".join(lines) + "\n")
    res = build_clip(SourceSpec(d / "frames", d), ev["category"], detector="jsonl", detections_path=p, encoder=enc)
    assert res.events_found == 2 and len(res.records) == 2
    assert sorted(r["hand_side"] for r in res.records) == ["left", "right"]
    assert len({r["id"] for r in res.records}) == 2  # two records, not one stored twice


def test_batches_and_resume_after_a_kill(rec, events, enc, tmp_path):
    """Commit every event; a build killed after its second batch resumes there and redoes nothing."""
    ann = open_annotations(rec / "annotations.csv", nouns="all")
    spec = SourceSpec(_frames(rec))
    dets = rec / "detections" / "P90_01.jsonl"
    lab = labels_for(ann, spec)
    full = build_clip(spec, labels=lab, detector="jsonl", detections_path=dets, encoder=enc)

    store = MemoryStore.create(tmp_path / "s", encoder_id=enc.id, embedding_dim=enc.dim)

    class Killed(Exception):
        pass

    commits = []
    real_append = store.append

    def dying_append(*a, **kw):  # the process dies before its third commit
        if len(commits) == 2:
            raise Killed
        commits.append(kw.get("progress"))
        return real_append(*a, **kw)

    store.append = dying_append
    with pytest.raises(Killed):
        build_into_store(store, spec, labels=lab, detector="jsonl", detections_path=dets, encoder=enc, batch_events=1)
    store = MemoryStore.open(tmp_path / "s", readonly=False)
    assert store.count() == 2 and not store.sql("SELECT * FROM sources").num_rows
    prog = store.sql("SELECT upto_frame, events_done, records FROM progress ORDER BY upto_frame").to_pylist()
    assert [p["records"] for p in prog] == [1, 2] and [p["events_done"] for p in prog] == [1, 2]
    seen = [None, prog[-1]["upto_frame"]]
    calls = []
    import abc_memory.build as B

    real = B.build_clip

    def spy(*a, **kw):
        calls.append(kw["resume_from"])
        return real(*a, **kw)

    B.build_clip = spy
    try:
        res, totals = build_into_store(store, spec, labels=lab, detector="jsonl", detections_path=dets, encoder=enc,
                                       batch_events=1)
    finally:
        B.build_clip = real
    assert calls == [seen[1]] and totals["resumed_from"] == seen[1]
    assert totals["skipped"] == 0  # nothing committed before was built again
    got = store.sql("SELECT id FROM memory ORDER BY id").column("id").to_pylist()
    assert got == sorted(r["id"] for r in full.records)
    src = store.sql("SELECT records, events FROM sources").to_pylist()
    assert src == [{"records": len(full.records), "events": full.events_found}]
    # built: a third call does nothing
    s2 = build([spec.path], tmp_path / "s", annotations=ann, detector="jsonl", detections=dets, progress=False)
    assert s2.clips_skipped == 1 and store.count() == len(full.records)


def test_built_in_detector_over_a_long_recording(rec, events, enc):
    from abc_memory.detections.builtin import BuiltinDetectorConfig

    spec = SourceSpec(rec / "P90_01.mp4")
    res = build_clip(spec, "thing", detector="builtin", encoder=enc,
                     builtin_config=BuiltinDetectorConfig(span_max_frames=150))
    # one span per grasp (cut at the scene changes between takes). Each grasp found lies near its contact
    # frame; how many are found is the built-in detector's yield on the generator's own skin and scene
    # model (measured once: 1 of 4 here, 8 frames early; benchmarks/results/extraction_seed1_builtin.md
    # has the detector at scale)
    fjs = sorted(r["frame_contact"] for r in res.records)
    assert len(fjs) >= 1, res.rejects
    for fj in fjs:
        assert min(abs(fj - e["frame_contact"]) for e in events) <= 10
    assert res.read["frames_decoded_detector"] == 900
    assert res.read["peak_frames_held"] <= 46


def test_bad_build_requests(rec, tmp_path):
    with pytest.raises(UserError, match="not both"):
        build_clip(SourceSpec(_frames(rec)), "cup", labels=object(), detector="jsonl")
    other = tmp_path / "P77_01"
    shutil.copytree(rec / ev_clip_frames(rec), other)
    # EPIC's CSV covers many videos; a source it does not cover is named before anything is built
    with pytest.raises(UserError, match=r"no annotated segment for .*P77_01 \(looked for video P77_01"):
        build([other], tmp_path / "s", annotations=open_annotations(rec / "EPIC_100_train.csv"), detector="jsonl",
              detections=rec / "detections", progress=False)
    # a plain file names the videos being built: a row for another one is a typo, named by its line
    with pytest.raises(UserError, match=r"annotations.csv:2: column 'video': video 'P90_01' is not among"):
        build([other], tmp_path / "s", annotations=open_annotations(rec / "annotations.csv"), detector="jsonl",
              detections=rec / "detections", progress=False)
    assert not (tmp_path / "s").exists()  # nothing written


def ev_clip_frames(rec: Path) -> str:
    return next(p for p in (rec / "clips").glob("*/*/frames")).relative_to(rec).as_posix()


def test_annotation_csv_rows_as_published(rec):
    rows = list(csv.DictReader(open(rec / "EPIC_100_train.csv")))
    assert list(rows[0]) == ["narration_id", "participant_id", "video_id", "narration_timestamp",
                             "start_timestamp", "stop_timestamp", "start_frame", "stop_frame", "narration", "verb",
                             "verb_class", "noun", "noun_class", "all_nouns", "all_noun_classes"]
