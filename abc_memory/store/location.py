"""Where a store lives: a local folder, or a prefix in S3-compatible object storage (``s3://bucket/prefix``).

:class:`ObjectPath` is the small part of :class:`pathlib.Path` the store uses (``/``, ``name``,
``parent``, ``relative_to``, ``exists``, ``stat``, reading and writing whole objects) over
pyarrow's S3 filesystem, so the store's code reads the same for both. Objects are written
whole (an S3 PUT is atomic), so nothing needs the temporary-name-then-rename dance.

Credentials and the endpoint come from the usual environment variables (``AWS_ACCESS_KEY_ID``,
``AWS_SECRET_ACCESS_KEY``, ``AWS_REGION``, ``AWS_ENDPOINT_URL`` for a non-AWS server,
``AWS_ALLOW_HTTP=true`` for plain http). Delta commits on S3 need an atomic put-if-absent:
:func:`delta_storage_options` asks delta-rs for conditional puts (``If-None-Match``), which AWS S3,
MinIO, Ceph RGW, Cloudflare R2 and moto support; set ``ROBO_ABC_S3_CONDITIONAL_PUT=`` (empty) to
leave it to delta-rs's own environment settings (a DynamoDB locking provider, say).
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path, PurePosixPath

_SCHEMES = ("s3://", "s3a://")


def is_remote(root) -> bool:
    return isinstance(root, ObjectPath) or (isinstance(root, str) and root.lower().startswith(_SCHEMES))


def store_location(root) -> Path | ObjectPath:
    """``root`` as the store uses it: a Path for a local folder, an ObjectPath for ``s3://``."""
    if isinstance(root, ObjectPath):
        return root
    if is_remote(root):
        return ObjectPath(str(root))
    return Path(root)


def resolve_root(root) -> str:
    """A store root as flows pass it to other processes: an absolute folder, or the ``s3://`` URI as given."""
    if is_remote(root):
        return str(ObjectPath(str(root)))
    return str(Path(root).resolve())


def delta_storage_options(root) -> dict[str, str] | None:
    """delta-rs storage options for a store root (None: local)."""
    if not is_remote(root):
        return None
    opts: dict[str, str] = {}
    cput = os.environ.get("ROBO_ABC_S3_CONDITIONAL_PUT", "etag")
    if cput:
        opts["conditional_put"] = cput
    if os.environ.get("AWS_ENDPOINT_URL", "").startswith("http://"):
        opts.setdefault("allow_http", "true")
    return opts


_FS_CACHE: dict[str, object] = {}


def _filesystem(bucket: str):
    fs = _FS_CACHE.get(bucket)
    if fs is None:
        from pyarrow import fs as pafs

        fs, _ = pafs.FileSystem.from_uri(f"s3://{bucket}")
        _FS_CACHE[bucket] = fs
    return fs


@dataclass(frozen=True)
class _Stat:
    st_size: int
    st_mtime_ns: int


@dataclass(frozen=True)
class ObjectPath:
    """An object or prefix in S3-compatible storage, with the pathlib calls the store makes."""

    uri: str

    def __post_init__(self):
        scheme, _, rest = self.uri.partition("://")
        object.__setattr__(self, "uri", "s3://" + rest.strip("/"))

    # ---------------------------------------------------------------- names
    @property
    def _key(self) -> str:
        return self.uri[len("s3://"):]

    @property
    def bucket(self) -> str:
        return self._key.split("/", 1)[0]

    @property
    def fs(self):
        return _filesystem(self.bucket)

    @property
    def fs_path(self) -> str:
        """The path pyarrow's S3 filesystem takes (``bucket/key``)."""
        return self._key

    def __truediv__(self, other) -> ObjectPath:
        return ObjectPath(f"{self.uri}/{str(other).strip('/')}")

    def __str__(self) -> str:
        return self.uri

    def __lt__(self, other) -> bool:
        return str(self) < str(other)

    @property
    def name(self) -> str:
        return self._key.rsplit("/", 1)[-1]

    @property
    def parent(self) -> ObjectPath:
        return ObjectPath("s3://" + self._key.rsplit("/", 1)[0]) if "/" in self._key else self

    def relative_to(self, other) -> PurePosixPath:
        base = str(other).rstrip("/") + "/"
        if not self.uri.startswith(base):
            raise ValueError(f"{self.uri} is not under {other}")
        return PurePosixPath(self.uri[len(base):])

    def with_name(self, name: str) -> ObjectPath:
        return self.parent / name

    # ---------------------------------------------------------------- objects
    def _info(self):
        return self.fs.get_file_info(self.fs_path)

    def exists(self) -> bool:
        from pyarrow import fs as pafs

        return self._info().type != pafs.FileType.NotFound

    def is_dir(self) -> bool:
        from pyarrow import fs as pafs

        if self._info().type == pafs.FileType.Directory:
            return True
        sel = pafs.FileSelector(self.fs_path, allow_not_found=True, recursive=False)
        return bool(self.fs.get_file_info(sel))

    def stat(self) -> _Stat:
        info = self._info()
        from pyarrow import fs as pafs

        if info.type == pafs.FileType.NotFound:
            raise FileNotFoundError(self.uri)
        return _Stat(int(info.size or 0), int(info.mtime_ns or 0))

    def mkdir(self, parents: bool = True, exist_ok: bool = True) -> None:
        """Object storage has no folders: nothing to make."""

    def read_bytes(self) -> bytes:
        try:
            with self.fs.open_input_stream(self.fs_path) as f:
                return f.read()
        except FileNotFoundError:
            raise
        except OSError as exc:
            if "not found" in str(exc).lower() or "nosuchkey" in str(exc).lower():
                raise FileNotFoundError(self.uri) from exc
            raise

    def read_text(self, encoding: str = "utf-8") -> str:
        return self.read_bytes().decode(encoding)

    def write_bytes(self, data: bytes) -> None:
        with self.fs.open_output_stream(self.fs_path) as f:
            f.write(data)

    def write_text(self, text: str, encoding: str = "utf-8") -> None:
        self.write_bytes(text.encode(encoding))

    def open_output(self):
        return self.fs.open_output_stream(self.fs_path)

    def open_input_file(self):
        return self.fs.open_input_file(self.fs_path)

    def unlink(self, missing_ok: bool = False) -> None:
        try:
            self.fs.delete_file(self.fs_path)
        except FileNotFoundError:
            if not missing_ok:
                raise

    def glob(self, pattern: str):
        """Objects directly under this prefix whose name matches ``pattern`` (fnmatch)."""
        import fnmatch

        from pyarrow import fs as pafs

        sel = pafs.FileSelector(self.fs_path, allow_not_found=True, recursive=False)
        for info in self.fs.get_file_info(sel):
            name = info.path.rsplit("/", 1)[-1]
            if info.type == pafs.FileType.File and fnmatch.fnmatch(name, pattern):
                yield ObjectPath("s3://" + info.path)
