"""Read a synthetic clip's ground truth back: ``load_clip_gt(clip_dir) -> ClipGT``.

Masks live in ``masks.npz`` (uint8 0/1 arrays ``object``, ``affordance``, ``hand``
of shape (T, H, W)); they are loaded lazily, once, on first access.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from abc_memory.errors import InputError

MASK_NAMES = ("object", "affordance", "hand")


@dataclass
class ClipGT:
    path: Path
    meta: dict
    frames: list[dict]
    _masks: dict[str, np.ndarray] | None = field(default=None, repr=False)

    @property
    def n_frames(self) -> int:
        return len(self.frames)

    @property
    def contact_frame(self) -> int:
        return int(self.meta["contact_events"][0]["start_frame"])

    def masks(self) -> dict[str, np.ndarray]:
        if self._masks is None:
            p = self.path / "masks.npz"
            try:
                with np.load(p, allow_pickle=False) as z:
                    self._masks = {k: z[k] for k in MASK_NAMES}
            except (OSError, KeyError, ValueError) as exc:
                raise InputError(f"cannot read masks {p}: {exc}") from exc
        return self._masks

    def object_mask(self, t: int) -> np.ndarray:
        return self.masks()["object"][t].astype(bool)

    def affordance_mask(self, t: int) -> np.ndarray:
        return self.masks()["affordance"][t].astype(bool)

    def hand_mask(self, t: int) -> np.ndarray:
        return self.masks()["hand"][t].astype(bool)


def load_clip_gt(clip_dir) -> ClipGT:
    """Meta (``gt.json``), per-frame records (``gt_frames.jsonl``) and lazy masks of one clip."""
    d = Path(clip_dir)
    meta_p, frames_p = d / "gt.json", d / "gt_frames.jsonl"
    try:
        meta = json.loads(meta_p.read_text())
    except (OSError, ValueError) as exc:
        raise InputError(f"cannot read clip ground truth {meta_p}: {exc}") from exc
    try:
        frames = [json.loads(line) for line in frames_p.read_text().splitlines() if line.strip()]
    except (OSError, ValueError) as exc:
        raise InputError(f"cannot read per-frame ground truth {frames_p}: {exc}") from exc
    if len(frames) != int(meta.get("n_frames", -1)):
        raise InputError(f"{frames_p} has {len(frames)} lines but {meta_p} says n_frames={meta.get('n_frames')}")
    return ClipGT(d, meta, frames)


def list_clips(root) -> list[Path]:
    """Clip folders under a clips root, from its ``index.json`` (or by looking for ``gt.json``)."""
    root = Path(root)
    idx = root / "index.json"
    if idx.exists():
        data = json.loads(idx.read_text())
        if data.get("kind") == "clips":
            return [root / e["path"] for e in data["clips"]]
    return sorted(p.parent for p in root.glob("*/*/gt.json"))
