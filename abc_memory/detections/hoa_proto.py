"""EPIC-KITCHENS-100 hand-object detections: the protobuf wire format and the pickle around it.

A real EPIC user's file (``P01/P01_01.pkl``) is a pickled Python ``list`` of
``bytes``, one serialized ``model.detections.Detections`` message per frame, in
frame order. Boxes and offsets are normalised to the frame size; frame numbers
are 1-based. The message types are built here from descriptors (no ``protoc``
step), with the field numbers of the ``epic_kitchens.hoa`` library.

Pickles can run code when loaded. :func:`load_pickle` uses an unpickler that
admits no class at all: a list of bytes needs none, and a hostile file fails
with :class:`~abc_memory.errors.InputError` before anything runs.
:func:`iter_pickled_bytes` goes further for long videos: it walks the pickle's
opcodes without building anything and yields where each message's bytes lie in
the file, so a reader holds an index of offsets rather than every message; any
opcode that a list of bytes does not need (a global, a call) is refused.
"""

from __future__ import annotations

import io
import pickle
import pickletools
from collections.abc import Iterator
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


# opcodes a pickled list of bytes is made of (protocols 3-5); their arguments' length prefix in bytes
_BYTES_OPS = {"SHORT_BINBYTES": 1, "BINBYTES": 4, "BINBYTES8": 8, "BYTEARRAY8": 8}
_MEMO_PUT = {"MEMOIZE", "BINPUT", "LONG_BINPUT", "PUT"}
_MEMO_GET = {"BINGET", "LONG_BINGET", "GET"}
_NEUTRAL = {"PROTO", "FRAME"}


class _NotAListOfBytes(ValueError):
    pass


def iter_pickled_bytes(path: str | Path) -> Iterator[tuple[int, int]]:
    """``(offset, length)`` in the file of each ``bytes`` item of a pickled list, in list order.

    Nothing is unpickled: the opcodes are read as a stream (constant memory) and
    only those a list of bytes is made of are admitted, so a hostile or foreign
    file raises :class:`InputError` naming the opcode and its byte position.
    """
    path = Path(path)
    try:
        f = open(path, "rb")  # noqa: SIM115 - closed below
    except OSError as exc:
        raise InputError(f"cannot read hand-object pickle {path}: {exc.strerror or exc}") from exc
    memo: dict[int, tuple[int, int] | None] = {}
    last: tuple[int, int] | None = None  # the object on top of the stack, if it is bytes
    state = "start"  # start -> list -> (items) -> stop
    pending: list[tuple[int, int]] = []
    n_items = 0
    with f:
        if not f.read(1):
            raise InputError(f"hand-object pickle {path} is empty")
        f.seek(0)
        try:
            for op, arg, pos in pickletools.genops(f):
                name = op.name
                if name in _NEUTRAL:
                    continue
                if state == "start":
                    if name != "EMPTY_LIST":
                        raise _NotAListOfBytes(f"refused: it starts with {name} at byte {pos}, not a list")
                    state, last = "list", None
                    continue
                if name == "STOP":
                    state = "stop"
                    break
                if name in _MEMO_PUT:
                    memo[len(memo) if name == "MEMOIZE" else int(arg)] = last
                elif name in _MEMO_GET:
                    if memo.get(int(arg)) is None:
                        raise _NotAListOfBytes(f"memo reference {arg} at byte {pos} is not a bytes item")
                    last = memo[int(arg)]
                    pending.append(last)
                elif name in _BYTES_OPS:
                    last = (pos + 1 + _BYTES_OPS[name], len(arg))
                    pending.append(last)
                elif name == "MARK":
                    last = None
                elif name in ("APPENDS", "APPEND"):
                    yield from pending
                    n_items += len(pending)
                    pending, last = [], None
                else:
                    raise _NotAListOfBytes(f"refused opcode {name} at byte {pos} (a list of bytes needs none)")
        except _NotAListOfBytes as exc:
            raise InputError(f"hand-object pickle {path} is not a list of serialized detections: {exc}") from exc
        except Exception as exc:  # noqa: BLE001 - a cut-off or garbled file is the file's fault
            raise InputError(f"hand-object pickle {path} is damaged: {exc}") from exc
    if state != "stop":
        raise InputError(f"hand-object pickle {path} is damaged: it ends before its STOP opcode")
    if pending:
        raise InputError(f"hand-object pickle {path} is not a list of bytes: items outside the list")


def dump_pickle(messages: list[bytes], path: str | Path) -> None:
    """Write a list of serialized messages as EPIC does (protocol 4 keeps old readers happy)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "wb") as f:
        pickle.dump(list(messages), f, protocol=4)
    tmp.replace(path)
