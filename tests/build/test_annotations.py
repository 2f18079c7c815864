"""Per-event labels: EPIC-KITCHENS-100 action CSVs as published, the plain per-segment format, the noun rule,
and one-line errors for bad files."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from abc_memory.errors import InputError, UserError
from abc_memory.labels import PAPER_CATEGORIES, category_of_noun, load_annotations, parse_nouns, source_names

EPIC_HEADER = ("narration_id,participant_id,video_id,narration_timestamp,start_timestamp,stop_timestamp,"
               "start_frame,stop_frame,narration,verb,verb_class,noun,noun_class,all_nouns,all_noun_classes")


def _epic_row(k, video, a, b, noun, cls, verb="take"):
    return (f'{video}_{k},{video.split("_")[0]},{video},00:00:01.00,00:00:01.00,00:00:02.00,{a},{b},'
            f'{verb} {noun},{verb},0,{noun},{cls},"[\'{noun}\']",[{cls}]')


def test_noun_rule():
    assert category_of_noun("board:chopping") == "chopping_board"
    assert category_of_noun("glass:wine") == "wine_glass"
    assert category_of_noun("handle:door") == "door_handle"
    assert category_of_noun("Knife") == "knife"
    assert category_of_noun("liquid:washing:up") == "up_washing_liquid"
    assert category_of_noun("salt & pepper") == "salt_pepper"
    with pytest.raises(ValueError):
        category_of_noun(":::")
    assert parse_nouns(None) == frozenset(PAPER_CATEGORIES) and parse_nouns("all") is None
    assert parse_nouns("board:chopping, cup") == {"chopping_board", "cup"}


def test_epic_csv_as_published_with_noun_vocabulary_and_overlaps(tmp_path):
    (tmp_path / "EPIC_100_noun_classes.csv").write_text(
        "id,key,instances,category\n0,cup,\"['cup']\",crockery\n1,board:chopping,\"['board:chopping']\",utensils\n"
        "2,tap,\"['tap']\",appliances\n")
    rows = [_epic_row(0, "P01_01", 8, 202, "cup", 0), _epic_row(1, "P01_01", 150, 400, "board", 1, "hold"),
            _epic_row(2, "P01_01", 500, 600, "tap", 2), _epic_row(0, "P02_03", 1, 50, "cup", 0)]
    p = tmp_path / "EPIC_100_train.csv"
    p.write_text(EPIC_HEADER + "\n" + "\n".join(rows) + "\n")
    ann = load_annotations(p, kept=None)
    assert ann.fmt == "epic" and sorted(ann.by_video) == ["P01_01", "P02_03"]
    lab = ann.for_source(source_names("/data/P01/P01_01.MP4"), "P01_01.MP4")
    # 1-based EPIC frames -> 0-based: start_frame 8 is index 7
    assert lab.label(7).category == "cup" and lab.label(6).reason == "outside_segments"
    # the noun comes from noun_class through the vocabulary ("board" -> board:chopping)
    assert lab.label(300).category == "chopping_board"
    # overlapping actions (as EPIC's are): the one that started last wins
    d = lab.label(160)
    assert d.category == "chopping_board" and d.segment.line == 3
    kept = load_annotations(p, kept=parse_nouns("cup")).for_source(["P01_01"], "x")
    assert kept.label(160).category == "cup"  # only the kept noun's segment counts
    no = kept.label(550)
    assert no.category is None and no.reason == "noun_not_kept" and "tap" in no.detail
    assert kept.hash() != lab.hash()  # the kept nouns are part of what labels depend on


def test_plain_format_csv_and_jsonl(tmp_path):
    c = tmp_path / "seg.csv"
    c.write_text("video,start_frame,stop_frame,category\nclipA,0,10,Mug\nclipA,11,20,board:chopping\n")
    ann = load_annotations(c)
    lab = ann.for_source(["clipA"], "clipA")
    assert ann.fmt == "plain" and lab.label(0).category == "mug" and lab.label(20).category == "chopping_board"
    assert lab.label(21).reason == "outside_segments"
    j = tmp_path / "seg.jsonl"
    j.write_text("\n".join(json.dumps(r) for r in [
        {"video": "v1", "start_frame": 5, "stop_frame": 9, "category": "cup"},
        {"video": "v2", "start_frame": 0, "stop_frame": 3, "category": "knife", "note": "extra fields are fine"},
    ]) + "\n")
    ann = load_annotations(j, kept=None)
    assert ann.for_source(["v2"], "v2").label(3).category == "knife"
    ann.check_known([["v1"], ["v2", "x"]])
    with pytest.raises(InputError, match=r"seg.jsonl:2: column 'video': video 'v2' is not among"):
        ann.check_known([["v1"]])
    col = tmp_path / "by_path.csv"
    col.write_text("clip_path,start_frame,stop_frame,category\n/data/a.mp4,0,9,cup\n")
    assert load_annotations(col, video_column="clip_path").for_source(source_names("/data/a.mp4"), "a").label(
        4).category == "cup"


@pytest.mark.parametrize("text,message", [
    ("video,start_frame,category\nv,1,cup\n", r"x.csv: missing column\(s\) stop_frame for a plain segments file"),
    (EPIC_HEADER.replace(",stop_frame", "") + "\n", r"missing column\(s\) stop_frame for an EPIC-KITCHENS-100"),
    ("video,start_frame,stop_frame,category\nv,1,2.5,cup\n", r"x.csv:2: column 'stop_frame': '2.5' is not an integer"),
    ("video,start_frame,stop_frame,category\nv,ten,20,cup\n", r"x.csv:2: column 'start_frame': 'ten' is not an"),
    ("video,start_frame,stop_frame,category\nv,9,3,cup\n", r"x.csv:2: column 'stop_frame': 3 < start_frame 9"),
    ("video,start_frame,stop_frame,category\nv,0,10,cup\nw,0,5,cup\nv,10,12,mug\n",
     r"x.csv:4: segment 10-12 of video 'v' overlaps line 2 \(0-10\)"),
    ("video,start_frame,stop_frame,category\nv,-1,3,cup\n", r"x.csv:2: column 'start_frame': -1 < 0"),
    ("video,start_frame,stop_frame,category\nv,1,3\n", r"x.csv:2: 3 cells, the header has 4 columns"),
    ("video,start_frame,stop_frame,category\n,1,3,cup\n", r"x.csv:2: column 'video' is empty"),
    ("", r"x.csv: no annotations \(the file is empty\)"),
    ("video,start_frame,stop_frame,category\n", r"x.csv: no annotations \(a header and no rows\)"),
    (EPIC_HEADER + "\n" + _epic_row(0, "P01_01", 0, 5, "cup", 0) + "\n", r"x.csv:2: column 'start_frame': 0: EPIC"),
])
def test_bad_annotation_files_are_one_line_errors(tmp_path, text, message):
    p = tmp_path / "x.csv"
    p.write_text(text)
    with pytest.raises(InputError, match=message) as e:
        load_annotations(p)
    assert "\n" not in str(e.value)


def test_epic_noun_class_missing_from_the_vocabulary(tmp_path):
    (tmp_path / "EPIC_100_noun_classes.csv").write_text("id,key,instances,category\n0,cup,x,y\n")
    p = tmp_path / "EPIC_100_train.csv"
    p.write_text(EPIC_HEADER + "\n" + _epic_row(0, "P01_01", 1, 5, "pan", 7) + "\n")
    with pytest.raises(InputError, match=r"EPIC_100_train.csv:2: column 'noun_class': class 7 is not in the noun"):
        load_annotations(p)
    (tmp_path / "EPIC_100_noun_classes.csv").unlink()
    assert load_annotations(p, kept=None).for_source(["P01_01"], "x").label(2).category == "pan"  # the noun column


def test_cli_bad_annotations_one_line_nothing_written(tmp_path):
    clip = tmp_path / "P01_01"
    clip.mkdir()
    import cv2
    import numpy as np

    cv2.imwrite(str(clip / "frame_0000000001.jpg"), np.zeros((16, 16, 3), np.uint8))
    bad = tmp_path / "seg.csv"
    bad.write_text("video,start_frame,stop_frame,category\nP01_01,5,x,cup\n")
    r = subprocess.run([sys.executable, "-m", "robo_abc", "build", str(clip), "--annotations", str(bad),
                        "--store", str(tmp_path / "store"), "--detector", "jsonl", "--detections",
                        str(tmp_path)], capture_output=True, text=True)
    assert r.returncode != 0 and "Traceback" not in r.stderr
    lines = [line for line in r.stderr.splitlines() if line.strip()]
    assert len(lines) == 1 and "seg.csv:2: column 'stop_frame': 'x' is not an integer" in lines[0]
    assert not (tmp_path / "store").exists()
    r = subprocess.run([sys.executable, "-m", "robo_abc", "build", str(clip), "--category", "cup", "--nouns",
                        "cup", "--store", str(tmp_path / "store")], capture_output=True, text=True)
    assert r.returncode != 0 and "go with --annotations" in r.stderr


def test_source_names():
    assert source_names("/e/rgb_frames/P01/P01_01")[0] == "P01_01"
    assert source_names("/e/P01_01.tar")[0] == "P01_01"
    assert source_names("/clips/cup/cup_000/frames", clip_id="cup_000")[0] == "cup_000"
    with pytest.raises(UserError):
        load_annotations("/no/such/file.csv")
