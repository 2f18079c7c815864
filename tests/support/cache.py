"""Generated test data kept in pytest's cache, keyed on the generator's source code and its arguments.

Rendering is the slow part of the tests that need clips; the generator is
deterministic, so its output is cached under a key made of ``abc_memory/synth``'s
code and the arguments: a change to either makes it again. The folder is filled
through a temporary name and a rename, so concurrent test sessions never see
half-written data; entries of an older generator unused for an hour are deleted.
"""

from __future__ import annotations

import hashlib
import os
import shutil
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

STALE_AFTER_S = 3600


def synth_key(*args) -> str:
    import abc_memory.synth as synth

    h = hashlib.sha256(repr(args).encode())
    for p in sorted(Path(synth.__file__).parent.glob("*.py")):
        h.update(p.read_bytes())
    return h.hexdigest()[:16]


def cached_folder(cache_root: Path, prefix: str, key: str, make: Callable[[Path], None]) -> Path:
    """``cache_root/<prefix>-<key>``, made by ``make(folder)`` unless it is already there."""
    cache_root = Path(cache_root)
    target = cache_root / f"{prefix}-{key}"
    if not (target / "DONE").exists():
        tmp = Path(tempfile.mkdtemp(prefix=f".tmp-{prefix}-", dir=cache_root))
        make(tmp)
        (tmp / "DONE").write_text("ok\n")
        try:
            os.rename(tmp, target)
        except OSError:  # another session got there first
            shutil.rmtree(tmp, ignore_errors=True)
        for old in cache_root.glob(f"{prefix}-*"):
            if old != target and time.time() - old.stat().st_mtime > STALE_AFTER_S:
                shutil.rmtree(old, ignore_errors=True)
    return target
