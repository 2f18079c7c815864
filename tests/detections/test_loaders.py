"""Detection files (JSON Lines, EPIC HOA pickles), hand-object matching, the dispatcher."""

from __future__ import annotations

import json
import os
import pickle

import pytest

from abc_memory.detections import DETECTOR_IDS, load_detections, match_hands_to_objects
from abc_memory.detections.hoa_proto import dump_pickle, encode_frame
from abc_memory.detections.jsonl import dump_jsonl
from abc_memory.detections.loaders import load_hoa, load_jsonl
from abc_memory.detections.matching import MatchConfig
from abc_memory.detections.types import FrameDetections, HandDetection, ObjectDetection
from abc_memory.errors import InputError


def sample(frame: int, w: int = 456, h: int = 256) -> FrameDetections:
    hand = HandDetection(
        box=(100, 100, 160, 180), score=0.9, side="right", state="portable_object", offset=(80, -20)
    )
    other = HandDetection(box=(300, 120, 340, 200), score=0.8, side="left", state="no_contact")
    objs = (
        ObjectDetection(box=(200, 90, 260, 130), score=0.7),
        ObjectDetection(box=(110, 110, 150, 170), score=0.6),
    )
    return FrameDetections(frame=frame, width=w, height=h, hands=(hand, other), objects=objs)


# ---- JSON Lines ----


def test_jsonl_roundtrip(tmp_path):
    dets = {f: sample(f) for f in (0, 3, 7)}
    p = dump_jsonl(dets, tmp_path / "d.jsonl")
    back = load_jsonl(p)
    assert sorted(back) == [0, 3, 7]
    assert back[3].hands[0].box == (100, 100, 160, 180) and back[3].hands[0].offset == (80, -20)
    assert back[7].objects[1].score == pytest.approx(0.6)


@pytest.mark.parametrize(
    "line, needle",
    [
        ("{not json", "not valid JSON"),
        ('{"width": 10, "height": 10}', "missing field 'frame'"),
        (
            '{"frame": 1, "width": 10, "height": 10, "hands": [{"box": [5, 5, 1, 1], "side": "left", '
            '"state": "no_contact"}]}',
            "x2 < x1",
        ),
        ('{"frame": 1, "width": 10, "height": 10, "objects": [{"box": [1, 2, 3]}]}', "4 numbers"),
        (
            '{"frame": 1, "width": 10, "height": 10, "hands": [{"box": [1, 1, 2, 2], "side": "up", '
            '"state": "no_contact"}]}',
            "side",
        ),
        (
            '{"frame": 1, "width": 10, "height": 10, "objects": [{"box": [1, 1, 2, 2], "score": Infinity}]}',
            "non-finite",
        ),
        ('{"frame": 0, "width": 0, "height": 10}', "width and height"),
    ],
)
def test_jsonl_errors_name_file_and_line(tmp_path, line, needle):
    p = tmp_path / "d.jsonl"
    p.write_text(sample(0).to_line() + "\n\n" + line + "\n")
    with pytest.raises(InputError) as e:
        load_jsonl(p)
    assert f"{p}:3:" in str(e.value) and needle in str(e.value)


def test_jsonl_empty_and_duplicate(tmp_path):
    p = tmp_path / "d.jsonl"
    p.write_text("")
    with pytest.raises(InputError, match="no detections"):
        load_jsonl(p)
    p.write_text(sample(2).to_line() + "\n" + sample(2).to_line() + "\n")
    with pytest.raises(InputError, match=r":2: frame 2 appears twice"):
        load_jsonl(p)
    with pytest.raises(InputError, match="cannot read"):
        load_jsonl(tmp_path / "nope.jsonl")


# ---- EPIC HOA pickles ----


def write_epic(root, video_id="P01_01", frames=(0, 1, 2)):
    msgs = [encode_frame(sample(f), video_id) for f in frames]
    path = root / video_id.split("_")[0] / f"{video_id}.pkl"
    dump_pickle(msgs, path)
    return path


def test_hoa_layouts_and_scaling(tmp_path):
    path = write_epic(tmp_path)
    for args in [(path, None), (tmp_path, "P01_01"), (path.parent, "P01_01")]:
        dets = load_hoa(args[0], video_id=args[1])
        assert sorted(dets) == [0, 1, 2]
        assert dets[1].hands[0].box == pytest.approx((100, 100, 160, 180), abs=1e-3)
    # scaled to a 912x512 frame source: every coordinate doubles
    big = load_hoa(path, width=912, height=512)
    assert big[0].hands[0].box == pytest.approx((200, 200, 320, 360), abs=1e-2)
    assert big[0].hands[0].offset == pytest.approx((160, -40), abs=1e-2)
    assert (big[0].width, big[0].height) == (912, 512)
    assert big[0].hands[0].state == "portable_object" and big[0].hands[1].side == "left"
    with pytest.raises(InputError, match="video id"):
        load_hoa(tmp_path)
    with pytest.raises(InputError, match="P02_01.pkl"):
        load_hoa(tmp_path, video_id="P02_01")


def test_hoa_wrong_video_and_bad_message(tmp_path):
    p = tmp_path / "P01_02.pkl"
    dump_pickle([encode_frame(sample(0), "P01_01")], p)
    with pytest.raises(InputError, match="belongs to video 'P01_01'"):
        load_hoa(p)
    dump_pickle([b"\xff\xff\xff garbage"], p)
    with pytest.raises(InputError, match="message 0"):
        load_hoa(p)


class _Hostile:
    def __init__(self, fn, arg):
        self.fn, self.arg = fn, arg

    def __reduce__(self):
        return (self.fn, (self.arg,))


@pytest.mark.parametrize("how", ["os.system", "eval"])
def test_hostile_pickle_runs_nothing(tmp_path, how):
    marker = tmp_path / "pwned"
    if how == "os.system":
        payload = _Hostile(os.system, f"touch {marker}")
    else:
        payload = _Hostile(eval, f"open({str(marker)!r}, 'w').write('x')")
    p = tmp_path / "P01_01.pkl"
    p.write_bytes(pickle.dumps([payload], protocol=4))
    with pytest.raises(InputError) as e:
        load_hoa(p)
    assert "P01_01.pkl" in str(e.value) and "refused" in str(e.value)
    assert not marker.exists()


# ---- matching ----


def test_match_uses_offset():
    det = sample(0)
    pairs = match_hands_to_objects(det)
    assert len(pairs) == 2
    # hand centre (130, 140) + offset (80, -20) = (210, 120): the first object, although the
    # second overlaps the hand
    assert pairs[0][1] == det.objects[0]
    assert pairs[1][1] is None  # no contact


def test_match_falls_back_to_overlap_and_handles_no_objects():
    hand = HandDetection(box=(100, 100, 160, 180), score=0.9, side="right", state="stationary_object")
    far = ObjectDetection(box=(0, 0, 20, 20), score=0.9)
    over = ObjectDetection(box=(140, 150, 400, 250), score=0.5)  # centre far away, overlaps the hand
    det = FrameDetections(frame=0, width=456, height=256, hands=(hand,), objects=(far, over))
    assert match_hands_to_objects(det)[0][1] == over
    assert match_hands_to_objects(FrameDetections(0, 456, 256, (hand,), ()))[0][1] is None
    # thresholds drop candidates
    assert match_hands_to_objects(det, MatchConfig(object_threshold=0.6))[0][1] == far
    assert match_hands_to_objects(det, MatchConfig(hand_threshold=0.95))[0][1] is None


# ---- dispatcher ----


def test_load_detections_dispatch(tmp_path):
    jp = dump_jsonl({f: sample(f, 456, 256) for f in range(3)}, tmp_path / "d.jsonl")
    same = load_detections("jsonl", jp, 456, 256)
    assert same[0].hands[0].box == (100, 100, 160, 180)
    half = load_detections("jsonl", jp, 228, 128, n_frames=3)
    assert half[0].hands[0].box == pytest.approx((50, 50, 80, 90)) and half[0].width == 228
    with pytest.raises(InputError, match="frame 2 but the frames source has 2"):
        load_detections("jsonl", jp, 456, 256, n_frames=2)
    hp = write_epic(tmp_path)
    assert sorted(load_detections("hoa", hp, 456, 256, n_frames=3)) == [0, 1, 2]
    with pytest.raises(InputError, match="unknown detections kind"):
        load_detections("yolo", jp, 1, 1)
    assert set(DETECTOR_IDS) >= {"jsonl", "hoa", "builtin"}
    assert len(set(DETECTOR_IDS.values())) == len(DETECTOR_IDS)
    json.dumps(DETECTOR_IDS)
