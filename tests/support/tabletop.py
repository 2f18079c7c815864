"""OpenCV-drawn tabletop clips with known hand/object boxes, for testing the built-in detector."""

from __future__ import annotations

import cv2
import numpy as np

SKIN_BGR = (120, 160, 215)  # a light skin tone (YCrCb Cr ~ 150, Cb ~ 110)


def table(rng: np.random.Generator, w: int, h: int) -> np.ndarray:
    """A busy, non-skin texture: greys, greens and blues with many small strokes and blobs."""
    noise = cv2.resize(rng.random((h // 8, w // 8)).astype(np.float32), (w, h), interpolation=cv2.INTER_CUBIC)
    img = (np.array((90, 110, 80), np.float32) * (0.7 + 0.6 * noise[..., None])).clip(0, 255).astype(np.uint8)
    palette = [(200, 60, 40), (60, 140, 60), (150, 150, 150), (40, 40, 40), (210, 200, 190), (150, 90, 30)]
    for _ in range(int(w * h / 12)):
        c = palette[int(rng.integers(len(palette)))]
        x, y = int(rng.integers(w)), int(rng.integers(h))
        if rng.random() < 0.5:
            cv2.circle(img, (x, y), int(rng.integers(1, 4)), c, -1)
        else:
            cv2.line(img, (x, y), (x + int(rng.integers(-6, 7)), y + int(rng.integers(-6, 7))), c, 1)
    return img


def draw_object(img, box, colour=(200, 80, 40)):
    """A smooth, shaded box-shaped object."""
    x1, y1, x2, y2 = box
    for x in range(x1, x2):
        shade = 0.75 + 0.25 * (x - x1) / max(x2 - x1 - 1, 1)
        cv2.line(img, (x, y1), (x, y2 - 1), tuple(int(c * shade) for c in colour), 1)


def draw_hand(img, centre, side="right", sleeve=(60, 40, 150)):
    """A palm, four fingers pointing up, a thumb, and a sleeve down to the frame border."""
    h, w = img.shape[:2]
    cx, cy = centre
    sx = 1 if side == "right" else -1
    # sleeve from the wrist to the bottom border, drifting towards the hand's side
    pts = np.array(
        [[cx - 14, cy + 18], [cx + 14, cy + 18], [cx + 14 + sx * 40, h], [cx - 14 + sx * 40, h]], np.int32
    )
    cv2.fillPoly(img, [pts], sleeve)
    cv2.ellipse(img, (cx, cy), (18, 22), 0, 0, 360, SKIN_BGR, -1)
    for k in range(4):
        fx = cx - 13 + 9 * k
        cv2.line(img, (fx, cy - 10), (fx, cy - 34), SKIN_BGR, 6)
    cv2.line(img, (cx - sx * 16, cy), (cx - sx * 30, cy - 14), SKIN_BGR, 7)
    return (cx - 34, cy - 38, cx + 34, cy + 26)


def clip(
    n: int = 12,
    w: int = 320,
    h: int = 240,
    seed: int = 0,
    side: str = "right",
    move: bool = False,
    pan: bool = False,
):
    """Frames and truth: the hand moves up towards the object and touches it from frame n // 2 on.

    ``move``: from contact on, hand and object slide up together (a portable object being lifted);
    ``pan``: the camera pans (the whole view shifts by up to 6 px), as a head-mounted one does.
    """
    rng = np.random.default_rng(seed)
    big = table(rng, w + 20, h + 20)
    obj0 = (130, 60, 190, 110)
    frames, truth = [], []
    onset = n // 2
    for i in range(n):
        ox, oy = (int(round(6 * np.sin(i / n * np.pi))), int(round(3 * i / n))) if pan else (0, 0)
        img = big[10 + oy : 10 + oy + h, 10 + ox : 10 + ox + w].copy()
        lift = 4 * max(0, i - onset) if move else 0
        obj = (obj0[0] - ox, obj0[1] - oy - lift, obj0[2] - ox, obj0[3] - oy - lift)
        draw_object(img, obj)
        t = min(1.0, i / onset)
        cx = int(160 + (1 - t) * 60 * (1 if side == "right" else -1)) - ox
        cy = int(140 + (1 - t) * 60) + 8 - oy - lift
        draw_hand(img, (cx, cy), side=side)
        frames.append(img)
        truth.append({"contact": i >= onset, "hand_centre": (cx, cy), "object_box": obj})
    return frames, truth


def grasp_clip(n: int = 30, w: int = 320, h: int = 240, seed: int = 0, side: str = "right", sleeve=(60, 40, 150)):
    """Frames and truth of a grasp as egocentric clips show it: the hand waits low in the view (frames
    0-5), reaches fast and slows down (6-11), holds still on the object (contact from frame 12), then
    lifts it with the object (3 px a frame from frame 18). ``sleeve=SKIN_BGR``: a bare forearm."""
    rng = np.random.default_rng(seed)
    base = table(rng, w, h)
    obj0 = (130, 60, 190, 110)
    sx = 1 if side == "right" else -1
    start, end = np.array([160 + sx * 75, 200]), np.array([160, 128])
    frames, truth = [], []
    for i in range(n):
        if i <= 5:
            c = start
        elif i < 12:
            t = (i - 5) / 7
            c = start + (end - start) * (1 - (1 - t) ** 3)
        else:
            c = end
        lift = 3 * max(0, i - 17)
        img = base.copy()
        obj = (obj0[0], obj0[1] - lift, obj0[2], obj0[3] - lift)
        draw_object(img, obj)
        draw_hand(img, (int(round(c[0])), int(round(c[1])) - lift), side=side, sleeve=sleeve)
        frames.append(img)
        truth.append({"contact": i >= 12, "object_box": obj})
    return frames, truth
