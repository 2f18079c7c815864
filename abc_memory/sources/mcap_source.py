"""MCAP image topics: ``foxglove.CompressedImage``/``RawImage`` (protobuf or JSON) and ROS 2 CDR images.

Supported (schema name, message encoding):

* ``foxglove.CompressedImage`` and ``foxglove.RawImage`` in ``protobuf`` (the class is built
  from the schema's own FileDescriptorSet, so any producer's descriptor works) or ``json``
  (``data`` base64, as Foxglove writes it);
* ``sensor_msgs/msg/CompressedImage``, ``sensor_msgs/msg/Image`` and
  ``foxglove_msgs/msg/CompressedImage`` in ``cdr`` (parsed by :mod:`abc_memory.sources.cdr`).
  Raw encodings: rgb8, bgr8, mono8, rgba8, bgra8.

The file is scanned once at open with a small record reader of our own: only
record headers are read (message bodies are skipped by seeking, chunks are
decompressed), which builds an in-memory index ``frame -> location``. So files
without a summary section (what ROS 2 recorders and crashed writers leave) are
counted exactly, and ``read(i)`` seeks straight to message ``i``. Frames are the
topic's messages in file order; timestamps are the messages' ``log_time`` in
seconds. A truncated file keeps every complete message: iteration yields them,
then raises :class:`FrameSourceError` at the first missing frame.
"""

from __future__ import annotations

import base64
import json
import struct
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from abc_memory.errors import InputError
from abc_memory.sources import cdr
from abc_memory.sources.base import FrameSource, FrameSourceError, sha256_file
from abc_memory.sources.images import decode_image

MAGIC = b"\x89MCAP0\r\n"
OP_FOOTER, OP_SCHEMA, OP_CHANNEL, OP_MESSAGE, OP_CHUNK, OP_DATA_END = 0x02, 0x03, 0x04, 0x05, 0x06, 0x0F

SUPPORTED = {
    ("foxglove.CompressedImage", "protobuf"),
    ("foxglove.CompressedImage", "json"),
    ("foxglove.RawImage", "protobuf"),
    ("foxglove.RawImage", "json"),
    ("sensor_msgs/msg/CompressedImage", "cdr"),
    ("sensor_msgs/msg/Image", "cdr"),
    ("foxglove_msgs/msg/CompressedImage", "cdr"),
}
RAW_ENCODINGS = {"rgb8": 3, "bgr8": 3, "mono8": 1, "rgba8": 4, "bgra8": 4}


def _supported_text() -> str:
    return ", ".join(f"{s} ({e})" for s, e in sorted(SUPPORTED))


@dataclass(frozen=True)
class _Schema:
    id: int
    name: str
    encoding: str
    data: bytes


@dataclass(frozen=True)
class _Channel:
    id: int
    topic: str
    message_encoding: str
    schema_id: int


class _Body:
    """Little-endian field reader for one MCAP record body."""

    def __init__(self, data: bytes):
        self.d, self.p = data, 0

    def take(self, n: int) -> bytes:
        if self.p + n > len(self.d):
            raise ValueError("record body ends early")
        out = self.d[self.p : self.p + n]
        self.p += n
        return out

    def u16(self) -> int:
        return struct.unpack("<H", self.take(2))[0]

    def u32(self) -> int:
        return struct.unpack("<I", self.take(4))[0]

    def u64(self) -> int:
        return struct.unpack("<Q", self.take(8))[0]

    def string(self) -> str:
        return self.take(self.u32()).decode("utf-8")


def _decompress(compression: str, data: bytes, size: int) -> bytes:
    if compression == "":
        return data
    if compression == "zstd":
        import zstandard

        return zstandard.ZstdDecompressor().decompress(data, max_output_size=size)
    if compression == "lz4":
        import lz4.frame

        return lz4.frame.decompress(data)
    raise ValueError(f"unsupported chunk compression {compression!r}")


class McapSource(FrameSource):
    def __init__(self, path: str | Path, topic: str | None = None):
        self.path = Path(path).resolve()
        self._schemas: dict[int, _Schema] = {}
        self._channels: dict[int, _Channel] = {}
        # per channel: (log_time_ns, chunk_offset or -1, start, length, channel_id); start is in the chunk's records
        self._messages: dict[int, list[tuple[int, int, int, int]]] = {}
        self._damage: str | None = None
        #: frames whose PNG failed only its checksums and were decoded leniently (see sources.images)
        self.lenient_frames = 0
        self._file = open(self.path, "rb")  # noqa: SIM115 - closed in close()
        try:
            self._scan()
            self.topic, self._channel_ids = self._select_topic(topic)
        except BaseException:
            self._file.close()
            raise
        self.uri = f"{self.path}#{self.topic}"
        # file order: a top-level message by its offset; one inside a chunk by the chunk's offset, then position
        self._index = sorted(
            (loc for cid in self._channel_ids for loc in self._messages.get(cid, [])),
            key=lambda m: (m[1], m[2]) if m[1] >= 0 else (m[2], 0),
        )
        if len(self._index) > 1 and self._index[-1][0] > self._index[0][0]:
            self.fps = (len(self._index) - 1) / ((self._index[-1][0] - self._index[0][0]) * 1e-9)
        self._decoders: dict[int, object] = {}
        self._chunk_cache: tuple[int, bytes] | None = None
        self._hash: str | None = None
        if not self._index and self._damage is None:
            raise InputError(f"{self.path}: topic {self.topic} has no messages")

    # ---- scanning ----

    def _records(self, f, start: int, end: int, chunk_offset: int):
        """Yield (opcode, body_start, length) of records in [start, end); reads bodies lazily."""
        pos = start
        while pos < end:
            f.seek(pos)
            head = f.read(9)
            if len(head) < 9:
                raise EOFError(f"record header at byte {pos} is cut off")
            op, length = struct.unpack("<BQ", head)
            if pos + 9 + length > end:
                raise EOFError(f"record at byte {pos} (opcode 0x{op:02x}) is cut off")
            yield op, pos + 9, length
            pos += 9 + length

    def _handle(self, op: int, read, start: int, length: int, chunk_offset: int) -> None:
        if op == OP_SCHEMA:
            b = _Body(read(start, length))
            sid = b.u16()
            self._schemas[sid] = _Schema(sid, b.string(), b.string(), b.take(b.u32()))
        elif op == OP_CHANNEL:
            b = _Body(read(start, length))
            cid, sid = b.u16(), b.u16()
            self._channels[cid] = _Channel(cid, b.string(), b.string(), sid)
        elif op == OP_MESSAGE:
            if length < 22:
                raise ValueError(f"message record at byte {start - 9} is too short")
            cid, _seq, log_time = struct.unpack("<HIQ", read(start, 14))
            self._messages.setdefault(cid, []).append((log_time, chunk_offset, start + 22, length - 22, cid))

    def _scan(self) -> None:
        f = self._file
        size = self.path.stat().st_size
        if f.read(8) != MAGIC:
            raise InputError(f"{self.path}: not an MCAP file (bad magic bytes)")

        def read_file(start: int, length: int) -> bytes:
            f.seek(start)
            return f.read(length)

        try:
            for op, start, length in self._records(f, 8, size, -1):
                if op == OP_FOOTER:
                    return
                if op == OP_DATA_END:
                    continue
                if op == OP_CHUNK:
                    data = self._chunk_records(start, length)

                    def read_chunk(s: int, n: int, data=data) -> bytes:
                        return data[s : s + n]

                    pos = 0
                    while pos < len(data):
                        if pos + 9 > len(data):
                            raise ValueError(f"chunk at byte {start - 9} has a cut-off record")
                        iop, ilen = struct.unpack("<BQ", data[pos : pos + 9])
                        if pos + 9 + ilen > len(data):
                            raise ValueError(f"chunk at byte {start - 9} has a cut-off record")
                        self._handle(iop, read_chunk, pos + 9, ilen, start - 9)
                        pos += 9 + ilen
                else:
                    self._handle(op, read_file, start, length, -1)
            self._damage = "the file ends without a footer (truncated)"
        except (EOFError, ValueError, UnicodeDecodeError, struct.error) as exc:
            self._damage = f"the file is truncated or corrupt: {exc}"

    def _chunk_records(self, start: int, length: int) -> bytes:
        f = self._file
        f.seek(start)
        b = _Body(f.read(length))
        b.u64(), b.u64()
        usize = b.u64()
        b.u32()
        compression = b.string()
        rlen = b.u64()
        return _decompress(compression, b.take(rlen), usize)

    def _select_topic(self, topic: str | None) -> tuple[str, list[int]]:
        by_topic: dict[str, list[_Channel]] = {}
        for ch in self._channels.values():
            by_topic.setdefault(ch.topic, []).append(ch)

        def kind(ch: _Channel) -> tuple[str, str, str]:
            s = self._schemas.get(ch.schema_id)
            return (s.name if s else "(no schema)", s.encoding if s else "", ch.message_encoding)

        if topic is not None:
            chans = by_topic.get(topic)
            if not chans:
                listing = ", ".join(sorted(by_topic)) or "none"
                raise InputError(f"{self.path}: no topic {topic!r} (topics: {listing})")
            for ch in chans:
                name, senc, menc = kind(ch)
                if (name, menc) not in SUPPORTED:
                    raise InputError(
                        f"{self.path}: topic {topic} has schema {name} (schema encoding {senc or 'none'}, "
                        f"message encoding {menc}), which is not an image message; supported: {_supported_text()}"
                    )
            return topic, [ch.id for ch in chans]
        images = sorted(
            t for t, chans in by_topic.items() if all((kind(c)[0], kind(c)[2]) in SUPPORTED for c in chans)
        )
        if len(images) == 1:
            return images[0], [ch.id for ch in by_topic[images[0]]]
        if not images:
            listing = ", ".join(
                f"{t} ({kind(c[0])[0]}, {kind(c[0])[2]})" for t, c in sorted(by_topic.items())
            )
            extra = f"; {self._damage}" if self._damage else ""
            raise InputError(
                f"{self.path}: no image topic (channels: {listing or 'none'}{extra}); supported: {_supported_text()}"
            )
        raise InputError(f"{self.path}: several image topics ({', '.join(images)}); choose one with topic=")

    # ---- decoding ----

    def _message_bytes(self, index: int) -> bytes:
        _, chunk_offset, start, length, _ = self._index[index]
        if chunk_offset < 0:
            self._file.seek(start)
            return self._file.read(length)
        if self._chunk_cache is None or self._chunk_cache[0] != chunk_offset:
            self._chunk_cache = (
                chunk_offset,
                self._chunk_records(chunk_offset + 9, self._chunk_length(chunk_offset)),
            )
        return self._chunk_cache[1][start : start + length]

    def _chunk_length(self, chunk_offset: int) -> int:
        self._file.seek(chunk_offset + 1)
        return struct.unpack("<Q", self._file.read(8))[0]

    def _image_message(self, index: int, data: bytes) -> cdr.ImageMessage:
        ch = self._channels[self._channel_of(index)]
        schema = self._schemas[ch.schema_id]
        if ch.message_encoding == "cdr":
            parse = {
                "sensor_msgs/msg/CompressedImage": cdr.parse_compressed_image,
                "sensor_msgs/msg/Image": cdr.parse_image,
                "foxglove_msgs/msg/CompressedImage": cdr.parse_foxglove_compressed_image,
            }[schema.name]
            return parse(data)
        if ch.message_encoding == "json":
            d = json.loads(data)
            payload = base64.b64decode(d.get("data", ""))
            ts = d.get("timestamp") or {}
            stamp = float(ts.get("sec", 0)) + float(ts.get("nsec", 0)) * 1e-9 if isinstance(ts, dict) else 0.0
            return self._fields(schema.name, stamp, d, payload)
        cls = self._protobuf_class(schema)
        msg = cls()
        msg.ParseFromString(data)
        stamp = msg.timestamp.seconds + msg.timestamp.nanos * 1e-9 if msg.HasField("timestamp") else 0.0
        fields = {f.name: getattr(msg, f.name) for f in msg.DESCRIPTOR.fields if f.name != "data"}
        return self._fields(schema.name, stamp, fields, bytes(msg.data))

    @staticmethod
    def _fields(schema_name: str, stamp: float, d: dict, payload: bytes) -> cdr.ImageMessage:
        frame_id = str(d.get("frame_id", ""))
        if schema_name == "foxglove.RawImage":
            return cdr.ImageMessage(
                stamp=stamp,
                frame_id=frame_id,
                data=payload,
                encoding=str(d.get("encoding", "")) or "?",
                width=int(d.get("width", 0)),
                height=int(d.get("height", 0)),
                step=int(d.get("step", 0)),
            )
        return cdr.ImageMessage(stamp=stamp, frame_id=frame_id, data=payload, format=str(d.get("format", "")))

    def _protobuf_class(self, schema: _Schema):
        cls = self._decoders.get(schema.id)
        if cls is None:
            from google.protobuf import descriptor_pb2, descriptor_pool, message_factory

            if schema.encoding != "protobuf":
                raise ValueError(f"schema {schema.name} has encoding {schema.encoding!r}, expected protobuf")
            fds = descriptor_pb2.FileDescriptorSet.FromString(schema.data)
            pool = descriptor_pool.DescriptorPool()
            for fd in fds.file:
                pool.Add(fd)
            cls = message_factory.GetMessageClass(pool.FindMessageTypeByName(schema.name))
            self._decoders[schema.id] = cls
        return cls

    def _channel_of(self, index: int) -> int:
        return self._index[index][4]

    def to_bgr(self, msg: cdr.ImageMessage) -> np.ndarray:
        import cv2

        if msg.compressed:
            try:
                img, lenient = decode_image(msg.data)
            except ValueError as exc:
                raise ValueError(f"compressed image (format {msg.format or '?'}): {exc}") from exc
            self.lenient_frames += int(lenient)
            return img
        enc = msg.encoding.lower()
        if enc not in RAW_ENCODINGS:
            raise ValueError(
                f"raw image encoding {msg.encoding!r} not supported ({', '.join(RAW_ENCODINGS)})"
            )
        c = RAW_ENCODINGS[enc]
        h, w = msg.height, msg.width
        step = msg.step or w * c
        if h <= 0 or w <= 0 or step < w * c or len(msg.data) < step * (h - 1) + w * c:
            raise ValueError(
                f"raw image {w}x{h} {enc} step {step} does not fit its {len(msg.data)} data bytes"
            )
        buf = np.frombuffer(msg.data, np.uint8)
        rows = np.lib.stride_tricks.as_strided(buf, shape=(h, w * c), strides=(step, 1))
        img = (
            np.ascontiguousarray(rows).reshape(h, w, c) if c > 1 else np.ascontiguousarray(rows).reshape(h, w)
        )
        conv = {
            "rgb8": cv2.COLOR_RGB2BGR,
            "mono8": cv2.COLOR_GRAY2BGR,
            "rgba8": cv2.COLOR_RGBA2BGR,
            "bgra8": cv2.COLOR_BGRA2BGR,
        }.get(enc)
        return cv2.cvtColor(img, conv) if conv is not None else img.copy()

    def _decode(self, index: int) -> np.ndarray:
        try:
            frame = self.to_bgr(self._image_message(index, self._message_bytes(index)))
        except Exception as exc:  # noqa: BLE001 - any failure to decode a message is the file's fault
            raise FrameSourceError(
                f"{self.path}: topic {self.topic} frame {index} does not decode: {exc}",
                path=self.path,
                frame=index,
            ) from exc
        self._note_size(frame, index)
        return frame

    # ---- interface ----

    def __len__(self) -> int:
        return len(self._index)

    @property
    def damage(self) -> str | None:
        """Why the file ends early (``None`` when it is whole)."""
        return self._damage

    def timestamp(self, index: int) -> float:
        return self._index[index][0] * 1e-9

    def iter_frames(self, start: int = 0, stop: int | None = None) -> Iterator[tuple[int, float, np.ndarray]]:
        n = len(self._index)
        stop_ = n if stop is None else min(int(stop), n)
        for index in range(max(0, int(start)), stop_):
            yield index, self.timestamp(index), self._decode(index)
        if self._damage is not None and (stop is None or stop > n):
            raise FrameSourceError(
                f"{self.path}: topic {self.topic} stops after frame {n - 1}: {self._damage}",
                path=self.path,
                frame=n,
            )

    def read(self, index: int) -> np.ndarray:
        return self._decode(self._check_index(index))

    def content_hash(self) -> str:
        if self._hash is None:
            self._hash = sha256_file(self.path).hexdigest()
        return self._hash

    def close(self) -> None:
        self._file.close()
