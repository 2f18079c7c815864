"""EPIC-KITCHENS per-video frame archives (``P01_01.tar`` of ``./frame_0000000001.jpg`` ...), read in place.

EPIC-KITCHENS-100 ships its RGB frames as one uncompressed tar per video. Unpacking
an hour of frames means 216,000 small files; this source reads them straight from
the archive instead. Opening walks the tar's 512-byte member headers once (member
data is skipped by seeking, never read) and keeps, per frame file, only its number
and where its bytes lie, so reading any frame is one seek and one read. Member
names may carry folders (``./frame_...``, ``P01_01/frame_...``); frames are matched
by file name, with the numbering rules of :mod:`abc_memory.sources.folder`.

Compressed archives (``.tar.gz``, ``.tar.bz2``, ...) cannot be read in place (no
seeking inside a compressed stream) and are refused with that reason. A tar cut
off part-way keeps every member that is whole: the index stops at the damage and
:attr:`damage` says why.
"""

from __future__ import annotations

import tarfile
from pathlib import Path, PurePosixPath

import numpy as np

from abc_memory.errors import InputError
from abc_memory.sources.base import sha256_file
from abc_memory.sources.folder import FRAME_NAME, NumberedFramesSource

TAR_SUFFIXES = (".tar",)
COMPRESSED_TAR_SUFFIXES = (".tar.gz", ".tgz", ".tar.bz2", ".tbz2", ".tar.xz", ".txz", ".tar.zst")


def is_tar_path(path: Path) -> bool:
    name = path.name.lower()
    return name.endswith(TAR_SUFFIXES) or name.endswith(COMPRESSED_TAR_SUFFIXES)


class FrameTarSource(NumberedFramesSource):
    def __init__(self, path: str | Path, fps: float | None = None):
        self.path = Path(path).resolve()
        self.uri = str(self.path)
        self.fps = float(fps) if fps else None
        self._damage: str | None = None
        if self.path.name.lower().endswith(COMPRESSED_TAR_SUFFIXES):
            raise InputError(f"{self.path}: a compressed tar cannot be read in place; unpack it, or repack it "
                             "uncompressed (EPIC's frame archives are plain .tar)")
        numbered: dict[int, tuple[int, int]] = {}
        try:
            tf = tarfile.open(self.path, mode="r:")  # noqa: SIM115 - closed below
        except (tarfile.TarError, OSError) as exc:
            raise InputError(f"{self.path}: not a readable tar archive: {exc}") from exc
        try:
            while True:
                try:
                    member = tf.next()
                except tarfile.TarError as exc:  # a damaged header: keep what came before it
                    self._damage = f"the archive is damaged after {len(numbered)} frame files: {exc}"
                    break
                if member is None:
                    break
                tf.members.clear()  # tarfile keeps every header it read; an index of offsets is enough
                m = FRAME_NAME.match(PurePosixPath(member.name).name)
                if not m or not member.isfile():
                    continue
                number = int(m.group(1))
                if number in numbered:
                    raise InputError(f"{self.path}: two members for frame {number} ({member.name})")
                numbered[number] = (member.offset_data, member.size)
            end_of_members = tf.offset
        finally:
            tf.close()
        size = self.path.stat().st_size
        if self._damage is None and size - end_of_members < 1024:  # no end-of-archive blocks: cut off
            self._damage = "the archive is truncated (it ends without its end-of-archive blocks)"
        if numbered:
            last_off, last_size = max(numbered.values())
            if last_off + last_size > size:  # the last member's bytes are cut off
                numbered = {n: v for n, v in numbered.items() if v[0] + v[1] <= size}
                self._damage = "the archive is truncated (its last frame file is cut off)"
        self._set_numbers(numbered, str(self.path))
        self._file = open(self.path, "rb")  # noqa: SIM115 - closed in close()
        self._hash: str | None = None

    @property
    def damage(self) -> str | None:
        """Why the archive's index stops early (``None`` when it reads to the end)."""
        return self._damage

    def member_offsets(self) -> np.ndarray:
        """``[n, 2]`` int64 (byte offset, size) of each frame file, in frame order."""
        return np.asarray(self._handles, dtype=np.int64).reshape(-1, 2)

    def _read_bytes(self, handle: tuple[int, int]) -> bytes:
        offset, size = handle
        self._file.seek(offset)
        data = self._file.read(size)
        if len(data) < size:
            raise OSError(f"member at byte {offset} is cut off ({len(data)} of {size} bytes)")
        return data

    def _where(self, handle: tuple[int, int], number: int) -> str:
        return f"{self.path} member frame_{number:010d} (at byte {handle[0]})"

    def content_hash(self) -> str:
        if self._hash is None:
            self._hash = sha256_file(self.path).hexdigest()
        return self._hash

    def close(self) -> None:
        if not self._file.closed:
            self._file.close()
