"""Contact sheets of synthetic data with the ground truth drawn, so a person can look at it.

Clips: one row per clip, three frames (approach, first contact F_j, after), with
the hand box (green), the object box (blue), the affordance part (red tint) and
the contact state. Scenes: a grid of robot views with the same overlays.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from abc_memory.errors import InputError

_GREEN, _BLUE, _RED, _WHITE = (60, 220, 60), (255, 140, 30), (40, 40, 255), (255, 255, 255)


def _read_clip_frame(clip_dir: Path, t: int) -> np.ndarray | None:
    import cv2

    from abc_memory.synth.writers import frame_name

    f = clip_dir / "frames" / frame_name(t)
    if f.exists():
        return cv2.imread(str(f))
    v = clip_dir / "video.mp4"
    if v.exists():
        cap = cv2.VideoCapture(str(v))
        cap.set(cv2.CAP_PROP_POS_FRAMES, t)
        ok, img = cap.read()
        cap.release()
        return img if ok else None
    return None


def _draw_box(img, box, color, thickness=1) -> None:
    import cv2

    if box:
        cv2.rectangle(img, (int(box[0]), int(box[1])), (int(box[2]) - 1, int(box[3]) - 1), color, thickness)


def _label(img, text, org=(4, 14), scale=0.42) -> None:
    import cv2

    cv2.putText(img, text, org, cv2.FONT_HERSHEY_SIMPLEX, scale, (0, 0, 0), 3, cv2.LINE_AA)
    cv2.putText(img, text, org, cv2.FONT_HERSHEY_SIMPLEX, scale, _WHITE, 1, cv2.LINE_AA)


def _tint(img, mask, color, alpha=0.45) -> None:
    if mask is not None and mask.any():
        img[mask] = (img[mask] * (1 - alpha) + np.array(color) * alpha).astype(np.uint8)


def _outline(img, mask, color) -> None:
    import cv2

    if mask is not None and mask.any():
        cs, _ = cv2.findContours(mask.astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
        cv2.drawContours(img, cs, -1, color, 1)


def clip_tiles(clip_dir: Path) -> list[np.ndarray]:
    from abc_memory.synth.gt import load_clip_gt

    gt = load_clip_gt(clip_dir)
    meta = gt.meta
    fj, n, fps = gt.contact_frame, gt.n_frames, float(meta["fps"])
    picks = [("approach", max(0, fj - int(round(0.6 * fps)))), ("F_j", fj), ("after", min(n - 1, n - 4))]
    tiles = []
    for name, t in picks:
        img = _read_clip_frame(clip_dir, t)
        if img is None:
            img = np.zeros((int(meta["height"]), int(meta["width"]), 3), np.uint8)
        g = gt.frames[t]
        _tint(img, gt.affordance_mask(t), _RED)
        _outline(img, gt.object_mask(t), _BLUE)
        _draw_box(img, g["object_box"], _BLUE)
        _draw_box(img, g["hand_box"], _GREEN)
        _label(img, f"{meta['clip_id']} {name} f{t}")
        _label(img, f"{g['hand_side']} {g['contact_state']}", (4, img.shape[0] - 6))
        tiles.append(img)
    return tiles


def scene_tile(scene_dir: Path, width: int = 320) -> np.ndarray:
    import cv2

    from abc_memory.synth.scenes import load_scene

    s = load_scene(scene_dir)
    img = cv2.cvtColor(s.rgb, cv2.COLOR_RGB2BGR)
    _tint(img, s.affordance_mask, _RED)
    _outline(img, s.object_mask, _BLUE)
    _draw_box(img, s.box, _BLUE, 2)
    k = width / img.shape[1]
    img = cv2.resize(img, (width, int(round(img.shape[0] * k))), interpolation=cv2.INTER_AREA)
    _label(img, f"{s.scene_id} ({s.object['affordance_part']})")
    return img


def _grid(tiles: list[np.ndarray], cols: int) -> np.ndarray:
    h, w = tiles[0].shape[:2]
    rows = (len(tiles) + cols - 1) // cols
    sheet = np.full((rows * (h + 2), cols * (w + 2), 3), 30, np.uint8)
    for i, t in enumerate(tiles):
        r, c = divmod(i, cols)
        sheet[r * (h + 2): r * (h + 2) + h, c * (w + 2): c * (w + 2) + w] = t
    return sheet


def make_preview(root, out, max_items: int | None = None) -> Path:
    """Write a contact sheet PNG of a clips folder or a scenes folder; returns its path."""
    import cv2

    root = Path(root)
    idx = root / "index.json"
    kind, entries = None, []
    if idx.exists():
        try:
            data = json.loads(idx.read_text())
        except ValueError as exc:
            raise InputError(f"{idx} is not valid JSON: {exc}") from exc
        kind = data.get("kind")
        entries = [root / e["path"] for e in data.get("clips" if kind == "clips" else "scenes", [])]
    else:
        entries = sorted(p.parent for p in root.glob("*/*/gt.json"))
        kind = "clips" if entries else None
        if not entries:
            entries = sorted(p.parent for p in root.glob("*/*/scene.json"))
            kind = "scenes" if entries else None
    if not entries:
        raise InputError(f"{root} holds neither synthetic clips nor scenes (no index.json, gt.json or scene.json)")
    if max_items:
        entries = entries[:max_items]
    if kind == "clips":
        tiles = [t for d in entries for t in clip_tiles(d)]
        sheet = _grid(tiles, 3)
    else:
        sheet = _grid([scene_tile(d) for d in entries], 4)
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    if not cv2.imwrite(str(out), sheet):
        raise InputError(f"cannot write preview image {out}")
    return out
