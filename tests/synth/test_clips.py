"""Synthetic clips: determinism, ground truth checked against itself, every format opens, preview renders."""

import base64
import json

import cv2
import numpy as np
import pytest

from abc_memory.detections.hoa_proto import decode_frame, load_pickle
from abc_memory.detections.types import FrameDetections
from abc_memory.synth.clips import ClipConfig, clip_seed, generate_clips, mask_box, plan_clip
from abc_memory.synth.gt import list_clips, load_clip_gt

SHORT = ClipConfig(duration_s=1.0)  # tests only; the default is 3 s
CATS = ("mug", "drawer")
GT_FILES = ("gt.json", "gt_frames.jsonl", "detections.jsonl", "detections.pkl", "masks.npz", "video.mcap")


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    a = tmp_path_factory.mktemp("clips_a")
    b = tmp_path_factory.mktemp("clips_b")
    pa = generate_clips(a, CATS, 1, seed=11, config=SHORT)
    pb = generate_clips(b, CATS, 1, seed=11, config=SHORT)
    return a, b, pa, pb


def test_layout_and_index(runs):
    a, _, pa, _ = runs
    idx = json.loads((a / "index.json").read_text())
    assert [e["clip_id"] for e in idx["clips"]] == ["mug_000", "drawer_000"]
    assert list_clips(a) == pa
    for d in pa:
        for name in GT_FILES + ("video.mp4",):
            assert (d / name).is_file(), name
        frames = sorted((d / "frames").glob("*.jpg"))
        assert len(frames) == SHORT.n_frames
        assert frames[0].name == "frame_0000000001.jpg"


def test_same_seed_same_bytes(runs):
    _, _, pa, pb = runs
    for da, db in zip(pa, pb):
        for name in GT_FILES:
            assert (da / name).read_bytes() == (db / name).read_bytes(), name
        for fa in sorted((da / "frames").glob("*.jpg")):
            assert fa.read_bytes() == (db / "frames" / fa.name).read_bytes()
        ca, cb = cv2.VideoCapture(str(da / "video.mp4")), cv2.VideoCapture(str(db / "video.mp4"))
        n = 0
        while True:
            oka, ia = ca.read()
            okb, ib = cb.read()
            assert oka == okb
            if not oka:
                break
            assert np.array_equal(ia, ib)
            n += 1
        assert n == SHORT.n_frames


def test_different_seed_differs(tmp_path):
    assert clip_seed(0, "mug", 0) != clip_seed(1, "mug", 0) != clip_seed(0, "mug", 1)
    a = plan_clip("mug", clip_seed(0, "mug", 0), SHORT).spec.to_json()
    b = plan_clip("mug", clip_seed(1, "mug", 0), SHORT).spec.to_json()
    assert a != b


def test_ground_truth_consistent(runs):
    _, _, pa, _ = runs
    for d in pa:
        gt = load_clip_gt(d)
        meta = gt.meta
        assert meta["width"] == 456 and meta["height"] == 256 and meta["fps"] == 30.0
        fj = gt.contact_frame
        assert 0 < fj < gt.n_frames - 1
        ev = meta["contact_events"][0]
        assert ev["state"] == ("portable_object" if meta["category"] == "mug" else "stationary_object")
        assert meta["contact_type"] == ("portable" if meta["category"] == "mug" else "stationary")
        m = gt.masks()
        assert m["object"].shape == (gt.n_frames, 256, 456) and m["object"].dtype == np.uint8
        assert set(np.unique(m["hand"])) <= {0, 1}
        for t, f in enumerate(gt.frames):
            assert f["frame"] == t
            om, am, hm = gt.object_mask(t), gt.affordance_mask(t), gt.hand_mask(t)
            assert not (am & ~om).any(), "affordance inside object"
            assert f["object_box"] == mask_box(om)
            assert f["affordance_box"] == mask_box(am)
            if f["hand_box"] is not None:
                assert f["hand_box"] == mask_box(hm)
            assert f["object_box"] is not None and not f["object_truncated"], "object stays in view"
            assert np.array(f["cam_to_world"]).shape == (4, 4)
            if t >= fj:
                assert f["contact_state"] == ev["state"]
                touch = cv2.dilate(hm.astype(np.uint8), np.ones((5, 5), np.uint8)).astype(bool) & om
                assert touch.any(), f"frame {t}: hand touches the object in the masks"
                assert f["hand_occludes_object"]
            else:
                assert f["contact_state"] == "no_contact"
        # at F_j the skin inside hand box & object box lies on the affordance part: its centroid (what the
        # memory builder keeps as the contact point) is on or right next to the part
        hb, ob = gt.frames[fj]["hand_box"], gt.frames[fj]["object_box"]
        x1, y1 = int(max(hb[0], ob[0])), int(max(hb[1], ob[1]))
        x2, y2 = int(min(hb[2], ob[2])), int(min(hb[3], ob[3]))
        skin = np.zeros_like(gt.hand_mask(fj))
        skin[y1:y2, x1:x2] = gt.hand_mask(fj)[y1:y2, x1:x2]
        assert skin.sum() > 20
        ys, xs = np.nonzero(skin)
        dist = cv2.distanceTransform((~gt.affordance_mask(fj)).astype(np.uint8), cv2.DIST_L2, 3)
        diag = float(np.hypot(ob[2] - ob[0], ob[3] - ob[1]))
        assert dist[int(ys.mean()), int(xs.mean())] <= max(6.0, 0.15 * diag)
        # before contact there are frames where the hand is in view and does not cover the object
        clear = [f for f in gt.frames[:fj] if f["hand_box"] and not f["hand_occludes_object"]]
        assert len(clear) >= 5


def test_default_timeline_has_a_clear_approach():
    cfg = ClipConfig()
    assert 2.0 <= cfg.duration_s <= 4.0 and cfg.n_frames == 90
    plan = plan_clip("cup", clip_seed(0, "cup", 0), cfg)
    # the hand reaches its grasp pose only near the end of the approach: >= 0.7 s of approach before F_j
    assert plan.contact_frame / cfg.fps >= 1.2
    reach = [t for t in range(cfg.n_frames) if np.allclose(plan.palm_poses[t], plan.palm_grasp)]
    assert reach and (plan.contact_frame - reach[0]) / cfg.fps < 0.5


def test_detections_jsonl_and_hoa_pickle_agree(runs):
    _, _, pa, _ = runs
    for d in pa:
        gt = load_clip_gt(d)
        dets = [FrameDetections.from_json(json.loads(line)) for line in (d / "detections.jsonl").read_text().splitlines()]
        assert [x.frame for x in dets] == list(range(gt.n_frames))
        msgs = load_pickle(d / "detections.pkl")
        assert len(msgs) == gt.n_frames
        for det, msg, f in zip(dets, msgs, gt.frames):
            vid, back = decode_frame(msg, 456, 256)
            assert vid == gt.meta["clip_id"] and back.frame == det.frame
            assert len(back.hands) == len(det.hands) and len(back.objects) == len(det.objects)
            for h1, h2 in zip(det.hands, back.hands):
                assert np.allclose(h1.box, h2.box, atol=1e-3) and h1.state == h2.state and h1.side == h2.side
                assert np.allclose(h1.offset, h2.offset, atol=1e-3)
            for o1, o2 in zip(det.objects, back.objects):
                assert np.allclose(o1.box, o2.box, atol=1e-3)
            if f["hand_box"]:
                assert list(det.hands[0].box) == f["hand_box"] and det.hands[0].state == f["contact_state"]
                ob = f["object_box"]
                off = det.hands[0].offset
                hc = det.hands[0].centre
                assert abs(hc[0] + off[0] - (ob[0] + ob[2]) / 2) < 1e-2
            assert list(det.objects[0].box) == f["object_box"]


def test_every_format_opens(runs):
    from mcap.reader import make_reader

    _, _, pa, _ = runs
    d = pa[0]
    cap = cv2.VideoCapture(str(d / "video.mp4"))
    assert cap.isOpened() and int(cap.get(cv2.CAP_PROP_FRAME_COUNT)) == SHORT.n_frames
    ok, img = cap.read()
    assert ok and img.shape == (256, 456, 3)
    first = cv2.imread(str(d / "frames" / "frame_0000000001.jpg"))
    assert first.shape == (256, 456, 3)
    assert np.abs(first.astype(int) - img.astype(int)).mean() < 12, "MP4 shows the same frame"
    with open(d / "video.mcap", "rb") as f:
        reader = make_reader(f)
        topics: dict[str, int] = {}
        for schema, channel, message in reader.iter_messages():
            topics[channel.topic] = topics.get(channel.topic, 0) + 1
            if channel.topic == "/camera/image" and topics[channel.topic] == 1:
                assert schema.name == "foxglove.CompressedImage" and channel.message_encoding == "json"
                msg = json.loads(message.data)
                jpeg = base64.b64decode(msg["data"])
                assert jpeg == (d / "frames" / "frame_0000000001.jpg").read_bytes()
                assert msg["format"] == "jpeg" and set(msg["timestamp"]) == {"sec", "nsec"}
            if channel.topic == "/ground_truth" and topics[channel.topic] == 1:
                assert json.loads(message.data)["frame"] == 0
    assert topics == {"/camera/image": SHORT.n_frames, "/ground_truth": SHORT.n_frames}


def test_preview_of_clips(runs, tmp_path):
    from abc_memory.synth.preview import make_preview

    a, _, _, _ = runs
    out = make_preview(a, tmp_path / "sheet.png")
    img = cv2.imread(str(out))
    assert img.shape[0] >= 2 * 256 and img.shape[1] >= 3 * 456
    assert img.std() > 20


def test_formats_subset_and_bad_format(tmp_path):
    cfg = ClipConfig(duration_s=0.4)
    (d,) = generate_clips(tmp_path, ["cup"], 1, seed=0, formats=("mp4",), config=cfg)
    assert (d / "video.mp4").exists() and not (d / "frames").exists() and not (d / "video.mcap").exists()
    assert (d / "masks.npz").exists() and (d / "detections.pkl").exists()
    with pytest.raises(ValueError, match="unknown clip format"):
        generate_clips(tmp_path, ["cup"], 1, seed=0, formats=("avi",), config=cfg)
    with pytest.raises(ValueError, match="unknown object category"):
        generate_clips(tmp_path, ["teapot"], 1, seed=0, config=cfg)


def test_config_validation():
    with pytest.raises(ValueError, match="timeline"):
        ClipConfig(grasp_at=0.2)
    with pytest.raises(ValueError, match="positive"):
        ClipConfig(duration_s=0)
