"""A small synthetic long recording for the tests, composed once and kept in pytest's cache.

Three clips of three seconds (cup, knife, mug: mug is outside the paper's nine
categories, so the default ``--nouns`` rejects its events), grasps every ~7 s
over 30 s, in the EPIC layout (frames, tar, HOA pickle, action CSV) and as MP4.
The cache key is the synth code and the arguments, as in ``tests/flows/flowclips.py``.
"""

from __future__ import annotations

import hashlib
import os
import shutil
import tempfile
import time
from pathlib import Path

CATEGORIES = ("cup", "knife", "mug")
SEED = 0
KW = {"minutes": 0.5, "grasp_every_s": 7.0, "clips_per_category": 1}
STALE_AFTER_S = 3600


def _key() -> str:
    import abc_memory.synth as synth

    h = hashlib.sha256(repr((CATEGORIES, SEED, sorted(KW.items()))).encode())
    for p in sorted(Path(synth.__file__).parent.glob("*.py")):
        h.update(p.read_bytes())
    return h.hexdigest()[:16]


def recording(cache_root: Path) -> Path:
    """The recording folder (see ``abc_memory.synth.recording`` for its layout)."""
    from abc_memory.synth.clips import ClipConfig
    from abc_memory.synth.recording import RecordingConfig, generate_recording

    target = Path(cache_root) / f"rec-{_key()}"
    if not (target / "DONE").exists():
        tmp = Path(tempfile.mkdtemp(prefix=".tmp-rec-", dir=cache_root))
        generate_recording(tmp, CATEGORIES, seed=SEED, formats=("mp4", "frames", "tar"),
                           config=RecordingConfig(**KW, clip=ClipConfig(texture_px=512)))
        (tmp / "DONE").write_text("ok\n")
        try:
            os.rename(tmp, target)
        except OSError:  # another session got there first
            shutil.rmtree(tmp, ignore_errors=True)
        for old in Path(cache_root).glob("rec-*"):
            if old != target and time.time() - old.stat().st_mtime > STALE_AFTER_S:
                shutil.rmtree(old, ignore_errors=True)
    return target
