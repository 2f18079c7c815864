"""EPIC-KITCHENS-100 hand-object detections: the protobuf wire format and the pickle around it.

A real EPIC user's file (``P01/P01_01.pkl``) is a pickled Python ``list`` of
``bytes``, one serialized ``model.detections.Detections`` message per frame, in
frame order. Boxes and offsets are normalised to the frame size; frame numbers
are 1-based. The message types are built here from descriptors (no ``protoc``
step), with the field numbers of the ``epic_kitchens.hoa`` library.

Pickles can run code when loaded. :func:`load_pickle` uses an unpickler that
admits no class at all: a list of bytes needs none, and a hostile file fails
with :class:`~abc_memory.errors.InputError` before anything runs.
"""

from __future__ import annotations

import io
import pickle
from functools import lru_cache
from pathlib import Path

from google.protobuf import descriptor_pb2, descriptor_pool, message_factory

from abc_memory.detections.types import CONTACT_STATES, FrameDetections, HandDetection, ObjectDetection
from abc_memory.errors import InputError

_PACKAGE = "model.detections"
_STATE_NAMES = ["NO_CONTACT", "SELF_CONTACT", "ANOTHER_PERSON", "PORTABLE_OBJECT", "STATIONARY_OBJECT"]
_SIDE_NAMES = ["LEFT", "RIGHT"]


@lru_cache(maxsize=1)
def message_classes() -> dict[str, type]:
    """The ``Detections``, ``HandDetection``, ``ObjectDetection``, ``BBox``, ``FloatVector`` classes."""
    F = descriptor_pb2.FieldDescriptorProto
    fdp = descriptor_pb2.FileDescriptorProto(
        name="abc_memory/epic_hoa_detections.proto", package=_PACKAGE, syntax="proto3"
    )

    def enum(name: str, values: list[str]) -> None:
        e = fdp.enum_type.add(name=name)
        for i, v in enumerate(values):
            e.value.add(name=v, number=i)

    def message(name: str, fields: list[tuple[str, int, int, str | None, bool]]) -> None:
        m = fdp.message_type.add(name=name)
        for fname, number, ftype, type_name, repeated in fields:
            f = m.field.add(name=fname, number=number, type=ftype)
            f.label = F.LABEL_REPEATED if repeated else F.LABEL_OPTIONAL
            if type_name:
                f.type_name = f".{_PACKAGE}.{type_name}"

    enum("HandState", _STATE_NAMES)
    enum("HandSide", _SIDE_NAMES)
    message("FloatVector", [("x", 1, F.TYPE_FLOAT, None, False), ("y", 2, F.TYPE_FLOAT, None, False)])
    message(
        "BBox",
        [
            ("left", 1, F.TYPE_FLOAT, None, False),
            ("top", 2, F.TYPE_FLOAT, None, False),
            ("right", 3, F.TYPE_FLOAT, None, False),
            ("bottom", 4, F.TYPE_FLOAT, None, False),
        ],
    )
    message(
        "HandDetection",
        [
            ("bbox", 1, F.TYPE_MESSAGE, "BBox", False),
            ("score", 2, F.TYPE_FLOAT, None, False),
            ("state", 3, F.TYPE_ENUM, "HandState", False),
            ("object_offset", 4, F.TYPE_MESSAGE, "FloatVector", False),
            ("side", 5, F.TYPE_ENUM, "HandSide", False),
        ],
    )
    message(
        "ObjectDetection",
        [("bbox", 1, F.TYPE_MESSAGE, "BBox", False), ("score", 2, F.TYPE_FLOAT, None, False)],
    )
    message(
        "Detections",
        [
            ("video_id", 1, F.TYPE_STRING, None, False),
            ("frame_number", 2, F.TYPE_INT32, None, False),
            ("hands", 3, F.TYPE_MESSAGE, "HandDetection", True),
            ("objects", 4, F.TYPE_MESSAGE, "ObjectDetection", True),
        ],
    )
    pool = descriptor_pool.DescriptorPool()
    pool.Add(fdp)
    names = ["Detections", "HandDetection", "ObjectDetection", "BBox", "FloatVector"]
    return {n: message_factory.GetMessageClass(pool.FindMessageTypeByName(f"{_PACKAGE}.{n}")) for n in names}


def encode_frame(det: FrameDetections, video_id: str) -> bytes:
    """Serialize one frame's detections as EPIC does: normalised boxes, 1-based frame number."""
    cls = message_classes()
    w, h = float(det.width), float(det.height)
    msg = cls["Detections"](video_id=video_id, frame_number=det.frame + 1)
    for hand in det.hands:
        m = msg.hands.add()
        m.bbox.left, m.bbox.top = hand.box[0] / w, hand.box[1] / h
        m.bbox.right, m.bbox.bottom = hand.box[2] / w, hand.box[3] / h
        m.score = hand.score
        m.state = CONTACT_STATES.index(hand.state)
        m.side = 0 if hand.side == "left" else 1
        m.object_offset.x, m.object_offset.y = hand.offset[0] / w, hand.offset[1] / h
    for obj in det.objects:
        m = msg.objects.add()
        m.bbox.left, m.bbox.top = obj.box[0] / w, obj.box[1] / h
        m.bbox.right, m.bbox.bottom = obj.box[2] / w, obj.box[3] / h
        m.score = obj.score
    return msg.SerializeToString()


def decode_frame(data: bytes, width: int, height: int) -> tuple[str, FrameDetections]:
    """Parse one serialized ``Detections`` message into pixel coordinates of a ``width`` x ``height`` frame."""
    msg = message_classes()["Detections"]()
    msg.ParseFromString(data)
    if msg.frame_number < 1:
        raise ValueError(f"frame_number must be >= 1 (EPIC numbers frames from 1), got {msg.frame_number}")
    hands = []
    for m in msg.hands:
        if m.state >= len(CONTACT_STATES) or m.side > 1:
            raise ValueError(f"unknown hand state {m.state} or side {m.side}")
        b = m.bbox
        box = (b.left * width, b.top * height, b.right * width, b.bottom * height)
        box = (min(box[0], box[2]), min(box[1], box[3]), max(box[0], box[2]), max(box[1], box[3]))
        hands.append(
            HandDetection(
                box=box,
                score=float(m.score),
                side="left" if m.side == 0 else "right",
                state=CONTACT_STATES[m.state],
                offset=(m.object_offset.x * width, m.object_offset.y * height),
            )
        )
    objects = []
    for m in msg.objects:
        b = m.bbox
        box = (b.left * width, b.top * height, b.right * width, b.bottom * height)
        box = (min(box[0], box[2]), min(box[1], box[3]), max(box[0], box[2]), max(box[1], box[3]))
        objects.append(ObjectDetection(box=box, score=float(m.score)))
    det = FrameDetections(
        frame=msg.frame_number - 1, width=width, height=height, hands=tuple(hands), objects=tuple(objects)
    )
    return msg.video_id, det


class _NoClassUnpickler(pickle.Unpickler):
    """Refuses every global: a list of bytes needs none, so anything else is hostile or wrong."""

    def find_class(self, module: str, name: str):  # noqa: D401
        raise pickle.UnpicklingError(f"refused to load {module}.{name}: HOA pickles hold only a list of bytes")


def load_pickle(path: str | Path) -> list[bytes]:
    """Read an EPIC HOA pickle safely: a list of serialized messages, or a clear InputError."""
    path = Path(path)
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise InputError(f"cannot read hand-object pickle {path}: {exc.strerror or exc}") from exc
    if not data:
        raise InputError(f"hand-object pickle {path} is empty")
    try:
        obj = _NoClassUnpickler(io.BytesIO(data)).load()
    except Exception as exc:  # noqa: BLE001 - any failure of an untrusted file is the file's fault
        raise InputError(f"hand-object pickle {path} is not a list of serialized detections: {exc}") from exc
    if not isinstance(obj, list) or not all(isinstance(b, (bytes, bytearray)) for b in obj):
        raise InputError(f"hand-object pickle {path} must hold a list of bytes, got {type(obj).__name__}")
    return [bytes(b) for b in obj]


def dump_pickle(messages: list[bytes], path: str | Path) -> None:
    """Write a list of serialized messages as EPIC does (protocol 4 keeps old readers happy)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "wb") as f:
        pickle.dump(list(messages), f, protocol=4)
    tmp.replace(path)
