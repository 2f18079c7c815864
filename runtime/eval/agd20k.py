"""Reader for AGD20K-layout affordance data.

The layout (Luo et al. 2022, the test split the paper evaluates on)::

    DATA/egocentric/<action>/<object>/<image>.jpg     # the images
    DATA/GT/<action>/<object>/<image>.png             # grayscale 0-255 heat maps, same stem
    DATA/boxes.json                                   # optional: {"<action>/<object>/<image>.jpg": [x1,y1,x2,y2]}

It must read data the project did not write, so it is lenient where that is
harmless and loud where it is not: image names may be nested below the object
folder (the category is always the second path component), any image size
works, hidden files (``.DS_Store``, ``._foo.jpg``) and non-image files are
ignored, an image without a ground-truth map or one that cannot be read is
skipped with a warning (collected in :attr:`Dataset.warnings`, which the report
prints). When there is no box for an image, the object box is the support of
its heat map (``heat > support_threshold``), dilated by ``box_dilation`` of the
box size on each side and clipped to the image.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from abc_memory.errors import InputError

IMAGE_SUFFIXES = (".jpg", ".jpeg", ".png", ".bmp", ".webp")
GT_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp")


@dataclass(frozen=True)
class DatasetConfig:
    """How boxes are found when the box file does not give one."""

    support_threshold: float = 0.0  # heat > this is the heat map's support
    box_dilation: float = 0.25  # grow the support box by this fraction of its size on each side
    boxes_file: str = "boxes.json"  # looked up in DATA when --boxes is not given


@dataclass
class Sample:
    """One evaluation image: where it is, its category, and the object box to query with."""

    key: str  # path relative to egocentric/, with forward slashes: "hold/knife/knife_001.jpg"
    image_path: Path
    gt_path: Path
    action: str
    category: str
    box: tuple[float, float, float, float] | None  # None: derive from the heat map when loaded
    box_source: str  # "file" or "heatmap"

    def load(self, config: DatasetConfig = DatasetConfig()) -> tuple[np.ndarray, np.ndarray, tuple]:
        """(rgb uint8 HxWx3, heat float32 HxW in 0-255, box) — the box from the file or the heat map."""
        rgb = read_rgb(self.image_path)
        heat = read_heat(self.gt_path)
        box = self.box if self.box is not None else box_from_heat(heat, config)
        if box is None:  # an empty heat map and no box: the whole image
            box = (0.0, 0.0, float(rgb.shape[1]), float(rgb.shape[0]))
        return rgb, heat, box


@dataclass
class Dataset:
    root: Path
    samples: list[Sample]
    warnings: list[str] = field(default_factory=list)
    boxes_path: Path | None = None

    def categories(self) -> list[str]:
        return sorted({s.category for s in self.samples})


def read_rgb(path: Path) -> np.ndarray:
    import cv2

    data = np.fromfile(str(path), dtype=np.uint8)
    img = cv2.imdecode(data, cv2.IMREAD_COLOR) if data.size else None
    if img is None:
        raise InputError(f"{path}: not a readable image")
    return cv2.cvtColor(img, cv2.COLOR_BGR2RGB)


def read_heat(path: Path) -> np.ndarray:
    """A ground-truth heat map as float32 0-255 (colour files are reduced to their luminance)."""
    import cv2

    data = np.fromfile(str(path), dtype=np.uint8)
    img = cv2.imdecode(data, cv2.IMREAD_UNCHANGED) if data.size else None
    if img is None:
        raise InputError(f"{path}: not a readable heat map")
    if img.ndim == 3:
        img = cv2.cvtColor(img[..., :3], cv2.COLOR_BGR2GRAY)
    img = img.astype(np.float32)
    if img.max() > 255:  # 16-bit maps: scale to 0-255
        img = img * (255.0 / 65535.0)
    return img


def box_from_heat(heat: np.ndarray, config: DatasetConfig = DatasetConfig()):
    """Bounding box of ``heat > support_threshold``, dilated and clipped; None if the map is empty."""
    ys, xs = np.nonzero(heat > config.support_threshold)
    if len(xs) == 0:
        return None
    x1, y1, x2, y2 = float(xs.min()), float(ys.min()), float(xs.max() + 1), float(ys.max() + 1)
    dx, dy = (x2 - x1) * config.box_dilation, (y2 - y1) * config.box_dilation
    h, w = heat.shape[:2]
    return (max(0.0, x1 - dx), max(0.0, y1 - dy), min(float(w), x2 + dx), min(float(h), y2 + dy))


def _gt_suffixes(image_suffix: str) -> list[str]:
    """Suffixes a ground-truth file may have, lower and upper case, ``.png`` first."""
    out = []
    for suf in GT_SUFFIXES + (image_suffix,):
        for v in (suf.lower(), suf.upper()):
            if v not in out:
                out.append(v)
    return out


def _hidden(rel: Path) -> bool:
    return any(part.startswith(".") or part.startswith("__MACOSX") for part in rel.parts)


def _load_boxes(path: Path) -> dict[str, tuple[float, float, float, float]]:
    try:
        raw = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise InputError(f"{path}: not a readable JSON box file ({exc})") from exc
    if not isinstance(raw, dict):
        raise InputError(f"{path}: a box file must be a JSON object {{image key: [x1, y1, x2, y2]}}")
    boxes = {}
    for key, value in raw.items():
        try:
            x1, y1, x2, y2 = (float(v) for v in value)
        except (TypeError, ValueError) as exc:
            raise InputError(f"{path}: box of {key!r} must be [x1, y1, x2, y2], got {value!r}") from exc
        if not (x2 > x1 and y2 > y1):
            raise InputError(f"{path}: box of {key!r} is degenerate: {value!r}")
        k = str(key).replace("\\", "/").lstrip("./")
        if k.startswith("egocentric/"):
            k = k[len("egocentric/"):]
        boxes[k] = (x1, y1, x2, y2)
    return boxes


def _find_dir(root: Path, name: str) -> Path | None:
    for child in sorted(root.iterdir()) if root.is_dir() else []:
        if child.is_dir() and child.name.lower() == name.lower():
            return child
    return None


def open_dataset(root, boxes=None, config: DatasetConfig = DatasetConfig(), actions=None) -> Dataset:
    """Index an AGD20K-layout folder (``egocentric/`` and ``GT/``); nothing is decoded yet.

    ``actions`` keeps only those action folders (the paper evaluates ``hold``); None keeps all.
    """
    root = Path(root)
    if not root.is_dir():
        raise InputError(f"{root}: no such data folder")
    ego = _find_dir(root, "egocentric")
    gt = _find_dir(root, "GT")
    if ego is None or gt is None:
        missing = " and ".join(n for n, d in (("egocentric/", ego), ("GT/", gt)) if d is None)
        raise InputError(f"{root}: not an AGD20K-layout folder (no {missing} inside)")
    boxes_path = Path(boxes) if boxes else (root / config.boxes_file)
    if boxes and not boxes_path.is_file():
        raise InputError(f"{boxes_path}: no such box file")
    box_map = _load_boxes(boxes_path) if boxes_path.is_file() else {}
    warnings: list[str] = []
    samples: list[Sample] = []
    for path in sorted(ego.rglob("*")):
        if not path.is_file():
            continue
        rel = path.relative_to(ego)
        if _hidden(rel) or path.suffix.lower() not in IMAGE_SUFFIXES:
            continue
        key = rel.as_posix()
        if len(rel.parts) < 3:
            warnings.append(f"{key}: skipped, not under egocentric/<action>/<object>/")
            continue
        if actions and rel.parts[0].lower() not in {a.lower() for a in actions}:
            continue
        gt_path = next(
            (p for p in (gt / rel.with_suffix(s) for s in _gt_suffixes(path.suffix)) if p.is_file()), None
        )
        if gt_path is None:
            warnings.append(f"{key}: skipped, no ground truth at GT/{rel.with_suffix('.png').as_posix()}")
            continue
        box = box_map.get(key)
        samples.append(
            Sample(
                key=key,
                image_path=path,
                gt_path=gt_path,
                action=rel.parts[0],
                category=rel.parts[1].strip().lower(),
                box=box,
                box_source="file" if box is not None else "heatmap",
            )
        )
    if not samples:
        which = f" of action(s) {', '.join(actions)}" if actions else ""
        raise InputError(f"{root}: no image{which} under egocentric/<action>/<object>/ has a ground-truth map in GT/")
    return Dataset(root=root, samples=samples, warnings=warnings, boxes_path=boxes_path if box_map else None)
