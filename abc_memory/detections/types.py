"""The detection data model shared by every backend (HOA pickles, JSON Lines, built-in).

Conventions (project-wide):

* ``frame`` is the 0-based position of the frame in its source. EPIC pickles
  number frames from 1; their loader subtracts one.
* Boxes are ``[x1, y1, x2, y2]`` in pixels of the frame the detections belong to.
* ``offset`` is the hand's object-offset vector in pixels: from the hand box
  centre towards the centre of the object it holds (Shan et al. 2020 predict it
  as a unit vector times a magnitude, normalised to the frame; loaders scale it).
* Contact states are the five of Shan et al. 2020.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from typing import Any

CONTACT_STATES = ("no_contact", "self_contact", "other_person", "portable_object", "stationary_object")
HAND_SIDES = ("left", "right")
OBJECT_CONTACT_STATES = ("portable_object", "stationary_object")


def _box(value: Any, what: str) -> tuple[float, float, float, float]:
    if not isinstance(value, (list, tuple)) or len(value) != 4:
        raise ValueError(f"{what} must be a list of 4 numbers [x1, y1, x2, y2], got {value!r}")
    x1, y1, x2, y2 = (float(v) for v in value)
    if not (x2 >= x1 and y2 >= y1):
        raise ValueError(f"{what} has x2 < x1 or y2 < y1: {value!r}")
    return (x1, y1, x2, y2)


@dataclass(frozen=True)
class HandDetection:
    box: tuple[float, float, float, float]
    score: float
    side: str
    state: str
    offset: tuple[float, float] = (0.0, 0.0)

    def __post_init__(self) -> None:
        if self.side not in HAND_SIDES:
            raise ValueError(f"hand side must be one of {HAND_SIDES}, got {self.side!r}")
        if self.state not in CONTACT_STATES:
            raise ValueError(f"hand contact state must be one of {CONTACT_STATES}, got {self.state!r}")

    @property
    def centre(self) -> tuple[float, float]:
        return ((self.box[0] + self.box[2]) / 2, (self.box[1] + self.box[3]) / 2)

    @property
    def in_object_contact(self) -> bool:
        return self.state in OBJECT_CONTACT_STATES

    def to_json(self) -> dict:
        return {
            "box": [round(v, 3) for v in self.box],
            "score": round(float(self.score), 5),
            "side": self.side,
            "state": self.state,
            "offset": [round(v, 3) for v in self.offset],
        }

    @classmethod
    def from_json(cls, d: dict) -> HandDetection:
        off = d.get("offset", (0.0, 0.0))
        if not isinstance(off, (list, tuple)) or len(off) != 2:
            raise ValueError(f"hand offset must be [dx, dy], got {off!r}")
        return cls(
            box=_box(d.get("box"), "hand box"),
            score=float(d.get("score", 1.0)),
            side=str(d.get("side")),
            state=str(d.get("state")),
            offset=(float(off[0]), float(off[1])),
        )


@dataclass(frozen=True)
class ObjectDetection:
    box: tuple[float, float, float, float]
    score: float

    @property
    def centre(self) -> tuple[float, float]:
        return ((self.box[0] + self.box[2]) / 2, (self.box[1] + self.box[3]) / 2)

    def to_json(self) -> dict:
        return {"box": [round(v, 3) for v in self.box], "score": round(float(self.score), 5)}

    @classmethod
    def from_json(cls, d: dict) -> ObjectDetection:
        return cls(box=_box(d.get("box"), "object box"), score=float(d.get("score", 1.0)))


@dataclass(frozen=True)
class FrameDetections:
    frame: int
    width: int
    height: int
    hands: tuple[HandDetection, ...] = field(default_factory=tuple)
    objects: tuple[ObjectDetection, ...] = field(default_factory=tuple)

    def to_json(self) -> dict:
        return {
            "frame": int(self.frame),
            "width": int(self.width),
            "height": int(self.height),
            "hands": [h.to_json() for h in self.hands],
            "objects": [o.to_json() for o in self.objects],
        }

    def to_line(self) -> str:
        return json.dumps(self.to_json(), separators=(",", ":"))

    @classmethod
    def from_json(cls, d: dict) -> FrameDetections:
        if not isinstance(d, dict):
            raise ValueError(f"a detections line must be a JSON object, got {type(d).__name__}")
        for key in ("frame", "width", "height"):
            if key not in d:
                raise ValueError(f"missing field {key!r}")
        frame = int(d["frame"])
        if frame < 0:
            raise ValueError(f"frame must be >= 0, got {frame}")
        return cls(
            frame=frame,
            width=int(d["width"]),
            height=int(d["height"]),
            hands=tuple(HandDetection.from_json(h) for h in d.get("hands", [])),
            objects=tuple(ObjectDetection.from_json(o) for o in d.get("objects", [])),
        )
