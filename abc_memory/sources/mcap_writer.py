"""Write image topics to MCAP in every encoding :class:`McapSource` reads (tests, synthetic clips).

``kind`` is one of ``foxglove-protobuf`` (``foxglove.CompressedImage``, schema =
a FileDescriptorSet built here with the field numbers of Foxglove's published
``.proto``), ``foxglove-json`` (JSON schema, ``data`` base64), ``ros2-compressed``
(``sensor_msgs/msg/CompressedImage``, CDR) or ``ros2-raw`` (``sensor_msgs/msg/Image``
bgr8, CDR). Timestamps are ``start_ns + i / fps``.
"""

from __future__ import annotations

import base64
import json
from collections.abc import Iterable
from functools import lru_cache
from pathlib import Path

import numpy as np

from abc_memory.sources import cdr

KINDS = ("foxglove-protobuf", "foxglove-json", "ros2-compressed", "ros2-raw")

_FOXGLOVE_JSON_SCHEMA = {
    "title": "foxglove.CompressedImage",
    "type": "object",
    "properties": {
        "timestamp": {
            "type": "object",
            "properties": {"sec": {"type": "integer"}, "nsec": {"type": "integer"}},
        },
        "frame_id": {"type": "string"},
        "data": {"type": "string", "contentEncoding": "base64"},
        "format": {"type": "string"},
    },
}

_ROS2_COMPRESSED_DEF = "std_msgs/Header header\nstring format\nuint8[] data\n"
_ROS2_IMAGE_DEF = (
    "std_msgs/Header header\nuint32 height\nuint32 width\nstring encoding\nuint8 is_bigendian\n"
    "uint32 step\nuint8[] data\n"
)


@lru_cache(maxsize=1)
def foxglove_compressed_image_class():
    """``(message class, FileDescriptorSet bytes)`` for ``foxglove.CompressedImage``."""
    from google.protobuf import descriptor_pb2, descriptor_pool, message_factory, timestamp_pb2

    F = descriptor_pb2.FieldDescriptorProto
    ts_file = descriptor_pb2.FileDescriptorProto()
    timestamp_pb2.DESCRIPTOR.CopyToProto(ts_file)
    fdp = descriptor_pb2.FileDescriptorProto(
        name="foxglove/CompressedImage.proto",
        package="foxglove",
        syntax="proto3",
        dependency=["google/protobuf/timestamp.proto"],
    )
    m = fdp.message_type.add(name="CompressedImage")
    m.field.add(
        name="timestamp",
        number=1,
        type=F.TYPE_MESSAGE,
        label=F.LABEL_OPTIONAL,
        type_name=".google.protobuf.Timestamp",
    )
    m.field.add(name="frame_id", number=4, type=F.TYPE_STRING, label=F.LABEL_OPTIONAL)
    m.field.add(name="data", number=2, type=F.TYPE_BYTES, label=F.LABEL_OPTIONAL)
    m.field.add(name="format", number=3, type=F.TYPE_STRING, label=F.LABEL_OPTIONAL)
    fds = descriptor_pb2.FileDescriptorSet(file=[ts_file, fdp])
    pool = descriptor_pool.DescriptorPool()
    pool.Add(ts_file)
    pool.Add(fdp)
    cls = message_factory.GetMessageClass(pool.FindMessageTypeByName("foxglove.CompressedImage"))
    return cls, fds.SerializeToString()


def _encode(frame: np.ndarray, fmt: str) -> bytes:
    import cv2

    ok, buf = cv2.imencode(".png" if fmt == "png" else ".jpg", frame)
    if not ok:
        raise ValueError("cv2.imencode failed")
    return buf.tobytes()


def write_image_mcap(
    path: str | Path,
    frames: Iterable[np.ndarray],
    *,
    fps: float = 30.0,
    topic: str = "/camera/image",
    kind: str = "foxglove-protobuf",
    fmt: str = "jpeg",
    frame_id: str = "camera",
    start_ns: int = 1_700_000_000_000_000_000,
    chunked: bool = True,
) -> int:
    """Write BGR ``frames`` as one image topic; returns the number of messages written."""
    from mcap.writer import CompressionType, Writer

    if kind not in KINDS:
        raise ValueError(f"kind must be one of {KINDS}, got {kind!r}")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    n = 0
    with open(path, "wb") as f:
        w = Writer(
            f,
            chunk_size=1 << 20 if chunked else 1,
            compression=CompressionType.ZSTD if chunked else CompressionType.NONE,
            use_chunking=chunked,
        )
        w.start(profile="ros2" if kind.startswith("ros2") else "", library="abc_memory")
        if kind == "foxglove-protobuf":
            cls, fds = foxglove_compressed_image_class()
            sid = w.register_schema("foxglove.CompressedImage", "protobuf", fds)
            cid = w.register_channel(topic, "protobuf", sid)
        elif kind == "foxglove-json":
            sid = w.register_schema(
                "foxglove.CompressedImage", "jsonschema", json.dumps(_FOXGLOVE_JSON_SCHEMA).encode()
            )
            cid = w.register_channel(topic, "json", sid)
        elif kind == "ros2-compressed":
            sid = w.register_schema(
                "sensor_msgs/msg/CompressedImage", "ros2msg", _ROS2_COMPRESSED_DEF.encode()
            )
            cid = w.register_channel(topic, "cdr", sid)
        else:
            sid = w.register_schema("sensor_msgs/msg/Image", "ros2msg", _ROS2_IMAGE_DEF.encode())
            cid = w.register_channel(topic, "cdr", sid)
        for i, frame in enumerate(frames):
            t_ns = start_ns + int(round(i * 1e9 / fps))
            stamp = t_ns * 1e-9
            if kind == "foxglove-protobuf":
                msg = cls(frame_id=frame_id, data=_encode(frame, fmt), format=fmt)
                msg.timestamp.seconds, msg.timestamp.nanos = divmod(t_ns, 1_000_000_000)
                data = msg.SerializeToString()
            elif kind == "foxglove-json":
                sec, nsec = divmod(t_ns, 1_000_000_000)
                payload = base64.b64encode(_encode(frame, fmt)).decode()
                data = json.dumps(
                    {
                        "timestamp": {"sec": sec, "nsec": nsec},
                        "frame_id": frame_id,
                        "data": payload,
                        "format": fmt,
                    }
                ).encode()
            elif kind == "ros2-compressed":
                data = cdr.write_compressed_image(stamp, frame_id, fmt, _encode(frame, fmt))
            else:
                h, wd = frame.shape[:2]
                data = cdr.write_image(
                    stamp, frame_id, h, wd, "bgr8", wd * 3, np.ascontiguousarray(frame).tobytes()
                )
            w.add_message(cid, log_time=t_ns, data=data, publish_time=t_ns, sequence=i)
            n += 1
        w.finish()
    return n
