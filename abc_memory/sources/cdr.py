"""A small ROS 2 CDR reader for the two image messages a camera topic carries.

ROS 2 serializes messages as OMG CDR with a 4-byte encapsulation header
(``00 01`` little-endian, ``00 00`` big-endian; XCDR2 plain ``00 07``/``00 06``).
Primitives are aligned to their size relative to the end of that header; a
string is a uint32 length (including the NUL) then the bytes; ``uint8[]`` is a
uint32 count then the bytes. Our messages hold no 8-byte primitives, so the
XCDR2 alignment cap (4) does not change the layout. Layouts:

* ``sensor_msgs/msg/CompressedImage``: Header header, string format, uint8[] data
* ``sensor_msgs/msg/Image``: Header header, uint32 height, uint32 width, string encoding,
  uint8 is_bigendian, uint32 step, uint8[] data
* ``foxglove_msgs/msg/CompressedImage``: builtin_interfaces/Time timestamp, string frame_id,
  uint8[] data, string format
* ``std_msgs/msg/Header``: builtin_interfaces/Time stamp (int32 sec, uint32 nanosec), string frame_id
"""

from __future__ import annotations

import struct
from dataclasses import dataclass

_ENCAPSULATIONS = {b"\x00\x00": ">", b"\x00\x01": "<", b"\x00\x06": ">", b"\x00\x07": "<"}


class CdrError(ValueError):
    """The bytes are not a valid CDR message of the expected type."""


class CdrReader:
    def __init__(self, data: bytes):
        if len(data) < 4:
            raise CdrError(f"CDR message too short ({len(data)} bytes)")
        endian = _ENCAPSULATIONS.get(bytes(data[:2]))
        if endian is None:
            raise CdrError(f"unsupported CDR encapsulation {bytes(data[:2]).hex()} (plain CDR/XCDR2 only)")
        self._e = endian
        self._buf = memoryview(data)[4:]
        self._pos = 0

    def _align(self, n: int) -> None:
        self._pos += (-self._pos) % n

    def _take(self, n: int) -> memoryview:
        if n < 0 or self._pos + n > len(self._buf):
            raise CdrError(
                f"CDR message ends early: need {n} bytes at offset {self._pos}, have {len(self._buf)}"
            )
        out = self._buf[self._pos : self._pos + n]
        self._pos += n
        return out

    def _prim(self, fmt: str, size: int):
        self._align(size)
        return struct.unpack(self._e + fmt, self._take(size))[0]

    def uint8(self) -> int:
        return self._prim("B", 1)

    def int32(self) -> int:
        return self._prim("i", 4)

    def uint32(self) -> int:
        return self._prim("I", 4)

    def string(self) -> str:
        n = self.uint32()
        raw = bytes(self._take(n))
        if n and raw[-1:] == b"\0":
            raw = raw[:-1]
        try:
            return raw.decode("utf-8")
        except UnicodeDecodeError as exc:
            raise CdrError(f"CDR string is not UTF-8: {exc}") from exc

    def bytes_seq(self) -> bytes:
        n = self.uint32()
        return bytes(self._take(n))

    def time(self) -> float:
        sec = self.int32()
        nsec = self.uint32()
        return sec + nsec * 1e-9


@dataclass(frozen=True)
class ImageMessage:
    """The fields an image topic needs, whatever message type carried them."""

    stamp: float
    frame_id: str
    data: bytes
    format: str = ""  # compressed images: 'jpeg', 'png', ...
    encoding: str = ""  # raw images: 'rgb8', 'bgr8', 'mono8', 'rgba8', 'bgra8'
    width: int = 0
    height: int = 0
    step: int = 0
    is_bigendian: bool = False

    @property
    def compressed(self) -> bool:
        return not self.encoding


def parse_compressed_image(data: bytes) -> ImageMessage:
    r = CdrReader(data)
    stamp = r.time()
    frame_id = r.string()
    fmt = r.string()
    payload = r.bytes_seq()
    return ImageMessage(stamp=stamp, frame_id=frame_id, data=payload, format=fmt)


def parse_image(data: bytes) -> ImageMessage:
    r = CdrReader(data)
    stamp = r.time()
    frame_id = r.string()
    height = r.uint32()
    width = r.uint32()
    encoding = r.string()
    big = bool(r.uint8())
    step = r.uint32()
    payload = r.bytes_seq()
    return ImageMessage(
        stamp=stamp,
        frame_id=frame_id,
        data=payload,
        encoding=encoding or "?",
        width=width,
        height=height,
        step=step,
        is_bigendian=big,
    )


def parse_foxglove_compressed_image(data: bytes) -> ImageMessage:
    r = CdrReader(data)
    stamp = r.time()
    frame_id = r.string()
    payload = r.bytes_seq()
    fmt = r.string()
    return ImageMessage(stamp=stamp, frame_id=frame_id, data=payload, format=fmt)


# ---- writers: used by tests and by the synthetic-data generator to produce ROS 2 recordings ----


class CdrWriter:
    def __init__(self) -> None:
        self._buf = bytearray(b"\x00\x01\x00\x00")

    def _align(self, n: int) -> None:
        pos = len(self._buf) - 4
        self._buf += b"\0" * ((-pos) % n)

    def uint8(self, v: int) -> None:
        self._buf += struct.pack("<B", v)

    def int32(self, v: int) -> None:
        self._align(4)
        self._buf += struct.pack("<i", v)

    def uint32(self, v: int) -> None:
        self._align(4)
        self._buf += struct.pack("<I", v)

    def string(self, s: str) -> None:
        raw = s.encode() + b"\0"
        self.uint32(len(raw))
        self._buf += raw

    def bytes_seq(self, b: bytes) -> None:
        self.uint32(len(b))
        self._buf += b

    def time(self, t: float) -> None:
        sec = int(t // 1)
        self.int32(sec)
        self.uint32(int(round((t - sec) * 1e9)) % 1_000_000_000)

    def getvalue(self) -> bytes:
        return bytes(self._buf)


def write_compressed_image(stamp: float, frame_id: str, fmt: str, payload: bytes) -> bytes:
    w = CdrWriter()
    w.time(stamp)
    w.string(frame_id)
    w.string(fmt)
    w.bytes_seq(payload)
    return w.getvalue()


def write_image(
    stamp: float, frame_id: str, height: int, width: int, encoding: str, step: int, payload: bytes
) -> bytes:
    w = CdrWriter()
    w.time(stamp)
    w.string(frame_id)
    w.uint32(height)
    w.uint32(width)
    w.string(encoding)
    w.uint8(0)
    w.uint32(step)
    w.bytes_seq(payload)
    return w.getvalue()
