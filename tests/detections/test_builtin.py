"""The built-in detector on OpenCV-drawn tabletop clips (and on synthetic clips when the generator exists)."""

from __future__ import annotations

import numpy as np
import pytest

from abc_memory.boxes import iou
from abc_memory.detections import DETECTOR_IDS, match_hands_to_objects  # noqa: E402
from abc_memory.detections.builtin import BuiltinDetector, BuiltinDetectorConfig, skin_mask  # noqa: E402
from tests.support.tabletop import SKIN_BGR, clip, draw_hand, draw_object, grasp_clip, table


@pytest.mark.parametrize("side", ["right", "left"])
def test_static_object_contact_side_boxes(side):
    frames, truth = clip(n=12, side=side)
    dets = BuiltinDetector().detect(frames)
    assert sorted(dets) == list(range(12))
    for i, t in enumerate(truth):
        d = dets[i]
        assert (d.width, d.height) == (320, 240)
        assert len(d.hands) == 1, i
        hand = d.hands[0]
        assert hand.side == side
        cx, cy = t["hand_centre"]
        assert abs(hand.centre[0] - cx) < 12 and abs(hand.centre[1] - (cy - 6)) < 12
        assert hand.in_object_contact == t["contact"], i
        assert any(iou(o.box, t["object_box"]) > 0.8 for o in d.objects), i
        if t["contact"]:
            assert hand.state == "portable_object"
            obj = match_hands_to_objects(d)[0][1]
            assert obj is not None and iou(obj.box, t["object_box"]) > 0.8
            # offset points from the hand towards the object
            assert hand.offset[1] < 0


@pytest.mark.parametrize("pan", [False, True])
def test_moving_object_found_by_motion(pan):
    frames, truth = clip(n=24, move=True, pan=pan)
    det = BuiltinDetector()
    dets = det.detect(frames)
    states = [d.hands[0].in_object_contact for d in (dets[i] for i in range(24))]
    onset = states.index(True)
    true_onset = [t["contact"] for t in truth].index(True)
    assert abs(onset - true_onset) <= det.config.grasp_lead_frames
    assert all(states[onset:])  # stays in contact while the object is carried
    # before anything moves, the object box is where the object stands
    first = dets[0].objects
    assert first and first[0].box[0] == pytest.approx(truth[0]["object_box"][0], abs=6)
    assert first[0].box[1] <= truth[0]["object_box"][1] + 6


def test_contact_type_rules_and_override():
    rng = np.random.default_rng(3)
    img = table(rng, 320, 240)
    draw_object(img, (0, 20, 200, 150))  # touches the border and is large: furniture
    draw_hand(img, (120, 175))
    det = BuiltinDetector(BuiltinDetectorConfig(use_motion=False)).detect_frame(img)
    assert det.hands and det.hands[0].state == "stationary_object"
    forced = BuiltinDetector(BuiltinDetectorConfig(contact_type="portable_object")).detect_frame(img)
    assert forced.hands[0].state == "portable_object"
    with pytest.raises(ValueError, match="contact_type"):
        BuiltinDetector(BuiltinDetectorConfig(contact_type="held"))


def test_two_hands_and_no_hands():
    rng = np.random.default_rng(5)
    img = table(rng, 320, 240)
    draw_hand(img, (80, 150), side="left", sleeve=(40, 120, 40))
    draw_hand(img, (240, 150), side="right")
    d = BuiltinDetector().detect_frame(img)
    assert sorted(h.side for h in d.hands) == ["left", "right"]
    left = next(h for h in d.hands if h.side == "left")
    assert left.centre[0] < 160
    empty = BuiltinDetector().detect_frame(table(rng, 320, 240))
    assert empty.hands == ()
    assert not skin_mask(table(rng, 64, 64)).any()


def test_deterministic_and_full_resolution():
    frames, _ = clip(n=10)
    big = [np.repeat(np.repeat(f, 2, axis=0), 2, axis=1) for f in frames]  # 640x480: processed at 320
    a = BuiltinDetector().detect(big)
    b = BuiltinDetector().detect(big)
    assert a == b
    small = BuiltinDetector().detect(frames)
    assert a[9].width == 640 and a[9].hands[0].box[2] == pytest.approx(2 * small[9].hands[0].box[2], abs=4)
    assert BuiltinDetector.id == DETECTOR_IDS["builtin"]


def test_accepts_frame_source_tuples():
    frames, _ = clip(n=8)
    as_tuples = [(i + 10, i / 30, f) for i, f in enumerate(frames)]
    d = BuiltinDetector().detect(as_tuples)
    assert sorted(d) == list(range(10, 18)) and d[10].frame == 10


def test_on_synthetic_clip(tmp_path):
    from abc_memory.detections.loaders import load_jsonl
    from abc_memory.sources import open_source
    from abc_memory.synth import clips

    config = clips.ClipConfig(duration_s=1.0)
    d = clips.render_clip("mug", 11, tmp_path / "mug_000", "mug_000", ("mp4",), config)
    gt = load_jsonl(d / "detections.jsonl")
    with open_source(d / "video.mp4") as src:
        dets = BuiltinDetector().detect(src)
    hand_ious = [
        iou(gt[f].hands[0].box, max(dets[f].hands, key=lambda h: iou(h.box, gt[f].hands[0].box)).box)
        for f in gt
        if gt[f].hands and dets[f].hands
    ]
    assert len(hand_ious) >= 0.8 * sum(1 for f in gt if gt[f].hands)
    assert float(np.mean(hand_ious)) > 0.6
    agree = sum(
        (gt[f].hands[0].in_object_contact if gt[f].hands else False)
        == (dets[f].hands[0].in_object_contact if dets[f].hands else False)
        for f in gt
    )
    assert agree / len(gt) > 0.7


def _disc_masks(centres, w=120, h=90, r=10):
    import cv2

    out = []
    for c in centres:
        m = np.zeros((h, w), np.uint8)
        if c is not None:
            cv2.circle(m, c, r, 1, -1)
        out.append(m.astype(bool))
    return out


def _hands_of(masks):
    from abc_memory.detections.builtin_frame import HandRegion as _Hand
    from abc_memory.detections.builtin_frame import box_of as _box_of

    return [[_Hand(mask=m, box=_box_of(m), area=int(m.sum()), fill=0.8)] if m.any() else [] for m in masks]


def test_rest_onset_is_where_the_hand_stops_after_its_reach():
    # hover, reach fast (6 px / frame), slow down, stop at frame 12, then stay
    xs = [30, 30, 30, 36, 42, 48, 54, 60, 64, 67, 69, 70, 71, 71, 71, 71, 71]
    masks = _disc_masks([(x, 45) for x in xs])
    det = BuiltinDetector()
    onset = det._rest_onset(_hands_of(masks), masks, 120, 90)
    assert onset is not None and 11 <= onset <= 13
    # a hand that never reaches (hardly moves) gives no rest onset: the motion rules decide
    still = _disc_masks([(40 + (k % 2), 45) for k in range(12)])
    assert det._rest_onset(_hands_of(still), still, 120, 90) is None
    # a hand touching the border (entering the view) is no reach
    entering = _disc_masks([(60, 95 - 6 * k) for k in range(4)] + [(60, 71)] * 6, h=90)
    assert det._rest_onset(_hands_of(entering), entering, 120, 90) is None


def test_reach_after_a_hand_that_enters_far_into_the_view():
    # no hand, then a hand seen first well inside the view, moving 8 px / frame for two frames (its entry's
    # falling edge), hovering, reaching at 5 px / frame and stopping at frame 16
    xs = [None] * 4 + [30, 38, 46, 46, 46, 46, 46, 51, 56, 61, 66, 71] + [71] * 6
    masks = _disc_masks([None if x is None else (x, 45) for x in xs])
    hands = _hands_of(masks)
    new = BuiltinDetector(BuiltinDetectorConfig(reach_top_of_peaks=True))._rest_onset(hands, masks, 120, 90)
    assert new is not None and 15 <= new <= 17
    # measured against the entry's edge, the reach falls short of reach_rel 0.7 and none is found; the
    # default's 0.5 finds it
    assert BuiltinDetector(BuiltinDetectorConfig(reach_rel=0.7))._rest_onset(hands, masks, 120, 90) is None
    found = BuiltinDetector()._rest_onset(hands, masks, 120, 90)
    assert found is not None and 15 <= found <= 17


def test_rest_onset_off_uses_motion_rules():
    frames, _ = clip(n=24, move=True)
    a = BuiltinDetector(BuiltinDetectorConfig(use_hand_rest=False)).detect(frames)
    assert any(h.in_object_contact for d in a.values() for h in d.hands)


def test_hand_scores_pass_the_default_event_threshold():
    from abc_memory.contact.config import EventConfig

    frames, _ = clip(n=12)
    dets = BuiltinDetector().detect(frames)
    scores = [h.score for d in dets.values() for h in d.hands]
    assert scores and min(scores) >= EventConfig().min_hand_score and max(scores) <= 1.0


@pytest.mark.parametrize("side", ["right", "left"])
def test_grasp_onset_object_at_rest_and_side(side):
    frames, truth = grasp_clip(side=side)
    dets = BuiltinDetector().detect(frames)
    states = [bool(dets[i].hands and dets[i].hands[0].in_object_contact) for i in range(len(frames))]
    true_onset = [t["contact"] for t in truth].index(True)
    onset = states.index(True)
    assert abs(onset - true_onset) <= 1
    assert all(states[onset:])
    for i in range(onset):  # the hand waits and reaches: the object box is the object at rest, whole
        objs = dets[i].objects
        assert len(objs) == 1 and iou(objs[0].box, truth[i]["object_box"]) > 0.85, i
    assert all(d.hands[0].side == side for d in dets.values() if d.hands)
    # the old clip rule (object motion minus a lead) is what use_hand_rest=False gives: a different path
    old = BuiltinDetector(BuiltinDetectorConfig(use_hand_rest=False)).detect(frames)
    assert iou(old[3].objects[0].box, truth[3]["object_box"]) < iou(dets[3].objects[0].box, truth[3]["object_box"])


def test_grasp_without_motion_falls_back():
    # the same clip cut before the lift: nothing was moved, so the rest path finds no object and the
    # per-frame / moved-object rules decide (no exception, every frame answered)
    frames, _ = grasp_clip(n=16)
    det = BuiltinDetector()
    cfg = det.config
    smalls = [det._work(f)[0] for f in frames]
    skins = [skin_mask(s, cfg) for s in smalls]
    hands = [det._hands(s) for s in skins]
    homs = det._register(smalls, skins)
    shapes = [f.shape for f in frames]
    assert det._detect_rest(list(range(16)), shapes, [1.0] * 16, smalls, skins, hands, homs) is None
    dets = det.detect(frames)
    assert sorted(dets) == list(range(16))


def _frames_for_one_grasp():
    """Ten frames of one right-hand grasp: contact 2-8, the box out of the object's at 5, and a second,
    spurious left 'hand' over the object at 6."""
    from abc_memory.detections.types import FrameDetections, HandDetection, ObjectDetection

    obj = ObjectDetection(box=(100.0, 100.0, 140.0, 140.0), score=0.9)
    out = {}
    for f in range(10):
        state = "portable_object" if 2 <= f <= 8 and f != 5 else "no_contact"
        hands = [HandDetection(box=(90.0, 110.0, 120.0, 150.0), score=0.9, side="right", state=state)]
        if f == 6:
            hands.append(HandDetection(box=(0.0, 0.0, 200.0, 200.0), score=0.9, side="left", state="portable_object"))
        out[f] = FrameDetections(frame=f, width=320, height=240, hands=tuple(hands), objects=(obj,))
    return out


def _contact_runs(out, side):
    return [f for f in sorted(out) if any(h.side == side and h.in_object_contact for h in out[f].hands)]


def test_one_grasp_is_one_hand_and_one_run():
    out = BuiltinDetector()._first_run_only(_frames_for_one_grasp())
    assert _contact_runs(out, "right") == list(range(2, 9))  # the flicker at 5 is bridged
    assert _contact_runs(out, "left") == []  # the other side's region is no contact
    right5 = next(h for h in out[5].hands if h.side == "right")
    assert right5.state == "portable_object" and right5.offset == (15.0, -10.0)  # towards the object's centre


def test_one_grasp_without_the_one_hand_rule_keeps_gaps_and_both_sides():
    det = BuiltinDetector(BuiltinDetectorConfig(single_grasp_one_hand=False))
    out = det._first_run_only(_frames_for_one_grasp())
    assert _contact_runs(out, "right") == [2, 3, 4, 7, 8]  # at 6 the spurious region overlaps the object more
    assert _contact_runs(out, "left") == [6]


def test_hand_tip_keeps_the_fingers_end_of_an_arm_that_enters_the_view():
    from abc_memory.detections.builtin_clip import hand_tip

    h, w = 120, 200
    view = np.ones((h, w), bool)
    arm = np.zeros((h, w), bool)
    arm[60:120, 90:110] = True  # the forearm, from the bottom border up
    arm[40:60, 80:130] = True  # the hand at its end, bent to the right
    loose = np.zeros((h, w), bool)
    loose[10:20, 10:20] = True  # a hand whose sleeve is not skin: touches no border
    tip = hand_tip(arm | loose, view, 30, 3)
    assert tip[10:20, 10:20].all()  # kept whole
    assert tip[40:60, 110:130].any() and not tip[90:120, 90:110].any()  # the far end, not the wrist
    # the frame's own border counts as the view's edge (a registered mask ends there, not at the image's)
    view[100:, :] = False
    inner = arm & view
    assert not hand_tip(inner, view, 30, 3)[85:100, 90:110].any()
    assert hand_tip(arm, view, 0, 3).sum() < arm.sum()  # length 0: the farthest pixels only


def test_object_at_rest_is_bounded_by_the_hand_tip_not_a_bare_forearm():
    # a bare forearm is skin from the frame border to the hand: the object at rest is bounded with the
    # hand's tip, so its box before the contact is the object's (the whole mask and the held part's colours
    # against the ring only, the defaults of the round before, give a box that runs up the lift's path)
    frames, truth = grasp_clip(sleeve=SKIN_BGR)
    before = BuiltinDetectorConfig(hand_tip_px=0, held_table_model=False, held_colour_ratio=1.5)
    for cfg, good in ((BuiltinDetectorConfig(), True), (before, False)):
        dets = BuiltinDetector(cfg).detect(frames)
        fit = [iou(dets[i].objects[0].box, truth[i]["object_box"]) if dets[i].objects else 0.0 for i in range(12)]
        assert (min(fit) > 0.9) == good, fit


def test_rest_choice_takes_the_rest_whose_tip_covers_the_change(monkeypatch):
    # four candidate rests: a pause short of the object (the tip over unchanged table), one with no object
    # found, the grasp (half the tip over the object's old place, changed by the end), and a large tip that
    # covers more changed pixels than the grasp's but a smaller share of itself
    h, w = 40, 60
    change = np.zeros((h, w), bool)
    change[10:20, 30:40] = True
    tips = {k: np.zeros((h, w), bool) for k in (5, 7, 9, 11)}
    tips[5][22:26, 20:24] = True  # short of the object: share 0
    tips[9][14:18, 28:32] = True  # the grasp: 8 of 16 px changed, share 0.5
    tips[11][0:20, 36:56] = True  # 40 of 400 px changed, share 0.1
    obj = np.zeros((h, w), bool)
    obj[10:20, 30:40] = True

    def rest_object(self, smalls, skins, homs, hmasks, onset, debug=None):
        if debug is not None:
            debug.update(hand=tips[onset], change=change)
        return None if onset == 7 else obj

    monkeypatch.setattr(BuiltinDetector, "_reach_candidates",
                        lambda self, hands, masks, w, h: [(2, 5), (6, 7), (8, 9), (10, 11)])
    monkeypatch.setattr(BuiltinDetector, "_rest_object", rest_object)
    smalls = [np.zeros((h, w, 3), np.uint8)] * 12
    chosen = BuiltinDetector(BuiltinDetectorConfig(rest_choice="tip_change"))._choose_rest(smalls, [], [], [], [])
    assert chosen[1:] == (8, 9) and chosen[0] is obj
    first = BuiltinDetector(BuiltinDetectorConfig(rest_choice="first"))._choose_rest(smalls, [], [], [], [])
    assert first[1:] == (2, 5)
    # only the first two candidates tried: the pause is the only one with an object
    two = BuiltinDetector(BuiltinDetectorConfig(rest_choice="tip_change", max_reaches=2))._choose_rest(
        smalls, [], [], [], [])
    assert two[1:] == (2, 5)
    with pytest.raises(ValueError, match="rest_choice"):
        BuiltinDetector(BuiltinDetectorConfig(rest_choice="nearest"))._choose_rest(smalls, [], [], [], [])
