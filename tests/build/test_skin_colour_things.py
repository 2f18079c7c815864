"""Skin-coloured things that are not the hand: the contact step's occlusion gate and the built-in
detector's moving skin keep them out (both switch off to the old rule)."""

import cv2
import numpy as np

from abc_memory.contact.config import SkinConfig
from abc_memory.contact.skin import contact_points, occluder_mask
from abc_memory.detections.builtin import BuiltinDetector, BuiltinDetectorConfig
from abc_memory.detections.builtin_frame import skin_mask
from tests.support.tabletop import SKIN_BGR, draw_hand, table

WOOD_BGR = (90, 135, 195)  # a light wood the YCrCb rule takes for skin (a shade darker than SKIN_BGR)


def _scene(rng, hand_at=None):
    img = table(np.random.default_rng(0), 320, 240)
    cv2.rectangle(img, (120, 60), (220, 110), WOOD_BGR, -1)  # a wooden handle lying on the table
    if hand_at is not None:
        draw_hand(img, hand_at)
    noise = rng.normal(0, 1.5, img.shape)
    return np.clip(img + noise, 0, 255).astype(np.uint8)


def test_occlusion_gate_keeps_the_hand_and_drops_a_skin_coloured_object():
    rng = np.random.default_rng(1)
    clear = _scene(rng)  # F_c: the handle alone
    touch = _scene(rng, hand_at=(170, 112))  # F_j: the hand's fingers over the handle's lower edge
    assert skin_mask(clear[60:110, 120:220]).mean() > 0.9, "the handle passes the skin rule"
    hand_box, obj_box = (136, 74, 204, 160), (120, 60, 220, 110)
    drawn = np.zeros_like(touch)
    draw_hand(drawn, (170, 112))
    hand = (np.abs(drawn.astype(int) - SKIN_BGR).max(axis=2) == 0)  # the hand's skin as drawn
    H = np.eye(3)
    gate = occluder_mask(touch, (clear, H), hand_box, SkinConfig())
    assert gate is not None and gate[hand].mean() > 0.9 and gate[62:74, 125:215].mean() < 0.05
    cfg = SkinConfig()
    new = contact_points(touch, hand_box, obj_box, cfg, np.random.default_rng(0), reference=(clear, H))
    old = contact_points(touch, hand_box, obj_box, SkinConfig(occlusion_gate=False), np.random.default_rng(0),
                         reference=(clear, H))
    on_hand = lambda pts: np.mean([hand[int(y), int(x)] for x, y in pts])  # noqa: E731
    assert on_hand(new.points) > 0.9
    assert on_hand(old.points) < on_hand(new.points), "skin colour alone takes the handle too"
    # no reference (or the gate off): the rule and the per-frame classifier alone, as before
    plain = contact_points(touch, hand_box, obj_box, cfg, np.random.default_rng(0))
    assert np.array_equal(plain.points, old.points)


def _skin_table_clip(n=24, hand=True):
    """A table of skin colour; from frame 6 on a hand comes in from the bottom right, reaches an object
    and stops on it (frame 14), then lifts it. (The detector's background is the scene before the hand
    came, as in the synthetic clips and in the padded spans of long recordings.)"""
    rng = np.random.default_rng(2)
    base = np.full((260, 340, 3), WOOD_BGR, np.uint8)
    grain = table(np.random.default_rng(5), 340, 260)
    base = np.where((grain.sum(axis=2) % 7 == 0)[..., None], (base * 0.8).astype(np.uint8), base)
    frames = []
    for i in range(n):
        img = base[10:250, 10:330].copy()
        lift = max(0, i - 16) * 3
        cv2.rectangle(img, (140, 60 - lift), (200, 110 - lift), (200, 80, 40), -1)
        t = min(1.0, max(0, i - 6) / 8)
        cx, cy = int(160 + (1 - t) * 90), int(150 + (1 - t) * 110) - lift
        if hand and i >= 6:
            draw_hand(img, (cx, cy))
        frames.append(np.clip(img + rng.normal(0, 1.5, img.shape), 0, 255).astype(np.uint8))
    return frames


def test_moving_skin_finds_the_hand_on_a_skin_coloured_table():
    frames = _skin_table_clip()
    det = BuiltinDetector()
    smalls = [det._work(f)[0] for f in frames]
    rule = [skin_mask(s, det.config) for s in smalls]
    assert np.mean([r.mean() for r in rule]) > 0.5, "the rule takes most of the table for skin"
    homs = det._register(smalls, rule)
    assert all(h is not None for h in homs), "registration copes with a skin-coloured table"
    moving = det._moving_skin(smalls, rule, homs)
    late = moving[15]
    # what the hand and arm cover in frame 15: where it differs from the same frame without them
    bare = _skin_table_clip(hand=False)[15]
    arm = cv2.resize((np.abs(frames[15].astype(int) - bare).max(axis=2) > 15).astype(np.uint8),
                     late.shape[::-1], interpolation=cv2.INTER_NEAREST).astype(bool)
    assert late.mean() < 0.1, "the table is left out"
    assert (late & arm).sum() > 0.9 * late.sum() and (late & arm).sum() > 0.4 * arm.sum(), "the hand is kept"
    # the hand region from the moving skin is the hand; from the rule alone (``moving_skin=False`` keeps
    # it), the table
    new_box = det._hands(late)[0].box
    old_box = BuiltinDetector(BuiltinDetectorConfig(moving_skin=False))._hands(rule[15])[0].box
    area = lambda b: (b[2] - b[0]) * (b[3] - b[1])  # noqa: E731
    assert area(new_box) < 0.15 * late.size < area(old_box)
